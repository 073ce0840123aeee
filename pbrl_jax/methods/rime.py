"""RIME (Cheng et al., ICML 2024): robust reward learning from noisy preferences.

Before each pass over the labels (each epoch in ``epochs`` mode — RIME's ``train_reward`` — or
once per session in ``steps`` mode), the ensemble-mean prediction p̂ = mean over members of
P(σ¹ ≻ σ⁰) gives every labelled pair its loss ℓ = −[y ln p̂ + (1 − y) ln(1 − p̂)] (the KL to the
label up to the label's entropy). With x the running maximum of the trusted losses (an
exponential average with rate ``stats_rate``, as RIME's ``RunningMeanStd(mode='fixed')``) and
Var their running variance:

- **trusted** if ℓ < −ln(x + 1e-8) + α·x + min(β_t · Var, 3), with β_t decaying linearly from
  ``beta_init`` to ``beta_min`` over ``decay_passes`` passes;
- **flipped** (trained on 1 − y) if ℓ > −ln τ;
- every other labelled pair is left out of this pass.

The statistics then absorb the trusted losses. The state (statistics and pass count) persists
across sessions. Not implemented: RIME's warm start of the reward model from the pre-training
intrinsic reward (README, Methods).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax.configlib import Component, register_component
from pbrl_jax.fit_hooks import FitContext, RewardFitHook, register_fit_hook

_UNCERTAINTY_CAP = 3.0  # RIME's min(β_t · Var, 3)
_EPS = 1e-8


@struct.dataclass
class RIMEHParams:
    alpha: jax.Array
    beta_init: jax.Array
    beta_min: jax.Array
    decay_passes: jax.Array
    tau: jax.Array


@struct.dataclass
class RIMEState:
    """Running statistics of the trusted losses (RIME starts from mean 0, var 1, max 0), the
    passes so far, and the last pass's shares (reported)."""

    mean: jax.Array
    var: jax.Array
    max: jax.Array
    count: jax.Array
    passes: jax.Array
    trusted: jax.Array
    flipped: jax.Array

    @classmethod
    def create(cls) -> RIMEState:
        f = lambda v: jnp.asarray(v, jnp.float32)
        return cls(mean=f(0.0), var=f(1.0), max=f(0.0), count=f(0.0), passes=f(0.0), trusted=f(jnp.nan),
                   flipped=f(jnp.nan))


def pair_losses(logits: jax.Array, labels: jax.Array) -> jax.Array:
    """ℓ of each pair from member logits ``[E, P]`` and soft labels ``[P]``: the cross-entropy of
    the label against the ensemble-mean probability."""
    p = jnp.clip(jax.nn.sigmoid(logits).mean(0), 1e-7, 1.0 - 1e-7)
    return -(labels * jnp.log(p) + (1.0 - labels) * jnp.log(1.0 - p))


def select(losses: jax.Array, labelled: jax.Array, st: RIMEState, hp: RIMEHParams):
    """(trusted ``[P]``, flipped ``[P]``, threshold) for losses ``[P]`` under statistics ``st``."""
    decayed = hp.beta_init - (hp.beta_init - hp.beta_min) * st.passes / hp.decay_passes
    beta = jnp.maximum(hp.beta_min, decayed)
    x = st.max
    threshold = -jnp.log(x + _EPS) + hp.alpha * x + jnp.minimum(beta * st.var, _UNCERTAINTY_CAP)
    trusted = labelled & (losses < threshold)
    flipped = labelled & (losses > -jnp.log(hp.tau))
    return trusted, flipped, threshold


def update_stats(st: RIMEState, values: jax.Array, mask: jax.Array, rate: float) -> RIMEState:
    """RIME's ``RunningMeanStd(mode='fixed')`` update with the masked ``values``: mean and max move
    by ``rate`` toward the batch's, the variance pools by counts (unchanged if the mask is empty)."""
    n = mask.sum().astype(jnp.float32)
    safe_n = jnp.maximum(n, 1.0)
    batch_mean = jnp.sum(values * mask) / safe_n
    batch_var = jnp.sum(((values - batch_mean) ** 2) * mask) / safe_n
    batch_max = jnp.max(jnp.where(mask, values, -jnp.inf))
    delta = batch_mean - st.mean
    total = st.count + n
    safe_total = jnp.maximum(total, 1.0)
    var = (st.var * st.count + batch_var * n + delta**2 * st.count * n / safe_total) / safe_total
    new = st.replace(mean=st.mean + delta * rate, max=st.max + (batch_max - st.max) * rate, var=var,
                     count=total)
    return jax.tree.map(lambda a, b: jnp.where(n > 0, a, b), new, st)


@register_fit_hook("rime", enabled_by="rime")
class RIME(RewardFitHook):
    def __init__(self, config):
        super().__init__(config)
        self.rate = config.rime.stats_rate

    def init_state(self) -> RIMEState:
        return RIMEState.create()

    def summary(self, state: RIMEState) -> dict[str, jax.Array]:
        return {"rime_trusted": state.trusted, "rime_flipped": state.flipped}

    def prepare(self, key, hp, ctx: FitContext, labels, weights, state: RIMEState):
        prefs = ctx.prefs
        core = jax.lax.slice_in_dim(prefs.pairs, ctx.core, ctx.core + ctx.horizon, axis=2)
        losses = pair_losses(ctx.rm.pair_logits(ctx.state, core), labels)
        labelled = weights > 0
        trusted, flipped, _ = select(losses, labelled, state, hp.extra["rime"])
        n = jnp.maximum(labelled.sum(), 1).astype(jnp.float32)
        state = update_stats(state, losses, trusted, self.rate).replace(
            passes=state.passes + 1.0, trusted=trusted.sum() / n, flipped=flipped.sum() / n)
        labels = jnp.where(flipped, 1.0 - labels, labels)
        return labels, weights * (trusted | flipped), state


def _defaults(learner: str) -> ml_collections.ConfigDict:
    c = ml_collections.ConfigDict()
    c.enabled = False  # static
    c.alpha = 0.5  # traced: α of the lower threshold (RIME: 0.5)
    c.beta_init = 3.0  # traced: β_t starts here … (RIME: 3)
    c.beta_min = 1.0  # traced: … and decays linearly to here (RIME: 1)
    c.decay_passes = 600.0  # traced: passes the decay takes (RIME's k: 600 on Meta-World, 60 on DMC)
    c.tau = 0.001  # traced: flip pairs whose loss exceeds −ln τ (RIME: 0.001)
    c.stats_rate = 0.1  # static: rate of the running mean / max of trusted losses (RIME: 0.1)
    return c


def _check(c, v) -> None:
    v.non_negative("rime.alpha", "rime.beta_init", "rime.beta_min")
    v.positive("rime.decay_passes", "rime.tau")
    v.unit("rime.tau", "rime.stats_rate")


register_component(Component(
    name="rime", defaults=_defaults, learners=("ppo", "sac"), order=72,
    traced=("alpha", "beta_init", "beta_min", "decay_passes", "tau"), check=_check,
    hparams=lambda c: RIMEHParams(**{f: jnp.float32(c.rime[f]) for f in
                                     ("alpha", "beta_init", "beta_min", "decay_passes", "tau")})))
