"""PrefPPO: PPO on a learned Bradley–Terry reward, with a synthetic B-Pref teacher in the loop.

``learners.make_train(config, env)`` returns a ``PrefPPO`` whose ``train(key, hparams)`` is the whole run
as one pure, jittable function, so ``jax.jit(jax.vmap(train))(keys, hparams)`` trains many runs
at once. For the host loop (progress, logging) it also exposes the pieces ``init``, ``chunk``
(``eval_every`` PPO iterations, then an evaluation) and ``evaluate``.

One PPO iteration: unroll ``rollout_length`` steps of ``num_envs`` envs → cut
``segments_per_iter`` segments into the recent-segment pool → if a feedback session is due:
sample candidate pairs, select queries, ask the teacher, train the reward ensemble → reward the
rollout with the ensemble mean (or the ground truth, when ``reward_source="ground_truth"``:
same code path) → PPO update → the methods' ``after_update`` hooks (on the segment pool).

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

import math
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax.agents.ppo import PPO, PPOConfig, PPOHParams, PPOState, check_ppo_config, ppo_hparams
from pbrl_jax.config import check_session_schedule, num_iterations, num_sessions, pretrains
from pbrl_jax.config.components import Block, block, register_component, static, traced
from pbrl_jax.feedback import teachers
from pbrl_jax.feedback.buffers import PreferenceBuffer, SegmentPool
from pbrl_jax.feedback.reward_model import RewardModel, RewardModelState, pearson, step_features
from pbrl_jax.feedback.session import Feedback, Segments
from pbrl_jax.feedback.teachers import TeacherParams
from pbrl_jax.learners import exploration, hooks, rollout
from pbrl_jax.learners.base import Program


@struct.dataclass
class PrefPPOHParams:
    """Traced hyperparameters of one PrefPPO run (float32 scalars; a leading axis when vmapped).
    ``extra``: the traced values of the other components that declare ``hparams``, by block."""

    ppo: PPOHParams
    reward_lr: jax.Array
    teacher: TeacherParams
    entropy_scale: jax.Array  # weight of the k-NN bonus during pre-training
    reward_stop_acc: jax.Array | float = 0.97
    extra: dict[str, Any] = struct.field(default_factory=dict)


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
    fit_state: tuple  # the fit hooks' persistent states (FeedbackState.hooks; () without hooks)
    hook_states: tuple  # one per learner hook (``self.hooks``), in order; () without hooks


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


class PrefPPO(Program):
    """The PrefPPO program for one config and env (static); call ``train(key, hparams)``."""

    # NaN in iterations without a session; the reward correlation is NaN if a reward is constant
    sparse_metrics = Program.sparse_metrics + ("train_reward_corr",)

    def __init__(self, config: ml_collections.ConfigDict, env: Any):
        self.config, self.env = config, env
        c, fcfg = config, config.feedback
        self.obs_dim, self.act_dim = env.observation_size, env.action_size
        self.learned = c.reward_source == "learned"
        self.agent = PPO(self.obs_dim, self.act_dim, hidden=tuple(c.ppo.hidden),
                         activation=c.ppo.activation, epochs=c.ppo.epochs,
                         num_minibatches=c.ppo.num_minibatches, max_grad_norm=c.ppo.max_grad_norm,
                         reward_scale=c.ppo.reward_scale)
        self.rm = RewardModel.from_config(self.obs_dim + self.act_dim, c.reward_model, obs_dim=self.obs_dim)
        self.num_iterations = num_iterations(c)
        self.num_chunks = self.num_iterations // c.eval_every
        self.num_sessions = num_sessions(c)
        self.env_steps_per_iter = c.num_envs * c.rollout_length
        self.pretrain_iters = prefppo_pretrain_iters(c)  # P
        self.first_session = first_session(c)
        self.hooks = hooks.learner_hooks(hooks.LearnerContext(
            config=c, learner="ppo", learned=self.learned, rm=self.rm, pretrain_end=self.pretrain_iters))
        self.fb = Feedback(self.rm, fcfg, c.reward_model, config=c, obs_dim=self.obs_dim,
                           warm_started=any(h.reward_arrives_trained for h in self.hooks))
        self.sparse_metrics = (*type(self).sparse_metrics, *(m for h in self.hooks for m in h.sparse_metrics))

    # --- init ------------------------------------------------------------------------------
    def init(self, key: jax.Array, hp: PrefPPOHParams) -> TrainState:
        c, fcfg = self.config, self.config.feedback
        key, key_env, key_agent, key_rm = jax.random.split(key, 4)
        d = self.obs_dim + self.act_dim
        return TrainState(
            key=key, env=rollout.reset(self.env, key_env, c.num_envs, c.episode_length, c.stagger_episodes,
                                       c.fresh_per_episode),
            agent=self.agent.init(key_agent, hp.ppo), reward=self.rm.init(key_rm, hp.reward_lr),
            pool=SegmentPool.create(fcfg.pool_capacity, self.fb.stored_length, d),
            prefs=self.fb.create_prefs(d), fit_state=self.fb.init_hook_states(),
            labels_used=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32),
            pretrain_obs=jnp.zeros((self.pretrain_iters * c.rollout_length, c.num_envs, self.obs_dim)),
            entropy_stats=exploration.RunningMeanStd.create(),
            hook_states=tuple(h.init() for h in self.hooks))

    # --- unsupervised pre-training ---------------------------------------------------------
    def reference_index(self, key: jax.Array, it: jax.Array) -> tuple[jax.Array, jax.Array]:
        """(row ``[S]``, env ``[S]``): ``prefppo.knn_samples`` uniform draws among the pre-training
        states stored up to and including iteration ``it``'s rollout."""
        c = self.config
        key_row, key_env = jax.random.split(key)
        rows = jax.random.randint(key_row, (c.prefppo.knn_samples,), 0, (it + 1) * c.rollout_length)
        return rows, jax.random.randint(key_env, (c.prefppo.knn_samples,), 0, c.num_envs)

    def intrinsic_reward(self, ts: TrainState, hp: PrefPPOHParams, key: jax.Array, it: jax.Array,
                         obs: jax.Array):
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
    def feedback(self, ts: TrainState, hp: PrefPPOHParams, key: jax.Array, session: jax.Array):
        """One feedback session on the recent-segment pool (``feedback.Feedback.session``)."""
        return self.session(ts, hp, key, session, self.segments(ts))

    def segments(self, ts: TrainState) -> Segments:
        """The segments a session's queries come from: the pool, or the part a hook picks
        (``query_segments``)."""
        pool = ts.pool
        picked = hooks.first(self.hooks, "query_segments", pool)
        if picked is None:
            return Segments(x=pool.x, gt=pool.gt_reward, valid=pool.valid, count=pool.count)
        return picked

    # --- one PPO iteration -----------------------------------------------------------------
    def iteration(self, ts: TrainState, hp: PrefPPOHParams, it: jax.Array):
        c, fcfg = self.config, self.config.feedback
        key, key_roll, key_seg, key_fb, key_ppo, key_knn, key_value = jax.random.split(ts.key, 7)
        agent = ts.agent
        env_carry, tr = rollout.unroll(self.env, lambda k, o: self.agent.sample(agent, k, o),
                                       ts.env, key_roll, c.rollout_length, c.episode_length, it=it)
        ts = ts.replace(key=key, env=env_carry, env_steps=ts.env_steps + self.env_steps_per_iter)
        metrics = {}
        if self.learned:
            x, gt, valid = cut_segments(key_seg, tr, fcfg.segments_per_iter, self.fb.stored_length)
            ts = ts.replace(pool=ts.pool.add(x, gt, valid))
            due, session = self.fb.due(it, self.first_session, fcfg.session_every, self.num_sessions)
            skip = lambda ts, *_: (ts, self.fb.skipped_metrics())
            ts, fb_metrics = jax.lax.cond(due, self.feedback, skip, ts, hp, key_fb, session)
            metrics.update(fb_metrics)
        else:
            metrics.update(self.fb.skipped_metrics())  # same columns as a learned-reward run

        def task_reward(ts):
            if self.learned:
                mean, std = self.rm.predict(ts.reward, step_features(tr.obs, tr.action))
                return hooks.shape_reward(self.hooks, hp, mean, std, ts.env_steps), ts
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
        metrics["train_reward_corr"] = pearson(reward, tr.gt_reward)  # … and how it tracks the true one
        return self.after_update_hooks(ts.replace(agent=agent), hp, key, it, metrics), metrics

    def after_update_hooks(self, ts: TrainState, hp: PrefPPOHParams, key: jax.Array, it: jax.Array,
                           metrics: dict) -> TrainState:
        """The hooks' ``after_update`` in turn, on the segment pool (their ``buffer``), each on a
        key split off ``key`` (the state's key; without an acting hook nothing is split); their
        metrics go into ``metrics``."""
        states = list(ts.hook_states)
        for i, h in enumerate(self.hooks):
            if h.acts_after_update:
                key, key_hook = jax.random.split(key)
                states[i], reward, m = h.after_update(states[i], ts.reward, ts.pool, hp, key_hook, it)
                ts = ts.replace(key=key, reward=reward, hook_states=tuple(states))
                metrics.update(m)
        return ts


