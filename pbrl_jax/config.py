"""Configuration: the default PrefPPO config, validation before any tracing, and the traced
``HParams`` built from a config.

Static fields (shapes, loop lengths, ensemble size, segment length, query method) fix a compile.
Traced fields — marked ``# traced`` below — are leaves of ``HParams``: a grid over them reuses one
compiled program.
"""

from __future__ import annotations

import difflib
import math

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax import queries, teachers
from pbrl_jax.agents.ppo import PPOHParams
from pbrl_jax.agents.sac import SACHParams
from pbrl_jax.feedback import FEEDBACK_SOURCES, FIT_MODES, RENORMALIZE, REWARD_FIT_HOOKS

REWARD_SOURCES = ("learned", "ground_truth")
LEARNERS = ("ppo", "sac", "rlif", "hgdagger")  # ppo → PrefPPO, sac → PEBBLE, rlif / hgdagger → rlif.py
_INTERVENTION_LEARNERS = ("rlif", "hgdagger")  # configured by rlif_config.py (until per-component config)


def default_config(learner: str = "ppo") -> ml_collections.ConfigDict:
    """The default config of a learner on ``arm_reach``, sized to finish in a few minutes on
    2 CPU cores: ``"ppo"`` → PrefPPO, ``"sac"`` → PEBBLE."""
    if learner == "sac":
        return pebble_config()
    if learner in _INTERVENTION_LEARNERS:
        from pbrl_jax import rlif_config

        return rlif_config.default_config(learner, pebble_config(), add_host_fields)
    if learner != "ppo":
        raise ConfigError(f"unknown learner {learner!r}; choose one of {LEARNERS}")
    c = ml_collections.ConfigDict()
    c.env = "arm_reach"  # registry name in envs.make
    c.learner = "ppo"
    c.reward_source = "learned"  # "learned" (PbRL) or "ground_truth" (baseline)
    c.seed = 0
    c.num_seeds = 2  # runs trained at once by jax.vmap
    c.num_envs = 64  # parallel envs per run
    c.episode_length = 100  # fixed time limit (env steps)
    c.stagger_episodes = True  # each env's episode clock starts at a uniform t ∈ [0, episode_length)
    c.rollout_length = 50  # env steps per env per PPO iteration
    c.total_env_steps = 600_000  # per run; rounded up to whole evaluation chunks
    c.eval_every = 20  # PPO iterations between evaluations (one host sync per chunk)
    c.num_eval_envs = 32  # episodes per evaluation

    c.ppo = ml_collections.ConfigDict()
    c.ppo.hidden = (64, 64)
    c.ppo.activation = "tanh"
    c.ppo.epochs = 4
    c.ppo.num_minibatches = 4
    c.ppo.max_grad_norm = 0.5
    c.ppo.learning_rate = 1e-3  # traced
    c.ppo.entropy_coef = 1e-3  # traced
    c.ppo.clip_eps = 0.2  # traced
    c.ppo.gamma = 0.97  # traced
    c.ppo.gae_lambda = 0.95  # traced
    c.ppo.value_coef = 0.5  # traced

    # B-Pref's PrefPPO: unsupervised state-entropy PPO before the first query (learned reward only
    # unless ground_truth_pretrain), then the first session and a value-head reset.
    c.prefppo = ml_collections.ConfigDict()
    c.prefppo.pretrain_steps = 32_000  # env steps per run on the k-NN bonus (B-Pref: 32k; 0: off)
    c.prefppo.knn_k = 5  # the bonus is the distance to the k-th nearest pre-training state
    c.prefppo.knn_samples = 1024  # pre-training states the neighbours are searched among, per iteration
    c.prefppo.entropy_scale = 1.0  # traced: weight of the normalised bonus
    c.prefppo.reset_value = True  # re-initialise the value head when pre-training ends (B-Pref)
    c.prefppo.ground_truth_pretrain = False  # pre-train reward_source=ground_truth runs too (off: plain PPO)

    c.reward_model = reward_model_config()

    c.feedback = ml_collections.ConfigDict()
    c.feedback.budget = 400  # total labels per run (skipped queries count)
    c.feedback.queries_per_session = 40
    c.feedback.first_session = 0  # iteration of the first session
    c.feedback.session_every = 15  # iterations between sessions (spread over the run)
    c.feedback.segment_length = 25  # H, env steps per segment
    c.feedback.segments_per_iter = 64  # segments cut from each rollout into the pool
    c.feedback.pool_capacity = 1024  # recent segments kept for querying
    c.feedback.candidates_factor = 10  # candidates = factor × queries_per_session
    c.feedback.query_method = "disagreement"  # one of queries.METHODS
    c.feedback.source = "scripted"  # a name in feedback.FEEDBACK_SOURCES: who labels the queries

    c.teacher = teacher_config("oracle")
    c.out = ""  # run directory; default runs/<env>-<time>
    add_host_fields(c)
    return c


