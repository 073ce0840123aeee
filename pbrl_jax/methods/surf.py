"""SURF (Park et al., ICLR 2022): semi-supervised reward learning.

Every fit step adds, per ensemble member, a loss on ``surf.ratio`` × B unlabelled pairs drawn
from the session's recent segments: the member's own prediction on the pair's H core steps
(no gradient) gives P = P(σ¹ ≻ σ⁰); pairs with max(P, 1 − P) ≥ τ get the pseudo-label
[P > 0.5], and the loss is ``weight`` × the mean over all drawn pairs of the Bradley–Terry
cross-entropy on the confident ones (SURF's ``(loss · mask).mean()``). With the temporal crop on
(``crop.enabled``, as SURF's preset has it) the pseudo-labelled pair's returns are cropped like
the labelled ones'.

Difference from the reference (alinlab/SURF ``reward_model_semi_dataaug.py``): SURF draws
``inv_label_ratio`` × the queries unlabelled pairs at every session into a buffer kept over the
run and passes through it ``μ·128`` pairs a step; we draw fresh pairs at every step among the
session's recent segments (PEBBLE draws 2 × ``unlabelled_factor`` × the queries of them, from
the window the queries come from), so older sessions' pairs drop out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from pbrl_jax.config.components import Block, block, static, traced
from pbrl_jax.feedback import queries
from pbrl_jax.feedback.fit_hooks import FitContext, Minibatch, RewardFitHook, register_fit_hook
from pbrl_jax.feedback.reward_model import bradley_terry_loss
from pbrl_jax.methods.crop import crop_mask


def _check(c, v) -> None:
    v.unit("surf.threshold")
    v.positive("surf.ratio")
    if c.learner == "sac":
        v.positive("surf.unlabelled_factor")
    v.non_negative("surf.weight")


@block("surf", learners=("ppo", "sac"), order=71, check=_check)
class SURFConfig(Block):
    """The ``surf`` block; its traced fields reach the fit as ``hp.extra["surf"]``."""

    enabled: bool = static(False)
    # τ: confidence max(P, 1 − P) above which a pair is pseudo-labelled (SURF: 0.95–0.99; its
    # Meta-World runs 0.99)
    threshold: float = traced(0.99)
    ratio: int = static(4)  # unlabelled pairs per labelled pair in a batch (SURF's μ: 4)
    weight: float = traced(1.0)  # λ: weight of the unlabelled loss (SURF: 1)
    # SURF's inv_label_ratio: a session (PEBBLE) draws 2 × this × queries recent segments for the
    # unlabelled pairs (at least the two per query candidate it draws anyway; SURF: 10, its
    # walker_walk script 100)
    unlabelled_factor: int = static(10, learners=("sac",))


SURFHParams = SURFConfig.HParams  # threshold, weight: float32 scalars


def pseudo_labels(logits: jax.Array, threshold: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(pseudo-label ``[P > 0.5]``, confident ``max(P, 1 − P) ≥ τ``, SURF's ``>=``) for logits R¹ − R⁰."""
    p = jax.nn.sigmoid(logits)
    return (p > 0.5).astype(jnp.float32), jnp.maximum(p, 1.0 - p) >= threshold


def unlabelled_loss(rm, state, params, x: jax.Array, valid: jax.Array, core: int, horizon: int,
                    threshold: jax.Array, steps: jax.Array | None = None) -> jax.Array:
    """SURF's loss per member on unlabelled pairs ``x [E, U, 2, S, d]`` (raw features), ``valid
    [E, U]``: pseudo-labels from the member's own (gradient-free) returns on the core steps
    ``[core, core + H)``; Bradley–Terry cross-entropy of the returns weighted by ``steps [E, U, 2,
    S]`` (a crop; None: the core steps) on the confident pairs; mean over the valid pairs. ``[E]``."""
    xn = rm.normalize(state, x)
    core_x = jax.lax.slice_in_dim(xn, core, core + horizon, axis=3)
    returns = rm.member_returns(jax.lax.stop_gradient(params), core_x)  # [E, U, 2]
    label, confident = pseudo_labels(returns[..., 1] - returns[..., 0], threshold)
    aug = rm.member_returns(params, core_x) if steps is None else rm.member_returns(params, xn, steps)
    ce = bradley_terry_loss(aug[..., 1] - aug[..., 0], label)
    valid = valid.astype(jnp.float32)
    return (ce * confident * valid).sum(-1) / jnp.maximum(valid.sum(-1), 1.0)


@register_fit_hook("surf", enabled_by="surf")
class SURF(RewardFitHook):
    """Adds ``weight`` × Σ_members ``unlabelled_loss`` on ``ratio`` × B pairs of distinct recent
    segments per member, drawn afresh at every step."""

    def __init__(self, config):
        super().__init__(config)
        self.ratio = config.surf.ratio
        if config.get("learner") == "sac":
            self.segments = 2 * config.surf.unlabelled_factor * config.feedback.queries_per_session
        crop = config.get("crop")
        self.crop_range = crop.range if crop is not None and crop.get("enabled", False) else None

    def loss(self, key, hp, ctx: FitContext, params, mb: Minibatch):
        if ctx.segs is None:
            raise ValueError("SURF draws unlabelled pairs from the session's segments: "
                             "fit through Feedback.fit")
        shp = hp.extra["surf"]
        e, b = mb.labels.shape
        u = self.ratio * b
        key_pairs, key_crop = jax.random.split(key)
        idx = queries.sample_candidates(key_pairs, ctx.segs.count, e * u).reshape(e, u, 2)
        x = ctx.segs.x[idx]  # [E, U, 2, S, d]
        steps = None
        if self.crop_range is not None:
            steps = crop_mask(key_crop, (e, u), x.shape[3], ctx.horizon, self.crop_range)
        per_member = unlabelled_loss(ctx.rm, ctx.state, params, x, ctx.segs.valid[idx].all(-1), ctx.core,
                                     ctx.horizon, shp.threshold, steps)
        return shp.weight * per_member.sum(), {}

