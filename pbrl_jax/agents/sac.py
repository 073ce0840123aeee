"""SAC: tanh-Gaussian actor, twin Q critics with Polyak-averaged targets, learned temperature.

Pure functions over a frozen ``SACState``. Static: widths, activation, log-std range, target
entropy (−|A|), target-update period, the networks' ``compute_dtype``. Traced (``SACHParams``):
learning rates, initial temperature, τ, γ. Every update steps the critics, the actor and the
temperature; the targets take a Polyak step on updates 0, k, 2k, … (k = ``target_update_every``;
PEBBLE's SAC: k = 2).

The twin critics are one MLP's parameters stacked on a leading axis of 2 and applied with
``jax.vmap`` (one call returns ``[2, B]``).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

from pbrl_jax.agents.networks import ACTIVATIONS, MLP, with_learning_rate
from pbrl_jax.config.components import Block, static, traced

_NUM_CRITICS = 2


@struct.dataclass
class SACHParams:
    actor_lr: jax.Array | float = 3e-4
    critic_lr: jax.Array | float = 3e-4
    alpha_lr: jax.Array | float = 3e-4
    init_temperature: jax.Array | float = 0.1  # initial α (PEBBLE: 0.1)
    tau: jax.Array | float = 0.005  # Polyak step of the target critics per update
    gamma: jax.Array | float = 0.99


class SACConfig(Block, hparams_type=SACHParams):
    """The ``sac`` config block: static sizes, and the traced fields of ``SACHParams``. Each
    learner that trains SAC registers it with its rules (``SACConfig.component("sac", ...)``:
    ``learners/pebble.py``, ``learners/rlif.py``)."""

    hidden: tuple[int, ...] = static((128, 128))  # PEBBLE on Meta-World: 3 × 256 (the GPU config: 2 × 256)
    activation: str = static("relu")
    batch_size: int = static(128)
    utd: float = static(4.0)  # gradient updates per env-step batch (one step of all num_envs envs)
    buffer_capacity: int = static(100_000)  # transitions per run (rows = capacity // num_envs)
    log_std_min: float = static(-5.0)
    log_std_max: float = static(2.0)
    actor_lr: float = traced(3e-4)
    critic_lr: float = traced(3e-4)
    alpha_lr: float = traced(3e-4)  # PEBBLE: 1e-4; our rewards are ≤ 1 a step, so α must fall faster
    init_temperature: float = traced(0.1)
    tau: float = traced(0.005)
    gamma: float = traced(0.99)
    target_update_every: int = static(2)  # gradient updates per Polyak step of the target critics (PEBBLE: 2)
    # the networks' matmuls: "bfloat16" computes every layer in bf16 (parameters, optimiser state,
    # losses and the networks' outputs stay float32: mixed precision, as flax's ``dtype``)
    compute_dtype: str = static("float32")


TRACED = SACConfig.traced_fields  # SACHParams' fields
COMPUTE_DTYPES = {"float32": None, "bfloat16": jnp.bfloat16}  # name -> the MLPs' ``dtype``


def sac_config() -> ml_collections.ConfigDict:
    """The ``sac`` config block's defaults."""
    return SACConfig.defaults()


def check_sac_config(c, v, block: str = "sac") -> None:
    """Rules of the ``sac`` block (a ``config.components.Checker`` ``v``)."""
    s = c[block]
    fields = ("batch_size", "buffer_capacity", "actor_lr", "critic_lr", "alpha_lr", "init_temperature", "utd",
              "tau", "target_update_every")
    v.positive(*(f"{block}.{f}" for f in fields))
    v.unit(f"{block}.gamma", f"{block}.tau")
    v.rule(f"{block}.activation", lambda a: a in ACTIVATIONS,
           "{name} must be one of " + repr(sorted(ACTIVATIONS)) + ", got {v!r}")
    v.rule(f"{block}.compute_dtype", lambda d: d in COMPUTE_DTYPES,
           "{name} must be one of " + repr(sorted(COMPUTE_DTYPES)) + ", got {v!r}")
    v.number(f"{block}.log_std_min")
    v.rel((f"{block}.log_std_min", f"{block}.log_std_max"), lambda: s.log_std_min >= s.log_std_max,
          lambda: f"{block}.log_std_min ({s.log_std_min}) must be smaller than {block}.log_std_max "
                  f"({s.log_std_max})")