def pebble_config() -> ml_collections.ConfigDict:
    """PEBBLE (SAC on the learned reward, k-NN entropy pre-training) on ``arm_reach``, CPU-sized:
    2 seeds × 16 envs, 100k env steps and 400 oracle labels per seed.

    One iteration = ``rollout_length`` env steps of ``num_envs`` envs into the replay buffer, then
    round(``sac.utd`` × ``rollout_length``) SAC updates. Phases by env steps: ``random_steps`` of
    uniform actions without updates, ``pretrain_steps`` on the entropy bonus, then the first
    feedback session (and a critic reset) and training on the learned reward.
    """
    c = ml_collections.ConfigDict()
    c.env = "arm_reach"
    c.learner = "sac"
    c.reward_source = "learned"  # "learned" (PEBBLE) or "ground_truth" (SAC baseline, same code)
    c.seed = 0
    c.num_seeds = 2
    c.num_envs = 16
    c.episode_length = 100
    c.stagger_episodes = True  # each env's episode clock starts at a uniform t ∈ [0, episode_length)
    c.rollout_length = 10  # env steps per env per iteration
    c.total_env_steps = 100_000  # per run; rounded up to whole evaluation chunks
    c.eval_every = 25  # iterations between evaluations
    c.num_eval_envs = 32

    c.sac = ml_collections.ConfigDict()
    c.sac.hidden = (128, 128)  # PEBBLE's Meta-World runs use 3 × 256 (the GPU config: 2 × 256)
    c.sac.activation = "relu"
    c.sac.batch_size = 128
    c.sac.utd = 4.0  # gradient updates per env-step batch (one step of all num_envs envs)
    c.sac.buffer_capacity = 100_000  # transitions per run (rows = capacity // num_envs)
    c.sac.log_std_min = -5.0
    c.sac.log_std_max = 2.0
    c.sac.actor_lr = 3e-4  # traced
    c.sac.critic_lr = 3e-4  # traced
    c.sac.alpha_lr = 3e-4  # traced (PEBBLE: 1e-4; our rewards are ≤ 1 a step, so α must fall faster)
    c.sac.init_temperature = 0.1  # traced
    c.sac.tau = 0.005  # traced
    c.sac.gamma = 0.99  # traced
    c.sac.target_update_every = 2  # gradient updates per Polyak step of the target critics (PEBBLE: 2)

    c.pebble = ml_collections.ConfigDict()
    c.pebble.random_steps = 1_000  # env steps per run of uniform actions, no updates
    c.pebble.pretrain_steps = 9_000  # env steps per run on the k-NN entropy bonus (0: off)
    c.pebble.knn_k = 5
    c.pebble.knn_samples = 1024  # buffered states the neighbours are searched among, per batch
    c.pebble.entropy_scale = 1.0  # traced: weight of the normalised bonus
    c.pebble.reset_critic = True  # re-initialise the critics when pre-training ends
    c.pebble.reset_update = 100  # extra SAC updates right after the critic reset (PEBBLE: 100)
    c.pebble.ground_truth_pretrain = False  # GT-SAC also pre-trains and resets (off: plain SAC)

    c.reward_model = reward_model_config()

    c.feedback = ml_collections.ConfigDict()
    c.feedback.budget = 400
    c.feedback.queries_per_session = 40
    c.feedback.session_every = 25  # iterations between sessions; the first ends pre-training
    c.feedback.segment_length = 25
    c.feedback.query_window = 500  # newest buffer rows (env steps per env) queries come from
    c.feedback.candidates_factor = 10
    c.feedback.query_method = "disagreement"
    c.feedback.source = "scripted"

    c.teacher = teacher_config("oracle")
    c.out = ""
    add_host_fields(c)
    return c


