"""The learner-side method hook: how a method changes what a learner itself does.

The reward fit has its own extension point (``feedback.fit_hooks``); this one is for the rest of
a learner's loop. A hook is a ``LearnerHook`` subclass registered by name and switched on by a
method block's ``enabled`` (``register_learner_hook(name, enabled_by=block)``). A learner builds
its hooks once per static config (``learner_hooks(ctx)``) and calls them at fixed points; every
point of the base class leaves the learner as it is, so a hook overrides only its own:

- ``shape_reward(hp, mean, std, env_steps)``: the learned reward the agent trains on, from the
  ensemble's per-step mean and std ``[...]`` (both learners).
- ``query_rows(rows)``: PEBBLE, how many newest replay-buffer rows query candidates come from.
- ``query_segments(pool)``: PrefPPO, the pool segments query candidates come from (``None``: all).
- ``sample_index(buffer, key, batch_size, labels_left)``: PEBBLE (``labels_left``: the run has
  labels still to ask), the ``(row, env)`` indices ``[B]`` of an agent
  batch (``None``: uniform over the buffer).
- ``init()`` and ``after_update(state, reward, buffer, hp, key, it, learner=...)``: after an
  iteration's agent updates, with a state of the hook's own kept in the train state
  (``LearnerHook.EMPTY`` if none): returns ``(state, reward-model state, metrics)``. ``buffer``:
  PEBBLE's replay buffer, PrefPPO's segment pool. ``learner`` is
  the learner's whole train state, read-only (PEBBLE: its agent, preference buffer and label
  count; the reward the hook returns replaces ``learner.reward``); a hook that needs no more than
  the buffer may leave it out of its signature (``LearnerHook.reads_learner`` False).

A hook also says whether the reward model reaches its first session already trained
(``reward_arrives_trained``: the session then keeps its input statistics) and which metrics it adds
that are NaN where they did not happen (``sparse_metrics``).

Hooks only ever see a ``LearnerContext``: the static config, the learner's name and phases, and
its reward model. They compose in registration order (``LEARNER_HOOKS``); the learners name none.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
from flax import struct

from pbrl_jax.config.components import switched_on


@struct.dataclass
class EmptyState:
    """The state of a hook that keeps none: a pytree with no leaves."""


class LearnerContext(NamedTuple):
    """What a learner hook may read (all static): the run's ``config``, the learner's registry
    name (``"ppo"``, ``"sac"``), whether it trains on the learned reward (``learned``), its
    reward model (``rm``), the iterations of its unsupervised pre-training ``[start, end)`` (equal
    without one) and its agent updates per iteration (PEBBLE; 0 for PrefPPO)."""

    config: Any
    learner: str
    learned: bool
    rm: Any  # feedback.reward_model.RewardModel
    pretrain_start: int = 0
    pretrain_end: int = 0
    updates_per_iter: int = 0
    agent: Any = None  # the learner's agent (PEBBLE: its agents.sac.SAC; None where not given)

    @property
    def pretraining(self) -> bool:
        return self.pretrain_end > self.pretrain_start


class LearnerHook:
    """One method's part in a learner's loop (see the module docstring); the defaults change nothing."""

    EMPTY = EmptyState()
    reward_arrives_trained: bool = False
    sparse_metrics: tuple[str, ...] = ()
    reads_learner: bool = False  # after_update takes the learner's train state (``learner=``)

    def __init__(self, ctx: LearnerContext):
        self.ctx = ctx

    @classmethod
    def applies(cls, ctx: LearnerContext) -> bool:
        """Whether the hook acts in this learner and config (its block is already on)."""
        return True

    def init(self) -> Any:
        return self.EMPTY

    def shape_reward(self, hp, mean: jax.Array, std: jax.Array, env_steps: jax.Array) -> jax.Array:
        return mean

    def query_rows(self, rows: int) -> int:
        return rows

    def query_segments(self, pool) -> Any:
        return None

    def sample_index(self, buffer, key: jax.Array, batch_size: int, labels_left: jax.Array):
        return None

    @property
    def acts_after_update(self) -> bool:
        """Whether the hook defines ``after_update`` (the learner calls only those that do)."""
        return type(self).after_update is not LearnerHook.after_update

    def after_update(self, state, reward, buffer, hp, key: jax.Array, it: jax.Array, learner=None):
        return state, reward, {}

    def call_after_update(self, state, reward, buffer, hp, key: jax.Array, it: jax.Array, learner):
        """``after_update``, with ``learner`` (the train state, read-only) where the hook reads it."""
        if self.reads_learner:
            return self.after_update(state, reward, buffer, hp, key, it, learner=learner)
        return self.after_update(state, reward, buffer, hp, key, it)


# hook name -> (class, the config block whose ``enabled`` switches it on); registration order is
# the order hooks compose in
LEARNER_HOOKS: dict[str, tuple[type[LearnerHook], str]] = {}


def register_learner_hook(name: str, enabled_by: str):
    """Class decorator: the ``LearnerHook`` is on whenever ``config[enabled_by].enabled`` is and
    its ``applies(ctx)`` holds."""
    def add(cls: type[LearnerHook]) -> type[LearnerHook]:
        if not (isinstance(cls, type) and issubclass(cls, LearnerHook)):
            raise TypeError(f"register_learner_hook({name!r}) expects a LearnerHook subclass, got {cls!r}")
        LEARNER_HOOKS[name] = (cls, enabled_by)
        return cls
    return add


def learner_hooks(ctx: LearnerContext) -> tuple[LearnerHook, ...]:
    """The hooks switched on for ``ctx``, built, in registration order."""
    return tuple(cls(ctx) for cls, block in LEARNER_HOOKS.values()
                 if switched_on(ctx.config, block) and cls.applies(ctx))


def shape_reward(hooks, hp, mean: jax.Array, std: jax.Array, env_steps: jax.Array) -> jax.Array:
    """``mean`` through every hook's ``shape_reward`` in turn."""
    for h in hooks:
        mean = h.shape_reward(hp, mean, std, env_steps)
    return mean


def first(hooks, point: str, *args):
    """The first non-``None`` answer of the hooks at ``point`` (``None`` if no hook answers)."""
    for h in hooks:
        out = getattr(h, point)(*args)
        if out is not None:
            return out
    return None
