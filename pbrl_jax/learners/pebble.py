"""PEBBLE: SAC on a learned Bradley–Terry reward, with unsupervised pre-training (Lee et al. 2021).

``learners.make_train(config)`` with ``config.learner = "sac"`` returns a ``PEBBLE`` with the same
interface as PrefPPO's: ``train(key, hparams)`` is the whole run as one pure, jittable,
vmappable function; ``init`` / ``chunk`` / ``evaluate`` serve the host loop.

One iteration: unroll ``rollout_length`` steps of ``num_envs`` envs (uniform random actions
during the first ``random_steps``) into the replay buffer → a feedback session if one is due
(segments drawn from the newest ``query_window`` buffer rows) → at the end of pre-training, a
critic reset and ``pebble.reset_update`` extra SAC updates → ``round(utd × rollout_length)`` SAC
updates (none during the random phase) → the methods' ``after_update`` hooks.

Methods change the learner only through its learner hooks (``pbrl_jax.learners.hooks``): the
reward SAC trains on (``shape_reward``), the replay rows queries come from (``query_rows``), the
indices of a SAC batch (``sample_index``) and a step after the updates (``after_update``, with a
state of its own in ``TrainState.hook_states``, reading the train state where it asks to:
``reads_learner``).

The ground-truth baseline (``reward_source = "ground_truth"``) is plain SAC by default — random
steps, then SAC on the true reward, with no entropy pre-training, critic reset or extra updates
(B-Pref's SAC upper bound); ``pebble.ground_truth_pretrain = True`` gives it PEBBLE's phases.

Rewards of SAC batches are computed when the batch is sampled, from the *current* reward:
the k-NN state-entropy bonus during pre-training, then the reward ensemble's mean (or the
ground truth with ``reward_source = "ground_truth"``: the GT-SAC baseline on the same code
path). The buffer stores no learned reward, so nothing is stale after a reward update — this
replaces PEBBLE's relabelling pass.

Phase switches and sessions depend only on the iteration number, which is never batched, so
under ``vmap`` they stay real ``lax.cond``s.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from pbrl_jax.agents.sac import SAC, Batch, SACConfig, SACHParams, SACState, check_sac_config, sac_hparams
from pbrl_jax.config import check_session_schedule, num_iterations, num_sessions, pretrains
from pbrl_jax.config.components import Block, block, register_component, static, traced
from pbrl_jax.feedback import teachers
from pbrl_jax.feedback.buffers import PreferenceBuffer, ReplayBuffer
from pbrl_jax.feedback.reward_model import RewardModel, RewardModelState, pearson, step_features
from pbrl_jax.feedback.session import Feedback, Segments
from pbrl_jax.feedback.teachers import TeacherParams
from pbrl_jax.learners import exploration, hooks, rollout
from pbrl_jax.learners.base import Program


@struct.dataclass
class PEBBLEHParams:
    """Traced hyperparameters of one PEBBLE run (``extra`` as in ``PrefPPOHParams``)."""

    sac: SACHParams
    entropy_scale: jax.Array
    reward_lr: jax.Array
    teacher: TeacherParams
    reward_stop_acc: jax.Array | float = 0.97
    extra: dict[str, Any] = struct.field(default_factory=dict)


@struct.dataclass
class TrainState:
    key: jax.Array
    env: rollout.EnvCarry
    agent: SACState
    reward: RewardModelState
    buffer: ReplayBuffer
    prefs: PreferenceBuffer
    entropy_stats: exploration.RunningMeanStd  # of the raw k-NN bonus
    labels_used: jax.Array  # int32
    env_steps: jax.Array  # int32
    fit_state: tuple  # the fit hooks' persistent states (FeedbackState.hooks; () without hooks)
    hook_states: tuple  # one per learner hook (``self.hooks``), in order; () without hooks


class PEBBLE(Program):
    """The PEBBLE program for one config and env (static); call ``train(key, hparams)``."""

    # NaN in iterations without a session, and in the random phase (no updates)
    sparse_metrics = ("reward_loss", "reward_acc", "reward_epochs", "critic_loss", "q_mean", "actor_loss",
                      "entropy", "alpha", "batch_reward", "batch_reward_corr")

    def __init__(self, config: ml_collections.ConfigDict, env: Any):
        self.config, self.env = config, env
        c, fcfg = config, config.feedback
        self.obs_dim, self.act_dim = env.observation_size, env.action_size
        self.learned = c.reward_source == "learned"
        self.agent = SAC(self.obs_dim, self.act_dim, hidden=tuple(c.sac.hidden), activation=c.sac.activation,
                         log_std_min=c.sac.log_std_min, log_std_max=c.sac.log_std_max,
                         target_update_every=c.sac.target_update_every, compute_dtype=c.sac.compute_dtype)
        self.rm = RewardModel.from_config(self.obs_dim + self.act_dim, c.reward_model, obs_dim=self.obs_dim)
        self.random_iters, self.pretrain_end = pebble_phases(c)  # equal without pre-training
        self.pretraining = self.pretrain_end > self.random_iters
        self.num_iterations = num_iterations(c)
        self.num_chunks = self.num_iterations // c.eval_every
        self.num_sessions = num_sessions(c)
        self.env_steps_per_iter = c.num_envs * c.rollout_length
        self.updates_per_iter = updates_per_iter(c)
        self.hooks = hooks.learner_hooks(hooks.LearnerContext(
            config=c, learner="sac", learned=self.learned, rm=self.rm, pretrain_start=self.random_iters,
            pretrain_end=self.pretrain_end, updates_per_iter=self.updates_per_iter, agent=self.agent))
        self.fb = Feedback(self.rm, fcfg, c.reward_model, config=c,
                           warm_started=any(h.reward_arrives_trained for h in self.hooks),
                           obs_dim=self.obs_dim)
        self.sparse_metrics = (*type(self).sparse_metrics, *(m for h in self.hooks for m in h.sparse_metrics))
        # iteration of the critic reset (and its extra updates), or None
        self.reset_at = self.pretrain_end if c.pebble.reset_critic and self.pretraining else None
        self.buffer_rows = c.sac.buffer_capacity // c.num_envs

    # --- init ------------------------------------------------------------------------------
    def init(self, key: jax.Array, hp: PEBBLEHParams) -> TrainState:
        c = self.config
        key, key_env, key_agent, key_rm = jax.random.split(key, 4)
        return TrainState(
            key=key, env=rollout.reset(self.env, key_env, c.num_envs, c.episode_length, c.stagger_episodes,
                                       c.fresh_per_episode),
            agent=self.agent.init(key_agent, hp.sac), reward=self.rm.init(key_rm, hp.reward_lr),
            buffer=ReplayBuffer.create(self.buffer_rows, c.num_envs, self.obs_dim, self.act_dim),
            prefs=self.fb.create_prefs(self.obs_dim + self.act_dim), fit_state=self.fb.init_hook_states(),
            entropy_stats=exploration.RunningMeanStd.create(),
            hook_states=tuple(h.init() for h in self.hooks),
            labels_used=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.int32))

    # --- rewards at sample time -------------------------------------------------------------
    def sample_batch(self, ts: TrainState, hp: PEBBLEHParams, key: jax.Array, it: jax.Array,
                     entropy_stats: exploration.RunningMeanStd):
        """A SAC batch rewarded by the current reward of this iteration's phase.

        Returns (``Batch``, updated entropy stats, the batch's stored true reward ``[B]`` for the
        metrics). Pre-training (``it`` before the end of
        pre-training): entropy_scale × k-NN distance of next_obs / running std; afterwards the
        ensemble mean on (obs, action), or the stored ground truth for the GT baseline.
        """
        c, buf = self.config, ts.buffer
        key_idx, key_ref = jax.random.split(key)
        index = hooks.first(self.hooks, "sample_index", buf, key_idx, c.sac.batch_size,
                            ts.labels_used < c.feedback.budget)
        row, env = buf.sample_index(key_idx, c.sac.batch_size) if index is None else index
        obs, action, next_obs = buf.obs[row, env], buf.action[row, env], buf.next_obs[row, env]

        def intrinsic(stats):
            ref_row, ref_env = buf.sample_index(key_ref, c.pebble.knn_samples)
            bonus = exploration.knn_distance(next_obs, buf.next_obs[ref_row, ref_env], c.pebble.knn_k)
            stats = stats.update(bonus)
            return hp.entropy_scale * bonus / jnp.maximum(stats.std, 1e-8), stats

        def extrinsic(stats):
            if self.learned:
                mean, std = self.rm.predict(ts.reward, step_features(obs, action))
                return hooks.shape_reward(self.hooks, hp, mean, std, ts.env_steps), stats
            return buf.gt_reward[row, env], stats

        if self.pretraining:
            reward, entropy_stats = jax.lax.cond(it < self.pretrain_end, intrinsic, extrinsic, entropy_stats)
        else:  # plain SAC (the GT baseline): the k-NN bonus is never computed
            reward, entropy_stats = extrinsic(entropy_stats)
        discount = 1.0 - buf.terminated[row, env].astype(jnp.float32)
        batch = Batch(obs=obs, action=action, reward=reward, next_obs=next_obs, discount=discount)
        return batch, entropy_stats, buf.gt_reward[row, env]

    @staticmethod
    def _batch_metrics(batch: Batch, gt: jax.Array) -> dict[str, jax.Array]:
        """A SAC batch's mean reward and its correlation with the batch's true reward (a metric
        only: the true reward reaches SAC only in the ground-truth baseline)."""
        return {"batch_reward": batch.reward.mean(), "batch_reward_corr": pearson(batch.reward, gt)}

    def num_updates(self, it: jax.Array) -> jax.Array:
        """SAC updates in iteration ``it`` (after the random phase): ``updates_per_iter``, plus
        ``pebble.reset_update`` in the iteration of the critic reset (PEBBLE's
        ``update_after_reset``)."""
        n = self.updates_per_iter
        if self.reset_at is None:
            return n  # a Python int: the loop below is a fixed-length scan
        return n + jnp.where(it == self.reset_at, self.config.pebble.reset_update, 0).astype(jnp.int32)

    def sac_updates(self, ts: TrainState, hp: PEBBLEHParams, key: jax.Array, it: jax.Array):
        """``num_updates(it)`` SAC updates (a loop whose trip count depends only on the unbatched
        ``it``); returns the state and the mean metrics over the updates."""

        def step(i, carry):
            agent, stats, total = carry
            key_batch, key_update = jax.random.split(jax.random.fold_in(key, i))
            batch, stats, gt = self.sample_batch(ts, hp, key_batch, it, stats)  # reads buffer, reward
            agent, m = self.agent.update(agent, hp.sac, batch, key_update)
            m = {**m, **self._batch_metrics(batch, gt)}
            return agent, stats, jax.tree.map(jnp.add, total, m)

        n = self.num_updates(it)
        zeros = self._zero_metrics(ts, hp, key, it)
        agent, stats, total = jax.lax.fori_loop(0, n, step, (ts.agent, ts.entropy_stats, zeros))
        return ts.replace(agent=agent, entropy_stats=stats), jax.tree.map(lambda v: v / n, total)

    def _zero_metrics(self, ts: TrainState, hp: PEBBLEHParams, key: jax.Array, it: jax.Array):
        """Zeros shaped like one update's metrics (the loop's running sums start here)."""

        def one(agent, stats):
            batch, _, gt = self.sample_batch(ts, hp, key, it, stats)
            return {**self.agent.update(agent, hp.sac, batch, key)[1], **self._batch_metrics(batch, gt)}

        shapes = jax.eval_shape(one, ts.agent, ts.entropy_stats)
        return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    # --- feedback --------------------------------------------------------------------------
    def recent_segments(self, ts: TrainState, key: jax.Array) -> Segments:
        """Two segments per candidate pair (or more, ``Feedback.num_segments``), from the newest
        ``query_window`` buffer rows."""
        fcfg = self.config.feedback
        num = self.fb.num_segments
        window = fcfg.query_window
        for h in self.hooks:
            window = h.query_rows(window)
        x, gt, valid = ts.buffer.segments(key, num, self.fb.stored_length, window)
        return Segments(x=x, gt=gt, valid=valid, count=jnp.int32(num))

    def feedback(self, ts: TrainState, hp: PEBBLEHParams, key: jax.Array, session: jax.Array):
        key_seg, key_session = jax.random.split(key)
        segs = self.recent_segments(ts, key_seg)
        return self.session(ts, hp, key_session, session, segs)

    def after_update_hooks(self, ts: TrainState, hp: PEBBLEHParams, key: jax.Array, it: jax.Array,
                           metrics: dict) -> TrainState:
        """The hooks' ``after_update`` in turn, each on a key split off ``key`` (the iteration's
        key, already in ``ts``: the state leaves with the key after the last split); their
        metrics go into ``metrics``."""
        states = list(ts.hook_states)
        for i, h in enumerate(self.hooks):
            if h.acts_after_update:
                key, key_hook = jax.random.split(key)
                states[i], reward, m = h.call_after_update(states[i], ts.reward, ts.buffer, hp, key_hook,
                                                           it, ts)
                ts = ts.replace(key=key, reward=reward, hook_states=tuple(states))
                metrics.update(m)
        return ts

    # --- one iteration ---------------------------------------------------------------------
    def iteration(self, ts: TrainState, hp: PEBBLEHParams, it: jax.Array):
        c, fcfg = self.config, self.config.feedback
        key, key_roll, key_fb, key_reset, key_upd = jax.random.split(ts.key, 5)
        agent, a = ts.agent, self.act_dim
        exploring = it < self.random_iters

        def policy(k, obs):
            uniform = jax.random.uniform(k, obs.shape[:-1] + (a,), minval=-1.0, maxval=1.0)
            return jnp.where(exploring, uniform, self.agent.sample(agent, k, obs))

        env_carry, tr = rollout.unroll(self.env, policy, ts.env, key_roll, c.rollout_length, c.episode_length,
                                       it=it)
        terminated = tr.done & ~tr.truncated
        buffer = ts.buffer.add(tr.obs, tr.action, tr.next_obs, tr.gt_reward, tr.done, terminated)
        ts = ts.replace(key=key, env=env_carry, buffer=buffer,
                        env_steps=ts.env_steps + self.env_steps_per_iter)
        metrics = {}
        if self.learned:
            due, session = self.fb.due(it, self.pretrain_end, fcfg.session_every, self.num_sessions)
            skip = lambda ts, *_: (ts, self.fb.skipped_metrics())
            ts, fb_metrics = jax.lax.cond(due, self.feedback, skip, ts, hp, key_fb, session)
            metrics.update(fb_metrics)
        else:
            metrics.update(self.fb.skipped_metrics())  # same columns as a learned-reward run
        if self.reset_at is not None:
            reset = lambda ts: ts.replace(agent=self.agent.reset_critic(ts.agent, key_reset, hp.sac))
            ts = jax.lax.cond(it == self.reset_at, reset, lambda ts: ts, ts)

        def no_updates(ts, *_):
            shapes = jax.eval_shape(lambda: self.sac_updates(ts, hp, key_upd, it)[1])
            return ts, jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes)

        ts, sac_metrics = jax.lax.cond(exploring, no_updates, self.sac_updates, ts, hp, key_upd, it)
        metrics.update(sac_metrics)
        ts = self.after_update_hooks(ts, hp, key, it, metrics)
        metrics["train_gt_reward"] = tr.gt_reward.mean()
        return ts, metrics


# --- config: PEBBLE's components (pbrl_jax.config.components) ------------------------------------------
def pebble_phases(c) -> tuple[int, int]:
    """(first iteration with SAC updates, first iteration after pre-training = first session).
    Without pre-training (``pretrains`` False) the two are equal."""
    per_iter = c.num_envs * c.rollout_length
    random_iters = math.ceil(c.pebble.random_steps / per_iter)
    pretrain = math.ceil(c.pebble.pretrain_steps / per_iter) if pretrains(c, c.pebble) else 0
    return random_iters, random_iters + pretrain


def updates_per_iter(c) -> int:
    """SAC gradient updates per iteration: round(utd × rollout_length)."""
    return round(c.sac.utd * c.rollout_length)


def check_sac_run(c, v) -> None:
    """The ``sac`` block's rules and its relations to the run sizes (every SAC learner's)."""
    check_sac_config(c, v)
    rows = lambda: c.sac.buffer_capacity // c.num_envs
    v.rel(("sac.buffer_capacity", "num_envs", "rollout_length"), lambda: rows() < c.rollout_length,
          lambda: f"sac.buffer_capacity ({c.sac.buffer_capacity}) holds {rows()} steps per env, fewer "
                  f"than one iteration's rollout_length ({c.rollout_length})")
    v.rel(("sac.utd", "rollout_length"), lambda: updates_per_iter(c) < 1,
          lambda: f"sac.utd ({c.sac.utd}) × rollout_length ({c.rollout_length}) rounds to 0 gradient "
                  "updates per iteration")


def _check_pebble(c, v) -> None:
    p = c.pebble
    v.positive("pebble.knn_k", "pebble.knn_samples")
    v.non_negative("pebble.random_steps", "pebble.pretrain_steps", "pebble.entropy_scale",
                   "pebble.reset_update")
    v.rel(("pebble.knn_k", "pebble.knn_samples"), lambda: p.knn_k >= p.knn_samples,
          lambda: f"pebble.knn_k ({p.knn_k}) must be smaller than pebble.knn_samples ({p.knn_samples})")
    v.rel(("pebble.random_steps", "pebble.pretrain_steps", "total_env_steps"),
          lambda: p.random_steps + p.pretrain_steps >= c.total_env_steps,
          lambda: f"pebble.random_steps + pebble.pretrain_steps ({p.random_steps + p.pretrain_steps}) "
                  f"is not shorter than the run (total_env_steps = {c.total_env_steps})")


def _check_feedback(c, v) -> None:
    fcfg = c.feedback
    fbf = lambda *names: tuple(f"feedback.{n}" for n in names)
    v.positive("feedback.query_window")
    rows = lambda: c.sac.buffer_capacity // c.num_envs
    v.rel(("sac.buffer_capacity", "num_envs") + fbf("query_window"), lambda: rows() < fcfg.query_window,
          lambda: f"sac.buffer_capacity ({c.sac.buffer_capacity}) holds {rows()} steps per env, fewer "
                  f"than feedback.query_window ({fcfg.query_window})")
    v.rel(fbf("query_window", "segment_length"), lambda: fcfg.query_window < fcfg.segment_length,
          lambda: f"feedback.query_window ({fcfg.query_window}) is shorter than one segment "
                  f"(feedback.segment_length = {fcfg.segment_length})")
    starts = lambda: (fcfg.query_window - fcfg.segment_length + 1) * c.num_envs
    v.rel(fbf("query_window", "segment_length", "queries_per_session") + ("num_envs",),
          lambda: fcfg.query_window >= fcfg.segment_length and starts() < 2 * fcfg.queries_per_session,
          lambda: f"the query window holds {starts()} distinct segments ((feedback.query_window − "
                  "feedback.segment_length + 1) × num_envs), fewer than one session's queries need "
                  f"(2 × feedback.queries_per_session = {2 * fcfg.queries_per_session})")
    schedule = ("num_envs", "rollout_length", "total_env_steps", "eval_every", "pebble.random_steps",
                "pebble.pretrain_steps")
    check_session_schedule(c, v, schedule, lambda: pebble_phases(c)[1])


def pebble_hparams(c) -> PEBBLEHParams:
    """The traced hyperparameters of a PEBBLE config (float32 scalars)."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return PEBBLEHParams(sac=sac_hparams(c.sac), entropy_scale=f32(c.pebble.entropy_scale),
                         reward_lr=f32(c.reward_model.learning_rate),
                         teacher=teachers.as_arrays(teachers.TeacherParams(**c.teacher.to_dict())),
                         reward_stop_acc=f32(c.reward_model.stop_accuracy))