def reward_model_config() -> ml_collections.ConfigDict:
    """The reward ensemble and its fit schedule (both learners)."""
    r = ml_collections.ConfigDict()
    r.ensemble_size = 3
    r.hidden = (128, 128, 128)  # the reference uses 3 × 256 (the GPU configs do)
    r.activation = "leaky_relu"
    r.batch_size = 64  # pairs per member per step (reference: 128)
    # "epochs": B-Pref's schedule (≤ max_epochs passes over all labels, stop above stop_accuracy;
    # the B-Pref configs use it); "steps": updates_per_session minibatch steps. The CPU defaults
    # take "steps": at their 400 labels the epoch schedule stops at 97 % training accuracy with a
    # 10–30× higher loss, and default PrefPPO reached 73 ± 20 GT return (success 0.67) with it vs
    # 91.5 ± 0.2 (1.00) with steps (README, Methods).
    r.fit = "steps"
    r.max_epochs = 50  # epochs mode: at most this many passes over all labels per session
    #                    (B-Pref's reward_update: 50 in its PrefPPO scripts, 10–200 for PEBBLE)
    r.stop_accuracy = 0.97  # traced: epochs mode stops once training accuracy exceeds this
    r.updates_per_session = 100  # steps mode: gradient steps after each feedback session
    r.fit_hooks = ()  # names in feedback.REWARD_FIT_HOOKS applied to every fit step, in order
    r.renormalize = "refit"  # each session's input statistics: "refit" | "preserve" | "freeze"
    #                          (feedback.RENORMALIZE; README "Methods" has the measured trade-off)
    r.std_floor = 0.01  # input features with a smaller std are centred, not scaled
    r.input_clip = 10.0  # standardised inputs are clipped to ± this
    r.learning_rate = 3e-4  # traced
    return r


ON_NAN = ("stop_run", "stop_sweep")


def add_host_fields(c: ml_collections.ConfigDict) -> None:
    """Host-loop fields of every learner's config: they fix no compile (``HOST_FIELDS``)."""
    c.checkpoint_every = 0  # chunks between checkpoints (0: only at the end); needs an out dir
    c.keep_checkpoints = 2  # newest checkpoints kept (older ones are deleted)
    c.on_nan = "stop_run"  # a run turning non-finite: "stop_run" (freeze it) or "stop_sweep"


# Fields only the host loop reads: not part of a compile, free to differ on resume.
HOST_FIELDS = ("out", "checkpoint_every", "keep_checkpoints", "on_nan")


def teacher_config(name: str) -> ml_collections.ConfigDict:
    """A B-Pref preset as config fields (all traced)."""
    teachers.preset(name)  # raises for an unknown name, listing the presets
    defaults = teachers.TeacherParams()
    fields = ("beta", "gamma", "eps_mistake", "eps_skip", "eps_equal")
    return ml_collections.ConfigDict(
        {f: float(teachers.PRESETS[name].get(f, getattr(defaults, f))) for f in fields})


# Config fields that are leaves of HParams, so a sweep can vary them without recompiling.
PPO_TRACED_FIELDS = (
    [f"ppo.{f}" for f in ("learning_rate", "entropy_coef", "clip_eps", "gamma", "gae_lambda",
                                  "value_coef")]
    + ["reward_model.learning_rate", "reward_model.stop_accuracy"]
    + [f"teacher.{f}" for f in ("beta", "gamma", "eps_mistake", "eps_skip", "eps_equal")]
    + ["prefppo.entropy_scale"]
)


SAC_TRACED_FIELDS = (
    [f"sac.{f}" for f in ("actor_lr", "critic_lr", "alpha_lr", "init_temperature", "tau", "gamma")]
    + ["pebble.entropy_scale", "reward_model.learning_rate", "reward_model.stop_accuracy"]
    + [f"teacher.{f}" for f in ("beta", "gamma", "eps_mistake", "eps_skip", "eps_equal")]
)
TRACED_FIELDS = PPO_TRACED_FIELDS  # the default learner's


def traced_fields(c: ml_collections.ConfigDict) -> tuple[str, ...]:
    """Dotted config keys a sweep may vary for ``c``'s learner (leaves of its hparams)."""
    if c.learner in _INTERVENTION_LEARNERS:
        from pbrl_jax import rlif_config

        return rlif_config.TRACED_FIELDS
    return tuple(SAC_TRACED_FIELDS if c.learner == "sac" else PPO_TRACED_FIELDS)


@struct.dataclass
class HParams:
    """Traced hyperparameters of one run (float32 scalars; a leading axis when vmapped)."""

    ppo: PPOHParams
    reward_lr: jax.Array
    teacher: teachers.TeacherParams
    entropy_scale: jax.Array  # weight of the k-NN bonus during pre-training
    reward_stop_acc: jax.Array | float = 0.97


@struct.dataclass
class PEBBLEHParams:
    """Traced hyperparameters of one PEBBLE run."""

    sac: SACHParams
    entropy_scale: jax.Array
    reward_lr: jax.Array
    teacher: teachers.TeacherParams
    reward_stop_acc: jax.Array | float = 0.97


