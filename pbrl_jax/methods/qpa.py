"""QPA (Hu et al., ICLR 2024): query-policy alignment.

- **Policy-aligned queries**: query candidates come only from the newest ``qpa.window`` env steps
  of every env (PEBBLE: the newest ``window`` rows of the replay buffer, in place of
  ``feedback.query_window``; PrefPPO: the segments cut from the rollouts of the newest
  ⌈window / rollout_length⌉ iterations).
- **Hybrid experience replay** (PEBBLE): while the run has labels to ask (QPA's ``total_feedback <
  max_feedback``), ``round(hybrid_fraction × batch_size)`` transitions of every SAC batch come
  from the same newest ``window`` rows, the rest uniformly from the buffer; afterwards every batch
  is uniform.
- QPA's data augmentation is the temporal crop (``crop``), and the paper uses an ensemble of one
  reward model, queried uniformly within the window: all three are set by the preset
  (``methods.PRESETS["qpa"]``, ``configs/methods/qpa.py``), not by this block.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from pbrl_jax.config.components import Block, block, static, switched_on
from pbrl_jax.feedback.session import Segments
from pbrl_jax.learners.hooks import LearnerHook, register_learner_hook


def enabled(config) -> bool:
    return switched_on(config, "qpa")


def recent_slots(config) -> int:
    """PrefPPO: the pool slots (newest first) that hold the newest ``window`` env steps' segments."""
    return math.ceil(config.qpa.window / config.rollout_length) * config.feedback.segments_per_iter


def newest_slots(ptr: jnp.ndarray, capacity: int, count: int) -> jnp.ndarray:
    """Indices ``[count]`` of a ring pool's newest slots, newest first (``ptr``: the next write)."""
    return (ptr - 1 - jnp.arange(count)) % capacity


def hybrid_count(config) -> int:
    """PEBBLE: the transitions of each SAC batch drawn from the newest window."""
    return round(config.qpa.hybrid_fraction * config.sac.batch_size)


@register_learner_hook("qpa", enabled_by="qpa")
class PolicyAlignedQueries(LearnerHook):
    """Queries from the newest window (both learners) and PEBBLE's hybrid replay."""

    def __init__(self, ctx):
        super().__init__(ctx)
        c = ctx.config
        self.window = c.qpa.window
        self.slots = min(recent_slots(c), c.feedback.pool_capacity) if ctx.learner == "ppo" else 0
        self.hybrid = hybrid_count(c) if ctx.learner == "sac" else 0

    def query_rows(self, rows: int) -> int:
        return self.window

    def query_segments(self, pool):
        if not self.slots:
            return None
        idx = newest_slots(pool.ptr, pool.capacity, self.slots)
        return Segments(x=pool.x[idx], gt=pool.gt_reward[idx], valid=pool.valid[idx],
                        count=jnp.minimum(pool.count, self.slots))

    def sample_index(self, buffer, key, batch_size: int, labels_left):
        """Hybrid batches while the run has labels to ask (QPA's ``total_feedback <
        max_feedback``), then uniform ones (its plain ``agent.update``)."""
        if not self.hybrid:
            return None
        key_rest, key_recent = jax.random.split(key)
        recent = buffer.sample_recent_index(key_recent, self.hybrid, self.window)
        rest = buffer.sample_index(key_rest, batch_size - self.hybrid)
        hybrid = tuple(jnp.concatenate([a, b]) for a, b in zip(recent, rest, strict=True))
        uniform = buffer.sample_index(key, batch_size)
        return tuple(jnp.where(labels_left, h, u) for h, u in zip(hybrid, uniform, strict=True))


def _check(c, v) -> None:
    v.positive("qpa.window")
    if c.learner == "sac":
        v.unit("qpa.hybrid_fraction")
        if not c.qpa.get("enabled", False):
            return
        rows = lambda: c.sac.buffer_capacity // c.num_envs
        v.rel(("qpa.window", "sac.buffer_capacity", "num_envs"), lambda: c.qpa.window > rows(),
              lambda: f"qpa.window ({c.qpa.window}) is larger than the buffer's {rows()} steps per env")
        v.rel(("qpa.window", "feedback.segment_length"), lambda: c.qpa.window < c.feedback.segment_length,
              lambda: f"qpa.window ({c.qpa.window}) is shorter than one segment "
                      f"(feedback.segment_length = {c.feedback.segment_length})")
    elif c.qpa.get("enabled", False):
        slots = lambda: recent_slots(c)
        need = 2 * c.feedback.queries_per_session
        v.rel(("qpa.window", "rollout_length", "feedback.segments_per_iter", "feedback.queries_per_session"),
              lambda: slots() < need,
              lambda: f"qpa.window ({c.qpa.window}) keeps {slots()} pool segments, fewer than one session's "
                      f"queries need (2 × feedback.queries_per_session = {need})")


@block("qpa", learners=("ppo", "sac"), order=74, check=_check)
class QPAConfig(Block):
    """The ``qpa`` block (static only: QPA has no traced coefficient)."""

    enabled: bool = static(False)
    window: int = static(200)  # env steps per env that count as policy-aligned (2 episodes of the arm tasks)
    # PEBBLE: the share of each SAC batch from the window (QPA: 0.5)
    hybrid_fraction: float = static(0.5, learners=("sac",))