# --- config: PrefPPO's components (pbrl_jax.config.components) -----------------------------------------
def prefppo_pretrain_iters(c) -> int:
    """PPO iterations of k-NN state-entropy pre-training (0 if the run does not pre-train)."""
    per_iter = c.num_envs * c.rollout_length
    return math.ceil(c.prefppo.pretrain_steps / per_iter) if pretrains(c, c.prefppo) else 0


def first_session(c) -> int:
    """Iteration of the first feedback session: ``feedback.first_session`` iterations after
    pre-training."""
    return prefppo_pretrain_iters(c) + c.feedback.first_session


def _check_ppo(c, v) -> None:
    check_ppo_config(c, v)
    v.rel(("num_envs", "rollout_length", "ppo.num_minibatches"),
          lambda: (c.num_envs * c.rollout_length) % c.ppo.num_minibatches,
          lambda: f"num_envs × rollout_length ({c.num_envs * c.rollout_length}) must be divisible by "
                  f"ppo.num_minibatches ({c.ppo.num_minibatches})")


def _check_prefppo(c, v) -> None:
    v.positive("prefppo.knn_k", "prefppo.knn_samples")
    v.non_negative("prefppo.pretrain_steps", "prefppo.entropy_scale")
    v.rel(("prefppo.knn_k", "prefppo.knn_samples"), lambda: c.prefppo.knn_k >= c.prefppo.knn_samples,
          lambda: f"prefppo.knn_k ({c.prefppo.knn_k}) must be smaller than prefppo.knn_samples "
                  f"({c.prefppo.knn_samples})")
    v.rel(("prefppo.pretrain_steps", "prefppo.ground_truth_pretrain", "reward_source", "num_envs",
           "rollout_length", "total_env_steps", "eval_every"),
          lambda: prefppo_pretrain_iters(c) >= num_iterations(c),
          lambda: f"prefppo.pretrain_steps ({c.prefppo.pretrain_steps}) takes {prefppo_pretrain_iters(c)} "
                  f"iterations, not fewer than the run's {num_iterations(c)} (total_env_steps = "
                  f"{c.total_env_steps})")


