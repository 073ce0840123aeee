import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pbrl_jax.feedback.reward_model import RewardModel, bradley_terry_loss


def test_bradley_terry_hand_computed():
    # logit 0: P = 1/2 → loss ln 2 whatever the label.
    # logit ln 3: P(σ¹ ≻ σ⁰) = 3/4 → y=1: −ln(3/4); y=0: −ln(1/4); y=0.5: −(ln(3/4)+ln(1/4))/2.
    logits = jnp.array([0.0, np.log(3.0), np.log(3.0), np.log(3.0), -np.log(3.0)])
    labels = jnp.array([1.0, 1.0, 0.0, 0.5, 1.0])
    expected = [np.log(2), -np.log(0.75), -np.log(0.25), -(np.log(0.75) + np.log(0.25)) / 2,
                -np.log(0.25)]
    np.testing.assert_allclose(bradley_terry_loss(logits, labels), expected, rtol=1e-6)


@pytest.fixture(scope="module")
def rm():
    model = RewardModel(input_dim=3, ensemble_size=3, hidden=(8, 8), batch_size=4)
    return model, model.init(jax.random.PRNGKey(0), 1e-2)


def test_predict_is_member_mean_and_std(rm):
    model, state = rm
    x = jax.random.normal(jax.random.PRNGKey(1), (5, 7, 3))
    per_member = np.asarray(model.apply(state, x))
    assert per_member.shape == (3, 5, 7)
    assert np.all(np.abs(per_member) < 1)  # tanh head
    # members differ (independent initialisations)
    assert np.abs(per_member[0] - per_member[1]).max() > 1e-3
    mean, std = model.predict(state, x)
    np.testing.assert_allclose(mean, per_member.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(std, per_member.std(0), rtol=1e-5, atol=1e-6)


def test_loss_matches_numpy_on_segment_sums(rm):
    model, state = rm
    pairs = jax.random.normal(jax.random.PRNGKey(2), (3, 4, 2, 6, 3))  # [E, B, 2, H, d]
    labels = jnp.array([[1.0, 0.0, 0.5, 1.0]] * 3)
    weights = jnp.array([[1.0, 1.0, 1.0, 0.0]] * 3)  # last pair is padding
    loss, _ = model.loss(state.params, pairs, labels, weights)
    expected = 0.0
    for e in range(3):
        member = jax.tree.map(lambda p, e=e: p[e], state.params)
        r = np.asarray(model.net.apply(member, pairs[e]))[..., 0].sum(-1)  # [B, 2]
        p1 = 1 / (1 + np.exp(-(r[:, 1] - r[:, 0])))
        y = np.asarray(labels[e])
        ce = -(y * np.log(p1) + (1 - y) * np.log(1 - p1))
        expected += (ce * np.asarray(weights[e])).sum() / 3.0
    np.testing.assert_allclose(loss, expected, rtol=1e-5)


def test_normalizer_standardises_weighted_inputs(rm):
    model, state = rm
    x = jnp.concatenate([jax.random.normal(jax.random.PRNGKey(5), (20, 4, 3)) * 5 + 2,
                         jnp.full((10, 4, 3), 1e6)])  # the last 10 are masked out
    st = model.set_normalizer(state, x, jnp.arange(30) < 20)
    xn = np.asarray(model.normalize(st, x[:20])).reshape(-1, 3)
    np.testing.assert_allclose(xn.mean(0), 0, atol=1e-4)
    np.testing.assert_allclose(xn.std(0), 1, atol=1e-3)
    # apply normalises: shifting the stats with the data leaves the output unchanged
    shifted = st._replace(x_mean=st.x_mean + 3.0)
    np.testing.assert_allclose(model.apply(shifted, x[:20] + 3.0), model.apply(st, x[:20]), atol=1e-5)


def test_update_learns_a_separable_preference(rm):
    """Segments whose summed first feature is larger are preferred; after training every
    member ranks held-out pairs with a clear gap correctly."""
    model, state = rm

    def batch(key, n):
        x = jax.random.normal(key, (n, 2, 6, 3))
        y = (x[:, 1, :, 0].sum(-1) > x[:, 0, :, 0].sum(-1)).astype(jnp.float32)
        return x, y

    x, y = batch(jax.random.PRNGKey(3), 512)
    step = jax.jit(model.update)
    for i in range(300):
        idx = jax.random.randint(jax.random.PRNGKey(100 + i), (3, 32), 0, 512)
        state, _ = step(state, x[idx], y[idx], jnp.ones((3, 32)))
    xt, yt = batch(jax.random.PRNGKey(4), 400)
    gap = np.abs(np.asarray(xt[:, 1, :, 0].sum(-1) - xt[:, 0, :, 0].sum(-1)))
    clear = gap > 1.0  # pairs whose true returns differ by more than 1 (about 70% of them)
    logits = np.asarray(model.pair_logits(state, xt))[:, clear]  # [E, n_clear]
    acc = ((logits > 0) == (np.asarray(yt)[clear] > 0.5)).mean(-1)
    # Not 1.0: the tanh head bounds each step's reward, so a sum of squashed per-step rewards
    # cannot order every pair exactly as the linear sum does; an untrained member is at ~0.5.
    assert np.all(acc > 0.9), acc


def test_bfloat16_compute_matches_float32_on_the_same_params(rm):
    """compute_dtype="bfloat16" is mixed precision: the same float32 params, bf16 matmuls (in the
    compiled program), float32 rewards within bf16 rounding of the float32 model's, and loss
    gradients pointing the same way (the fit follows the same path)."""
    model, state = rm
    half = RewardModel(input_dim=3, ensemble_size=3, hidden=(8, 8), batch_size=4, compute_dtype="bfloat16")
    x = jax.random.normal(jax.random.PRNGKey(11), (5, 7, 3))
    r32, r16 = model.apply(state, x), half.apply(state, x)
    assert r16.dtype == jnp.float32
    err = np.abs(np.asarray(r16) - np.asarray(r32))
    assert 0 < err.max() < 0.03, err.max()  # bf16 keeps 8 bits of mantissa: ~0.4 % per rounding
    assert "bf16" in jax.jit(half.apply).lower(state, x).as_text()
    assert "bf16" not in jax.jit(model.apply).lower(state, x).as_text()

    pairs = jax.random.normal(jax.random.PRNGKey(12), (3, 4, 2, 6, 3))
    labels, weights = jnp.array([[1.0, 0.0, 1.0, 0.0]] * 3), jnp.ones((3, 4))
    g32, g16 = (jax.grad(lambda p, m=m: m.loss(p, pairs, labels, weights)[0])(state.params)
                for m in (model, half))
    a, b = (np.concatenate([np.ravel(v) for v in jax.tree.leaves(g)]) for g in (g32, g16))
    assert a @ b / (np.linalg.norm(a) * np.linalg.norm(b)) > 0.99
    with pytest.raises(ValueError, match="compute_dtype"):
        RewardModel(input_dim=3, compute_dtype="float16")


def test_near_constant_features_are_centred_not_scaled(rm):
    """A feature a random policy never moves (std ~1e-5, e.g. a cube's height) must not be
    divided by its tiny std: moving it by 0.05 moves its input by 0.05, not by 10–100 z-scores.
    Inputs far outside the data are clipped to ± input_clip."""
    model, state = rm
    key = jax.random.PRNGKey(7)
    x = jax.random.normal(key, (16, 5, 3)).at[..., 1].set(0.02 + 1e-5 * jax.random.normal(key, (16, 5)))
    st = model.set_normalizer(state, x, jnp.ones(16, bool), preserve=False)
    assert float(st.x_std[1]) == 1.0 and float(st.x_std[0]) > 0.5
    moved = x.at[..., 1].add(0.05)
    delta = np.asarray(model.normalize(st, moved) - model.normalize(st, x))
    np.testing.assert_allclose(delta[..., 1], 0.05, atol=1e-6)
    np.testing.assert_allclose(delta[..., 0], 0.0, atol=1e-6)
    far = np.asarray(model.normalize(st, jnp.full((2, 3), 1e4)))
    np.testing.assert_allclose(far, model.input_clip)


def test_renormalising_preserves_the_learned_reward(rm):
    """Re-fitting the input statistics (as every feedback session does) must leave r̂ unchanged
    on old data; only new labels may change it. The new statistics come from data shifted by
    0.7σ and rescaled — the kind of drift a changing policy causes."""
    model, state = rm
    k1, k2 = jax.random.split(jax.random.PRNGKey(11))
    old = jax.random.normal(k1, (32, 6, 3)) * jnp.array([2.0, 0.3, 1.0]) + 1.0
    scale = jnp.array([2.0, 0.3, 1.0])
    new = jax.random.normal(k2, (32, 6, 3)) * jnp.array([3.0, 0.2, 1.5]) + 1.0 + 0.7 * scale
    st_old = model.set_normalizer(state, old, jnp.ones(32, bool), preserve=False)
    before = np.asarray(model.apply(st_old, old))
    st_new = model.set_normalizer(st_old, new, jnp.ones(32, bool), preserve=True)
    assert np.abs(np.asarray(st_new.x_mean - st_old.x_mean)).min() > 0.05  # the stats did move
    np.testing.assert_allclose(np.asarray(model.apply(st_new, old)), before, atol=2e-5, rtol=1e-4)
    # Without the correction the same step changes the function (what the old code did).
    st_plain = model.set_normalizer(st_old, new, jnp.ones(32, bool), preserve=False)
    assert np.abs(np.asarray(model.apply(st_plain, old)) - before).max() > 1e-2


# --- the reward fit schedule (B-Pref: epochs over all labels, early stop at 97 % accuracy) ---

E_FIT, B_FIT, H_FIT, D_FIT, CAP_FIT = 2, 4, 3, 2, 12


def _fit_setup(fit="epochs", max_epochs=5, updates=7, min_epochs=0, iteration_stop=False):
    import ml_collections

    from pbrl_jax.feedback.buffers import PreferenceBuffer
    from pbrl_jax.feedback.session import Feedback

    model = RewardModel(D_FIT, ensemble_size=E_FIT, hidden=(8,), batch_size=B_FIT)
    fb = Feedback(model, ml_collections.ConfigDict(dict(candidates_factor=1, queries_per_session=1)),
                  ml_collections.ConfigDict(dict(fit=fit, max_epochs=max_epochs, min_epochs=min_epochs,
                                                 updates_per_session=updates, iteration_stop=iteration_stop)))
    key_x, key_y = jax.random.split(jax.random.PRNGKey(3))
    pairs = jax.random.normal(key_x, (CAP_FIT, 2, H_FIT, D_FIT))
    label = (pairs[:, 1, :, 0].sum(-1) > pairs[:, 0, :, 0].sum(-1)).astype(jnp.float32)
    mask = jnp.array([True] * 6 + [False] * 3 + [True] * 3)  # 9 labelled pairs, 3 skipped in between
    prefs = PreferenceBuffer(pairs=pairs, label=label, mask=mask, size=jnp.int32(CAP_FIT))
    return model, fb, prefs


@pytest.fixture(scope="module")
def fit_epochs():
    model, fb, prefs = _fit_setup()
    fit = jax.jit(lambda st, prefs, lr, stop: fb.fit_reward(st, prefs, jax.random.PRNGKey(0), lr, stop))
    return model, fb, prefs, fit


def _adam_steps(state) -> int:
    return int(state.opt_state.inner_state[0].count)


def test_fit_runs_whole_epochs_of_ceil_labels_over_batch(fit_epochs):
    model, fb, prefs, fit = fit_epochs
    state = model.init(jax.random.PRNGKey(1), 1e-3)
    never = jnp.float32(2.0)  # accuracy can never exceed it: every epoch runs
    st, m = fit(state, prefs, jnp.float32(1e-3), never)
    assert int(m["reward_epochs"]) == 5
    assert _adam_steps(st) == 5 * 3  # 9 labelled pairs in batches of 4: 3 steps an epoch
    first = jnp.float32(-1.0)  # any accuracy exceeds it: stop after the first epoch
    st, m = fit(state, prefs, jnp.float32(1e-3), first)
    assert int(m["reward_epochs"]) == 1 and _adam_steps(st) == 3


def test_min_epochs_delays_the_early_stop_and_max_epochs_still_bounds():
    """``min_epochs`` 3 (RIME's least_reward_update + 2): an accuracy that stops B-Pref's fit after
    one epoch stops this one after three; one that never stops it still ends at max_epochs (5)."""
    model, fb, prefs = _fit_setup(min_epochs=3)
    fit = jax.jit(lambda st, stop: fb.fit_reward(st, prefs, jax.random.PRNGKey(0), jnp.float32(1e-3), stop))
    state = model.init(jax.random.PRNGKey(1), 1e-3)
    st, m = fit(state, jnp.float32(-1.0))
    assert int(m["reward_epochs"]) == 3 and _adam_steps(st) == 3 * 3
    st, m = fit(state, jnp.float32(2.0))
    assert int(m["reward_epochs"]) == 5 and _adam_steps(st) == 5 * 3


def test_fit_early_stop_uses_pooled_training_accuracy(fit_epochs):
    """With a zero learning rate the model never changes, so every epoch's pre-update accuracy
    is the members' accuracy on the labelled hard pairs, pooled over members (numpy reference):
    a stop threshold just below it ends the fit after one epoch, just above it never."""
    model, fb, prefs, fit = fit_epochs
    state = model.init(jax.random.PRNGKey(2), 0.0)
    logits = np.asarray(model.pair_logits(state, prefs.pairs))  # [E, P]
    m = np.asarray(prefs.mask)
    acc = ((logits > 0) == (np.asarray(prefs.label) > 0.5))[:, m].mean()
    assert 0.0 < acc < 1.0
    _, below = fit(state, prefs, jnp.float32(0.0), jnp.float32(acc - 1e-3))
    _, above = fit(state, prefs, jnp.float32(0.0), jnp.float32(acc + 1e-3))
    assert int(below["reward_epochs"]) == 1 and int(above["reward_epochs"]) == 5


def test_fit_ignores_unlabelled_slots(fit_epochs):
    """Skipped queries and unused slots carry no label: garbage in them changes nothing."""
    model, fb, prefs, fit = fit_epochs
    state = model.init(jax.random.PRNGKey(1), 1e-3)
    junk = prefs.replace(pairs=jnp.where(prefs.mask[:, None, None, None], prefs.pairs, 1e3),
                         label=jnp.where(prefs.mask, prefs.label, 0.5))
    a, ma = fit(state, prefs, jnp.float32(1e-3), jnp.float32(2.0))
    b, mb = fit(state, junk, jnp.float32(1e-3), jnp.float32(2.0))
    jax.tree.map(np.testing.assert_array_equal, a.params, b.params)


def test_fit_steps_mode_runs_a_fixed_number_of_steps():
    model, fb, prefs = _fit_setup(fit="steps", updates=7)
    st, m = jax.jit(lambda s: fb.fit_reward(s, prefs, jax.random.PRNGKey(0), 1e-3))(
        model.init(jax.random.PRNGKey(1), 1e-3))
    assert _adam_steps(st) == 7
    np.testing.assert_allclose(float(m["reward_epochs"]), 7 * B_FIT / 9, rtol=1e-6)


def _surf_iterations(max_epochs: int, labels: int, batch: int) -> list[int]:
    """Plain-Python replay of SURF's ``semi_train_reward`` index loop (alinlab/SURF
    reward_model_semi_dataaug.py): the size of each step's labelled batch."""
    sizes, start = [], 0
    for _ in range(int(np.ceil(max_epochs * labels / batch))):
        last = min(start + batch, labels)
        sizes.append(last - start)
        start = 0 if last == labels else start + batch
    return sizes


def test_iterations_mode_runs_surfs_ceil_reward_update_times_labels_over_batch_steps():
    """9 labels in batches of 4, max_epochs 5: SURF's loop runs ceil(5 × 9 / 4) = 12 steps of
    4, 4, 1, 4, 4, 1, … labels (not 5 passes = 15 steps); with 3 labels ≤ the batch, every step is
    one pass of all of them and the steps are ceil(5 × 3 / 4) = 4."""
    model, fb, prefs = _fit_setup(fit="iterations", max_epochs=5)
    state = model.init(jax.random.PRNGKey(1), 1e-3)
    fit = jax.jit(lambda st, prefs: fb.fit_reward(st, prefs, jax.random.PRNGKey(0), 1e-3, jnp.float32(-1.0)))
    st, m = fit(state, prefs)
    ref = _surf_iterations(5, 9, B_FIT)
    assert len(ref) == 12 and ref[:3] == [4, 4, 1]
    assert _adam_steps(st) == len(ref)  # stop_accuracy −1 does not stop it: iteration_stop is off
    np.testing.assert_allclose(float(m["reward_epochs"]), 12 / 3, rtol=1e-6)
    few = prefs.replace(mask=jnp.arange(CAP_FIT) < 3)
    st, m = fit(state, few)
    assert _adam_steps(st) == len(_surf_iterations(5, 3, B_FIT)) == 4
    np.testing.assert_allclose(float(m["reward_epochs"]), 4.0, rtol=1e-6)


def test_iterations_mode_with_qpas_stop_ends_at_the_pooled_running_accuracy():
    """QPA's ``train_reward_iter`` breaks after the first step whose accuracy pooled over all the
    session's steps so far reaches the threshold (``>=``). With 3 labels (one batch, every step
    the same pairs) and a zero learning rate, every step's accuracy is the members' pooled
    accuracy a on those 3 (numpy): a threshold of a stops after one step, one just above a runs
    all ceil(5 × 3 / 4) = 4 steps."""
    model, fb, prefs = _fit_setup(fit="iterations", max_epochs=5, iteration_stop=True)
    state = model.init(jax.random.PRNGKey(2), 0.0)
    logits = np.asarray(model.pair_logits(state, prefs.pairs))  # [E, P]
    right = (logits > 0) == (np.asarray(prefs.label) > 0.5)
    first = next(i for i in range(CAP_FIT - 2) if 0.0 < right[:, i:i + 3].mean() < 1.0)
    acc = right[:, first:first + 3].mean()
    three = prefs.replace(mask=(jnp.arange(CAP_FIT) >= first) & (jnp.arange(CAP_FIT) < first + 3))
    fit = jax.jit(lambda stop: fb.fit_reward(state, three, jax.random.PRNGKey(0), jnp.float32(0.0), stop))
    st, _ = fit(jnp.float32(acc))
    assert _adam_steps(st) == 1
    st, _ = fit(jnp.float32(acc + 1e-3))
    assert _adam_steps(st) == 4


def test_renormalize_modes_of_a_session_fit():
    """refit: the statistics follow each session's segments; freeze: they stay those of the
    first session; preserve: they follow and r̂ on old data is unchanged by the step."""
    import ml_collections

    from pbrl_jax.feedback.buffers import PreferenceBuffer
    from pbrl_jax.feedback.session import Feedback, FeedbackState, Segments

    model = RewardModel(D_FIT, ensemble_size=E_FIT, hidden=(8,), batch_size=B_FIT)
    k0, k1 = jax.random.split(jax.random.PRNGKey(21))
    seg0 = Segments(x=jax.random.normal(k0, (8, H_FIT, D_FIT)), gt=jnp.zeros((8, H_FIT)),
                    valid=jnp.ones(8, bool), count=jnp.int32(8))
    seg1 = seg0._replace(x=jax.random.normal(k1, (8, H_FIT, D_FIT)) * 2.0 + 1.0)
    prefs = PreferenceBuffer.create(4, H_FIT, D_FIT)  # no labels: the fit is a no-op
    hp = types.SimpleNamespace(reward_lr=jnp.float32(1e-3), reward_stop_acc=0.97)
    stats = {}
    for mode in ("refit", "freeze", "preserve"):
        fb = Feedback(model, ml_collections.ConfigDict(dict(candidates_factor=1, queries_per_session=1)),
                      ml_collections.ConfigDict(dict(fit="epochs", max_epochs=2, updates_per_session=1,
                                                     renormalize=mode)))
        st = FeedbackState(reward=model.init(jax.random.PRNGKey(0), 1e-3), prefs=prefs,
                           labels_used=jnp.int32(0))
        st, _ = fb.fit(st, seg0, hp, jax.random.PRNGKey(1), jnp.int32(0))
        before = model.apply(st.reward, seg0.x)
        st, _ = fb.fit(st, seg1, hp, jax.random.PRNGKey(2), jnp.int32(1))
        stats[mode] = (np.asarray(st.reward.x_mean), np.asarray(model.apply(st.reward, seg0.x) - before))
    first = np.asarray(seg0.x).reshape(-1, D_FIT).mean(0)
    second = np.asarray(seg1.x).reshape(-1, D_FIT).mean(0)
    np.testing.assert_allclose(stats["freeze"][0], first, atol=1e-5)
    np.testing.assert_allclose(stats["refit"][0], second, atol=1e-5)
    np.testing.assert_allclose(stats["preserve"][0], second, atol=1e-5)
    assert np.abs(stats["freeze"][1]).max() == 0.0
    assert np.abs(stats["preserve"][1]).max() < 1e-4
    assert np.abs(stats["refit"][1]).max() > 1e-2
