"""One feedback session, shared by every learner: candidate pairs from a set of recent
segments → query selection → synthetic teacher → preference buffer → reward-ensemble fit.

The learner decides where segments come from (PrefPPO: its pool of segments cut from recent
rollouts; PEBBLE: segments drawn from the newest rows of its replay buffer) and when a session
is due; everything after that is here, so label accounting is the same for both.
"""

from __future__ import annotations

from typing import NamedTuple

import math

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


FIT_MODES = ("epochs", "steps")


class Feedback:
    """Static parts of a session (sizes, query method, budget, fit schedule) for one reward
    model. ``reward_config``: the config's ``reward_model`` block (``fit``, ``max_epochs``,
    ``updates_per_session``)."""

    def __init__(self, rm: RewardModel, feedback_config, reward_config):
        self.rm, self.fb = rm, feedback_config
        self.fit_mode = reward_config.fit
        self.max_epochs = reward_config.max_epochs
        self.updates_per_session = reward_config.updates_per_session
        self.num_candidates = feedback_config.candidates_factor * feedback_config.queries_per_session

    def create_prefs(self, dim: int) -> PreferenceBuffer:
        fb = self.fb
        return PreferenceBuffer.create(fb.budget + fb.queries_per_session, fb.segment_length, dim)

    def session(self, st: FeedbackState, segs: Segments, teacher: teachers.TeacherParams,
                reward_lr: jax.Array, key: jax.Array, session: jax.Array,
                stop_accuracy: jax.Array | float = 0.97):
        """Query, label, store, refit. ``session``: index of this session (0 = first: uniform
        queries, as the ensemble is untrained). ``stop_accuracy`` (traced): the ``epochs`` fit
        stops once the training accuracy exceeds it. Returns the new state and metrics."""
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
        # Function-preserving from the second session on: only new labels change r̂.
        reward = self.rm.set_normalizer(st.reward, segs.x, segs.valid, preserve=session > 0)
        reward, fit = self.fit_reward(reward, prefs, key_fit, reward_lr, stop_accuracy)
        st = FeedbackState(reward=reward, prefs=prefs, labels_used=st.labels_used + num_asked)
        return st, {"reward_loss": fit["reward_loss"], "reward_acc": self.reward_accuracy(reward, prefs),
                    "reward_epochs": fit["reward_epochs"]}

    def fit_reward(self, state: RewardModelState, prefs: PreferenceBuffer, key, lr,
                   stop_accuracy: jax.Array | float = 0.97):
        """Train the ensemble on every label so far, by ``self.fit_mode``:

        - ``epochs`` (B-Pref/PEBBLE): up to ``max_epochs`` passes over the labelled pairs, each
          member through its own random order in minibatches of ``batch_size`` (the last one
          partial), stopping after the first epoch whose training accuracy — the pre-update
          predictions of that epoch's batches, pooled over members and hard labels — exceeds
          ``stop_accuracy``. Loop lengths are traced (``lax.while_loop``), bounded statically by
          ``max_epochs × ⌈capacity / batch_size⌉`` steps.
        - ``steps``: exactly ``updates_per_session`` Adam steps on uniformly drawn minibatches.

        Returns the state and metrics (the last step's loss; ``reward_epochs`` = epochs run, or
        steps / steps-per-epoch in ``steps`` mode).
        """
        state = state._replace(opt_state=with_learning_rate(state.opt_state, lr))
        if self.fit_mode == "steps":
            return self._fit_steps(state, prefs, key)
        return self._fit_epochs(state, prefs, key, stop_accuracy)

    def _fit_steps(self, state: RewardModelState, prefs: PreferenceBuffer, key):
        rm = self.rm
        e, b = rm.ensemble_size, rm.batch_size

        def step(st, k):
            idx = jax.random.randint(k, (e, b), 0, jnp.maximum(prefs.size, 1))
            return rm.update(st, prefs.pairs[idx], prefs.label[idx], prefs.mask[idx].astype(jnp.float32))

        state, metrics = jax.lax.scan(step, state, jax.random.split(key, self.updates_per_session))
        labelled = jnp.maximum(prefs.mask.sum(), 1)
        epochs = self.updates_per_session * b / labelled
        return state, {"reward_loss": metrics["reward_loss"][-1], "reward_epochs": epochs.astype(jnp.float32)}

    def _fit_epochs(self, state: RewardModelState, prefs: PreferenceBuffer, key, stop_accuracy):
        rm = self.rm
        e, b = rm.ensemble_size, rm.batch_size
        capacity = prefs.mask.shape[0]
        num_labelled = prefs.mask.sum().astype(jnp.int32)
        num_batches = (num_labelled + b - 1) // b
        padded = math.ceil(capacity / b) * b

        def epoch(carry):
            st, k, ep, _, _ = carry
            k, k_order = jax.random.split(k)
            # Each member's own random order of the labelled slots (unlabelled ones sort last).
            u = jax.random.uniform(k_order, (e, capacity))
            order = jnp.argsort(jnp.where(prefs.mask[None], u, 2.0), axis=-1)
            order = jnp.pad(order, ((0, 0), (0, padded - capacity)))

            def batch(i, c):
                st, correct, hard, _ = c
                pos = i * b + jnp.arange(b)
                idx = jax.lax.dynamic_slice_in_dim(order, i * b, b, axis=1)  # [E, B]
                w = jnp.broadcast_to(pos < num_labelled, (e, b)).astype(jnp.float32)
                st, m = rm.update(st, prefs.pairs[idx], prefs.label[idx], w)
                return st, correct + m["reward_correct"], hard + m["reward_hard"], m["reward_loss"]

            zero = jnp.zeros((), jnp.float32)
            st, correct, hard, loss = jax.lax.fori_loop(0, num_batches, batch, (st, zero, zero, zero))
            return st, k, ep + 1, correct / jnp.maximum(hard, 1.0), loss

        def more(carry):
            _, _, ep, acc, _ = carry
            return (ep < self.max_epochs) & (acc <= stop_accuracy) & (num_labelled > 0)

        no_acc = jnp.full((), -jnp.inf, jnp.float32)  # before the first epoch: always run one
        init = (state, key, jnp.zeros((), jnp.int32), no_acc, jnp.zeros((), jnp.float32))
        state, _, epochs, _, loss = jax.lax.while_loop(more, epoch, init)
        return state, {"reward_loss": loss, "reward_epochs": epochs.astype(jnp.float32)}

    def reward_accuracy(self, reward: RewardModelState, prefs: PreferenceBuffer) -> jax.Array:
        """Accuracy of the ensemble mean on all labelled, non-equal preferences so far."""
        logits = self.rm.pair_logits(reward, prefs.pairs).mean(0)
        hard = prefs.mask & (prefs.label != 0.5)
        correct = (logits > 0) == (prefs.label > 0.5)
        return jnp.sum(correct & hard) / jnp.maximum(hard.sum(), 1)

    @staticmethod
    def skipped_metrics() -> dict[str, jax.Array]:
        """Metrics of an iteration without a session (NaN: excluded from chunk means)."""
        nan = jnp.float32(jnp.nan)
        return {"reward_loss": nan, "reward_acc": nan, "reward_epochs": nan}

    def due(self, it: jax.Array, first: int, every: int, num_sessions: int):
        """(is a session due at iteration ``it``, its index) for sessions at first + k·every."""
        k = it - first
        session = k // every
        return (k >= 0) & (k % every == 0) & (session < num_sessions), session
