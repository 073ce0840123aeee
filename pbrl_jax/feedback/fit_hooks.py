"""The reward-fit hook API (the second extension point of ``pbrl_jax.feedback.session``): a switchable
part of the reward fit — ``prepare`` the whole buffer before a pass (with a state kept across
sessions), transform each minibatch (``batch``), add a loss term (``loss``) — registered by name
and switched on by ``reward_model.fit_hooks`` or by a method block's ``enabled``. SURF, RIME and
the temporal crop (``pbrl_jax.methods``) are such hooks; ``feedback.Feedback`` runs them."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pbrl_jax.config.components import switched_on
from pbrl_jax.feedback.buffers import PreferenceBuffer
from pbrl_jax.feedback.reward_model import RewardModel, RewardModelState


class Minibatch(NamedTuple):
    """One fit step's pairs, per member: pairs ``[E, B, 2, S, d]`` (raw step features of the
    stored segments), labels ``[E, B]`` (soft P(σ¹ ≻ σ⁰)), weights ``[E, B]`` (0: not trained
    on), steps ``[E, B, 2, S]`` (per-step weights of each segment's return: 1 on the teacher's H
    core steps, or a crop's mask)."""

    pairs: jax.Array
    labels: jax.Array
    weights: jax.Array
    steps: jax.Array


class FitContext(NamedTuple):
    """What a fit hook may read: the model (``rm``) and its state before this step or pass
    (``state``), the session's recent segments (``segs``: unlabelled pairs come from here; None
    in a bare ``fit_reward``), the preference buffer (``prefs``), and where the teacher's H
    steps sit in a stored segment (``core``: slice start, ``horizon``: H)."""

    rm: RewardModel
    state: RewardModelState
    segs: Any  # feedback.Segments, or None
    prefs: PreferenceBuffer
    core: int
    horizon: int




class RewardFitHook:
    """A switchable part of the reward fit; every method is pure. Constructed once per program
    with the run's ``config``. The defaults do nothing.

    - ``context`` (class or instance attribute): steps of context each stored segment needs on
      each side of the teacher's H steps (a temporal crop's reach; the largest of all hooks
      is used).
    - ``segments`` (attribute): the fewest recent segments a session that draws them (PEBBLE)
      should draw (SURF's unlabelled pairs); the learner draws the largest of this and two per
      query candidate.
    - ``init_state()``: the hook's persistent state (a pytree; kept in ``FeedbackState.hooks``);
      ``summary(state)``: scalars every session reports (same keys for every state).
    - ``prepare(key, hp, ctx, labels, weights, state)``: before each pass over the labels (each
      epoch in ``epochs`` mode, once per session in ``steps`` mode) with the whole buffer's
      labels ``[P]`` and weights ``[P]`` (1 = labelled); returns (labels, weights, state).
    - ``lr_scale(hp, state)``: the factor on the reward learning rate for the pass about to
      start, from the hook's state before its ``prepare`` (e.g. RIME's warm-up); 1 by default.
    - ``batch(key, hp, ctx, mb)``: transforms one step's ``Minibatch``.
    - ``loss(key, hp, ctx, params, mb)``: an extra loss term of the member params being trained,
      (scalar, metrics).

    ``hp`` is the learner's traced hyperparameters (a method's own in ``hp.extra[block]``).
    """

    context: int = 0
    segments: int = 0

    def __init__(self, config):
        self.config = config

    def init_state(self):
        return ()

    def summary(self, state) -> dict[str, jax.Array]:
        """Scalars of the state that each session reports (e.g. the share of labels kept)."""
        return {}

    def prepare(self, key, hp, ctx: FitContext, labels, weights, state):
        return labels, weights, state

    def lr_scale(self, hp, state):
        return 1.0

    def batch(self, key, hp, ctx: FitContext, mb: Minibatch) -> Minibatch:
        return mb

    def loss(self, key, hp, ctx: FitContext, params, mb: Minibatch):
        return jnp.zeros(()), {}


REWARD_FIT_HOOKS: dict[str, type[RewardFitHook]] = {}
METHOD_HOOKS: dict[str, str] = {}  # hook name -> the config block whose ``enabled`` switches it on


def register_fit_hook(name: str, enabled_by: str | None = None):
    """Class decorator: make a ``RewardFitHook`` available in ``reward_model.fit_hooks``; with
    ``enabled_by=block`` it is also on whenever ``config[block].enabled`` is (a method's switch)."""
    def add(cls):
        REWARD_FIT_HOOKS[name] = cls
        if enabled_by is not None:
            METHOD_HOOKS[name] = enabled_by
        return cls
    return add


def fit_hook_names(config) -> tuple[str, ...]:
    """The hooks a run's fit applies, in order: those its methods switch on (in registration
    order), then ``reward_model.fit_hooks``."""
    on = tuple(n for n, block in METHOD_HOOKS.items() if switched_on(config, block))
    return on + tuple(n for n in config.reward_model.get("fit_hooks", ()) if n not in on)