@block("", learners=("sac",), order=10, hparams=pebble_hparams)
class PEBBLERunConfig(Block):
    """PEBBLE's run sizes, CPU-sized: 2 seeds × 16 envs, 100k env steps per seed.

    One iteration = ``rollout_length`` env steps of ``num_envs`` envs into the replay buffer, then
    round(``sac.utd`` × ``rollout_length``) SAC updates. Phases by env steps: ``random_steps`` of
    uniform actions without updates, ``pretrain_steps`` on the entropy bonus, then the first
    feedback session (and a critic reset) and training on the learned reward.
    """

    num_seeds: int = static(2)
    num_envs: int = static(16)
    episode_length: int = static(100)
    # each env's episode clock starts at a uniform t ∈ [0, episode_length)
    stagger_episodes: bool = static(True)
    # draw the reset states ended episodes restart from once per episode_length steps (kept in the
    # carry) instead of every unroll: for costly resets with a short rollout_length; exact while
    # episodes end only at the time limit (learners/rollout.py)
    fresh_per_episode: bool = static(False)
    rollout_length: int = static(10)  # env steps per env per iteration
    total_env_steps: int = static(100_000)  # per run; rounded up to whole evaluation chunks
    eval_every: int = static(25)  # iterations between evaluations
    num_eval_envs: int = static(32)


