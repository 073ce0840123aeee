"""Reward-model ensemble trained with the Bradley–Terry preference loss.

Each member maps one step's features ``x = obs ⊕ action`` to a reward in (-1, 1) (tanh head,
as in PEBBLE/B-Pref). The E members are one module's parameters stacked on a leading axis and
applied with ``jax.vmap``: ``apply`` on shared inputs ``[..., d]`` returns ``[E, ...]``; the
update gives every member its own minibatch (``[E, B, 2, H, d]``), as B-Pref gives each member its
own shuffle of the data.

Bradley–Terry on segment sums R⁰, R¹:  P(σ¹ ≻ σ⁰) = sigmoid(R¹ − R⁰).
Loss = cross-entropy against a soft label y ∈ [0, 1] (y = 1: σ¹ preferred, 0.5: equal).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax

from pbrl_jax.networks import ACTIVATIONS, MLP, with_learning_rate


class RewardModelState(NamedTuple):
    params: Any  # member params, every leaf [E, ...]
    opt_state: Any  # optax state of the stacked params


class RewardModel:
    """Pure-function ensemble: ``init``, ``apply``, ``predict``, ``loss``, ``update``.

    Static: ensemble size, widths, activation, batch size. Traced: the learning rate
    (``update`` takes it as an argument; the optimiser state carries it via
    ``optax.inject_hyperparams``).
    """

    def __init__(self, input_dim: int, ensemble_size: int = 3, hidden: tuple[int, ...] = (256, 256, 256),
                 activation: str = "leaky_relu", batch_size: int = 128):
        self.input_dim = input_dim
        self.ensemble_size = ensemble_size
        self.batch_size = batch_size
        self.net = nn.Sequential([MLP(hidden=tuple(hidden), out_dim=1, activation=ACTIVATIONS[activation]),
                                  nn.tanh])
        self.tx = optax.inject_hyperparams(optax.adam)(learning_rate=3e-4)

    def init(self, key: jax.Array, learning_rate: jax.Array) -> RewardModelState:
        keys = jax.random.split(key, self.ensemble_size)
        dummy = jnp.zeros((1, self.input_dim))
        params = jax.vmap(lambda k: self.net.init(k, dummy))(keys)
        opt_state = with_learning_rate(self.tx.init(params), learning_rate)
        return RewardModelState(params=params, opt_state=opt_state)

    def apply(self, params: Any, x: jax.Array) -> jax.Array:
        """Per-step rewards of every member. ``x [..., d]`` → ``[E, ...]``."""
        flat = x.reshape(-1, x.shape[-1])
        out = jax.vmap(lambda p: self.net.apply(p, flat)[..., 0])(params)
        return out.reshape((self.ensemble_size,) + x.shape[:-1])

    def predict(self, params: Any, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Ensemble mean and std of the per-step reward. ``x [..., d]`` → two ``[...]``."""
        r = self.apply(params, x)
        return r.mean(axis=0), r.std(axis=0)

    def pair_logits(self, params: Any, pairs: jax.Array) -> jax.Array:
        """``R¹ − R⁰`` of every member for segment pairs ``[Q, 2, H, d]`` → ``[E, Q]``."""
        returns = self.apply(params, pairs).sum(axis=-1)  # [E, Q, 2]
        return returns[..., 1] - returns[..., 0]

    def loss(self, params: Any, pairs: jax.Array, labels: jax.Array, weights: jax.Array):
        """Bradley–Terry loss of every member on its own batch.

        pairs ``[E, B, 2, H, d]``, labels ``[E, B]`` (soft, P(σ¹ ≻ σ⁰)), weights ``[E, B]``
        (0 for padding). Returns (sum over members of the weighted mean loss, metrics).
        """
        chex.assert_rank(pairs, 5)
        returns = jax.vmap(lambda p, x: self.net.apply(p, x)[..., 0].sum(-1))(params, pairs)  # [E, B, 2]
        logits = returns[..., 1] - returns[..., 0]
        ce = bradley_terry_loss(logits, labels)
        denom = jnp.maximum(weights.sum(axis=-1), 1.0)
        per_member = (ce * weights).sum(axis=-1) / denom
        hard = labels != 0.5
        correct = ((logits > 0) == (labels > 0.5)) & hard
        acc = (correct * weights).sum() / jnp.maximum((hard * weights).sum(), 1.0)
        return per_member.sum(), {"reward_loss": per_member.mean(), "reward_batch_acc": acc}

    def update(self, state: RewardModelState, pairs, labels, weights):
        grads, metrics = jax.grad(self.loss, has_aux=True)(state.params, pairs, labels, weights)
        updates, opt_state = self.tx.update(grads, state.opt_state, state.params)
        return RewardModelState(optax.apply_updates(state.params, updates), opt_state), metrics


def bradley_terry_loss(logits: jax.Array, labels: jax.Array) -> jax.Array:
    """Cross-entropy of P(σ¹ ≻ σ⁰) = sigmoid(logits) against soft labels, elementwise."""
    return -(labels * jax.nn.log_sigmoid(logits) + (1.0 - labels) * jax.nn.log_sigmoid(-logits))
