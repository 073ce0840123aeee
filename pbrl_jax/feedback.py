"""One feedback session, shared by every learner: candidate pairs from a set of recent
segments → query selection → synthetic teacher → preference buffer → reward-ensemble fit.

The learner decides where segments come from (PrefPPO: its pool of segments cut from recent
rollouts; PEBBLE: segments drawn from the newest rows of its replay buffer) and when a session
is due; everything after that is here, so label accounting is the same for both.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from pbrl_jax import queries, teachers
from pbrl_jax.buffers import PreferenceBuffer
from pbrl_jax.networks import with_learning_rate
from pbrl_jax.reward_model import RewardModel, RewardModelState


class Segments(NamedTuple):
    """A set of S segments to draw query pairs from: x ``[S, H, d]`` (obs ⊕ action), gt
    ``[S, H]`` ground-truth rewards (teacher only), valid ``[S]``, count: slots in use (scalar)."""

    x: jax.Array
    gt: jax.Array
    valid: jax.Array
    count: jax.Array


class FeedbackState(NamedTuple):
    reward: RewardModelState
    prefs: PreferenceBuffer
    labels_used: jax.Array  # int32: queries asked so far (skipped ones included)


class Feedback:
    """Static parts of a session (sizes, query method, budget) for one reward model."""

    def __init__(self, rm: RewardModel, feedback_config, updates_per_session: int):
        self.rm, self.fb = rm, feedback_config
        self.updates_per_session = updates_per_session
        self.num_candidates = feedback_config.candidates_factor * feedback_config.queries_per_session

    def create_prefs(self, dim: int) -> PreferenceBuffer:
        fb = self.fb
        return PreferenceBuffer.create(fb.budget + fb.queries_per_session, fb.segment_length, dim)

    def session(self, st: FeedbackState, segs: Segments, teacher: teachers.TeacherParams,
                reward_lr: jax.Array, key: jax.Array, session: jax.Array):
        """Query, label, store, refit. ``session``: index of this session (0 = first: uniform
        queries, as the ensemble is untrained). Returns the new state and metrics."""
        fb = self.fb
        q = fb.queries_per_session
        key_cand, key_sel, key_teach, key_fit = jax.random.split(key, 4)
        cand = queries.sample_candidates(key_cand, segs.count, self.num_candidates)  # [M, 2]
        cand_valid = segs.valid[cand].all(-1)
        pairs = segs.x[cand]  # [M, 2, H, d]
        logits = self.rm.pair_logits(st.reward, pairs)
        idx, q_valid = queries.select(fb.query_method, key_sel, logits, cand_valid, q,
                                      uniform_now=session == 0)
        q_pairs, q_gt = pairs[idx], segs.gt[cand[idx]]  # [Q, 2, H, d], [Q, 2, H]
        # Teacher thresholds scale with the mean return of the recent segments.
        margin = jnp.sum(segs.gt.sum(-1) * segs.valid) / jnp.maximum(segs.valid.sum(), 1)
        y, labelled = teachers.label(key_teach, teacher, q_gt[:, 0], q_gt[:, 1], margin)
        remaining = fb.budget - st.labels_used
        asked = q_valid & (jnp.arange(q) < remaining)  # a prefix: valid candidates rank first
        num_asked = asked.sum().astype(jnp.int32)
        prefs = st.prefs.add(q_pairs, y, asked & labelled, num_asked)
        reward = self.rm.set_normalizer(st.reward, segs.x, segs.valid)
        reward, fit = self.fit_reward(reward, prefs, key_fit, reward_lr)
        st = FeedbackState(reward=reward, prefs=prefs, labels_used=st.labels_used + num_asked)
        return st, {"reward_loss": fit["reward_loss"], "reward_acc": self.reward_accuracy(reward, prefs)}

    def fit_reward(self, state: RewardModelState, prefs: PreferenceBuffer, key, lr):
        """``updates_per_session`` Adam steps; each member draws its own minibatch."""
        rm = self.rm
        e, b = rm.ensemble_size, rm.batch_size
        state = state._replace(opt_state=with_learning_rate(state.opt_state, lr))

        def step(st, k):
            idx = jax.random.randint(k, (e, b), 0, jnp.maximum(prefs.size, 1))
            return rm.update(st, prefs.pairs[idx], prefs.label[idx], prefs.mask[idx].astype(jnp.float32))

        state, metrics = jax.lax.scan(step, state, jax.random.split(key, self.updates_per_session))
        return state, jax.tree.map(lambda m: m[-1], metrics)

    def reward_accuracy(self, reward: RewardModelState, prefs: PreferenceBuffer) -> jax.Array:
        """Accuracy of the ensemble mean on all labelled, non-equal preferences so far."""
        logits = self.rm.pair_logits(reward, prefs.pairs).mean(0)
        hard = prefs.mask & (prefs.label != 0.5)
        correct = (logits > 0) == (prefs.label > 0.5)
        return jnp.sum(correct & hard) / jnp.maximum(hard.sum(), 1)

    @staticmethod
    def skipped_metrics() -> dict[str, jax.Array]:
        """Metrics of an iteration without a session (NaN: excluded from chunk means)."""
        return {"reward_loss": jnp.float32(jnp.nan), "reward_acc": jnp.float32(jnp.nan)}

    def due(self, it: jax.Array, first: int, every: int, num_sessions: int):
        """(is a session due at iteration ``it``, its index) for sessions at first + k·every."""
        k = it - first
        session = k // every
        return (k >= 0) & (k % every == 0) & (session < num_sessions), session
