"""CPL (Hejna et al. 2024, "Contrastive Preference Learning: Learning from Human Feedback without
RL"): the policy is fitted to the preferences directly, with no reward model and no RL, pure JAX.

CPL reads a segment's score as its discounted sum of optimal advantages, which for the
maximum-entropy optimal policy are α log π(a | s); so the policy's own log-likelihood is the
score and Bradley–Terry on it is a supervised loss:

    S(σ) = α Σₜ γᵗ log π(aₜ | sₜ)
    L_CPL = E[ −y log σ(S¹ − λ S⁰) − (1 − y) log σ(S⁰ − λ S¹) ]     (``prefs.cpl_loss``)

with CPL's conservative bias λ ∈ (0, 1] (λ < 1 scales the disliked segment's score down, which
favours in-distribution actions). As in CPL's code, log π(a | s) is the fixed-variance form
−‖μ(s) − a‖² of a deterministic policy μ(s) = tanh(mean(s)) (its ``ContinuousMLPActor``), and
the regularisation is behaviour cloning, −E[log π] = E‖μ(s) − a‖² over the whole dataset:

    loss = BC                       for the first ``bc_fraction`` × ``num_updates`` updates
         = L_CPL + ``bc_coeff`` · BC   after

(CPL's ``bc_steps`` pretraining: 200k of 500k updates; ``bc_coeff`` 0 for CPL, 1 with λ = 1 for
its "CPL (BC)" variant). Defaults are CPL's state-based Meta-World ones: α = 0.1, λ = 0.5, BC
pretraining 40 %, bc_coeff 0, lr 1e-4, γ = 1 (its code sums log π undiscounted), 48 pairs (96
segments) per update. Traced: all of those but the pair count, and ``num_labels``. The network
is SAC's actor (its log-σ head unused), so the policy is an ``act`` like any other; CPL learns
no critic, so it makes no expert bundle.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax.offline import prefs
from pbrl_jax.offline.base import Data, OfflineProgram, base_config, register_offline_learner
from pbrl_jax.offline.iql import IQL


@struct.dataclass
class CPLHParams:
    lr: jax.Array | float = 1e-4
    alpha: jax.Array | float = 0.1
    bias: jax.Array | float = 0.5
    bc_coeff: jax.Array | float = 0.0
    bc_fraction: jax.Array | float = 0.4
    gamma: jax.Array | float = 1.0
    num_labels: jax.Array | float = 0.0


@struct.dataclass
class CPLState:
    actor: Any
    actor_opt: Any
    step: jax.Array  # updates done


@register_offline_learner("cpl")
class CPL(IQL):
    hparams_type = CPLHParams
    NAME = "cpl"
    needs_labels = True
    pairs_per_update = True
    has_critic = False
    train = OfflineProgram.train  # no reward is trained on: IQL's reward normalisation does not apply

    @classmethod
    def defaults(cls, env_name: str) -> ml_collections.ConfigDict:
        c = base_config(env_name, cls.NAME)
        hp = CPLHParams()
        for name in ("lr", "alpha", "bias", "bc_coeff", "bc_fraction", "gamma"):
            c[name] = float(getattr(hp, name))
        c.num_labels = 0
        c.pair_batch = 48  # CPL's 96 segments a batch
        return c

    def init(self, key: jax.Array, hp: CPLHParams) -> CPLState:
        from pbrl_jax.agents.networks import with_learning_rate
        from pbrl_jax.agents.sac import SACHParams

        actor = self.sac.init(key, SACHParams()).actor
        opt = with_learning_rate(self.tx.init(actor), hp.lr)
        return CPLState(actor=actor, actor_opt=opt, step=jnp.int32(0))

    def log_prob(self, actor, obs: jax.Array, action: jax.Array) -> jax.Array:
        """CPL's log π(a | s) of a deterministic policy: −‖μ(s) − a‖² (summed over action dims)."""
        mean, _ = self.policy(actor, obs)
        return -((mean - action) ** 2).sum(-1)

    def losses(self, actor, hp: CPLHParams, batch: Data) -> tuple[jax.Array, jax.Array]:
        """(L_CPL on the minibatch's pairs, BC on its transitions)."""
        fb = batch.prefs
        lp = self.log_prob(actor, fb.obs, fb.action)  # [B, 2, H]
        cpl = prefs.cpl_loss(lp, fb.y, hp.alpha, hp.gamma, hp.bias, fb.labelled)
        bc = -self.log_prob(actor, batch.obs, batch.action).mean()
        return cpl, bc

    def update(self, state: CPLState, hp: CPLHParams, batch: Data, key: jax.Array):
        pretrain = state.step < hp.bc_fraction * self.config.num_updates

        def loss(actor):
            cpl, bc = self.losses(actor, hp, batch)
            return jnp.where(pretrain, bc, cpl + hp.bc_coeff * bc), (cpl, bc)

        (total, (cpl, bc)), g = jax.value_and_grad(loss, has_aux=True)(state.actor)
        actor, actor_opt = self._step(state.actor, state.actor_opt, g)
        fb = batch.prefs
        lp = self.log_prob(state.actor, fb.obs, fb.action)
        acc = prefs.pair_accuracy(prefs.cpl_score(lp, hp.alpha, hp.gamma), fb.y, fb.labelled)
        return CPLState(actor=actor, actor_opt=actor_opt, step=state.step + 1), {
            "loss": total, "cpl_loss": cpl, "bc_loss": bc, "pair_acc": acc,
            "pretrain": pretrain.astype(jnp.float32)}