def hparams_from_config(c: ml_collections.ConfigDict) -> HParams | PEBBLEHParams:
    """The traced hyperparameters of ``c``'s learner (float32 scalars)."""
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    if c.learner in _INTERVENTION_LEARNERS:
        from pbrl_jax import rlif_config

        return rlif_config.hparams(c)
    teacher = teachers.as_arrays(teachers.TeacherParams(**c.teacher.to_dict()))
    if c.learner == "sac":
        s = c.sac
        return PEBBLEHParams(
            sac=SACHParams(actor_lr=f32(s.actor_lr), critic_lr=f32(s.critic_lr), alpha_lr=f32(s.alpha_lr),
                           init_temperature=f32(s.init_temperature), tau=f32(s.tau), gamma=f32(s.gamma)),
            entropy_scale=f32(c.pebble.entropy_scale), reward_lr=f32(c.reward_model.learning_rate),
            teacher=teacher, reward_stop_acc=f32(c.reward_model.stop_accuracy))
    return HParams(
        ppo=PPOHParams(learning_rate=f32(c.ppo.learning_rate), entropy_coef=f32(c.ppo.entropy_coef),
                       clip_eps=f32(c.ppo.clip_eps), gamma=f32(c.ppo.gamma),
                       gae_lambda=f32(c.ppo.gae_lambda), value_coef=f32(c.ppo.value_coef)),
        reward_lr=f32(c.reward_model.learning_rate),
        teacher=teacher,
        entropy_scale=f32(c.prefppo.entropy_scale),
        reward_stop_acc=f32(c.reward_model.stop_accuracy),
    )


class ConfigError(ValueError):
    """A config failed validation; the message lists every problem."""


def num_iterations(c) -> int:
    per_iter = c.num_envs * c.rollout_length
    chunks = max(1, math.ceil(c.total_env_steps / (per_iter * c.eval_every)))
    return chunks * c.eval_every


def num_sessions(c) -> int:
    return math.ceil(c.feedback.budget / c.feedback.queries_per_session)


def pretrains(c) -> bool:
    """Whether a run has the unsupervised pre-training phase: learned-reward runs, and
    ground-truth runs only with ``<learner block>.ground_truth_pretrain`` (the GT baselines of
    B-Pref, its PPO and SAC upper bounds, are the plain algorithms)."""
    block = c.pebble if c.learner == "sac" else c.prefppo
    return c.reward_source == "learned" or block.ground_truth_pretrain


def pebble_phases(c) -> tuple[int, int]:
    """(first iteration with SAC updates, first iteration after pre-training = first session).
    Without pre-training (``pretrains(c)`` False) the two are equal."""
    per_iter = c.num_envs * c.rollout_length
    random_iters = math.ceil(c.pebble.random_steps / per_iter)
    pretrain = math.ceil(c.pebble.pretrain_steps / per_iter) if pretrains(c) else 0
    return random_iters, random_iters + pretrain


def prefppo_pretrain_iters(c) -> int:
    """PPO iterations of k-NN state-entropy pre-training (0 if ``pretrains(c)`` is False)."""
    per_iter = c.num_envs * c.rollout_length
    return math.ceil(c.prefppo.pretrain_steps / per_iter) if pretrains(c) else 0


def first_session(c) -> int:
    """Iteration of the first feedback session: when pre-training ends (PEBBLE), or
    ``feedback.first_session`` iterations after it (PrefPPO)."""
    return pebble_phases(c)[1] if c.learner == "sac" else prefppo_pretrain_iters(c) + c.feedback.first_session


def updates_per_iter(c) -> int:
    """SAC gradient updates per iteration: round(utd × rollout_length)."""
    return round(c.sac.utd * c.rollout_length)


_COMMON_POSITIVE = ["num_seeds", "num_envs", "episode_length", "rollout_length", "total_env_steps",
                    "eval_every", "num_eval_envs", "reward_model.ensemble_size",
                    "reward_model.batch_size", "reward_model.updates_per_session", "feedback.budget",
                    "feedback.queries_per_session", "feedback.session_every",
                    "feedback.segment_length", "feedback.candidates_factor",
                    "reward_model.learning_rate", "keep_checkpoints", "reward_model.max_epochs",
                    "reward_model.std_floor", "reward_model.input_clip"]
_POSITIVE = {
    "ppo": ["ppo.epochs", "ppo.num_minibatches", "feedback.segments_per_iter",
            "feedback.pool_capacity", "ppo.learning_rate", "ppo.max_grad_norm",
            "prefppo.knn_k", "prefppo.knn_samples"],
    "sac": ["sac.batch_size", "sac.buffer_capacity", "feedback.query_window", "pebble.knn_k",
            "pebble.knn_samples", "sac.actor_lr", "sac.critic_lr", "sac.alpha_lr",
            "sac.init_temperature", "sac.utd", "sac.tau", "sac.target_update_every"],
}
_FLOAT_FIELDS = ("learning_rate", "_lr", "init_temperature", "utd", "tau", "max_grad_norm", "std_floor",
                 "input_clip")
