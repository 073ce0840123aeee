"""IPL (Hejna & Sadigh 2023, "Inverse Preference Learning"), its IQL form: IQL with no reward
model, the preferences fitted on the reward the Q-function implies, pure JAX.

The implied reward is the inverse Bellman operator's r̂(s, a) = Q(s, a) − γ (1 − d) V(s'). Per
update, on ``batch_size`` transitions of the whole dataset ("replay") and ``pair_batch`` usable
labelled pairs of ``H``-step segments (their 2·H steps each, "feedback"), with w the replay
weight (IPL's ``value/chi2/policy_replay_weight``, 0.5):

    value   L_V = (1 − w) E_fb[L₂^τ(Q̄ − V)] + w E_replay[L₂^τ(Q̄ − V)]                 (IQL's expectile)
    critic  L_Q = mean over the twin critics of  BT(Σₜ r̂ₜ; y)  +  c ((1 − w) E_fb[r̂²] + w E_replay[r̂²])
    actor   L_π = −((1 − w) E_fb + w E_replay)[ min(exp(β (Q̄ − V)), 100) log π(a | s) ]

in that order (IPL's: the critic sees the value step's V(s'), held fixed; the actor the new V).
BT is ``prefs.ipl_loss``'s Bradley–Terry on segment sums, the c-term IPL's χ² regulariser on
the implied reward (over the unlabelled data too: the only thing that ties Q to the dataset
outside the labelled segments). With ``target_clip`` on, V(s') in r̂ is clipped to
±1 / (c (1 − γ)), the bound the regulariser implies (IPL's locomotion configs; its Meta-World
ones leave it off). Target critics: Polyak, as IQL's.

Defaults by task family, from IPL's configs: manipulation (its Meta-World; here ``arm_*``)
τ = 0.75, β = 3 (its temperature 1/3), c = 3, no clipping; locomotion (its Gym-MuJoCo; here
``dmc_*``, ``point_mass``) τ = 0.7, β = 3, c = 0.5, clipping. lr 3e-4, γ 0.99, 2 × 256, 16
pairs per update. Traced: IQL's fields, ``chi2``, ``replay_weight``, ``target_clip`` (0/1),
``num_labels``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

from pbrl_jax.feedback.reward_model import pearson
from pbrl_jax.offline import prefs
from pbrl_jax.offline.base import Data, register_offline_learner
from pbrl_jax.offline.iql import IQL, IQLHParams, IQLState, advantage_weights, gaussian_log_prob

# IPL's configs per task family: expectile τ, inverse temperature β, χ² coefficient c, clipping
FAMILIES = {"locomotion": {"expectile": 0.7, "beta": 3.0, "chi2": 0.5, "target_clip": 1.0},
            "manipulation": {"expectile": 0.75, "beta": 3.0, "chi2": 3.0, "target_clip": 0.0}}


@struct.dataclass
class IPLHParams(IQLHParams):
    chi2: jax.Array | float = 0.5
    replay_weight: jax.Array | float = 0.5
    target_clip: jax.Array | float = 1.0
    num_labels: jax.Array | float = 0.0


def flat_steps(batch: Data):
    """(obs, action, next_obs, terminal) of the feedback pairs' steps, flattened, then the replay
    transitions, and the number of feedback steps ``n_fb`` in front."""
    fb = batch.prefs
    cat = lambda a, b: jnp.concatenate([a.reshape((-1,) + b.shape[1:]), b])
    n_fb = fb.terminal.size
    return (cat(fb.obs, batch.obs), cat(fb.action, batch.action), cat(fb.next_obs, batch.next_obs),
            cat(fb.terminal, batch.terminal), n_fb)


def split_mean(x: jax.Array, n_fb: int, w: jax.Array) -> jax.Array:
    """(1 − w) mean of the first ``n_fb`` entries (feedback) + w mean of the rest (replay)."""
    return (1.0 - w) * x[:n_fb].mean() + w * x[n_fb:].mean()


@register_offline_learner("ipl")
class IPL(IQL):
    hparams_type = IPLHParams
    NAME = "ipl"
    needs_labels = True
    pairs_per_update = True

    @classmethod
    def defaults(cls, env_name: str) -> ml_collections.ConfigDict:
        c = super().defaults(env_name)
        c.update(FAMILIES[c.family])
        c.replay_weight = 0.5
        c.num_labels = 0
        c.pair_batch = 16  # IPL's Meta-World feedback batch
        return c

    def next_value(self, value, hp: IPLHParams, next_obs: jax.Array) -> jax.Array:
        """V(s'), held fixed, clipped to ±1 / (c (1 − γ)) where ``target_clip``."""
        v = jax.lax.stop_gradient(self.v(value, next_obs))
        lim = 1.0 / (hp.chi2 * (1.0 - hp.gamma))
        return jnp.where(hp.target_clip > 0, jnp.clip(v, -lim, lim), v)

    def critic_loss(self, critic, value, hp: IPLHParams, batch: Data) -> jax.Array:
        """IPL's Q loss on a real minibatch (``batch.prefs``: the feedback pairs)."""
        obs, action, next_obs, terminal, n_fb = flat_steps(batch)
        q = self.sac.q_values(critic, obs, action)  # [2, M]
        next_v = self.next_value(value, hp, next_obs)
        fb, shape = batch.prefs, batch.prefs.terminal.shape  # [B, 2, H]
        w = hp.replay_weight

        def member(qm):
            pref = prefs.ipl_loss(qm[:n_fb].reshape(shape), next_v[:n_fb].reshape(shape), fb.terminal, fb.y,
                                  hp.gamma, hp.chi2 * (1.0 - w), fb.labelled)
            r_replay = prefs.ipl_implicit_reward(qm[n_fb:], next_v[n_fb:], terminal[n_fb:], hp.gamma)
            return pref + hp.chi2 * w * (r_replay**2).mean()

        return jax.vmap(member)(q).mean()

    def update(self, state: IQLState, hp: IPLHParams, batch: Data, key: jax.Array):
        obs, action, _, _, n_fb = flat_steps(batch)
        w = hp.replay_weight
        q_target = self.sac.q_values(state.target_critic, obs, action).min(0)

        def value_loss(value):
            diff = q_target - self.v(value, obs)
            tau = hp.expectile
            return split_mean(jnp.where(diff < 0, 1.0 - tau, tau) * diff**2, n_fb, w)

        lv, g = jax.value_and_grad(value_loss)(state.value)
        value, value_opt = self._step(state.value, state.value_opt, g)

        lq, g = jax.value_and_grad(self.critic_loss)(state.critic, value, hp, batch)
        critic, critic_opt = self._step(state.critic, state.critic_opt, g)

        adv = q_target - self.v(value, obs)
        weights = advantage_weights(adv, hp.beta)

        def actor_loss(actor):
            mean, log_std = self.policy(actor, obs)
            return -split_mean(weights * gaussian_log_prob(mean, log_std, action), n_fb, w)

        la, g = jax.value_and_grad(actor_loss)(state.actor)
        actor, actor_opt = self._step(state.actor, state.actor_opt, g)
        target_critic = optax.incremental_update(critic, state.target_critic, hp.target_tau)
        new = IQLState(actor=actor, critic=critic, target_critic=target_critic, value=value,
                       actor_opt=actor_opt, critic_opt=critic_opt, value_opt=value_opt)
        next_v = self.next_value(value, hp, batch.next_obs)
        r_hat = prefs.ipl_implicit_reward(self.sac.q_values(critic, batch.obs, batch.action).min(0), next_v,
                                          batch.terminal, hp.gamma)
        return new, {"value_loss": lv, "actor_loss": la, "critic_loss": lq, "adv_mean": adv.mean(),
                     "weight_mean": weights.mean(), "q_mean": q_target.mean(), "implied_reward": r_hat.mean(),
                     "implied_reward_corr": pearson(r_hat, batch.reward)}
