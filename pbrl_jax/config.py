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

REWARD_SOURCES = ("learned", "ground_truth")
LEARNERS = ("ppo", "sac")  # ppo → PrefPPO, sac → PEBBLE


def default_config(learner: str = "ppo") -> ml_collections.ConfigDict:
    """The default config of a learner on ``arm_reach``, sized to finish in a few minutes on
    2 CPU cores: ``"ppo"`` → PrefPPO, ``"sac"`` → PEBBLE."""
    if learner == "sac":
        return pebble_config()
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

    c.reward_model = ml_collections.ConfigDict()
    c.reward_model.ensemble_size = 3
    c.reward_model.hidden = (128, 128, 128)  # the reference uses 3 × 256 (GPU config does)
    c.reward_model.activation = "leaky_relu"
    c.reward_model.batch_size = 64  # pairs per member per step
    c.reward_model.updates_per_session = 100  # gradient steps after each feedback session
    c.reward_model.learning_rate = 3e-4  # traced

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

    c.teacher = teacher_config("oracle")
    c.out = ""  # run directory; default runs/<env>-<time>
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

    c.pebble = ml_collections.ConfigDict()
    c.pebble.random_steps = 1_000  # env steps per run of uniform actions, no updates
    c.pebble.pretrain_steps = 9_000  # env steps per run on the k-NN entropy bonus (0: off)
    c.pebble.knn_k = 5
    c.pebble.knn_samples = 1024  # buffered states the neighbours are searched among, per batch
    c.pebble.entropy_scale = 1.0  # traced: weight of the normalised bonus
    c.pebble.reset_critic = True  # re-initialise the critics when pre-training ends

    c.reward_model = ml_collections.ConfigDict()
    c.reward_model.ensemble_size = 3
    c.reward_model.hidden = (128, 128, 128)
    c.reward_model.activation = "leaky_relu"
    c.reward_model.batch_size = 64
    c.reward_model.updates_per_session = 100
    c.reward_model.learning_rate = 3e-4  # traced

    c.feedback = ml_collections.ConfigDict()
    c.feedback.budget = 400
    c.feedback.queries_per_session = 40
    c.feedback.session_every = 25  # iterations between sessions; the first ends pre-training
    c.feedback.segment_length = 25
    c.feedback.query_window = 500  # newest buffer rows (env steps per env) queries come from
    c.feedback.candidates_factor = 10
    c.feedback.query_method = "disagreement"

    c.teacher = teacher_config("oracle")
    c.out = ""
    return c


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
    + ["reward_model.learning_rate"]
    + [f"teacher.{f}" for f in ("beta", "gamma", "eps_mistake", "eps_skip", "eps_equal")]
)


SAC_TRACED_FIELDS = (
    [f"sac.{f}" for f in ("actor_lr", "critic_lr", "alpha_lr", "init_temperature", "tau", "gamma")]
    + ["pebble.entropy_scale", "reward_model.learning_rate"]
    + [f"teacher.{f}" for f in ("beta", "gamma", "eps_mistake", "eps_skip", "eps_equal")]
)
TRACED_FIELDS = PPO_TRACED_FIELDS  # the default learner's


def traced_fields(c: ml_collections.ConfigDict) -> tuple[str, ...]:
    """Dotted config keys a sweep may vary for ``c``'s learner (leaves of its hparams)."""
    return tuple(SAC_TRACED_FIELDS if c.learner == "sac" else PPO_TRACED_FIELDS)


@struct.dataclass
class HParams:
    """Traced hyperparameters of one run (float32 scalars; a leading axis when vmapped)."""

    ppo: PPOHParams
    reward_lr: jax.Array
    teacher: teachers.TeacherParams


@struct.dataclass
class PEBBLEHParams:
    """Traced hyperparameters of one PEBBLE run."""

    sac: SACHParams
    entropy_scale: jax.Array
    reward_lr: jax.Array
    teacher: teachers.TeacherParams


def hparams_from_config(c: ml_collections.ConfigDict) -> HParams | PEBBLEHParams:
    """The traced hyperparameters of ``c``'s learner (float32 scalars)."""
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    teacher = teachers.as_arrays(teachers.TeacherParams(**c.teacher.to_dict()))
    if c.learner == "sac":
        s = c.sac
        return PEBBLEHParams(
            sac=SACHParams(actor_lr=f32(s.actor_lr), critic_lr=f32(s.critic_lr), alpha_lr=f32(s.alpha_lr),
                           init_temperature=f32(s.init_temperature), tau=f32(s.tau), gamma=f32(s.gamma)),
            entropy_scale=f32(c.pebble.entropy_scale), reward_lr=f32(c.reward_model.learning_rate),
            teacher=teacher)
    return HParams(
        ppo=PPOHParams(learning_rate=f32(c.ppo.learning_rate), entropy_coef=f32(c.ppo.entropy_coef),
                       clip_eps=f32(c.ppo.clip_eps), gamma=f32(c.ppo.gamma),
                       gae_lambda=f32(c.ppo.gae_lambda), value_coef=f32(c.ppo.value_coef)),
        reward_lr=f32(c.reward_model.learning_rate),
        teacher=teacher,
    )