_UNIT = {"ppo": ["ppo.gamma", "ppo.gae_lambda"], "sac": ["sac.gamma", "sac.tau"]}
_NON_NEGATIVE = {"ppo": ["ppo.entropy_coef", "ppo.clip_eps", "ppo.value_coef", "feedback.first_session",
                         "prefppo.pretrain_steps", "prefppo.entropy_scale"],
                 "sac": ["pebble.random_steps", "pebble.pretrain_steps", "pebble.entropy_scale",
                         "pebble.reset_update"]}
_COMMON_NON_NEGATIVE = ["checkpoint_every", "teacher.eps_skip", "teacher.eps_equal"]
_INTEGER_NON_NEGATIVE = ("feedback.first_session", "pebble.random_steps", "pebble.pretrain_steps",
                         "checkpoint_every", "prefppo.pretrain_steps", "pebble.reset_update")
_CHOICES = {"reward_source": REWARD_SOURCES, "feedback.query_method": queries.METHODS, "on_nan": ON_NAN,
            "reward_model.fit": FIT_MODES, "reward_model.renormalize": RENORMALIZE}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _type_problem(key: str, value, default) -> str | None:
    """Why ``value`` cannot stand where the default config has ``default`` (None if it can)."""
    if key == "env" and not isinstance(value, str):
        return None  # a brax Env instance is allowed (``train(config, env=...)`` style)
    if key.endswith("fit_hooks"):
        ok = isinstance(value, (tuple, list)) and all(isinstance(v, str) for v in value)
        return None if ok else f"{key} must be a tuple of hook names, got {value!r}"
    if isinstance(default, bool):
        ok = isinstance(value, bool)
    elif isinstance(default, int):
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif isinstance(default, float):
        ok = _is_number(value)
    elif isinstance(default, tuple):
        ok = (isinstance(value, (tuple, list)) and len(value) > 0
              and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in value))
        if not ok:
            return f"{key} must be a non-empty tuple of positive integers, got {value!r}"
    else:
        ok = isinstance(value, type(default))
    if ok:
        return None
    want = {bool: "a bool", int: "an integer", float: "a number", str: "a string"}.get(
        type(default), type(default).__name__)
    return f"{key} must be {want}, got {type(value).__name__} {value!r}"


def key_problems(c: ml_collections.ConfigDict) -> tuple[list[str], set[str]]:
    """Unknown keys (with the closest known ones), missing keys and wrong types, checked against
    ``default_config(c.learner)``. Returns (problems, keys that have one)."""
    reference = default_config(c.learner)
    known, given = flat_keys(reference), flat_keys(c)
    problems, bad = [], set()
    for key in given:
        if key not in known:
            close = difflib.get_close_matches(key, known, n=3)
            hint = f"; did you mean {' or '.join(repr(k) for k in close)}?" if close else ""
            problems.append(f"unknown config key {key!r} for learner {c.learner!r}{hint}")
            bad.add(key)
        else:
            why = _type_problem(key, _get(c, key), _get(reference, key))
            if why:
                problems.append(why)
                bad.add(key)
    for key in known:
        if key not in given and key not in HOST_FIELDS:
            problems.append(f"config key {key!r} is missing (learner {c.learner!r}; start from "
                            f"pbrl_jax.default_config({c.learner!r}))")
            bad.add(key)
    return problems, bad


