"""MRN, Meta-Reward-Net (Liu et al., NeurIPS 2022): the reward learned through the critic.

PEBBLE only. Every ``mrn.meta_every`` env steps while labels remain (after the first session and
before the budget is spent), after the iteration's SAC updates, the reward ensemble takes one
bi-level step:

1. a SAC batch of ``sac.batch_size`` transitions, uniform over the replay buffer, rewarded by the
   ensemble mean r̂_φ (φ: the reward parameters, with gradients); the critic's loss
   L(θ, φ) = Σ over both heads of mean_B (Q_θ(s, a) − y)², y = r̂_φ(s, a) + γ d (min Q_target(s′, a′)
   − α log π(a′ | s′)), a′ ~ π(· | s′) and the next-state value stopped (SAC's critic loss, on r̂);
2. one functional SGD step of the critic: θ′(φ) = θ − η ∇_θ L(θ, φ) (η = ``mrn.inner_lr``, or the
   critic's learning rate ``sac.critic_lr`` where it is 0);
3. the outer loss on the newest ``mrn.reward_batch`` labelled pairs: ``outer_weight`` × Σ over both
   heads of the Bradley–Terry cross-entropy of Q_θ′(φ)(s₀, a₀) of each segment's first step
   (mean over the pairs that got a label); its gradient ∂/∂φ (through θ′) takes one step of the
   reward ensemble's own Adam (its optimiser state, shared with the sessions' fits).

The critic, actor and temperature are not touched by the step (the hook reads the agent's state
only); the next iteration's SAC updates reward their batches with the stepped model. PEBBLE's
own reward sessions are unchanged. ``outer_weight = 0`` leaves the reward model as it is (the
step is skipped, not a zero-gradient Adam step), so a sweep can hold MRN and its off arm in one
program. Differences from the reference code (RyanLiu112/MRN, ``train_MRN.py``): docs/methods.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from pbrl_jax.agents.sac import Batch
from pbrl_jax.config.components import Block, block, static, switched_on, traced
from pbrl_jax.feedback.reward_model import bradley_terry_loss, step_features
from pbrl_jax.learners.hooks import LearnerHook, register_learner_hook


def _check(c, v) -> None:
    v.non_negative("mrn.outer_weight", "mrn.inner_lr")
    v.positive("mrn.meta_every", "mrn.reward_batch")
    if not switched_on(c, "mrn"):
        return
    v.rel(("mrn.reward_batch", "feedback.budget"), lambda: c.mrn.reward_batch > c.feedback.budget,
          lambda: f"mrn.reward_batch ({c.mrn.reward_batch}) is larger than the label budget "
                  f"(feedback.budget = {c.feedback.budget})")


@block("mrn", learners=("sac",), order=75, check=_check)
class MRNConfig(Block):
    """The ``mrn`` block (PEBBLE); its traced fields reach the hook as ``hp.extra["mrn"]``."""

    enabled: bool = static(False)
    outer_weight: float = traced(0.1)  # the outer loss's weight (MRN: 0.1); 0 skips the step
    inner_lr: float = traced(0.0)  # η of the pseudo critic step; 0: the critic's lr (MRN: critic_lr)
    meta_every: int = static(1000)  # env steps per bi-level step (MRN: 1,000 walker, 10,000 door-open)
    # the newest labelled pairs the outer loss is taken on (MRN: its reward_batch, the session size)
    reward_batch: int = static(10)


MRNHParams = MRNConfig.HParams  # outer_weight, inner_lr: float32 scalars


def enabled(config) -> bool:
    return switched_on(config, "mrn")


def inner_rate(hp_mrn: MRNHParams, critic_lr: jax.Array) -> jax.Array:
    """η: ``inner_lr``, or the critic's learning rate where ``inner_lr`` is 0."""
    return jnp.where(hp_mrn.inner_lr > 0, hp_mrn.inner_lr, critic_lr)


def meta_steps_in(it: jax.Array, env_steps_per_iter: int, every: int) -> jax.Array:
    """How many multiples of ``every`` the env steps of iteration ``it``, (it·E, (it+1)·E], reach."""
    start = it.astype(jnp.int32) * env_steps_per_iter
    return (start + env_steps_per_iter) // every - start // every


def next_value(sac, agent, batch_next_obs: jax.Array, key: jax.Array) -> jax.Array:
    """min Q_target(s′, a′) − α log π(a′ | s′), a′ ~ π(· | s′): the critic target's stopped part ``[B]``."""
    next_action, next_log_prob = sac.sample_with_log_prob(agent.actor, key, batch_next_obs)
    next_q = sac.q_values(agent.target_critic, batch_next_obs, next_action).min(0)
    return jax.lax.stop_gradient(next_q - jnp.exp(agent.log_alpha) * next_log_prob)


def inner_loss(sac, critic, obs, action, reward, discount, next_v, gamma) -> jax.Array:
    """L(θ) = Σ_heads mean_B (Q_θ(s, a) − (r + γ d V′))² (SAC's critic loss, r carrying gradients)."""
    q = sac.q_values(critic, obs, action)  # [2, B]
    return ((q - (reward + gamma * discount * next_v)) ** 2).mean(-1).sum()


def pseudo_critic(sac, critic, obs, action, reward, discount, next_v, gamma, lr):
    """θ′ = θ − η ∇_θ L(θ): one plain SGD step of the critic, differentiable in ``reward``."""
    grads = jax.grad(lambda p: inner_loss(sac, p, obs, action, reward, discount, next_v, gamma))(critic)
    return jax.tree.map(lambda p, g: p - lr * g, critic, grads)


