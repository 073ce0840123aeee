"""One feedback session, shared by every learner: candidate pairs from a set of recent
segments → query selection → feedback source → preference buffer → reward-ensemble fit.

The learner decides where segments come from (PrefPPO: its pool of segments cut from recent
rollouts; PEBBLE: segments drawn from the newest rows of its replay buffer) and when a session
is due; everything after that is here, so label accounting is the same for both.

Two extension points, each a registry that a new component adds itself to (no edit here):

- **Feedback sources** (``FEEDBACK_SOURCES``, ``@register_feedback_source(name)``, chosen by
  ``feedback.source``): turn the selected ``Queries`` into ``Labels``. The B-Pref scripted
  teacher (``"scripted"``) is a pure function of traced ``hp.teacher``, so the whole session
  stays on device. The session is also available in pieces — ``select``, ``record``, ``fit`` —
  for sources that must leave the device (``config.components.HOST_SOURCES``: a person, replayed labels).
- **Reward-fit hooks** (``pbrl_jax.feedback.fit_hooks``, listed in ``reward_model.fit_hooks`` or switched
  on by a method block's ``enabled``): each pass over the labels starts with every hook's
  ``prepare`` of the whole buffer (RIME), every minibatch step goes through its ``batch`` (the
  crop) and adds its ``loss`` (SURF); stored segments keep the hooks' ``context`` steps.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import ml_collections

from pbrl_jax.agents.networks import with_learning_rate
from pbrl_jax.config.components import HOST_SOURCES, PBRL_LEARNERS, Block, block, static
from pbrl_jax.feedback import queries, teachers
from pbrl_jax.feedback.buffers import PreferenceBuffer
from pbrl_jax.feedback.fit_hooks import (
    REWARD_FIT_HOOKS,
    FitContext,
    Minibatch,
    fit_hook_names,
)
from pbrl_jax.feedback.reward_model import RewardModel, RewardModelState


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
    hooks: tuple = ()  # each fit hook's persistent state (``RewardFitHook.init_state``)


class Queries(NamedTuple):
    """A session's Q selected queries. pairs ``[Q, 2, H, d]`` (step features), gt ``[Q, 2, H]``
    (ground-truth rewards: scripted teachers only), asked ``[Q]`` (valid and within the budget; a
    prefix), margin (scalar scale of a segment return, for B-Pref's thresholds), index ``[Q, 2]``
    (the segments' indices in the session's ``Segments``, e.g. to render them)."""

    pairs: jax.Array
    gt: jax.Array
    asked: jax.Array
    margin: jax.Array
    index: jax.Array


class Labels(NamedTuple):
    """A source's answers: y ``[Q]`` soft label P(σ¹ ≻ σ⁰) ∈ [0, 1] (0.5: equal); labelled
    ``[Q]`` (False: skipped — the query still counts against the budget)."""

    y: jax.Array
    labelled: jax.Array


class FeedbackSource:
    """Turns queries into labels: ``label(key, hp, queries) -> Labels``, a pure function of the
    learner's traced hyperparameters ``hp``. Constructed once per program with the config's
    ``feedback`` block (static)."""

    def __init__(self, feedback_config):
        self.config = feedback_config

    def label(self, key: jax.Array, hp, q: Queries) -> Labels:
        raise NotImplementedError


FEEDBACK_SOURCES: dict[str, type[FeedbackSource]] = {}


def register_feedback_source(name: str):
    """Class decorator: make a ``FeedbackSource`` available as ``feedback.source = name``."""
    def add(cls):
        FEEDBACK_SOURCES[name] = cls
        return cls
    return add


@register_feedback_source("scripted")
class ScriptedTeacher(FeedbackSource):
    """The B-Pref teacher family (``teachers.label``) with traced ``hp.teacher``."""

    def label(self, key: jax.Array, hp, q: Queries) -> Labels:
        y, labelled = teachers.label(key, hp.teacher, q.gt[:, 0], q.gt[:, 1], q.margin)
        return Labels(y=y, labelled=labelled)


class Feedback:
    """Static parts of a session (sizes, query method, budget, fit schedule, fit hooks) for one
    reward model. ``feedback_config``/``reward_config``: the config's ``feedback`` and
    ``reward_model`` blocks; ``config``: the whole run config (the fit hooks read their method's
    block from it; default: just the two blocks).

    Stored segments are ``stored_length`` = H + 2 · ``context`` steps long (``context``: the
    largest of the hooks'; 0 without a cropping hook, when nothing changes): the teacher and the
    query scores see the H core steps, a crop may reach into the context.

    ``warm_started``: the model arrives trained (RIME's warm start, ``pbrl_jax.methods.rime``), so
    the first session's input statistics preserve its function instead of starting it afresh.

    ``obs_dim``: how many of a step's features are the observation (the rest: the action); the
    k-center query methods (``queries.KCENTER_METHODS``) measure distances on observations only
    and need it."""

    def __init__(self, rm: RewardModel, feedback_config, reward_config, config=None, warm_started=False,
                 obs_dim: int | None = None):
        self.rm, self.fcfg = rm, feedback_config
        self.warm_started = bool(warm_started)
        self.obs_dim = obs_dim
        if feedback_config.get("query_method") in queries.KCENTER_METHODS and obs_dim is None:
            raise ValueError(f"feedback.query_method {feedback_config.query_method!r} needs "
                             "Feedback(obs_dim=…): k-center measures observations only")
        if config is None:
            config = ml_collections.ConfigDict({"feedback": feedback_config.to_dict(),
                                                "reward_model": reward_config.to_dict()})
        self.source = FEEDBACK_SOURCES[feedback_config.get("source", "scripted")](feedback_config)
        self.hooks = tuple(REWARD_FIT_HOOKS[name](config) for name in fit_hook_names(config))
        self.context = max((int(h.context) for h in self.hooks), default=0)
        self.horizon = feedback_config.get("segment_length")  # H (a bare fit-only config may lack it)
        self.stored_length = None if self.horizon is None else self.horizon + 2 * self.context
        self.fit_mode = reward_config.fit
        self.renormalize = reward_config.get("renormalize", "refit")
        self.max_epochs, self.min_epochs = reward_config.max_epochs, reward_config.get("min_epochs", 0)
        self.iteration_stop = bool(reward_config.get("iteration_stop", False))
        self.updates_per_session = reward_config.updates_per_session
        self.num_candidates = feedback_config.candidates_factor * feedback_config.queries_per_session
        # segments a learner that draws them (PEBBLE) draws for a session: two per candidate, or
        # more where a hook asks (SURF's unlabelled pairs)
        self.num_segments = max([2 * self.num_candidates] + [int(h.segments) for h in self.hooks])

    def create_prefs(self, dim: int) -> PreferenceBuffer:
        capacity = self.fcfg.budget + self.fcfg.queries_per_session
        return PreferenceBuffer.create(capacity, self.stored_length, dim)

    def init_hook_states(self) -> tuple:
        """Every fit hook's initial persistent state (``FeedbackState.hooks``)."""
        return tuple(h.init_state() for h in self.hooks)

    def core(self, x: jax.Array, axis: int = -2) -> jax.Array:
        """The teacher's H steps of stored segments (``x [..., S, ...]``, time on ``axis``)."""
        if not self.context:
            return x
        return jax.lax.slice_in_dim(x, self.context, self.context + self.horizon, axis=axis % x.ndim)

    def session(self, st: FeedbackState, segs: Segments, hp, key: jax.Array, session: jax.Array):
        """Query, label, store, refit: ``select`` → ``self.source.label`` → ``record`` → ``fit``.

        ``hp``: the learner's traced hyperparameters (``teacher``, ``reward_lr``,
        ``reward_stop_acc``, and whatever the source and fit hooks read). ``session``: index of
        this session (0 = first: uniform queries, as the ensemble is untrained). Returns the new
        state and metrics."""
        key_cand, key_sel, key_teach, key_fit = jax.random.split(key, 4)
        q = self.select(st, segs, (key_cand, key_sel), session)
        st = self.record(st, q, self.source.label(key_teach, hp, q))
        return self.fit(st, segs, hp, key_fit, session)

    def select(self, st: FeedbackState, segs: Segments, keys, session: jax.Array) -> Queries:
        """The session's queries: ``candidates_factor × Q`` random pairs of distinct segments,
        the Q best by the query method (scored on the core steps), those the budget still allows
        marked ``asked``. ``keys``: (candidate key, selection key). The k-center methods measure
        the candidates' core steps against every labelled pair of ``st.prefs``."""
        fcfg, num_q = self.fcfg, self.fcfg.queries_per_session
        key_cand, key_sel = keys
        cand = queries.sample_candidates(key_cand, segs.count, self.num_candidates)  # [M, 2]
        cand_valid = segs.valid[cand].all(-1)
        pairs = segs.x[cand]  # [M, 2, S, d]
        logits = self.rm.pair_logits(st.reward, self.core(pairs))
        coverage = {}
        if fcfg.query_method in queries.KCENTER_METHODS:
            coverage = dict(features=queries.pair_features(self.core(pairs), self.obs_dim),
                            reference=queries.pair_features(self.core(st.prefs.pairs), self.obs_dim),
                            reference_valid=st.prefs.mask)
        idx, q_valid = queries.select(fcfg.query_method, key_sel, logits, cand_valid, num_q,
                                      uniform_now=session == 0, **coverage)
        # Teacher thresholds scale with the mean return of the recent segments.
        gt = self.core(segs.gt, axis=-1)  # [S_count, H]
        margin = jnp.sum(gt.sum(-1) * segs.valid) / jnp.maximum(segs.valid.sum(), 1)
        remaining = fcfg.budget - st.labels_used
        asked = q_valid & (jnp.arange(num_q) < remaining)  # a prefix: valid candidates rank first
        return Queries(pairs=pairs[idx], gt=gt[cand[idx]], asked=asked, margin=margin, index=cand[idx])

    def record(self, st: FeedbackState, q: Queries, labels: Labels) -> FeedbackState:
        """Store the asked queries with their labels; every asked query counts against the
        budget, labelled or skipped."""
        chex.assert_equal_shape([labels.y, labels.labelled, q.asked])
        num_asked = q.asked.sum().astype(jnp.int32)
        prefs = st.prefs.add(q.pairs, labels.y, q.asked & labels.labelled, num_asked)
        return st._replace(prefs=prefs, labels_used=st.labels_used + num_asked)

    def fit(self, st: FeedbackState, segs: Segments, hp, key: jax.Array, session: jax.Array):
        """Update the input statistics from ``segs`` by ``self.renormalize`` (``RENORMALIZE``; see
        ``warm_started``), then train the ensemble on every label so far."""
        first = session == 0
        if self.renormalize == "freeze":
            fresh = self.rm.set_normalizer(st.reward, segs.x, segs.valid, preserve=self.warm_started)
            reward = jax.tree.map(lambda a, b: jnp.where(first, a, b), fresh, st.reward)
        else:
            preserve = (~first & (self.renormalize == "preserve")) | (first & self.warm_started)
            reward = self.rm.set_normalizer(st.reward, segs.x, segs.valid, preserve=preserve)
        if len(st.hooks) != len(self.hooks):
            raise ValueError(f"FeedbackState.hooks: {len(st.hooks)} states for {len(self.hooks)} fit hooks "
                             "(start from Feedback.init_hook_states(), keep what fit returns)")
        lr, stop = hp.reward_lr, hp.reward_stop_acc
        reward, fit, hook_states = self._fit(reward, st.prefs, key, lr, stop, hp, segs, st.hooks)
        metrics = {"reward_loss": fit["reward_loss"], "reward_acc": self.reward_accuracy(reward, st.prefs),
                   "reward_epochs": fit["reward_epochs"]}
        for hook, hs in zip(self.hooks, hook_states, strict=True):
            metrics.update(hook.summary(hs))
        return st._replace(reward=reward, hooks=hook_states), metrics

    def fit_reward(self, state: RewardModelState, prefs: PreferenceBuffer, key, lr,
                   stop_accuracy: jax.Array | float = 0.97, hp=None):
        """Train the ensemble on every label so far, by ``self.fit_mode``:

        - ``epochs`` (B-Pref/PEBBLE): up to ``max_epochs`` passes over the labelled pairs, each
          member through its own random order in minibatches of ``batch_size`` (the last one
          partial), stopping after the first epoch — the ``min_epochs``-th or later — whose training
          accuracy (the pre-update predictions of that epoch's batches, pooled over members and
          hard labels) exceeds ``stop_accuracy``. Loop lengths are traced (``lax.while_loop``),
          bounded statically by ``max_epochs × ⌈capacity / batch_size⌉`` steps.
        - ``steps``: exactly ``updates_per_session`` Adam steps on uniformly drawn minibatches.
        - ``iterations`` (SURF's ``semi_train_reward``, QPA's ``train_reward_iter`` on DMC):
          ⌈``max_epochs`` × labels / ``batch_size``⌉ Adam steps through the same per-member
          passes as ``epochs`` (a pass of at most ``batch_size`` labels is one step: 10 labels
          and ``max_epochs`` 1,000 give 79 steps, not 1,000); with ``iteration_stop`` (QPA) the
          fit ends after the first step at which the accuracy pooled over the session's steps so
          far (pre-update predictions, members and hard labels) reaches ``stop_accuracy``.

        Every pass starts with the hooks' ``prepare`` and every minibatch step goes through their
        ``batch`` and ``loss`` (``RewardFitHook``; ``hp`` is passed to them; hooks that read the
        session's segments need ``fit``). Returns the state and metrics (the last step's loss;
        ``reward_epochs`` = epochs run, or steps / steps-per-epoch in ``steps`` mode).
        """
        state, metrics, _ = self._fit(state, prefs, key, lr, stop_accuracy, hp, None, self.init_hook_states())
        return state, metrics

    def _fit(self, state, prefs, key, lr, stop_accuracy, hp, segs, hook_states):
        state = state._replace(opt_state=with_learning_rate(state.opt_state, lr))
        if self.fit_mode == "steps":
            return self._fit_steps(state, prefs, key, lr, hp, segs, hook_states)
        if self.fit_mode == "iterations":
            return self._fit_iterations(state, prefs, key, lr, stop_accuracy, hp, segs, hook_states)
        return self._fit_epochs(state, prefs, key, lr, stop_accuracy, hp, segs, hook_states)

    def _context(self, state: RewardModelState, segs, prefs) -> FitContext:
        return FitContext(rm=self.rm, state=state, segs=segs, prefs=prefs, core=self.context,
                          horizon=self.horizon)

    def _prepare(self, state, prefs, key, lr, hp, segs, hook_states):
        """The hooks' ``prepare`` on the whole buffer, at the pass's learning rate (``lr`` × each
        hook's ``lr_scale``): (state, labels ``[P]``, weights ``[P]``, hook states)."""
        labels, weights = prefs.label, prefs.mask.astype(jnp.float32)
        if not self.hooks:
            return state, labels, weights, hook_states
        ctx, new_states = self._context(state, segs, prefs), []
        for hook, k, hs in zip(self.hooks, jax.random.split(key, len(self.hooks)), hook_states, strict=True):
            lr = lr * hook.lr_scale(hp, hs)
            labels, weights, hs = hook.prepare(k, hp, ctx, labels, weights, hs)
            new_states.append(hs)
        state = state._replace(opt_state=with_learning_rate(state.opt_state, lr))
        return state, labels, weights, tuple(new_states)

    def _update(self, st: RewardModelState, key: jax.Array, pairs, labels, weights, hp, segs, prefs):
        """One Adam step on a minibatch ``[E, B, 2, S, d]``, through the fit hooks."""
        if not self.hooks:
            return self.rm.update(st, pairs, labels, weights)
        keys = jax.random.split(key, 2 * len(self.hooks))
        ctx = self._context(st, segs, prefs)
        core = jnp.zeros(self.stored_length).at[self.context:self.context + self.horizon].set(1.0)
        mb = Minibatch(pairs=pairs, labels=labels, weights=weights,
                       steps=jnp.broadcast_to(core, pairs.shape[:-1]))
        for hook, k in zip(self.hooks, keys[::2], strict=True):
            mb = hook.batch(k, hp, ctx, mb)
        losses = [functools.partial(hook.loss, k, hp, ctx, mb=mb)
                  for hook, k in zip(self.hooks, keys[1::2], strict=True)]
        return self.rm.update(st, mb.pairs, mb.labels, mb.weights, extra_losses=losses, steps=mb.steps)

    def _fit_steps(self, state: RewardModelState, prefs: PreferenceBuffer, key, lr, hp, segs, hook_states):
        rm = self.rm
        e, b = rm.ensemble_size, rm.batch_size
        key, key_prep = jax.random.split(key) if self.hooks else (key, None)  # no split without hooks
        state, labels, weights, hook_states = self._prepare(state, prefs, key_prep, lr, hp, segs, hook_states)

        def step(st, k):
            # The hooks get a key of their own (split only when there are hooks, so the plain
            # fit's key stream, and its numbers, stay what they were).
            k_idx, k_hooks = jax.random.split(k) if self.hooks else (k, None)
            idx = jax.random.randint(k_idx, (e, b), 0, jnp.maximum(prefs.size, 1))
            return self._update(st, k_hooks, prefs.pairs[idx], labels[idx], weights[idx], hp, segs, prefs)

        state, metrics = jax.lax.scan(step, state, jax.random.split(key, self.updates_per_session))
        labelled = jnp.maximum(prefs.mask.sum(), 1)
        epochs = self.updates_per_session * b / labelled
        return state, {"reward_loss": metrics["reward_loss"][-1],
                       "reward_epochs": epochs.astype(jnp.float32)}, hook_states

    def _fit_epochs(self, state: RewardModelState, prefs: PreferenceBuffer, key, lr, stop_accuracy, hp, segs,
                    hook_states):
        b, capacity = self.rm.batch_size, prefs.mask.shape[0]
        num_labelled = prefs.mask.sum().astype(jnp.int32)
        num_batches = (num_labelled + b - 1) // b
        padded = math.ceil(capacity / b) * b

        def epoch(carry):
            st, k, ep, _, _, hs = carry
            if self.hooks:
                k, k_order, k_hooks, k_prep = jax.random.split(k, 4)
                st, labels, weights, hs = self._prepare(st, prefs, k_prep, lr, hp, segs, hs)
            else:
                k, k_order, k_hooks = jax.random.split(k, 3)
                labels, weights = prefs.label, None
            order = self._member_order(k_order, prefs, padded)

            def batch(i, c):
                st, correct, hard, _ = c
                st, m = self._batch_step(st, i, order, num_labelled, labels, weights, k_hooks, hp, segs,
                                         prefs)
                return st, correct + m["reward_correct"], hard + m["reward_hard"], m["reward_loss"]

            zero = jnp.zeros((), jnp.float32)
            st, correct, hard, loss = jax.lax.fori_loop(0, num_batches, batch, (st, zero, zero, zero))
            return st, k, ep + 1, correct / jnp.maximum(hard, 1.0), loss, hs

        def more(carry):
            ep, unmet = carry[2], (carry[3] <= stop_accuracy) | (carry[2] < self.min_epochs)
            return (ep < self.max_epochs) & unmet & (num_labelled > 0)

        no_acc = jnp.full((), -jnp.inf, jnp.float32)  # before the first epoch: always run one
        init = (state, key, jnp.zeros((), jnp.int32), no_acc, jnp.zeros((), jnp.float32), hook_states)
        state, _, epochs, _, loss, hook_states = jax.lax.while_loop(more, epoch, init)
        return state, {"reward_loss": loss, "reward_epochs": epochs.astype(jnp.float32)}, hook_states

    def _member_order(self, key, prefs: PreferenceBuffer, padded: int) -> jax.Array:
        """``[E, padded]``: each member's own random order of the labelled slots (unlabelled ones
        sort last), padded to whole batches."""
        capacity = prefs.mask.shape[0]
        u = jax.random.uniform(key, (self.rm.ensemble_size, capacity))
        order = jnp.argsort(jnp.where(prefs.mask[None], u, 2.0), axis=-1)
        return jnp.pad(order, ((0, 0), (0, padded - capacity)))

    def _batch_step(self, st, i, order, num_labelled, labels, weights, k_hooks, hp, segs, prefs):
        """One Adam step of every member on its ``i``-th batch of ``order`` (slots past the
        labelled ones weigh 0; ``weights``, a hook's per-label weights, multiply in)."""
        e, b = self.rm.ensemble_size, self.rm.batch_size
        pos = i * b + jnp.arange(b)
        idx = jax.lax.dynamic_slice_in_dim(order, i * b, b, axis=1)  # [E, B]
        w = jnp.broadcast_to(pos < num_labelled, (e, b)).astype(jnp.float32)
        if weights is not None:
            w = w * weights[idx]
        return self._update(st, jax.random.fold_in(k_hooks, i), prefs.pairs[idx], labels[idx], w, hp, segs,
                            prefs)

    def _fit_iterations(self, state: RewardModelState, prefs: PreferenceBuffer, key, lr, stop_accuracy, hp,
                        segs, hook_states):
        b, capacity = self.rm.batch_size, prefs.mask.shape[0]
        num_labelled = prefs.mask.sum().astype(jnp.int32)
        num_batches = (num_labelled + b - 1) // b
        total = (self.max_epochs * num_labelled + b - 1) // b  # SURF/QPA: ceil(reward_update × labels / 128)
        padded = math.ceil(capacity / b) * b

        def stopped(correct, hard):
            if not self.iteration_stop:
                return jnp.zeros((), bool)
            return (hard > 0) & (correct / jnp.maximum(hard, 1.0) >= stop_accuracy)

        def one_pass(carry):
            st, k, steps, correct, hard, loss, hs = carry
            k, k_order, k_hooks, k_prep = jax.random.split(k, 4)
            if self.hooks:
                st, labels, weights, hs = self._prepare(st, prefs, k_prep, lr, hp, segs, hs)
            else:
                labels, weights = prefs.label, None
            order = self._member_order(k_order, prefs, padded)

            def go_on(c):
                i, _, steps, correct, hard, _ = c
                return (i < num_batches) & (steps < total) & ~stopped(correct, hard)

            def batch(c):
                i, st, steps, correct, hard, _ = c
                st, m = self._batch_step(st, i, order, num_labelled, labels, weights, k_hooks, hp, segs,
                                         prefs)
                correct, hard = correct + m["reward_correct"], hard + m["reward_hard"]
                return i + 1, st, steps + 1, correct, hard, m["reward_loss"]

            _, st, steps, correct, hard, loss = jax.lax.while_loop(
                go_on, batch, (jnp.zeros((), jnp.int32), st, steps, correct, hard, loss))
            return st, k, steps, correct, hard, loss, hs

        def more(carry):
            steps, correct, hard = carry[2], carry[3], carry[4]
            return (steps < total) & ~stopped(correct, hard) & (num_labelled > 0)

        zero = jnp.zeros((), jnp.float32)
        init = (state, key, jnp.zeros((), jnp.int32), zero, zero, zero, hook_states)
        state, _, steps, _, _, loss, hook_states = jax.lax.while_loop(more, one_pass, init)
        passes = steps.astype(jnp.float32) / jnp.maximum(num_batches, 1).astype(jnp.float32)
        return state, {"reward_loss": loss, "reward_epochs": passes}, hook_states

    def reward_accuracy(self, reward: RewardModelState, prefs: PreferenceBuffer) -> jax.Array:
        """Accuracy of the ensemble mean on all labelled, non-equal preferences so far (on the
        teacher's core steps)."""
        logits = self.rm.pair_logits(reward, self.core(prefs.pairs)).mean(0)
        hard = prefs.mask & (prefs.label != 0.5)
        correct = (logits > 0) == (prefs.label > 0.5)
        return jnp.sum(correct & hard) / jnp.maximum(hard.sum(), 1)

    def skipped_metrics(self) -> dict[str, jax.Array]:
        """NaN metrics of an iteration without a session (left out of chunk means), named as a session's."""
        return {k: jnp.float32(jnp.nan) for k in self.metric_names}

    @property
    def metric_names(self) -> tuple[str, ...]:
        """What a session reports: the fit's loss, accuracy and epochs, and each hook's
        ``summary`` of its state."""
        return ("reward_loss", "reward_acc", "reward_epochs") + tuple(
            k for hook in self.hooks for k in hook.summary(hook.init_state()))

    def due(self, it: jax.Array, first: int, every: int, num_sessions: int):
        """(is a session due at iteration ``it``, its index) for sessions at first + k·every."""
        k = it - first
        session = k // every
        return (k >= 0) & (k % every == 0) & (session < num_sessions), session


def _check(c, v) -> None:
    fcfg = c.feedback
    v.positive(*(f"feedback.{n}" for n in ("budget", "queries_per_session", "session_every",
                                             "segment_length", "candidates_factor")))
    queries.check(c, v)
    v.choice("feedback.source", tuple(FEEDBACK_SOURCES) + tuple(HOST_SOURCES))  # the registries now
    v.rule("reward_model.fit_hooks", lambda hooks: all(h in REWARD_FIT_HOOKS for h in hooks),
           "{name} names unknown hooks {v!r}; registered: " + repr(sorted(REWARD_FIT_HOOKS)))
    v.rel(("feedback.budget", "feedback.queries_per_session"), lambda: fcfg.budget < fcfg.queries_per_session,
          lambda: f"feedback.budget ({fcfg.budget}) is smaller than feedback.queries_per_session "
                  f"({fcfg.queries_per_session})")
    v.rel(("feedback.segment_length", "episode_length"), lambda: fcfg.segment_length > c.episode_length,
          lambda: f"feedback.segment_length ({fcfg.segment_length}) is longer than episode_length "
                  f"({c.episode_length})")


@block("feedback", learners=PBRL_LEARNERS, order=50, check=_check)
class FeedbackConfig(Block):
    """The feedback block every learner shares; a learner adds where its segments come from."""

    budget: int = static(400)  # total labels per run (skipped queries count)
    queries_per_session: int = static(40)
    session_every: int = static(15)  # iterations between sessions (spread over the run)
    segment_length: int = static(25)  # H, env steps per segment
    candidates_factor: int = static(10)  # candidates = factor × queries_per_session
    query_method: str = static("disagreement")  # one of queries.METHODS
    source: str = static("scripted")  # a name in FEEDBACK_SOURCES: who labels the queries


feedback_config = FeedbackConfig.defaults  # learner -> the block's defaults
