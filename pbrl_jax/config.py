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

REWARD_SOURCES = ("learned", "ground_truth")
LEARNERS = ("ppo",)


def default_config() -> ml_collections.ConfigDict:
    """PrefPPO on ``arm_reach``, sized to finish in a few minutes on 2 CPU cores."""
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


TRACED_FIELDS = PPO_TRACED_FIELDS  # the default learner's


def traced_fields(c: ml_collections.ConfigDict) -> tuple[str, ...]:
    """Dotted config keys a sweep may vary for ``c``'s learner (leaves of its hparams)."""
    return tuple(PPO_TRACED_FIELDS)


@struct.dataclass
class HParams:
    """Traced hyperparameters of one run (float32 scalars; a leading axis when vmapped)."""

    ppo: PPOHParams
    reward_lr: jax.Array
    teacher: teachers.TeacherParams


def hparams_from_config(c: ml_collections.ConfigDict) -> HParams:
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    return HParams(
        ppo=PPOHParams(learning_rate=f32(c.ppo.learning_rate), entropy_coef=f32(c.ppo.entropy_coef),
                       clip_eps=f32(c.ppo.clip_eps), gamma=f32(c.ppo.gamma),
                       gae_lambda=f32(c.ppo.gae_lambda), value_coef=f32(c.ppo.value_coef)),
        reward_lr=f32(c.reward_model.learning_rate),
        teacher=teachers.as_arrays(teachers.TeacherParams(**c.teacher.to_dict())),
    )


class ConfigError(ValueError):
    """A config failed validation; the message lists every problem."""


def num_iterations(c) -> int:
    per_iter = c.num_envs * c.rollout_length
    chunks = max(1, math.ceil(c.total_env_steps / (per_iter * c.eval_every)))
    return chunks * c.eval_every


def num_sessions(c) -> int:
    return math.ceil(c.feedback.budget / c.feedback.queries_per_session)


def validate(c: ml_collections.ConfigDict) -> None:
    """Check a config before anything is traced; raise ``ConfigError`` listing all problems."""
    import envs  # the registry; local import keeps config importable without MuJoCo

    problems: list[str] = []
    positive = ["num_seeds", "num_envs", "episode_length", "rollout_length", "total_env_steps",
                "eval_every", "num_eval_envs", "ppo.epochs", "ppo.num_minibatches",
                "reward_model.ensemble_size", "reward_model.batch_size",
                "reward_model.updates_per_session", "feedback.budget",
                "feedback.queries_per_session", "feedback.session_every",
                "feedback.segment_length", "feedback.segments_per_iter", "feedback.pool_capacity",
                "feedback.candidates_factor", "ppo.learning_rate", "reward_model.learning_rate"]
    for name in positive:
        v = _get(c, name)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or v <= 0:
            problems.append(f"{name} must be a positive number, got {v!r}")
        elif not name.endswith("learning_rate") and not isinstance(v, int):
            problems.append(f"{name} must be an integer, got {v!r}")
    if not isinstance(c.feedback.first_session, int) or c.feedback.first_session < 0:
        problems.append(f"feedback.first_session must be an integer ≥ 0, got {c.feedback.first_session!r}")
    if isinstance(c.env, str) and c.env not in envs.registered():
        problems.append(f"env {c.env!r} is not registered; choose one of {envs.registered()}")
    if c.reward_source not in REWARD_SOURCES:
        problems.append(f"reward_source must be one of {REWARD_SOURCES}, got {c.reward_source!r}")
    if c.learner not in LEARNERS:
        problems.append(f"learner must be one of {LEARNERS}, got {c.learner!r}")
    if c.feedback.query_method not in queries.METHODS:
        problems.append(f"feedback.query_method must be one of {queries.METHODS}, "
                        f"got {c.feedback.query_method!r}")
    for name in ("ppo.activation", "reward_model.activation"):
        from pbrl_jax.networks import ACTIVATIONS
        if _get(c, name) not in ACTIVATIONS:
            problems.append(f"{name} must be one of {sorted(ACTIVATIONS)}, got {_get(c, name)!r}")
    for name in ("teacher.eps_mistake", "teacher.gamma", "ppo.gamma", "ppo.gae_lambda"):
        v = _get(c, name)
        if not 0.0 <= v <= 1.0:
            problems.append(f"{name} must be in [0, 1], got {v!r}")
    for name in ("teacher.eps_skip", "teacher.eps_equal", "ppo.entropy_coef", "ppo.clip_eps"):
        if _get(c, name) < 0:
            problems.append(f"{name} must be ≥ 0, got {_get(c, name)!r}")
    if not problems:  # relations between sizes, once each size is sane
        fb = c.feedback
        if fb.budget < fb.queries_per_session:
            problems.append(f"feedback.budget ({fb.budget}) is smaller than "
                            f"feedback.queries_per_session ({fb.queries_per_session})")
        if fb.segment_length > c.episode_length:
            problems.append(f"feedback.segment_length ({fb.segment_length}) is longer than "
                            f"episode_length ({c.episode_length})")
        if fb.segment_length > c.rollout_length:
            problems.append(f"feedback.segment_length ({fb.segment_length}) is longer than "
                            f"rollout_length ({c.rollout_length}): segments are cut from one rollout")
        if c.rollout_length > c.episode_length:
            problems.append(f"rollout_length ({c.rollout_length}) is longer than episode_length "
                            f"({c.episode_length}): an env would restart twice in one rollout "
                            "from the same fresh reset state")
        if fb.pool_capacity < 2:
            problems.append("feedback.pool_capacity must hold at least 2 segments")
        if (c.num_envs * c.rollout_length) % c.ppo.num_minibatches:
            problems.append(f"num_envs × rollout_length ({c.num_envs * c.rollout_length}) must be "
                            f"divisible by ppo.num_minibatches ({c.ppo.num_minibatches})")
        if c.reward_source == "learned":
            last = fb.first_session + (num_sessions(c) - 1) * fb.session_every
            if last >= num_iterations(c):
                problems.append(
                    f"the label budget needs {num_sessions(c)} sessions, the last at iteration "
                    f"{last}, but the run has only {num_iterations(c)} iterations: raise "
                    "total_env_steps or queries_per_session, or lower session_every or budget")
    if problems:
        raise ConfigError("invalid config:\n  - " + "\n  - ".join(problems))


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