def first_steps(pairs: jax.Array, horizon: int) -> jax.Array:
    """Features of each segment's first core step ``[P, 2, d]`` from stored pairs ``[P, 2, S, d]``
    (S = H + 2 · context: the core starts at the context)."""
    return pairs[:, :, (pairs.shape[2] - horizon) // 2]


def outer_loss(sac, critic, x0: jax.Array, labels: jax.Array, weights: jax.Array, obs_dim: int):
    """Σ_heads of the weighted-mean Bradley–Terry cross-entropy of the critic's Q at the first steps
    ``x0 [P, 2, d]`` (obs ⊕ action), labels P(σ¹ ≻ σ⁰) ``[P]``, weights ``[P]``."""
    flat = x0.reshape(-1, x0.shape[-1])  # [P · 2, d]
    q = sac.q_values(critic, flat[:, :obs_dim], flat[:, obs_dim:])
    q = q.reshape((q.shape[0],) + x0.shape[:2])  # [2 heads, P, 2 segments]
    ce = bradley_terry_loss(q[..., 1] - q[..., 0], labels)  # [2, P]
    return ((ce * weights).sum(-1) / jnp.maximum(weights.sum(), 1.0)).sum()


def newest_pairs(prefs, count: int):
    """The ``count`` newest slots of the preference buffer (it is never overwritten: slots
    [size − count, size)), and their weights: 1 where the pair got a label."""
    idx = prefs.size - count + jnp.arange(count)
    valid = (idx >= 0) & prefs.mask[jnp.clip(idx, 0)]
    idx = jnp.clip(idx, 0)
    return prefs.pairs[idx], prefs.label[idx], valid.astype(jnp.float32)


def meta_objective(rm, sac, reward_params, reward_state, agent, batch: Batch, next_v, x0, labels, weights,
                   gamma, lr, obs_dim: int):
    """The outer loss (without its weight) at the reward parameters φ = ``reward_params``
    (``batch.reward`` is not read: the inner step's reward is r̂_φ)."""
    x = step_features(batch.obs, batch.action)
    r_hat = rm.apply(reward_state._replace(params=reward_params), x).mean(0)
    critic = pseudo_critic(sac, agent.critic, batch.obs, batch.action, r_hat, batch.discount, next_v,
                           gamma, lr)
    return outer_loss(sac, critic, x0, labels, weights, obs_dim)


@register_learner_hook("mrn", enabled_by="mrn")
class MetaRewardStep(LearnerHook):
    """The bi-level step of the reward model after PEBBLE's SAC updates (the module docstring)."""

    reads_learner = True
    sparse_metrics = ("mrn_outer_loss",)

    @classmethod
    def applies(cls, ctx) -> bool:
        return ctx.learner == "sac" and ctx.learned

    def __init__(self, ctx):
        super().__init__(ctx)
        c = ctx.config
        self.sac, self.rm = ctx.agent, ctx.rm
        self.obs_dim = self.sac.obs_dim
        self.env_steps_per_iter = c.num_envs * c.rollout_length
        self.every, self.count = c.mrn.meta_every, c.mrn.reward_batch
        self.batch_size, self.budget = c.sac.batch_size, c.feedback.budget
        self.horizon = c.feedback.segment_length

    def meta_step(self, reward, learner, hp, key):
        """One bi-level step: (reward-model state, outer loss before the step)."""
        buf, agent, hp_mrn = learner.buffer, learner.agent, hp.extra["mrn"]
        key_idx, key_next = jax.random.split(key)
        row, env = buf.sample_index(key_idx, self.batch_size)
        next_obs = buf.next_obs[row, env]
        batch = Batch(obs=buf.obs[row, env], action=buf.action[row, env], reward=jnp.zeros(self.batch_size),
                      next_obs=next_obs, discount=1.0 - buf.terminated[row, env].astype(jnp.float32))
        next_v = next_value(self.sac, agent, next_obs, key_next)
        pairs, labels, weights = newest_pairs(learner.prefs, self.count)
        x0 = first_steps(pairs, self.horizon)
        lr = inner_rate(hp_mrn, hp.sac.critic_lr)
        objective = lambda params: meta_objective(self.rm, self.sac, params, reward, agent, batch, next_v, x0,
                                                  labels, weights, hp.sac.gamma, lr, self.obs_dim)
        loss, grads = jax.value_and_grad(objective)(reward.params)
        grads = jax.tree.map(lambda g: hp_mrn.outer_weight * g, grads)
        updates, opt_state = self.rm.tx.update(grads, reward.opt_state, reward.params)
        stepped = reward._replace(params=optax.apply_updates(reward.params, updates), opt_state=opt_state)
        return stepped, hp_mrn.outer_weight * loss

    def after_update(self, state, reward, buffer, hp, key, it, learner=None):
        n = meta_steps_in(it, self.env_steps_per_iter, self.every)
        n = jnp.where(it >= self.ctx.pretrain_end, n, 0)  # labels exist from the first session on

        def body(i, carry):
            reward, total, done = carry
            # while labels remain; outer_weight 0 keeps the model as it is (an Adam step on zero
            # gradients would still move it by its momentum)
            on = ((learner.labels_used < self.budget) & (learner.prefs.size > 0)
                  & (hp.extra["mrn"].outer_weight > 0))
            stepped, loss = self.meta_step(reward, learner, hp, jax.random.fold_in(key, i))
            reward = jax.tree.map(lambda a, b: jnp.where(on, a, b), stepped, reward)
            return reward, total + jnp.where(on, loss, 0.0), done + on.astype(jnp.float32)

        reward, total, done = jax.lax.fori_loop(0, n, body, (reward, jnp.float32(0.0), jnp.float32(0.0)))
        loss = jnp.where(done > 0, total / jnp.maximum(done, 1.0), jnp.nan)
        return state, reward, {"mrn_outer_loss": loss}

