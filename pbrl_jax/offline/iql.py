"""IQL (Kostrikov, Nair & Levine 2022, "Offline RL with Implicit Q-Learning") and BC, as offline
learners (``base.OfflineProgram``), pure JAX.

IQL never queries Q at an action outside the dataset. Per update, on a minibatch (s, a, r, s', d):

    value   L_V = E[ L₂^τ(Q̄(s, a) − V(s)) ],   L₂^τ(u) = |τ − 1(u < 0)| u²   (expectile τ)
    actor   L_π = −E[ min(exp(β (Q̄(s, a) − V(s))), 100) · log π(a | s) ]   (advantage-weighted)
    critic  L_Q = Σᵢ E[ (Qᵢ(s, a) − (r + γ (1 − d) V(s')))² ]
    targets Q̄ = min of the twin target critics, Polyak step τ_target per update

in that order (the actor sees the value step's V, the critic its V(s')). β = 0 makes every weight
1: the actor loss is then behaviour cloning's −E[log π(a | s)], so **BC is IQL with β = 0** (its
critic is still fitted, only so that an expert bundle made by BC has a Q-function; the actor
never sees it). One program trains both: β is traced.

The networks are SAC's (``agents.sac.SAC``: an actor MLP with a mean and a squashed log-σ head,
twin critics stacked on a leading axis) plus a value MLP, so a trained IQL policy is an expert
bundle as it stands (``intervention/bundle.py``: deterministic action tanh(mean), Q = min of the
twin critics). The policy density is N(tanh(mean(s)), σ(s)²) on the dataset action (no tanh
Jacobian: dataset actions at ±1 stay finite); IQL's own code also squashes only the mean.

Defaults (``defaults(env)``): the paper's hyperparameters by task family, both traced —
locomotion (Gym-MuJoCo; here ``dmc_*`` and ``point_mass``) τ = 0.7, β = 3; manipulation
(Adroit / Kitchen; here the ``arm_*`` tasks) τ = 0.7, β = 0.5; AntMaze's τ = 0.9, β = 10 has no
task here. lr 3e-4 for all three networks, γ = 0.99, target step 0.005, batch 256, 2 × 256 ReLU.
Rewards are normalised by the dataset's return range before training (``normalize_returns``,
static, on by default): r · T / (max R − min R), R an episode's return and T the episode length,
so the dataset's returns span T. That is the IQL paper's Gym-locomotion normalisation
(×1000 / (max R − min R) with T = 1,000) and the one Preference Transformer's code applies to its
learned reward (``pt.PT`` goes through this same step), so IQL with the true reward and PT-style
IQL on a learned one see rewards of one scale. The paper leaves Adroit/Kitchen rewards raw; here the
arm tasks are normalised too (with raw rewards of ~6 a step, arm_push's IQL fell below BC:
``docs/offline.md``). ``reward_scale`` (traced, 1) multiplies the reward after it.
Not done: the actor's cosine learning-rate decay and the Adroit/Kitchen actor dropout.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

from pbrl_jax.agents.networks import ACTIVATIONS, MLP
from pbrl_jax.agents.sac import SAC
from pbrl_jax.offline.base import OfflineProgram, base_config, register_offline_learner

MAX_WEIGHT = 100.0  # IQL's clip of exp(β A)

# The IQL paper's (τ, β) per task family, and which family each of pbrl_jax's tasks is taken for.
FAMILIES = {"locomotion": (0.7, 3.0), "manipulation": (0.7, 0.5), "antmaze": (0.9, 10.0)}


def family(env_name: str) -> str:
    return "manipulation" if env_name.startswith("arm_") else "locomotion"


# --- the losses, as pure functions of arrays (tests/test_offline.py checks them in NumPy) ---------
def expectile_loss(diff: jax.Array, tau: jax.Array) -> jax.Array:
    """Mean of ``|τ − 1(diff < 0)| diff²`` (IQL's L₂^τ with diff = Q − V)."""
    weight = jnp.where(diff < 0, 1.0 - tau, tau)
    return (weight * diff**2).mean()


def episode_returns(reward: jax.Array, episode: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(return of every episode id ``[N]``, whether the id occurs ``[N]``) of per-step rewards
    ``[N]`` with episode ids ``[N]`` (ids < N: N segments is a static bound)."""
    n = reward.shape[0]
    returns = jax.ops.segment_sum(reward, episode, num_segments=n)
    present = jax.ops.segment_sum(jnp.ones_like(reward), episode, num_segments=n) > 0
    return returns, present


def returns_rescale(reward: jax.Array, episode: jax.Array, episode_length: int) -> jax.Array:
    """r · T / (max R − min R) over the episodes present: the dataset's returns then span T."""
    returns, present = episode_returns(reward, episode)
    spread = jnp.where(present, returns, -jnp.inf).max() - jnp.where(present, returns, jnp.inf).min()
    return reward * episode_length / jnp.maximum(spread, 1e-6)


def advantage_weights(adv: jax.Array, beta: jax.Array, max_weight: float = MAX_WEIGHT) -> jax.Array:
    """``min(exp(β A), max_weight)``: IQL's advantage-weighted regression weights."""
    return jnp.minimum(jnp.exp(beta * adv), max_weight)


def gaussian_log_prob(mean: jax.Array, log_std: jax.Array, x: jax.Array) -> jax.Array:
    """log N(x; mean, exp(log_std)²) summed over the last axis."""
    z = (x - mean) * jnp.exp(-log_std)
    return (-0.5 * z**2 - log_std - 0.5 * jnp.log(2 * jnp.pi)).sum(-1)


@struct.dataclass
class IQLHParams:
    actor_lr: jax.Array | float = 3e-4
    critic_lr: jax.Array | float = 3e-4
    value_lr: jax.Array | float = 3e-4
    expectile: jax.Array | float = 0.7
    beta: jax.Array | float = 3.0
    gamma: jax.Array | float = 0.99
    target_tau: jax.Array | float = 0.005
    reward_scale: jax.Array | float = 1.0


@struct.dataclass
class IQLState:
    actor: Any
    critic: Any  # twin, every leaf [2, ...]
    target_critic: Any
    value: Any
    actor_opt: Any
    critic_opt: Any
    value_opt: Any


@register_offline_learner("iql")
class IQL(OfflineProgram):
    hparams_type = IQLHParams

    @classmethod
    def defaults(cls, env_name: str) -> ml_collections.ConfigDict:
        c = base_config(env_name, cls.NAME)
        hp = IQLHParams()
        for name in ("actor_lr", "critic_lr", "value_lr", "gamma", "target_tau", "reward_scale"):
            c[name] = float(getattr(hp, name))
        c.family = family(env_name)
        c.expectile, c.beta = FAMILIES[c.family]
        c.normalize_returns = True  # returns_rescale before training (the module docstring)
        return c

    NAME = "iql"

    def __init__(self, config: ml_collections.ConfigDict, env):
        super().__init__(config, env)
        c = config
        self.sac = SAC(self.obs_dim, self.act_dim, hidden=tuple(c.hidden), activation=c.activation,
                       log_std_min=c.log_std_min, log_std_max=c.log_std_max)
        self.value_net = MLP(hidden=tuple(c.hidden), out_dim=1, activation=ACTIVATIONS[c.activation])
        self.tx = optax.inject_hyperparams(optax.adam)(learning_rate=3e-4)

    def init(self, key: jax.Array, hp: IQLHParams) -> IQLState:
        from pbrl_jax.agents.networks import with_learning_rate
        from pbrl_jax.agents.sac import SACHParams

        k_sac, k_value = jax.random.split(key)
        s = self.sac.init(k_sac, SACHParams())
        value = self.value_net.init(k_value, jnp.zeros((1, self.obs_dim)))
        opt = lambda p, lr: with_learning_rate(self.tx.init(p), lr)
        return IQLState(actor=s.actor, critic=s.critic, target_critic=s.target_critic, value=value,
                        actor_opt=opt(s.actor, hp.actor_lr), critic_opt=opt(s.critic, hp.critic_lr),
                        value_opt=opt(value, hp.value_lr))

    def train(self, key: jax.Array, hp: IQLHParams, data):
        """``OfflineProgram.train`` on the dataset's rewards, normalised if ``normalize_returns``."""
        if self.config.normalize_returns:
            data = data.replace(reward=returns_rescale(data.reward, data.episode, self.config.episode_length))
        return super().train(key, hp, data)

    # --- pieces ----------------------------------------------------------------------------------
    def policy(self, actor, obs):
        """(mean, log σ) of the policy N(tanh(μ(s)), σ(s)²); log σ squashed into [min, max] as SAC's."""
        out = self.sac.actor.apply(actor, obs)
        mu, log_std = jnp.split(out, 2, axis=-1)
        lo, hi = self.sac.log_std_min, self.sac.log_std_max
        return jnp.tanh(mu), lo + 0.5 * (hi - lo) * (jnp.tanh(log_std) + 1)

    def v(self, value, obs):
        return self.value_net.apply(value, obs)[..., 0]

    def mean_action(self, state: IQLState, obs: jax.Array) -> jax.Array:
        return self.sac.deterministic_action(state.actor, obs)

    def _step(self, params, opt_state, grads):
        updates, opt_state = self.tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state

    # --- one update ------------------------------------------------------------------------------
    def update(self, state: IQLState, hp: IQLHParams, batch, key: jax.Array):
        q_target = self.sac.q_values(state.target_critic, batch.obs, batch.action).min(0)

        def value_loss(value):
            return expectile_loss(q_target - self.v(value, batch.obs), hp.expectile)

        lv, g = jax.value_and_grad(value_loss)(state.value)
        value, value_opt = self._step(state.value, state.value_opt, g)

        adv = q_target - self.v(value, batch.obs)
        weights = advantage_weights(adv, hp.beta)

        def actor_loss(actor):
            mean, log_std = self.policy(actor, batch.obs)
            return -(weights * gaussian_log_prob(mean, log_std, batch.action)).mean()

        la, g = jax.value_and_grad(actor_loss)(state.actor)
        actor, actor_opt = self._step(state.actor, state.actor_opt, g)

        next_v = self.v(value, batch.next_obs)
        target = hp.reward_scale * batch.reward + hp.gamma * (1.0 - batch.terminal) * next_v

        def critic_loss(critic):
            q = self.sac.q_values(critic, batch.obs, batch.action)
            return ((q - target) ** 2).mean(-1).sum()

        lq, g = jax.value_and_grad(critic_loss)(state.critic)
        critic, critic_opt = self._step(state.critic, state.critic_opt, g)
        target_critic = optax.incremental_update(critic, state.target_critic, hp.target_tau)
        state = IQLState(actor=actor, critic=critic, target_critic=target_critic, value=value,
                         actor_opt=actor_opt, critic_opt=critic_opt, value_opt=value_opt)
        return state, {"value_loss": lv, "actor_loss": la, "critic_loss": lq, "adv_mean": adv.mean(),
                       "weight_mean": weights.mean(), "q_mean": q_target.mean()}


@register_offline_learner("bc")
class BC(IQL):
    """Behaviour cloning: IQL with β = 0 (every advantage weight 1; see the module docstring)."""

    NAME = "bc"

    @classmethod
    def defaults(cls, env_name: str) -> ml_collections.ConfigDict:
        c = super().defaults(env_name)
        c.beta = 0.0
        return c