def sac_hparams(block) -> SACHParams:
    """The block's traced fields as float32 scalars."""
    return SACConfig.hparams_of(block)


@struct.dataclass
class SACState:
    actor: Any
    critic: Any  # twin params, every leaf [2, ...]
    target_critic: Any
    log_alpha: jax.Array  # scalar
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    step: jax.Array  # int32: gradient updates done so far (schedules the target updates)


class Batch(NamedTuple):
    """B transitions. obs/next_obs ``[B, o]``, action ``[B, a]`` (in [-1, 1]), reward ``[B]``,
    discount ``[B]`` (0 where the episode terminated, 1 otherwise — truncation bootstraps)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    discount: jax.Array


class SAC:
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256),
                 activation: str = "relu", log_std_min: float = -5.0, log_std_max: float = 2.0,
                 target_update_every: int = 1, compute_dtype: str = "float32"):
        act = ACTIVATIONS[activation]
        dtype = COMPUTE_DTYPES[compute_dtype]
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.actor = MLP(hidden=tuple(hidden), out_dim=2 * act_dim, activation=act, dtype=dtype)
        self.critic = MLP(hidden=tuple(hidden), out_dim=1, activation=act, dtype=dtype)
        self.log_std_min, self.log_std_max = log_std_min, log_std_max
        self.target_entropy = -float(act_dim)
        self.target_update_every = target_update_every
        self.tx = optax.inject_hyperparams(optax.adam)(learning_rate=3e-4)

    # --- init ------------------------------------------------------------------------------
    def init_critic(self, key: jax.Array, lr: jax.Array):
        """Fresh twin critics, their targets (= copies) and optimiser state."""
        dummy = jnp.zeros((1, self.obs_dim + self.act_dim))
        params = jax.vmap(lambda k: self.critic.init(k, dummy))(jax.random.split(key, _NUM_CRITICS))
        return params, params, with_learning_rate(self.tx.init(params), lr)

    def init(self, key: jax.Array, hp: SACHParams) -> SACState:
        key_actor, key_critic = jax.random.split(key)
        actor = self.actor.init(key_actor, jnp.zeros((1, self.obs_dim)))
        critic, target, critic_opt = self.init_critic(key_critic, hp.critic_lr)
        log_alpha = jnp.log(jnp.asarray(hp.init_temperature, jnp.float32))
        return SACState(actor=actor, critic=critic, target_critic=target, log_alpha=log_alpha,
                        actor_opt=with_learning_rate(self.tx.init(actor), hp.actor_lr),
                        critic_opt=critic_opt,
                        alpha_opt=with_learning_rate(self.tx.init(log_alpha), hp.alpha_lr),
                        step=jnp.zeros((), jnp.int32))

    def reset_critic(self, state: SACState, key: jax.Array, hp: SACHParams) -> SACState:
        """Re-initialise critics, targets and critic optimiser (PEBBLE, after pre-training)."""
        critic, target, opt = self.init_critic(key, hp.critic_lr)
        return state.replace(critic=critic, target_critic=target, critic_opt=opt)

    # --- acting ----------------------------------------------------------------------------
    def _dist(self, actor_params, obs):
        out = self.actor.apply(actor_params, obs).astype(jnp.float32)
        mean, log_std = jnp.split(out, 2, axis=-1)
        # Smooth squash of log σ into [min, max] (as PEBBLE's SAC).
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (jnp.tanh(log_std) + 1)
        return mean, log_std

    def sample_with_log_prob(self, actor_params, key: jax.Array, obs: jax.Array):
        """Reparameterised tanh-Gaussian sample ``[..., a]`` in (-1, 1) and its log-density ``[...]``."""
        mean, log_std = self._dist(actor_params, obs)
        noise = jax.random.normal(key, mean.shape)
        u = mean + jnp.exp(log_std) * noise
        log_prob = (-0.5 * noise**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)
        # log |d tanh(u)/du| = 2 (log 2 − u − softplus(−2u)), numerically stable.
        log_prob -= (2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))).sum(-1)
        return jnp.tanh(u), log_prob

    def sample(self, state: SACState, key: jax.Array, obs: jax.Array) -> jax.Array:
        return self.sample_with_log_prob(state.actor, key, obs)[0]

    def mean_action(self, state: SACState, obs: jax.Array) -> jax.Array:
        return self.deterministic_action(state.actor, obs)

    def deterministic_action(self, actor_params, obs: jax.Array) -> jax.Array:
        """The deterministic (mean) action ``tanh(μ(obs))`` ``[..., a]`` of actor parameters."""
        return jnp.tanh(self._dist(actor_params, obs)[0])

    def q_values(self, critic_params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Both critics' Q ``[2, B]`` for ``obs [B, o]``, ``action [B, a]``."""
        x = jnp.concatenate([obs, action], axis=-1)
        return jax.vmap(lambda p: self.critic.apply(p, x)[..., 0].astype(jnp.float32))(critic_params)

    # --- losses ----------------------------------------------------------------------------
    def critic_loss(self, critic_params, state: SACState, hp: SACHParams, batch: Batch, key):
        next_action, next_log_prob = self.sample_with_log_prob(state.actor, key, batch.next_obs)
        next_q = self.q_values(state.target_critic, batch.next_obs, next_action).min(0)
        alpha = jnp.exp(state.log_alpha)
        target = batch.reward + hp.gamma * batch.discount * (next_q - alpha * next_log_prob)
        q = self.q_values(critic_params, batch.obs, batch.action)
        loss = ((q - jax.lax.stop_gradient(target)) ** 2).mean(-1).sum()
        return loss, {"critic_loss": loss, "q_mean": q.mean()}

    def actor_loss(self, actor_params, state: SACState, batch: Batch, key):
        action, log_prob = self.sample_with_log_prob(actor_params, key, batch.obs)
        q = self.q_values(state.critic, batch.obs, action).min(0)
        alpha = jnp.exp(state.log_alpha)
        loss = (alpha * log_prob - q).mean()
        return loss, {"actor_loss": loss, "entropy": -log_prob.mean()}

    def alpha_loss(self, log_alpha, entropy: jax.Array):
        return jnp.exp(log_alpha) * (entropy - self.target_entropy)

    # --- one gradient update ---------------------------------------------------------------
    def update(self, state: SACState, hp: SACHParams, batch: Batch, key: jax.Array):
        """One critic, actor and temperature step, then a Polyak step of the targets if
        ``state.step`` is a multiple of ``target_update_every``."""
        key_critic, key_actor = jax.random.split(key)
        grads, m_critic = jax.grad(self.critic_loss, has_aux=True)(state.critic, state, hp, batch, key_critic)
        updates, critic_opt = self.tx.update(grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, updates)
        state = state.replace(critic=critic, critic_opt=critic_opt)

        grads, m_actor = jax.grad(self.actor_loss, has_aux=True)(state.actor, state, batch, key_actor)
        updates, actor_opt = self.tx.update(grads, state.actor_opt, state.actor)
        actor = optax.apply_updates(state.actor, updates)

        entropy = jax.lax.stop_gradient(m_actor["entropy"])
        grad_alpha = jax.grad(self.alpha_loss)(state.log_alpha, entropy)
        updates, alpha_opt = self.tx.update(grad_alpha, state.alpha_opt, state.log_alpha)
        log_alpha = optax.apply_updates(state.log_alpha, updates)

        polyak = optax.incremental_update(critic, state.target_critic, hp.tau)
        due = state.step % self.target_update_every == 0
        target = jax.tree.map(lambda new, old: jnp.where(due, new, old), polyak, state.target_critic)
        state = state.replace(actor=actor, actor_opt=actor_opt, log_alpha=log_alpha,
                              alpha_opt=alpha_opt, target_critic=target, step=state.step + 1)
        return state, {**m_critic, **m_actor, "alpha": jnp.exp(log_alpha)}
