"""The feedback-source and reward-fit-hook extension points: a new source and a new hook are
added here, in the test file alone, and the trainer uses them (issue: adding one takes no edit
outside the file that defines it)."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from conftest import tiny_config

import pbrl_jax
from pbrl_jax import teachers
from pbrl_jax.feedback import (
    Feedback,
    FeedbackSource,
    FeedbackState,
    Labels,
    RewardFitHook,
    Segments,
    register_feedback_source,
    register_fit_hook,
)
from pbrl_jax.reward_model import RewardModel


@register_feedback_source("toy_first_feature")
class FirstFeatureTeacher(FeedbackSource):
    """Prefers the segment whose summed first feature is larger; never looks at the true reward;
    skips the first query of every session."""

    def label(self, key, hp, q):
        s = q.pairs[..., 0].sum(-1)  # [Q, 2]
        return Labels(y=(s[:, 1] > s[:, 0]).astype(jnp.float32), labelled=jnp.arange(s.shape[0]) > 0)


@register_fit_hook("toy_flip_and_l2")
class FlipAndL2(RewardFitHook):
    """Flips every label (a relabelling hook) and adds weight × Σ params² (a loss-term hook)."""

    def batch(self, key, hp, rm, state, pairs, labels, weights):
        return pairs, 1.0 - labels, weights

    def loss(self, key, hp, rm, state, params):
        l2 = sum(jnp.sum(p**2) for p in jax.tree.leaves(params))
        return self.config.toy_weight * l2, {"toy_l2": l2}


def test_registered_names_pass_validation_and_reach_the_program():
    c = tiny_config()
    c.feedback.source = "toy_first_feature"
    c.reward_model.fit_hooks = ("toy_flip_and_l2",)
    program = pbrl_jax.make_train(c)  # validates: the registered names are known choices
    assert isinstance(program.fb.source, FirstFeatureTeacher)
    assert [type(h) for h in program.fb.hooks] == [FlipAndL2]


H, D, S, Q = 4, 3, 16, 4


def _session(source, hooks):
    rm = RewardModel(D, ensemble_size=2, hidden=(8,), batch_size=4)
    fb_config = dict(budget=8, queries_per_session=Q, candidates_factor=2, query_method="uniform",
                     segment_length=H, source=source)
    fb = Feedback(rm, ml_collections.ConfigDict(fb_config),
                  ml_collections.ConfigDict(dict(fit="steps", max_epochs=1, updates_per_session=50,
                                                 fit_hooks=hooks, toy_weight=10.0)))

    @jax.jit
    def run(key):
        key_x, key_gt, key_rm, key_s = jax.random.split(key, 4)
        segs = Segments(x=jax.random.normal(key_x, (S, H, D)), gt=jax.random.uniform(key_gt, (S, H)),
                        valid=jnp.ones(S, bool), count=jnp.int32(S))
        st = FeedbackState(reward=rm.init(key_rm, jnp.float32(1e-2)), prefs=fb.create_prefs(D),
                           labels_used=jnp.int32(0))
        hp = SimpleNamespace(teacher=teachers.preset("oracle"), reward_lr=jnp.float32(1e-2),
                             reward_stop_acc=0.97)
        st, m = fb.session(st, segs, hp, key_s, jnp.int32(0))
        logits = rm.pair_logits(st.reward, st.prefs.pairs).mean(0)
        return st, m, logits

    return run(jax.random.PRNGKey(0))


def test_toy_source_labels_and_toy_hook_changes_the_fit():
    st, _, _ = _session("toy_first_feature", ())
    prefs = jax.tree.map(np.asarray, st.prefs)
    s = prefs.pairs[:Q, ..., 0].sum(-1)
    np.testing.assert_array_equal(prefs.label[:Q], (s[:, 1] > s[:, 0]).astype(np.float32))
    assert list(prefs.mask[:Q]) == [False, True, True, True]  # the toy's skip
    assert int(st.labels_used) == Q  # the skipped query still counts
    # With the hook the model learns the flipped labels, and its L2 term shrinks the weights.
    plain, _, logits_plain = _session("toy_first_feature", ())
    flipped, m, logits_flip = _session("toy_first_feature", ("toy_flip_and_l2",))
    agree = lambda logits: ((np.asarray(logits)[1:Q] > 0) == (prefs.label[1:Q] > 0.5)).mean()
    assert agree(logits_plain) == 1.0 and agree(logits_flip) == 0.0
    norm = lambda s: sum(float(jnp.sum(p**2)) for p in jax.tree.leaves(s.reward.params))
    assert norm(flipped) < norm(plain)