def validate(c: ml_collections.ConfigDict) -> None:
    """Check a config before anything is traced; raise ``ConfigError`` listing all problems.

    Checked: unknown keys (with did-you-mean) and missing keys against ``default_config`` of the
    learner, types, ranges (positive sizes and learning rates, probabilities and discounts in
    [0, 1], non-negative coefficients, choices), then relations between fields (segment vs
    episode and rollout, budget vs sessions vs run length, buffer vs query window, …). Every
    problem is reported at once; a relation is checked whenever the fields it reads passed.
    """
    import envs  # the registry; local import keeps config importable without MuJoCo
    from pbrl_jax.networks import ACTIVATIONS

    if not isinstance(c, ml_collections.ConfigDict):
        raise ConfigError(f"invalid config: expected an ml_collections.ConfigDict, got {type(c).__name__}")
    if c.get("learner") not in LEARNERS:
        raise ConfigError(f"invalid config:\n  - learner must be one of {LEARNERS}, got {c.get('learner')!r}")
    lr = c.learner
    problems, bad = key_problems(c)
    host = ml_collections.ConfigDict()
    add_host_fields(host)  # the defaults stand in for host fields an older config lacks
    given = set(flat_keys(c))
    get = lambda name: host[name] if name in host and name not in given else _get(c, name)
    if lr in _INTERVENTION_LEARNERS:
        _validate_intervention(c, problems, bad, host)
        return

    def check(name: str, ok, message: str) -> None:
        if name in bad:
            return  # already reported (unknown, missing or mistyped)
        if not ok(get(name)):
            problems.append(message.format(name=name, v=get(name)))
            bad.add(name)

    for name in _COMMON_POSITIVE + _POSITIVE[lr]:
        integer = not name.endswith(_FLOAT_FIELDS)
        check(name, lambda v: _is_number(v) and v > 0, "{name} must be a positive number, got {v!r}")
        if integer:
            check(name, lambda v: isinstance(v, int), "{name} must be an integer, got {v!r}")
    for name in _NON_NEGATIVE[lr] + _COMMON_NON_NEGATIVE:
        integer = name in _INTEGER_NON_NEGATIVE
        kind = "an integer ≥ 0" if integer else "≥ 0"
        ok = lambda v, integer=integer: _is_number(v) and v >= 0 and (isinstance(v, int) or not integer)
        check(name, ok, "{name} must be " + kind + ", got {v!r}")
    for name in ["teacher.eps_mistake", "teacher.gamma", "reward_model.stop_accuracy"] + _UNIT[lr]:
        check(name, lambda v: _is_number(v) and 0.0 <= v <= 1.0, "{name} must be in [0, 1], got {v!r}")
    check("teacher.beta", lambda v: _is_number(v) and not math.isnan(v),
          "{name} must be a number (inf or ≤ 0: the rational teacher), got {v!r}")
    choices_now = {**_CHOICES, "feedback.source": tuple(FEEDBACK_SOURCES)}  # registries, as they are now
    for name, choices in choices_now.items():
        check(name, lambda v, choices=choices: v in choices,
              "{name} must be one of " + repr(tuple(choices)) + ", got {v!r}")
    for name in (f"{lr}.activation", "reward_model.activation"):
        check(name, lambda v: v in ACTIVATIONS, "{name} must be one of " + repr(sorted(ACTIVATIONS))
              + ", got {v!r}")
    if "env" not in bad and isinstance(c.env, str) and c.env not in envs.registered():
        problems.append(f"env {c.env!r} is not registered; choose one of {envs.registered()}")
    check("reward_model.fit_hooks", lambda v: all(h in REWARD_FIT_HOOKS for h in v),
          "{name} names unknown hooks {v!r}; registered: " + repr(sorted(REWARD_FIT_HOOKS)))
    if lr == "sac":
        check("sac.log_std_min", lambda v: _is_number(v), "{name} must be a number, got {v!r}")
    problems += _relations(c, bad)
    if problems:
        raise ConfigError("invalid config:\n  - " + "\n  - ".join(problems))


def _validate_intervention(c, problems: list[str], bad: set[str], host) -> None:
    """``validate`` for the learners of intervention feedback: their rules are ``rlif_config.check``."""
    import envs
    from pbrl_jax import rlif_config
    from pbrl_jax.configlib import Checker
    from pbrl_jax.networks import ACTIVATIONS

    chk = Checker(c, default_config(c.learner), problems, bad, fallback={k: host[k] for k in host})
    rlif_config.check(c, chk)
    chk.choice("sac.activation", sorted(ACTIVATIONS))
    chk.number("sac.log_std_min", "sac.log_std_max")
    chk.choice("on_nan", ON_NAN)
    if "env" not in bad and isinstance(c.env, str) and c.env not in envs.registered():
        problems.append(f"env {c.env!r} is not registered; choose one of {envs.registered()}")
    if problems:
        raise ConfigError("invalid config:\n  - " + "\n  - ".join(problems))


