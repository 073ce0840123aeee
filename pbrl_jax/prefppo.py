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

B-Pref's unsupervised pre-training (``prefppo.pretrain_steps`` env steps, rounded up to P whole
iterations; learned-reward runs only unless ``prefppo.ground_truth_pretrain``): in iterations
< P the rollout is rewarded by the k-NN state-entropy bonus of each step's observation (the
state the action was taken in) against the pre-training states seen so far, over a running std
— segments still go into the pool. At iteration P the first session runs on those segments, the
value head is re-initialised (``prefppo.reset_value``) and PPO continues on the learned reward.

Feedback sessions happen at iterations ``P + first_session + k·session_every``, k <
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

from pbrl_jax import exploration, rollout
from pbrl_jax.agents.ppo import PPO, PPOState
from pbrl_jax.buffers import PreferenceBuffer, SegmentPool
from pbrl_jax.config import HParams, first_session, num_iterations, num_sessions, prefppo_pretrain_iters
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
    pretrain_obs: jax.Array  # [P·T, N, o] observations of the P pre-training rollouts (0 rows: none)
    entropy_stats: exploration.RunningMeanStd  # of the raw k-NN bonus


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
        self.pretrain_iters = prefppo_pretrain_iters(c)  # P
        self.first_session = first_session(c)

    # --- init ------------------------------------------------------------------------------
    def init(self, key: jax.Array, hp: HParams) -> TrainState:
        c, fb = self.config, self.config.feedback
        key, key_env, key_agent, key_rm = jax.random.split(key, 4)
        d = self.obs_dim + self.act_dim
        return TrainState(
            key=key, env=rollout.reset(self.env, key_env, c.num_envs, c.episode_length, c.stagger_episodes),
            agent=self.agent.init(key_agent, hp.ppo), reward=self.rm.init(key_rm, hp.reward_lr),
            pool=SegmentPool.create(fb.pool_capacity, fb.segment_length, d),
            prefs=self.fb.create_prefs(d),
            labels_used=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
            pretrain_obs=jnp.zeros((self.pretrain_iters * c.rollout_length, c.num_envs, self.obs_dim)),
            entropy_stats=exploration.RunningMeanStd.create())

    # --- unsupervised pre-training ---------------------------------------------------------
    def reference_index(self, key: jax.Array, it: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(row ``[S]``, env ``[S]``): ``prefppo.knn_samples`` uniform draws among the pre-training
        states stored up to and including iteration ``it``'s rollout."""
        c = self.config
        key_row, key_env = jax.random.split(key)
        rows = jax.random.randint(key_row, (c.prefppo.knn_samples,), 0, (it + 1) * c.rollout_length)
        return rows, jax.random.randint(key_env, (c.prefppo.knn_samples,), 0, c.num_envs)

    def intrinsic_reward(self, ts: TrainState, hp: HParams, key: jax.Array, it: jax.Array, obs: jax.Array):
        """B-Pref's pre-training reward for rollout ``it``'s observations ``obs [T, N, o]``.

        Stores ``obs`` at rows ``it·T …``, then reward[t, n] = entropy_scale × (distance from
        obs[t, n] to its ``knn_k``-th nearest of ``reference_index`` states) / std, the running std
        of the bonus after this rollout's values. Returns (reward ``[T, N]``, state).
        """
        c = self.config
        t_len, n, o = obs.shape
        stored = jax.lax.dynamic_update_slice(ts.pretrain_obs, obs.astype(ts.pretrain_obs.dtype),
                                              (it * t_len, 0, 0))
        rows, envs = self.reference_index(key, it)
        bonus = exploration.knn_distance(obs.reshape(-1, o), stored[rows, envs], c.prefppo.knn_k)
        stats = ts.entropy_stats.update(bonus)
        reward = hp.entropy_scale * bonus.reshape(t_len, n) / jnp.maximum(stats.std, 1e-8)
        return reward, ts.replace(pretrain_obs=stored, entropy_stats=stats)

    # --- feedback --------------------------------------------------------------------------
    def feedback(self, ts: TrainState, hp: HParams, key: jax.Array, session: jax.Array):
        """One feedback session on the recent-segment pool (``feedback.Feedback.session``)."""
        pool = ts.pool
        segs = Segments(x=pool.x, gt=pool.gt_reward, valid=pool.valid, count=pool.count)
        return self.session(ts, hp, key, session, segs)

    # --- one PPO iteration -----------------------------------------------------------------
    def iteration(self, ts: TrainState, hp: HParams, it: jax.Array):
        c, fb = self.config, self.config.feedback
        key, key_roll, key_seg, key_fb, key_ppo, key_knn, key_value = jax.random.split(ts.key, 7)
        agent = ts.agent
        env_carry, tr = rollout.unroll(self.env, lambda k, o: self.agent.sample(agent, k, o),
                                       ts.env, key_roll, c.rollout_length, c.episode_length)
        ts = ts.replace(key=key, env=env_carry, env_steps=ts.env_steps + self.env_steps_per_iter)
        metrics = {}
        if self.learned:
            x, gt, valid = cut_segments(key_seg, tr, fb.segments_per_iter, fb.segment_length)
            ts = ts.replace(pool=ts.pool.add(x, gt, valid))
            due, session = self.fb.due(it, self.first_session, fb.session_every, self.num_sessions)
            skip = lambda ts, *_: (ts, Feedback.skipped_metrics())
            ts, fb_metrics = jax.lax.cond(due, self.feedback, skip, ts, hp, key_fb, session)
            metrics.update(fb_metrics)
        else:
            metrics.update(Feedback.skipped_metrics())  # same columns as a learned-reward run

        def task_reward(ts):
            if self.learned:
                return self.rm.predict(ts.reward, step_features(tr.obs, tr.action))[0], ts
            return tr.gt_reward, ts

        if self.pretrain_iters:
            pretrain = lambda ts: self.intrinsic_reward(ts, hp, key_knn, it, tr.obs)
            reward, ts = jax.lax.cond(it < self.pretrain_iters, pretrain, task_reward, ts)
            if c.prefppo.reset_value:
                reset = lambda a: self.agent.reset_value_head(a, key_value)
                agent = jax.lax.cond(it == self.pretrain_iters, reset, lambda a: a, agent)
        else:
            reward, ts = task_reward(ts)
        agent, ppo_metrics = self.agent.update(agent, hp.ppo, key_ppo, tr.obs, tr.raw_action, reward,
                                               tr.done, tr.truncated, tr.next_obs)
        metrics.update(ppo_metrics)
        metrics["train_gt_reward"] = tr.gt_reward.mean()
        metrics["train_reward"] = reward.mean()  # what PPO was trained on: bonus, learned or true
        return ts.replace(agent=agent), metrics
