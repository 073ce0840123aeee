"""Config of the learners on intervention feedback (``rlif.py``): defaults, rules, traced fields
and hparams. ``config.py`` delegates to these for ``learner in ("rlif", "hgdagger")``; this
module imports nothing from ``config`` (so no import cycle), and its pieces are what the
per-component config will register."""

from __future__ import annotations

import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax import intervention
from pbrl_jax.agents.sac import SACHParams

REWARD_SOURCE = "intervention"  # the only reward source of these learners


@struct.dataclass
class RLIFHParams:
    """Traced hyperparameters of one RLIF / HG-DAgger run."""

    sac: SACHParams
    intervention: intervention.InterventionParams


# --- config ----------------------------------------------------------------------------------
LEARNERS = ("rlif", "hgdagger")
TRACED_FIELDS = (tuple(f"sac.{f}" for f in ("actor_lr", "critic_lr", "alpha_lr", "init_temperature", "tau",
                                           "gamma"))
                 + tuple(f"intervention.{f}" for f in ("threshold", "random_prob", "duration")))


def default_config(learner: str, base: ml_collections.ConfigDict,
                   add_host_fields) -> ml_collections.ConfigDict:
    """RLIF (or HG-DAgger) on ``arm_reach``, CPU-sized like PEBBLE's default ``base`` (2 seeds ×
    16 envs, SAC 2 × 128, 4 updates per env step), 60k env steps. ``intervention.expert`` must
    name an expert bundle (``pbrl expert --env arm_reach`` writes one)."""
    c = ml_collections.ConfigDict()
    for k in ("env", "seed", "num_seeds", "num_envs", "episode_length", "stagger_episodes", "rollout_length"):
        c[k] = base[k]
    c.learner = learner
    c.reward_source = REWARD_SOURCE  # the only one: the learner never sees a reward from the env
    c.total_env_steps = 60_000
    c.eval_every = base.eval_every
    c.num_eval_envs = base.num_eval_envs
    c.sac = base.sac  # the PEBBLE program's SAC (HG-DAgger uses its actor and actor_lr only)
    c.rlif = ml_collections.ConfigDict()
    c.rlif.random_steps = 1_000  # env steps of uniform random agent actions (the teacher watches), no updates
    c.intervention = ml_collections.ConfigDict()
    c.intervention.expert = ""  # path of an expert bundle (pbrl expert --env NAME → DIR/expert)
    # traced: intervene when Q_E(s, a_E) − Q_E(s, a_agent) > threshold (inf: never by value). Units
    # of the expert's Q; on arm_reach (Q_E ≈ 35) a uniform-random action's gap has median 0.83, a
    # 0.8-success policy's 0.10 (measured, README "Intervention feedback").
    c.intervention.threshold = 0.5
    c.intervention.random_prob = 0.0  # traced: per-step probability of a random intervention (0: off)
    c.intervention.duration = 5.0  # traced: steps the expert acts once it intervenes (rounded, ≥ 1)
    c.out = ""
    add_host_fields(c)
    return c


def check(c: ml_collections.ConfigDict, chk) -> None:
    """The rules of an RLIF / HG-DAgger config (a ``configlib.Checker``)."""
    import os

    chk.positive("num_seeds", "num_envs", "episode_length", "rollout_length", "total_env_steps", "eval_every",
                 "num_eval_envs", "keep_checkpoints", "sac.batch_size", "sac.buffer_capacity", "sac.actor_lr",
                 "sac.critic_lr", "sac.alpha_lr", "sac.init_temperature", "sac.utd", "sac.tau",
                 "sac.target_update_every")
    chk.non_negative("checkpoint_every", "rlif.random_steps", "intervention.random_prob")
    chk.unit("sac.gamma", "sac.tau", "intervention.random_prob")
    chk.rule("intervention.threshold", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)
             and v == v, "{name} must be a number (inf: no value-based interventions), got {v!r}")
    chk.rule("intervention.duration", lambda v: isinstance(v, (int, float)) and v >= 1,
             "{name} must be ≥ 1 (steps the expert acts per intervention), got {v!r}")
    chk.choice("reward_source", (REWARD_SOURCE,))
    chk.rule("intervention.expert", lambda v: isinstance(v, str) and os.path.isdir(os.path.join(v, "meta")),
             "{name} must be the path of an expert bundle (train one with `pbrl expert --env NAME`: "
             "DIR/expert), got {v!r}")
    rows = lambda: c.sac.buffer_capacity // c.num_envs
    chk.rel(("sac.buffer_capacity", "num_envs", "rollout_length"), lambda: rows() < c.rollout_length,
            lambda: f"sac.buffer_capacity ({c.sac.buffer_capacity}) holds {rows()} steps per env, fewer than "
                    f"one iteration's rollout_length ({c.rollout_length})")
    chk.rel(("sac.utd", "rollout_length"), lambda: round(c.sac.utd * c.rollout_length) < 1,
            lambda: f"sac.utd ({c.sac.utd}) × rollout_length ({c.rollout_length}) rounds to 0 updates per "
                    "iteration")
    chk.rel(("rollout_length", "episode_length"), lambda: c.rollout_length > c.episode_length,
            lambda: f"rollout_length ({c.rollout_length}) is longer than episode_length ({c.episode_length})")
    chk.rel(("rlif.random_steps", "total_env_steps"), lambda: c.rlif.random_steps >= c.total_env_steps,
            lambda: f"rlif.random_steps ({c.rlif.random_steps}) is not shorter than the run "
                    f"(total_env_steps = {c.total_env_steps})")


def hparams(c: ml_collections.ConfigDict) -> RLIFHParams:
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    s, i = c.sac, c.intervention
    return RLIFHParams(
        sac=SACHParams(actor_lr=f32(s.actor_lr), critic_lr=f32(s.critic_lr), alpha_lr=f32(s.alpha_lr),
                       init_temperature=f32(s.init_temperature), tau=f32(s.tau), gamma=f32(s.gamma)),
        intervention=intervention.InterventionParams(
            threshold=f32(i.threshold), random_prob=f32(i.random_prob), duration=f32(i.duration)))