def _relations(c, bad: set[str]) -> list[str]:
    """Relations between fields; each is checked only if every field it reads passed."""
    problems = []
    fb = c.feedback

    def rel(fields: tuple[str, ...], failed, message) -> None:
        if not bad.intersection(fields) and failed():
            problems.append(message())

    fbf = lambda *names: tuple(f"feedback.{n}" for n in names)
    rel(fbf("budget", "queries_per_session"), lambda: fb.budget < fb.queries_per_session,
        lambda: f"feedback.budget ({fb.budget}) is smaller than feedback.queries_per_session "
                f"({fb.queries_per_session})")
    rel(fbf("segment_length") + ("episode_length",), lambda: fb.segment_length > c.episode_length,
        lambda: f"feedback.segment_length ({fb.segment_length}) is longer than episode_length "
                f"({c.episode_length})")
    rel(("rollout_length", "episode_length"), lambda: c.rollout_length > c.episode_length,
        lambda: f"rollout_length ({c.rollout_length}) is longer than episode_length ({c.episode_length}): "
                "an env would restart twice in one rollout from the same fresh reset state")
    if c.learner == "ppo":
        rel(fbf("segment_length") + ("rollout_length",), lambda: fb.segment_length > c.rollout_length,
            lambda: f"feedback.segment_length ({fb.segment_length}) is longer than rollout_length "
                    f"({c.rollout_length}): segments are cut from one rollout")
        need = 2 * fb.queries_per_session if "feedback.queries_per_session" not in bad else 2
        rel(fbf("pool_capacity", "queries_per_session"), lambda: fb.pool_capacity < max(2, need),
            lambda: f"feedback.pool_capacity ({fb.pool_capacity}) holds fewer segments than one "
                    f"session's queries need (2 × feedback.queries_per_session = {need})")
        rel(fbf("pool_capacity", "segments_per_iter"), lambda: fb.segments_per_iter > fb.pool_capacity,
            lambda: f"feedback.segments_per_iter ({fb.segments_per_iter}) is larger than "
                    f"feedback.pool_capacity ({fb.pool_capacity}): one iteration would overwrite itself")
        rel(("prefppo.knn_k", "prefppo.knn_samples"), lambda: c.prefppo.knn_k >= c.prefppo.knn_samples,
            lambda: f"prefppo.knn_k ({c.prefppo.knn_k}) must be smaller than prefppo.knn_samples "
                    f"({c.prefppo.knn_samples})")
        rel(("prefppo.pretrain_steps", "prefppo.ground_truth_pretrain", "reward_source", "num_envs",
             "rollout_length", "total_env_steps", "eval_every"),
            lambda: prefppo_pretrain_iters(c) >= num_iterations(c),
            lambda: f"prefppo.pretrain_steps ({c.prefppo.pretrain_steps}) takes {prefppo_pretrain_iters(c)} "
                    f"iterations, not fewer than the run's {num_iterations(c)} (total_env_steps = "
                    f"{c.total_env_steps})")
        rel(("num_envs", "rollout_length", "ppo.num_minibatches"),
            lambda: (c.num_envs * c.rollout_length) % c.ppo.num_minibatches,
            lambda: f"num_envs × rollout_length ({c.num_envs * c.rollout_length}) must be divisible by "
                    f"ppo.num_minibatches ({c.ppo.num_minibatches})")
    else:
        rows = lambda: c.sac.buffer_capacity // c.num_envs
        rel(("sac.buffer_capacity", "num_envs") + fbf("query_window"), lambda: rows() < fb.query_window,
            lambda: f"sac.buffer_capacity ({c.sac.buffer_capacity}) holds {rows()} steps per env, fewer "
                    f"than feedback.query_window ({fb.query_window})")
        rel(fbf("query_window", "segment_length"), lambda: fb.query_window < fb.segment_length,
            lambda: f"feedback.query_window ({fb.query_window}) is shorter than one segment "
                    f"(feedback.segment_length = {fb.segment_length})")
        starts = lambda: (fb.query_window - fb.segment_length + 1) * c.num_envs
        rel(fbf("query_window", "segment_length", "queries_per_session") + ("num_envs",),
            lambda: fb.query_window >= fb.segment_length and starts() < 2 * fb.queries_per_session,
            lambda: f"the query window holds {starts()} distinct segments ((feedback.query_window − "
                    "feedback.segment_length + 1) × num_envs), fewer than one session's queries need "
                    f"(2 × feedback.queries_per_session = {2 * fb.queries_per_session})")
        rel(("sac.buffer_capacity", "num_envs", "rollout_length"), lambda: rows() < c.rollout_length,
            lambda: f"sac.buffer_capacity ({c.sac.buffer_capacity}) holds {rows()} steps per env, fewer "
                    f"than one iteration's rollout_length ({c.rollout_length})")
        rel(("sac.utd", "rollout_length"), lambda: updates_per_iter(c) < 1,
            lambda: f"sac.utd ({c.sac.utd}) × rollout_length ({c.rollout_length}) rounds to 0 gradient "
                    "updates per iteration")
        rel(("sac.log_std_min", "sac.log_std_max"), lambda: c.sac.log_std_min >= c.sac.log_std_max,
            lambda: f"sac.log_std_min ({c.sac.log_std_min}) must be smaller than sac.log_std_max "
                    f"({c.sac.log_std_max})")
        rel(("pebble.knn_k", "pebble.knn_samples"), lambda: c.pebble.knn_k >= c.pebble.knn_samples,
            lambda: f"pebble.knn_k ({c.pebble.knn_k}) must be smaller than pebble.knn_samples "
                    f"({c.pebble.knn_samples})")
        rel(("pebble.random_steps", "pebble.pretrain_steps", "total_env_steps"),
            lambda: c.pebble.random_steps + c.pebble.pretrain_steps >= c.total_env_steps,
            lambda: f"pebble.random_steps + pebble.pretrain_steps "
                    f"({c.pebble.random_steps + c.pebble.pretrain_steps}) is not shorter than the run "
                    f"(total_env_steps = {c.total_env_steps})")
    schedule = ("num_envs", "rollout_length", "total_env_steps", "eval_every") + fbf(
        "budget", "queries_per_session", "session_every") + (
        ("feedback.first_session", "prefppo.pretrain_steps", "prefppo.ground_truth_pretrain")
        if c.learner == "ppo" else ("pebble.random_steps", "pebble.pretrain_steps"))
    if c.get("reward_source") == "learned":
        def late():
            last = first_session(c) + (num_sessions(c) - 1) * fb.session_every
            return last >= num_iterations(c)

        rel(schedule, late, lambda: (
            f"the label budget needs {num_sessions(c)} sessions, the last at iteration "
            f"{first_session(c) + (num_sessions(c) - 1) * fb.session_every}, but the run has only "
            f"{num_iterations(c)} iterations: raise total_env_steps or queries_per_session, or lower "
            "session_every or budget"))
    return problems


