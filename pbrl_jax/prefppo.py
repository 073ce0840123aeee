"""PrefPPO: PPO on a learned Bradley–Terry reward, with a synthetic B-Pref teacher in the loop.

``learners.make_train(config, env)`` returns a ``Train`` whose ``train(key, hparams)`` is the whole run
as one pure, jittable function, so ``jax.jit(jax.vmap(train))(keys, hparams)`` trains many runs
at once. For the host loop (progress, logging) it also exposes the pieces ``init``, ``chunk``
(``eval_every`` PPO iterations, then an evaluation) and ``evaluate``.

One PPO iteration: unroll ``rollout_length`` steps of ``num_envs`` envs → cut
``segments_per_iter`` segments into the recent-segment pool → if a feedback session is due:
sample candidate pairs, select queries, ask the teacher, train the reward ensemble → reward the
rollout with the ensemble mean (or the ground truth, when ``reward_source="ground_truth"``:
same code path) → PPO update.

Feedback sessions happen at iterations ``first_session + k·session_every``, k <
ceil(budget / queries_per_session). The schedule depends only on the iteration number, which is
never batched, so under ``vmap`` the session stays a real ``lax.cond`` (not a select that would
run reward training every iteration).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax import rollout
from pbrl_jax.agents.ppo import PPO, PPOState
from pbrl_jax.buffers import PreferenceBuffer, SegmentPool
from pbrl_jax.config import HParams, num_iterations, num_sessions
from pbrl_jax.feedback import Feedback, Segments
from pbrl_jax.program import Program, register_learner
from pbrl_jax.reward_model import RewardModel, RewardModelState, step_features


@struct.dataclass
class TrainState:
    key: jax.Array
    env: rollout.EnvCarry
    agent: PPOState
    reward: RewardModelState
    pool: SegmentPool
    prefs: PreferenceBuffer
    labels_used: jax.Array  # int32: queries asked so far (skipped ones included)
    env_steps: jax.Array  # int32


def cut_segments(key: jax.Array, tr: rollout.Transition, num: int, horizon: int):
    """Cut ``num`` segments of ``horizon`` steps out of a rollout ``[T, N]``, each inside one
    episode (no episode end before its last step). Returns x ``[K, H, d]``, gt ``[K, H]`` and
    valid ``[K]`` (False when the chosen env had no episode-internal window)."""
    length, num_envs = tr.done.shape
    starts = length - horizon + 1
    key_env, key_start = jax.random.split(key)
    # ends_before[k] = number of episode ends among steps < k; a window [s, s+H) is valid if
    # none of steps s .. s+H-2 ended an episode.
    ends = jnp.concatenate([jnp.zeros((1, num_envs)), jnp.cumsum(tr.done[:-1], 0)], 0)  # [T, N]
    crossing = ends[horizon - 1: horizon - 1 + starts] - ends[:starts]  # [starts, N]
    ok = crossing == 0
    env_idx = jax.random.randint(key_env, (num,), 0, num_envs)
    logits = jnp.where(ok[:, env_idx].T, 0.0, -jnp.inf)  # [K, starts]
    start = jax.random.categorical(key_start, logits)  # [K]; any start if none is ok
    valid = ok[start, env_idx]
    t_idx = start[:, None] + jnp.arange(horizon)  # [K, H]
    x = step_features(tr.obs, tr.action)[t_idx, env_idx[:, None]]
    return x, tr.gt_reward[t_idx, env_idx[:, None]], valid


@register_learner("ppo")
class Train(Program):
    """The PrefPPO program for one config and env (static); call ``train(key, hparams)``."""

    def __init__(self, config: ml_collections.ConfigDict, env: Any):
        self.config, self.env = config, env
        c, fb = config, config.feedback
        self.obs_dim, self.act_dim = env.observation_size, env.action_size
        self.learned = c.reward_source == "learned"
        self.agent = PPO(self.obs_dim, self.act_dim, hidden=tuple(c.ppo.hidden),
                         activation=c.ppo.activation, epochs=c.ppo.epochs,
                         num_minibatches=c.ppo.num_minibatches, max_grad_norm=c.ppo.max_grad_norm)
        self.rm = RewardModel.from_config(self.obs_dim + self.act_dim, c.reward_model)
        self.num_iterations = num_iterations(c)
        self.num_chunks = self.num_iterations // c.eval_every
        self.num_sessions = num_sessions(c)
        self.env_steps_per_iter = c.num_envs * c.rollout_length
        self.fb = Feedback(self.rm, fb, c.reward_model)

    # --- init ------------------------------------------------------------------------------
    def init(self, key: jax.Array, hp: HParams) -> TrainState:
        c, fb = self.config, self.config.feedback
        key, key_env, key_agent, key_rm = jax.random.split(key, 4)
        d = self.obs_dim + self.act_dim
        return TrainState(
            key=key, env=rollout.reset(self.env, key_env, c.num_envs),
            agent=self.agent.init(key_agent, hp.ppo), reward=self.rm.init(key_rm, hp.reward_lr),
            pool=SegmentPool.create(fb.pool_capacity, fb.segment_length, d),
            prefs=self.fb.create_prefs(d),
            labels_used=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32))

    # --- feedback --------------------------------------------------------------------------
    def feedback(self, ts: TrainState, hp: HParams, key: jax.Array, session: jax.Array):
        """One feedback session on the recent-segment pool (``feedback.Feedback.session``)."""
        pool = ts.pool
        segs = Segments(x=pool.x, gt=pool.gt_reward, valid=pool.valid, count=pool.count)
        return self.session(ts, hp, key, session, segs)

    # --- one PPO iteration -----------------------------------------------------------------
    def iteration(self, ts: TrainState, hp: HParams, it: jax.Array):
        c, fb = self.config, self.config.feedback
        key, key_roll, key_seg, key_fb, key_ppo = jax.random.split(ts.key, 5)
        agent = ts.agent
        env_carry, tr = rollout.unroll(self.env, lambda k, o: self.agent.sample(agent, k, o),
                                       ts.env, key_roll, c.rollout_length, c.episode_length)
        ts = ts.replace(key=key, env=env_carry, env_steps=ts.env_steps + self.env_steps_per_iter)
        metrics = {}
        if self.learned:
            x, gt, valid = cut_segments(key_seg, tr, fb.segments_per_iter, fb.segment_length)
            ts = ts.replace(pool=ts.pool.add(x, gt, valid))
            due, session = self.fb.due(it, fb.first_session, fb.session_every, self.num_sessions)
            skip = lambda ts, *_: (ts, Feedback.skipped_metrics())
            ts, fb_metrics = jax.lax.cond(due, self.feedback, skip, ts, hp, key_fb, session)
            metrics.update(fb_metrics)
            reward = self.rm.predict(ts.reward, step_features(tr.obs, tr.action))[0]
        else:
            reward = tr.gt_reward
            metrics.update(Feedback.skipped_metrics())  # same columns as a learned-reward run
        agent, ppo_metrics = self.agent.update(agent, hp.ppo, key_ppo, tr.obs, tr.raw_action, reward,
                                               tr.done, tr.truncated, env_carry.state.obs)
        metrics.update(ppo_metrics)
        metrics["train_gt_reward"] = tr.gt_reward.mean()
        return ts.replace(agent=agent), metrics