class ConfigError(ValueError):
    """A config failed validation; the message lists every problem."""


def num_iterations(c) -> int:
    per_iter = c.num_envs * c.rollout_length
    chunks = max(1, math.ceil(c.total_env_steps / (per_iter * c.eval_every)))
    return chunks * c.eval_every


def num_sessions(c) -> int:
    return math.ceil(c.feedback.budget / c.feedback.queries_per_session)


def pebble_phases(c) -> tuple[int, int]:
    """(first iteration with SAC updates, first iteration after pre-training = first session)."""
    per_iter = c.num_envs * c.rollout_length
    random_iters = math.ceil(c.pebble.random_steps / per_iter)
    return random_iters, random_iters + math.ceil(c.pebble.pretrain_steps / per_iter)


def first_session(c) -> int:
    """Iteration of the first feedback session (PEBBLE: when pre-training ends)."""
    return pebble_phases(c)[1] if c.learner == "sac" else c.feedback.first_session


def updates_per_iter(c) -> int:
    """SAC gradient updates per iteration: round(utd × rollout_length)."""
    return round(c.sac.utd * c.rollout_length)


_COMMON_POSITIVE = ["num_seeds", "num_envs", "episode_length", "rollout_length", "total_env_steps",
                    "eval_every", "num_eval_envs", "reward_model.ensemble_size",
                    "reward_model.batch_size", "reward_model.updates_per_session", "feedback.budget",
                    "feedback.queries_per_session", "feedback.session_every",
                    "feedback.segment_length", "feedback.candidates_factor",
                    "reward_model.learning_rate"]
_POSITIVE = {
    "ppo": ["ppo.epochs", "ppo.num_minibatches", "feedback.segments_per_iter",
            "feedback.pool_capacity", "ppo.learning_rate"],
    "sac": ["sac.batch_size", "sac.buffer_capacity", "feedback.query_window", "pebble.knn_k",
            "pebble.knn_samples", "sac.actor_lr", "sac.critic_lr", "sac.alpha_lr",
            "sac.init_temperature", "sac.utd", "sac.tau"],
}
_FLOAT_FIELDS = ("learning_rate", "_lr", "init_temperature", "utd", "tau")
_UNIT = {"ppo": ["ppo.gamma", "ppo.gae_lambda"], "sac": ["sac.gamma", "sac.tau"]}
_NON_NEGATIVE = {"ppo": ["ppo.entropy_coef", "ppo.clip_eps", "feedback.first_session"],
                 "sac": ["pebble.random_steps", "pebble.pretrain_steps", "pebble.entropy_scale"]}
_INTEGER_NON_NEGATIVE = ("feedback.first_session", "pebble.random_steps", "pebble.pretrain_steps")


def validate(c: ml_collections.ConfigDict) -> None:
    """Check a config before anything is traced; raise ``ConfigError`` listing all problems."""
    import envs  # the registry; local import keeps config importable without MuJoCo
    from pbrl_jax.networks import ACTIVATIONS

    if c.get("learner") not in LEARNERS:
        raise ConfigError(f"invalid config:\n  - learner must be one of {LEARNERS}, got {c.get('learner')!r}")
    lr = c.learner
    problems: list[str] = []
    for name in _COMMON_POSITIVE + _POSITIVE[lr]:
        v = _get(c, name)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or v <= 0:
            problems.append(f"{name} must be a positive number, got {v!r}")
        elif not name.endswith(_FLOAT_FIELDS) and not isinstance(v, int):
            problems.append(f"{name} must be an integer, got {v!r}")
    for name in _NON_NEGATIVE[lr]:
        v = _get(c, name)
        kind = "an integer ≥ 0" if name in _INTEGER_NON_NEGATIVE else "≥ 0"
        if not isinstance(v, (int, float)) or isinstance(v, bool) or v < 0:
            problems.append(f"{name} must be {kind}, got {v!r}")
        elif name in _INTEGER_NON_NEGATIVE and not isinstance(v, int):
            problems.append(f"{name} must be {kind}, got {v!r}")
    if isinstance(c.env, str) and c.env not in envs.registered():
        problems.append(f"env {c.env!r} is not registered; choose one of {envs.registered()}")
    if c.reward_source not in REWARD_SOURCES:
        problems.append(f"reward_source must be one of {REWARD_SOURCES}, got {c.reward_source!r}")
    if c.feedback.query_method not in queries.METHODS:
        problems.append(f"feedback.query_method must be one of {queries.METHODS}, "
                        f"got {c.feedback.query_method!r}")
    for name in (f"{lr}.activation", "reward_model.activation"):
        if _get(c, name) not in ACTIVATIONS:
            problems.append(f"{name} must be one of {sorted(ACTIVATIONS)}, got {_get(c, name)!r}")
    for name in ["teacher.eps_mistake", "teacher.gamma"] + _UNIT[lr]:
        v = _get(c, name)
        if not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
            problems.append(f"{name} must be in [0, 1], got {v!r}")
    for name in ("teacher.eps_skip", "teacher.eps_equal"):
        if _get(c, name) < 0:
            problems.append(f"{name} must be ≥ 0, got {_get(c, name)!r}")
    if not problems:  # relations between sizes, once each size is sane
        problems += _relations(c)
    if problems:
        raise ConfigError("invalid config:\n  - " + "\n  - ".join(problems))