def _get(c, dotted: str):
    for part in dotted.split("."):
        c = c[part]
    return c


def apply_overrides(c: ml_collections.ConfigDict, overrides: list[str]) -> ml_collections.ConfigDict:
    """Return a copy of ``c`` with ``key=value`` overrides (dotted keys) applied.

    Values are parsed as Python literals and must match the field's type; an unknown key raises
    ``ConfigError`` with the closest valid keys.
    """
    import ast

    c = ml_collections.ConfigDict(c.to_dict())
    keys = flat_keys(c)
    problems = []
    for item in overrides:
        if "=" not in item:
            problems.append(f"override {item!r} is not of the form key=value")
            continue
        key, raw = item.split("=", 1)
        key = key.strip()
        if key not in keys:
            close = difflib.get_close_matches(key, keys, n=3)
            hint = f"; did you mean {' or '.join(close)}?" if close else ""
            problems.append(f"unknown config key {key!r}{hint}")
            continue
        old = _get(c, key)
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            value = raw  # a bare string
        if raw in ("inf", "-inf"):
            value = float(raw)
        if isinstance(old, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(old, tuple) and isinstance(value, (list, int, str)):
            value = tuple(value) if isinstance(value, list) else (value,)
        if type(value) is not type(old):
            problems.append(f"{key} expects {type(old).__name__}, got {raw!r}")
            continue
        parent, leaf = (c, key) if "." not in key else (_get(c, key.rsplit(".", 1)[0]), key.rsplit(".", 1)[1])
        parent[leaf] = value
    if problems:
        raise ConfigError("invalid overrides:\n  - " + "\n  - ".join(problems))
    return c


def config_from_dict(d: dict) -> ml_collections.ConfigDict:
    """A config from ``config.to_dict()`` or its JSON (lists back to tuples where the learner's
    default has a tuple; unknown keys are kept, for ``validate`` to report)."""
    reference = default_config(d.get("learner", "ppo")) if d.get("learner", "ppo") in LEARNERS else None

    def convert(node: dict, ref):
        out = {}
        for k, v in node.items():
            r = ref.get(k) if isinstance(ref, ml_collections.ConfigDict) else None
            if isinstance(v, dict):
                out[k] = convert(v, r)
            elif isinstance(v, list) and (isinstance(r, tuple) or r is None):
                out[k] = tuple(v)
            elif isinstance(r, float) and v in ("inf", "-inf", "nan"):  # logging.to_jsonable's
                out[k] = float(v)
            else:
                out[k] = v
        return out

    return ml_collections.ConfigDict(convert(d, reference))


def flat_keys(c, prefix: str = "") -> list[str]:
    out = []
    for k, v in c.items():
        if isinstance(v, ml_collections.ConfigDict):
            out += flat_keys(v, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}")
    return out