def _check_feedback(c, v) -> None:
    fcfg = c.feedback
    fbf = lambda *names: tuple(f"feedback.{n}" for n in names)
    v.positive(*fbf("segments_per_iter", "pool_capacity"))
    v.non_negative("feedback.first_session")
    v.rel(fbf("segment_length") + ("rollout_length",), lambda: fcfg.segment_length > c.rollout_length,
          lambda: f"feedback.segment_length ({fcfg.segment_length}) is longer than rollout_length "
                  f"({c.rollout_length}): segments are cut from one rollout")
    need = 2 * fcfg.queries_per_session if "feedback.queries_per_session" not in v.bad else 2
    v.rel(fbf("pool_capacity", "queries_per_session"), lambda: fcfg.pool_capacity < max(2, need),
          lambda: f"feedback.pool_capacity ({fcfg.pool_capacity}) holds fewer segments than one "
                  f"session's queries need (2 × feedback.queries_per_session = {need})")
    v.rel(fbf("pool_capacity", "segments_per_iter"), lambda: fcfg.segments_per_iter > fcfg.pool_capacity,
          lambda: f"feedback.segments_per_iter ({fcfg.segments_per_iter}) is larger than "
                  f"feedback.pool_capacity ({fcfg.pool_capacity}): one iteration would overwrite itself")
    schedule = ("num_envs", "rollout_length", "total_env_steps", "eval_every", "feedback.first_session",
                "prefppo.pretrain_steps", "prefppo.ground_truth_pretrain")
    check_session_schedule(c, v, schedule, lambda: first_session(c))