def _relations(c) -> list[str]:
    problems = []
    fb = c.feedback
    if fb.budget < fb.queries_per_session:
        problems.append(f"feedback.budget ({fb.budget}) is smaller than "
                        f"feedback.queries_per_session ({fb.queries_per_session})")
    if fb.segment_length > c.episode_length:
        problems.append(f"feedback.segment_length ({fb.segment_length}) is longer than "
                        f"episode_length ({c.episode_length})")
    if c.rollout_length > c.episode_length:
        problems.append(f"rollout_length ({c.rollout_length}) is longer than episode_length "
                        f"({c.episode_length}): an env would restart twice in one rollout "
                        "from the same fresh reset state")
    if c.learner == "ppo":
        if fb.segment_length > c.rollout_length:
            problems.append(f"feedback.segment_length ({fb.segment_length}) is longer than "
                            f"rollout_length ({c.rollout_length}): segments are cut from one rollout")
        if fb.pool_capacity < 2:
            problems.append("feedback.pool_capacity must hold at least 2 segments")
        if (c.num_envs * c.rollout_length) % c.ppo.num_minibatches:
            problems.append(f"num_envs × rollout_length ({c.num_envs * c.rollout_length}) must be "
                            f"divisible by ppo.num_minibatches ({c.ppo.num_minibatches})")
    else:
        rows = c.sac.buffer_capacity // c.num_envs
        if rows < fb.query_window:
            problems.append(f"sac.buffer_capacity ({c.sac.buffer_capacity}) holds {rows} steps per env, "
                            f"fewer than feedback.query_window ({fb.query_window})")
        if fb.query_window < fb.segment_length:
            problems.append(f"feedback.query_window ({fb.query_window}) is shorter than one segment "
                            f"(feedback.segment_length = {fb.segment_length})")
        if rows < c.rollout_length:
            problems.append(f"sac.buffer_capacity ({c.sac.buffer_capacity}) holds {rows} steps per env, "
                            f"fewer than one iteration's rollout_length ({c.rollout_length})")
        if updates_per_iter(c) < 1:
            problems.append(f"sac.utd ({c.sac.utd}) × rollout_length ({c.rollout_length}) rounds to "
                            "0 gradient updates per iteration")
        if c.pebble.knn_k >= c.pebble.knn_samples:
            problems.append(f"pebble.knn_k ({c.pebble.knn_k}) must be smaller than "
                            f"pebble.knn_samples ({c.pebble.knn_samples})")
        if c.pebble.random_steps + c.pebble.pretrain_steps >= c.total_env_steps:
            problems.append(f"pebble.random_steps + pebble.pretrain_steps "
                            f"({c.pebble.random_steps + c.pebble.pretrain_steps}) is not shorter than "
                            f"the run (total_env_steps = {c.total_env_steps})")
    if c.reward_source == "learned" and not problems:
        last = first_session(c) + (num_sessions(c) - 1) * fb.session_every
        if last >= num_iterations(c):
            problems.append(
                f"the label budget needs {num_sessions(c)} sessions, the last at iteration "
                f"{last}, but the run has only {num_iterations(c)} iterations: raise "
                "total_env_steps or queries_per_session, or lower session_every or budget")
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
        if isinstance(old, tuple) and isinstance(value, (list, int)):
            value = tuple(value) if isinstance(value, list) else (value,)
        if type(value) is not type(old):
            problems.append(f"{key} expects {type(old).__name__}, got {raw!r}")
            continue
        parent, leaf = (c, key) if "." not in key else (_get(c, key.rsplit(".", 1)[0]), key.rsplit(".", 1)[1])
        parent[leaf] = value
    if problems:
        raise ConfigError("invalid overrides:\n  - " + "\n  - ".join(problems))
    return c


def flat_keys(c, prefix: str = "") -> list[str]:
    out = []
    for k, v in c.items():
        if isinstance(v, ml_collections.ConfigDict):
            out += flat_keys(v, f"{prefix}{k}.")
        else:
            out.append(f"{prefix}{k}")
    return out