run_fields = PEBBLERunConfig.defaults  # learner -> PEBBLE's run sizes (the intervention learners' too)

register_component(SACConfig.component("sac", learners=("sac",), order=20, check=check_sac_run, hparams=None))


# hparams=None: entropy_scale is a field of PEBBLEHParams (pebble_hparams)
@block("pebble", learners=("sac",), order=30, check=_check_pebble, hparams=None)
class PEBBLEConfig(Block):
    """The ``pebble`` block: the random and unsupervised pre-training phases, and the critic reset."""

    random_steps: int = static(1_000)  # env steps per run of uniform actions, no updates
    pretrain_steps: int = static(9_000)  # env steps per run on the k-NN entropy bonus (0: off)
    knn_k: int = static(5)
    knn_samples: int = static(1024)  # buffered states the neighbours are searched among, per batch
    entropy_scale: float = traced(1.0)  # weight of the normalised bonus
    reset_critic: bool = static(True)  # re-initialise the critics when pre-training ends
    reset_update: int = static(100)  # extra SAC updates right after the critic reset (PEBBLE: 100)
    ground_truth_pretrain: bool = static(False)  # GT-SAC also pre-trains and resets (off: plain SAC)


@block("feedback", learners=("sac",), order=51, check=_check_feedback)
class PEBBLEFeedbackConfig(Block):
    """Where PEBBLE's queries come from: the newest rows of its replay buffer (added to the shared
    ``feedback`` block)."""

    session_every: int = static(25)  # iterations between sessions; the first ends pre-training
    query_window: int = static(500)  # newest buffer rows (env steps per env) queries come from