def prefppo_hparams(c) -> PrefPPOHParams:
    """The traced hyperparameters of a PrefPPO config (float32 scalars)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return PrefPPOHParams(ppo=ppo_hparams(c.ppo), reward_lr=f32(c.reward_model.learning_rate),
                   teacher=teachers.as_arrays(teachers.TeacherParams(**c.teacher.to_dict())),
                   entropy_scale=f32(c.prefppo.entropy_scale),
                   reward_stop_acc=f32(c.reward_model.stop_accuracy))


@block("", learners=("ppo",), order=10, hparams=prefppo_hparams)
class PrefPPORunConfig(Block):
    """The run's sizes, CPU-sized: 2 seeds × 64 envs, 600k env steps and 400 labels per seed."""

    num_seeds: int = static(2)  # runs trained at once by jax.vmap
    num_envs: int = static(64)  # parallel envs per run
    episode_length: int = static(100)  # fixed time limit (env steps)
    # each env's episode clock starts at a uniform t ∈ [0, episode_length)
    stagger_episodes: bool = static(True)
    # draw the reset states ended episodes restart from once per episode_length steps (kept in the
    # carry) instead of every unroll: for costly resets with a short rollout_length; exact while
    # episodes end only at the time limit (learners/rollout.py)
    fresh_per_episode: bool = static(False)
    rollout_length: int = static(50)  # env steps per env per PPO iteration
    total_env_steps: int = static(600_000)  # per run; rounded up to whole evaluation chunks
    eval_every: int = static(20)  # PPO iterations between evaluations (one host sync per chunk)
    num_eval_envs: int = static(32)  # episodes per evaluation


register_component(PPOConfig.component("ppo", learners=("ppo",), order=20, check=_check_ppo, hparams=None))


# hparams=None: entropy_scale is a field of PrefPPOHParams (prefppo_hparams)
@block("prefppo", learners=("ppo",), order=30, check=_check_prefppo, hparams=None)
class PrefPPOConfig(Block):
    """The ``prefppo`` block. B-Pref's PrefPPO: unsupervised state-entropy PPO before the first
    query (learned reward only unless ground_truth_pretrain), then the first session and a
    value-head reset."""

    pretrain_steps: int = static(32_000)  # env steps per run on the k-NN bonus (B-Pref: 32k; 0: off)
    knn_k: int = static(5)  # the bonus is the distance to the k-th nearest pre-training state
    knn_samples: int = static(1024)  # pre-training states the neighbours are searched among, per iteration
    entropy_scale: float = traced(1.0)  # weight of the normalised bonus
    reset_value: bool = static(True)  # re-initialise the value head when pre-training ends (B-Pref)
    # pre-train reward_source=ground_truth runs too (off: plain PPO)
    ground_truth_pretrain: bool = static(False)


@block("feedback", learners=("ppo",), order=51, check=_check_feedback)
class PrefPPOFeedbackConfig(Block):
    """Where PrefPPO's queries come from: a pool of segments cut from recent rollouts (added to
    the shared ``feedback`` block)."""

    first_session: int = static(0)  # iterations after pre-training before the first session
    session_every: int = static(15)  # iterations between sessions (spread over the run)
    segments_per_iter: int = static(64)  # segments cut from each rollout into the pool
    pool_capacity: int = static(1024)  # recent segments kept for querying
