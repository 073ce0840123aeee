"""SURF, RIME, RUNE, QPA and the temporal crop (``pbrl_jax.methods``): each mechanism against a
hand-computed or plain-numpy reference, RIME's warm start off = today's RIME bit for bit (the
methods off = today's learners: test_pebble.py), and a sweep over a method's traced coefficient =
one compile."""

import math
import os

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pandas as pd
import pytest
from conftest import (
    DATA,
    XLA_DEFAULTS,
    assert_equals_a_golden_variant,
    golden_runs,
    tiny_config,
    tiny_pebble_config,
)

import pbrl_jax
from pbrl_jax import methods
from pbrl_jax.config import ConfigError, hparams_from_config, traced_fields
from pbrl_jax.feedback import teachers
from pbrl_jax.feedback.buffers import ReplayBuffer
from pbrl_jax.feedback.reward_model import RewardModel
from pbrl_jax.feedback.session import Feedback, FeedbackState, Segments, fit_hook_names
from pbrl_jax.learners import exploration
from pbrl_jax.methods import crop, qpa, rime, rune, surf

GOLDEN_RIME = os.path.join(DATA, "golden_rime_run.json")


# --- temporal crop ------------------------------------------------------------------------------
def test_crops_are_one_window_per_segment_of_a_shared_length_inside_the_stored_segment():
    h, r, stored = 10, 3, 16  # window 3 on each side
    m = np.asarray(crop.crop_mask(jax.random.PRNGKey(0), (500,), stored, h, r))  # [500, 2, S]
    assert m.shape == (500, 2, stored) and set(np.unique(m)) <= {0.0, 1.0}
    lengths = m.sum(-1)
    np.testing.assert_array_equal(lengths[:, 0], lengths[:, 1])  # one length per pair
    assert lengths.min() == h - r and lengths.max() == h + r  # every length of the range occurs
    for row in m.reshape(-1, stored):  # one contiguous run of ones inside [0, S)
        on = np.flatnonzero(row)
        assert on[-1] - on[0] + 1 == len(on) and on[0] >= 0 and on[-1] < stored
    starts = np.argmax(m > 0, axis=-1)
    assert (starts[:, 0] != starts[:, 1]).any()  # the two segments move independently


# --- SURF ---------------------------------------------------------------------------------------
def test_pseudo_labels_are_exactly_the_pairs_above_the_threshold():
    logits = jnp.array([-5.0, -0.1, 0.0, 0.3, 2.0, 4.6, 4.5])
    label, confident = surf.pseudo_labels(logits, 0.99)
    p = 1 / (1 + np.exp(-np.asarray(logits, np.float64)))
    np.testing.assert_array_equal(np.asarray(confident), np.maximum(p, 1 - p) >= 0.99)
    np.testing.assert_array_equal(np.asarray(label), (p > 0.5).astype(np.float32))
    assert list(np.asarray(confident)) == [True, False, False, False, False, True, False]


def test_surf_loss_matches_a_numpy_reference():
    """Per member: pseudo-labels from its own core-step returns, cross-entropy of its cropped
    returns on the confident pairs, mean over the valid pairs."""
    e, u, h, w, d = 2, 6, 4, 1, 3
    s = h + 2 * w
    rm = RewardModel(d, ensemble_size=e, hidden=(8,), batch_size=4)
    state = rm.init(jax.random.PRNGKey(0), jnp.float32(1e-3))
    x = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (e, u, 2, s, d))
    valid = jnp.array([[True] * 5 + [False], [True] * 6])
    steps = crop.crop_mask(jax.random.PRNGKey(2), (e, u), s, h, 1)
    got = np.asarray(surf.unlabelled_loss(rm, state, state.params, x, valid, w, h, 0.6, steps))
    r = np.asarray(rm.apply(state, x.reshape(-1, d)), np.float64)  # [E, E·U·2·S]: every member on all
    r = r.reshape(e, e, u, 2, s)[np.arange(e), np.arange(e)]  # member i on its own pairs [E, U, 2, S]
    core = r[..., w:w + h].sum(-1)
    p = 1 / (1 + np.exp(-(core[..., 1] - core[..., 0])))
    conf, lab = np.maximum(p, 1 - p) >= 0.6, (p > 0.5).astype(np.float64)
    aug = (r * np.asarray(steps)).sum(-1)
    q = 1 / (1 + np.exp(-(aug[..., 1] - aug[..., 0])))
    ce = -(lab * np.log(q) + (1 - lab) * np.log(1 - q))
    want = (ce * conf * np.asarray(valid)).sum(-1) / np.asarray(valid).sum(-1)
    assert conf.any() and not conf.all()  # the threshold separates the drawn pairs
    np.testing.assert_allclose(got, want, rtol=2e-5)


# --- RIME ---------------------------------------------------------------------------------------
def _rime_hp(**kw):
    f = {"alpha": 0.5, "beta_init": 3.0, "beta_min": 1.0, "decay_passes": 30.0, "tau": 0.001,
         "warm_start_lr": 3e-4, "lr_warmup_passes": 0.0, **kw}
    return rime.RIMEHParams(**{k: jnp.float32(v) for k, v in f.items()})


def test_pebble_surf_draws_its_unlabelled_factor_of_segments(tiny_pebble):
    """SURF's inv_label_ratio: a PEBBLE session draws 2 × unlabelled_factor × Q recent segments
    (at least the 2 × candidates it draws without SURF)."""
    c = methods.apply(tiny_pebble_config(), "surf")
    q, cand = c.feedback.queries_per_session, c.feedback.candidates_factor
    c.surf.unlabelled_factor = cand + 3
    program = pbrl_jax.make_train(c)
    assert program.fb.num_segments == 2 * (cand + 3) * q
    segs = program.recent_segments(tiny_pebble.initial_state, jax.random.PRNGKey(1))  # its buffer only
    assert segs.x.shape[0] == int(segs.count) == 2 * (cand + 3) * q
    c.surf.unlabelled_factor = 1
    assert pbrl_jax.make_train(c).fb.num_segments == 2 * cand * q


def test_rime_keeps_and_flips_exactly_the_pairs_its_thresholds_select():
    st = rime.RIMEState.create().replace(max=jnp.float32(0.5), var=jnp.float32(0.2), passes=jnp.float32(15.0))
    # β_15 = 3 − 2·15/30 = 2; lower threshold = −ln 0.5 + 0.5·0.5 + min(2·0.2, 3) = 1.3431…
    threshold = -math.log(0.5 + 1e-8) + 0.25 + 0.4
    losses = jnp.array([0.1, 1.34, 1.35, 7.0, 6.8, 0.2, 9.0])
    labelled = jnp.array([True, True, True, True, True, False, False])
    trusted, flipped, thr = rime.select(losses, labelled, st, _rime_hp())
    assert float(thr) == pytest.approx(threshold, rel=1e-6)
    assert list(np.asarray(trusted)) == [True, True, False, False, False, False, False]
    assert list(np.asarray(flipped)) == [False, False, False, True, False, False, False]  # > −ln τ = 6.908
    # the variance term is capped at 3, and β does not fall below beta_min
    st2 = st.replace(var=jnp.float32(100.0), passes=jnp.float32(1000.0))
    _, _, thr2 = rime.select(losses, labelled, st2, _rime_hp())
    assert float(thr2) == pytest.approx(-math.log(0.5 + 1e-8) + 0.25 + 3.0, rel=1e-6)


def test_rime_statistics_follow_the_reference_running_update():
    """RIME's RunningMeanStd(mode='fixed', lr=0.1) on the trusted losses, in plain Python."""
    mean, var, mx, count = 0.0, 1.0, 0.0, 0
    st = rime.RIMEState.create()
    rng = np.random.default_rng(0)
    for _ in range(4):
        values = rng.uniform(0, 2, 9)
        mask = rng.uniform(size=9) < 0.7
        st = rime.update_stats(st, jnp.asarray(values, jnp.float32), jnp.asarray(mask), 0.1)
        v = values[mask]
        bm, bv, n = v.mean(), v.var(), len(v)
        delta, total = bm - mean, count + n
        var = (var * count + bv * n + delta**2 * count * n / total) / total
        mean, mx, count = mean + 0.1 * delta, mx + 0.1 * (v.max() - mx), total
    np.testing.assert_allclose([st.mean, st.var, st.max, st.count], [mean, var, mx, count], rtol=1e-5)
    same = rime.update_stats(st, jnp.ones(9), jnp.zeros(9, bool), 0.1)  # an empty mask changes nothing
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(np.array_equal(a, b, equal_nan=True)), same, st))


def test_rime_prepare_drops_and_flips_pairs_of_a_noisy_buffer():
    """A buffer whose labels are the model's own choices but for its two most confident pairs,
    flipped: the prepared pass trains on 1 − y for exactly those two and keeps the pairs whose loss
    is under the lower threshold (τ is set between the two groups' losses)."""
    from pbrl_jax.feedback.buffers import PreferenceBuffer
    from pbrl_jax.feedback.session import FitContext

    d, h, p = 2, 6, 8
    rm = RewardModel(d, ensemble_size=2, hidden=(4,), batch_size=4)
    state = rm.init(jax.random.PRNGKey(0), jnp.float32(1e-3))
    pairs = 20.0 * jax.random.normal(jax.random.PRNGKey(1), (p, 2, h, d))
    logits = np.asarray(rm.pair_logits(state, pairs))
    noisy = (logits.mean(0) > 0).astype(np.float32)
    wrong = np.argsort(-np.abs(logits.mean(0)))[:2]
    noisy[wrong] = 1 - noisy[wrong]
    losses = np.asarray(rime.pair_losses(jnp.asarray(logits), jnp.asarray(noisy)))
    right = np.setdiff1d(np.arange(p), wrong)
    assert losses[wrong].min() > losses[right].max()  # the construction separates the two groups
    tau = math.exp(-(losses[wrong].min() + losses[right].max()) / 2)
    prefs = PreferenceBuffer(pairs=pairs, label=jnp.asarray(noisy), mask=jnp.ones(p, bool), size=jnp.int32(p))
    ctx = FitContext(rm=rm, state=state, segs=None, prefs=prefs, core=0, horizon=h)
    hook = rime.RIME(ml_collections.ConfigDict({"rime": {"stats_rate": 0.1}}))
    hp = type("HP", (), {"extra": {"rime": _rime_hp(tau=tau)}})()
    st = hook.init_state().replace(max=jnp.float32(1.0), var=jnp.float32(0.1))
    lower = -math.log(1.0 + 1e-8) + 0.5 * 1.0 + min(3.0 * 0.1, 3.0)  # β_0 = 3
    labels, weights, st = hook.prepare(None, hp, ctx, prefs.label, jnp.ones(p), st)
    trusted, flipped = losses < lower, losses > -math.log(tau)
    assert list(np.flatnonzero(flipped)) == sorted(wrong)
    np.testing.assert_array_equal(np.asarray(weights), (trusted | flipped).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(labels), np.where(flipped, 1 - noisy, noisy))
    assert float(st.passes) == 1.0 and float(st.flipped) == pytest.approx(2 / p)
    assert float(st.trusted) == pytest.approx(trusted.mean())


def test_rime_warms_the_learning_rate_up_over_its_first_passes():
    """``rime.lr_warmup_passes`` W = 4 (RIME's constant schedule with warm-up, stepped once a
    pass): pass i trains at min(1, i / W) of the rate. Pass 0 leaves the parameters as they were;
    pass 2 gives the bits of a fit at half the rate without warm-up; from pass 4 on the full rate."""
    from pbrl_jax.feedback.buffers import PreferenceBuffer

    d, h, p = 3, 4, 10
    cfg = ml_collections.ConfigDict({
        "feedback": dict(candidates_factor=1, queries_per_session=1, segment_length=h),
        "reward_model": dict(fit="steps", max_epochs=1, updates_per_session=3, fit_hooks=()),
        "rime": dict(enabled=True, stats_rate=0.1)})
    rm = RewardModel(d, ensemble_size=2, hidden=(8,), batch_size=4)
    fb = Feedback(rm, cfg.feedback, cfg.reward_model, config=cfg)
    pairs = jax.random.normal(jax.random.PRNGKey(1), (p, 2, h, d))
    label = (pairs[:, 1, :, 0].sum(-1) > pairs[:, 0, :, 0].sum(-1)).astype(jnp.float32)
    prefs = PreferenceBuffer(pairs=pairs, label=label, mask=jnp.ones(p, bool), size=jnp.int32(p))
    state = rm.init(jax.random.PRNGKey(0), jnp.float32(1e-2))

    @jax.jit
    def fit(passes, warmup, lr):
        hp = type("HP", (), {"extra": {"rime": _rime_hp(lr_warmup_passes=warmup)}})()
        hs = (rime.RIMEState.create().replace(passes=passes),)
        return fb._fit(state, prefs, jax.random.PRNGKey(2), lr, 0.97, hp, None, hs)[0].params

    f32 = jnp.float32
    same = lambda a, b: jax.tree.all(jax.tree.map(lambda x, y: bool(np.array_equal(x, y)), a, b))
    assert same(fit(f32(0), f32(4), f32(1e-2)), state.params)  # pass 0: rate 0
    assert not same(fit(f32(0), f32(0), f32(1e-2)), state.params)  # no warm-up: it trains
    assert same(fit(f32(2), f32(4), f32(1e-2)), fit(f32(2), f32(0), f32(5e-3)))
    assert same(fit(f32(7), f32(4), f32(1e-2)), fit(f32(7), f32(0), f32(1e-2)))


def test_rime_preset_takes_rimes_reward_schedule():
    """RIME's Meta-World scripts: reward_update 10, least_reward_update 5 (stop above 0.98 once
    epoch > 5, i.e. from the 7th pass), warm-up int(max_feedback / reward_batch × 5 / 3 + 0.5)."""
    c = tiny_pebble_config()  # 390 labels, 80 a session
    r = methods.apply(c, "rime")
    assert (r.reward_model.fit, r.reward_model.max_epochs, r.reward_model.min_epochs) == ("epochs", 10, 7)
    assert r.reward_model.stop_accuracy == 0.98
    assert r.rime.lr_warmup_passes == float(int(390 / 80 * 5 / 3 + 0.5)) == 8.0
    assert c.reward_model.fit == "steps" and c.rime.lr_warmup_passes == 0.0  # the input is untouched
    pbrl_jax.validate(r)


# --- RIME's warm start ---------------------------------------------------------------------------
def _welford(mean, var, count, x):
    """exploration.RunningMeanStd.update in plain numpy (float64)."""
    n, bm, bv = x.size, x.mean(), x.var()
    delta, total = bm - mean, count + n
    return mean + delta * n / total, (var * count + bv * n + delta**2 * count * n / total) / total, total


def test_rime_warm_start_loss_and_targets_match_numpy():
    """The MSE of every member onto RIME's normalised bonus, (b − μ) / max(μ − b_min, b_max − μ)
    with running μ, b_min, b_max, on constructed batches against plain numpy."""
    e, b, d = 3, 16, 4
    rm = RewardModel(d, ensemble_size=e, hidden=(8,), batch_size=4)
    state = rm.init(jax.random.PRNGKey(0), jnp.float32(1e-3))
    state = state._replace(x_mean=jnp.array([0.5, -1.0, 0.0, 2.0]), x_std=jnp.array([2.0, 1.0, 0.5, 1.0]))
    x = 2.0 * jax.random.normal(jax.random.PRNGKey(1), (b, d))
    rng = np.random.default_rng(0)
    bonuses = [rng.uniform(0.5, 2.0, b), np.concatenate([rng.uniform(0.2, 1.0, b - 1), [4.0]])]
    st, mean, var, count, low, high = rime.WarmStartState.create(), 0.0, 1.0, 1e-4, np.inf, -np.inf
    targets_of = jax.jit(rime.warm_start_targets)
    for bonus in bonuses:
        targets, st = targets_of(jnp.asarray(bonus, jnp.float32), st)
        mean, var, count = _welford(mean, var, count, bonus)
        low, high = min(low, bonus.min()), max(high, bonus.max())
        want = (bonus - mean) / max(mean - low, high - mean)
        np.testing.assert_allclose(np.asarray(targets), want, rtol=1e-5, atol=1e-6)
        assert np.abs(want).max() == pytest.approx(1.0)  # each batch holds a running extreme here
    np.testing.assert_allclose([st.stats.mean, st.stats.var, st.low, st.high], [mean, var, low, high],
                               rtol=1e-5)
    loss_of = jax.jit(lambda reward, t: rm.regression_loss(reward.params, rm.normalize(reward, x), t))
    got = float(loss_of(state, jnp.asarray(want, jnp.float32)))
    r = np.asarray(jax.jit(rm.apply)(state, x), np.float64)  # [E, B]
    assert got == pytest.approx(((r - want) ** 2).mean(-1).sum(), rel=1e-5)
    # one warm-start step: the loss before the step, at the given learning rate, params moved
    before, b0 = rime.WarmStartState.create(), jnp.asarray(bonuses[0], jnp.float32)
    new, _, loss = jax.jit(lambda *a: rime.warm_start_step(rm, *a))(state, before, x, b0, jnp.float32(5e-3))
    t0, _ = targets_of(b0, before)
    assert float(loss) == pytest.approx(float(loss_of(state, t0)))
    assert float(new.opt_state.hyperparams["learning_rate"]) == pytest.approx(5e-3)
    assert float(loss_of(new, t0)) < float(loss)


def _warm_pebble_config():
    c = tiny_pebble_config()
    c.rime.enabled = c.rime.warm_start = True
    return c


def test_rime_warm_start_aligns_the_reward_model_with_the_pretraining_bonus(tiny_pebble):
    """PEBBLE's warm-start iterations on a buffer of states with uneven density: the ensemble
    mean r̂ correlates with the k-NN bonus of the buffered states (against all of them) more than
    at initialisation, and its MSE onto the normalised bonus falls."""
    c = _warm_pebble_config()
    program = pbrl_jax.make_train(c)
    hp = hparams_from_config(c)
    ts = tiny_pebble.initial_state_for(program, hp)
    (hook,) = program.hooks
    assert isinstance(hook, rime.WarmStart) and isinstance(ts.hook_states[0], rime.WarmStartState)
    rows, n, o, a = 64, c.num_envs, program.obs_dim, program.act_dim
    k_obs, k_scale, k_act = jax.random.split(jax.random.PRNGKey(1), 3)
    obs = jax.random.normal(k_obs, (rows, n, o)) * jnp.exp(0.7 * jax.random.normal(k_scale, (rows, n, 1)))
    act = jax.random.uniform(k_act, (rows, n, a), minval=-1.0, maxval=1.0)
    z = jnp.zeros((rows, n))
    ts = ts.replace(buffer=ts.buffer.add(obs, act, obs, z, z.astype(bool), z.astype(bool)))
    flat_obs, flat_x = obs.reshape(-1, o), jnp.concatenate([obs, act], -1).reshape(-1, o + a)
    bonus = np.asarray(exploration.knn_distance(flat_obs, flat_obs, c.pebble.knn_k), np.float64)
    target = (bonus - bonus.mean()) / max(bonus.mean() - bonus.min(), bonus.max() - bonus.mean())

    def fit_to_bonus(reward):
        r_hat = np.asarray(program.rm.predict(reward, flat_x)[0], np.float64)
        return np.corrcoef(r_hat, bonus)[0, 1], np.mean((r_hat - target) ** 2)

    corr0, mse0 = fit_to_bonus(ts.reward)
    warm = jax.jit(hook.after_update)
    state, reward = ts.hook_states[0], ts.reward
    it = jnp.int32(program.random_iters)  # a pre-training iteration
    for i in range(2):  # 2 pre-training iterations: 2 × 5 × 40 MSE steps
        state, reward, m = warm(state, reward, ts.buffer, hp, jax.random.PRNGKey(10 + i), it)
        assert np.isfinite(float(m["warm_start_loss"]))
    ts = ts.replace(reward=reward, hook_states=(state,))
    outside = warm(state, reward, ts.buffer, hp, jax.random.PRNGKey(9), jnp.int32(program.pretrain_end))
    assert np.isnan(float(outside[2]["warm_start_loss"]))  # after pre-training: nothing happens
    same = zip(jax.tree.leaves(outside[1]), jax.tree.leaves(reward), strict=True)
    assert all(np.array_equal(a, b) for a, b in same)
    corr1, mse1 = fit_to_bonus(ts.reward)
    print(f"warm start: corr {corr0:.3f} -> {corr1:.3f}, mse {mse0:.4f} -> {mse1:.4f}")
    assert corr1 > corr0 and corr1 > 0 and mse1 < mse0
    assert float(state.low) >= 0 and float(state.high) > float(state.low)


def test_the_first_session_keeps_a_warm_started_reward_model():
    """With ``warm_started`` the first session's input standardisation preserves r̂ (a fit at
    learning rate 0 then leaves it unchanged); the cold first session's statistics change it."""
    h, d, s_count = 4, 3, 12
    cfg = ml_collections.ConfigDict({
        "feedback": dict(budget=6, queries_per_session=3, candidates_factor=2, query_method="uniform",
                         segment_length=h, source="scripted"),
        "reward_model": dict(fit="steps", max_epochs=1, updates_per_session=2, fit_hooks=())})
    rm = RewardModel(d, ensemble_size=2, hidden=(8,), batch_size=4)
    x = 3.0 + 2.0 * jax.random.normal(jax.random.PRNGKey(0), (s_count, h, d))
    segs = Segments(x=x, gt=jnp.zeros((s_count, h)), valid=jnp.ones(s_count, bool), count=jnp.int32(s_count))
    hp = type("HP", (), {"teacher": teachers.preset("oracle"), "reward_lr": jnp.float32(0.0),
                         "reward_stop_acc": 0.97, "extra": {}})()
    probe = x.reshape(-1, d)
    fb = Feedback(rm, cfg.feedback, cfg.reward_model, config=cfg, warm_started=True)
    st = FeedbackState(reward=rm.init(jax.random.PRNGKey(1), jnp.float32(0.0)), prefs=fb.create_prefs(d),
                       labels_used=jnp.int32(0), hooks=())
    @jax.jit
    def first_session(st):  # fb.session with its pieces: the labelled state and the fitted one
        q = fb.select(st, segs, (jax.random.PRNGKey(2), jax.random.PRNGKey(3)), jnp.int32(0))
        st = fb.record(st, q, fb.source.label(jax.random.PRNGKey(4), hp, q))
        return st, fb.fit(st, segs, hp, jax.random.PRNGKey(5), jnp.int32(0))[0]

    st, new = first_session(st)
    assert int(st.prefs.mask.sum()) == 3  # labels to fit
    before = np.asarray(rm.apply(st.reward, probe))
    np.testing.assert_allclose(np.asarray(rm.apply(new.reward, probe)), before, rtol=1e-4, atol=1e-5)
    # what a cold first session does instead (the learners' path, covered by the golden runs)
    cold = rm.set_normalizer(st.reward, segs.x, segs.valid, preserve=False)
    assert np.abs(np.asarray(rm.apply(cold, probe)) - before).max() > 1e-2


def test_rime_warm_start_is_pebbles_and_needs_its_pretraining():
    c = tiny_config()
    c.rime.enabled = c.rime.warm_start = True
    with pytest.raises(ConfigError, match="rime.warm_start is PEBBLE's"):
        pbrl_jax.validate(c)
    ppo = methods.apply(tiny_config(), "rime")  # the preset: the filter only on PrefPPO
    assert ppo.rime.enabled and not ppo.rime.warm_start
    pbrl_jax.validate(ppo)
    assert methods.apply(tiny_pebble_config(), "rime").rime.warm_start  # RIME's setting on PEBBLE
    c = _warm_pebble_config()
    c.pebble.pretrain_steps = 0
    with pytest.raises(ConfigError, match="rime.warm_start needs PEBBLE's unsupervised pre-training"):
        pbrl_jax.validate(c)
    gt = _warm_pebble_config()
    gt.reward_source = "ground_truth"  # no reward model to warm-start: allowed, and nothing happens
    pbrl_jax.validate(gt)
    assert not pbrl_jax.make_train(gt).hooks
    off = tiny_pebble_config()
    off.rime.warm_start = True  # RIME itself off
    pbrl_jax.validate(off)
    assert not rime.warm_starts(off) and not pbrl_jax.make_train(off).hooks


def _rime_golden_config():
    """Tiny PEBBLE + RIME, 40 iterations: pre-training in 5 … 24, sessions of 80 at 25 and 35."""
    c = tiny_pebble_config()
    c.rime.enabled = True
    c.total_env_steps, c.eval_every, c.feedback.session_every, c.feedback.budget = 3200, 20, 10, 160
    return c


def test_rime_without_its_warm_start_is_todays_rime_bit_for_bit():
    """``rime.warm_start = False``: the run equals, bit for bit, that of the code before the warm
    start existed (``tests/data/golden_rime_run.json``, written by the commit it names)."""
    c = _rime_golden_config()
    assert not c.rime.warm_start
    program = pbrl_jax.make_train(c)
    train = jax.jit(program.train, compiler_options=XLA_DEFAULTS)  # golden bits
    _, m = train(jax.random.PRNGKey(0), hparams_from_config(c))
    assert_equals_a_golden_variant(GOLDEN_RIME, {"pebble_rime": golden_runs(m)})


# --- RUNE ---------------------------------------------------------------------------------------
def test_rune_weight_decays_as_beta0_times_one_minus_rho_to_the_t():
    hp = rune.RUNEHParams(beta0=jnp.float32(0.05), rho=jnp.float32(1e-3))
    for t in (0, 1, 10, 2000):
        base = float(np.float32(1.0) - np.float32(1e-3))  # ρ is a float32 leaf
        want = float(np.float32(0.05)) * base**t
        assert float(rune.weight(hp, jnp.int32(t))) == pytest.approx(want, rel=1e-5)


def test_pebble_batches_under_rune_get_the_ensemble_std_times_the_decayed_weight(tiny_pebble):
    c = tiny_pebble_config()
    c.rune.enabled, c.rune.beta0, c.rune.rho = True, 0.5, 1e-4
    program = pbrl_jax.make_train(c)
    hp = hparams_from_config(c)
    ts = tiny_pebble.initial_state_for(program, hp)
    shapes = [(program.obs_dim,), (program.act_dim,), (program.obs_dim,), ()]
    obs, act, nxt, gt = (jax.random.normal(jax.random.PRNGKey(i), (8, c.num_envs) + shape)
                         for i, shape in enumerate(shapes))
    no = jnp.zeros((8, c.num_envs), bool)
    buf = ts.buffer.add(obs, act, nxt, gt, no, no)
    ts = ts.replace(buffer=buf, env_steps=jnp.int32(3000))
    it = jnp.int32(program.pretrain_end + 1)  # training on the learned reward
    batch, _, _ = program.sample_batch(ts, hp, jax.random.PRNGKey(5), it, ts.entropy_stats)
    mean, std = program.rm.predict(ts.reward, jnp.concatenate([batch.obs, batch.action], -1))
    beta = 0.5 * float(np.float32(1.0) - np.float32(1e-4)) ** 3000  # ρ is a float32 leaf
    np.testing.assert_allclose(batch.reward, mean + beta * std, rtol=1e-5, atol=1e-7)
    assert float(jnp.abs(std).max()) > 0


# --- QPA ----------------------------------------------------------------------------------------
def _tagged_buffer(rows=40, envs=3, written=37):
    """A replay buffer whose obs[..., 0] is the write index of the row (0 = oldest)."""
    buf = ReplayBuffer.create(rows, envs, 2, 1)
    t = jnp.arange(written, dtype=jnp.float32)
    obs = jnp.broadcast_to(t[:, None, None], (written, envs, 2))
    z = jnp.zeros((written, envs))
    for lo in range(0, written, 10):  # several writes (≤ capacity each)
        hi = min(lo + 10, written)
        buf = buf.add(obs[lo:hi], jnp.zeros((hi - lo, envs, 1)), obs[lo:hi], z[lo:hi], z[lo:hi].astype(bool),
                      z[lo:hi].astype(bool))
    return buf, written


def test_qpa_hybrid_rows_come_from_the_newest_window():
    buf, written = _tagged_buffer()
    row, env = buf.sample_recent_index(jax.random.PRNGKey(0), 400, 7)
    tags = np.asarray(buf.obs[row, env, 0])
    assert tags.min() == written - 7 and tags.max() == written - 1  # exactly the 7 newest, all of them


def test_pebble_qpa_queries_and_hybrid_batches_use_the_window(tiny_pebble):
    c = tiny_pebble_config()
    c.qpa.enabled, c.qpa.window, c.qpa.hybrid_fraction = True, 30, 0.25
    program = pbrl_jax.make_train(c)
    hp = hparams_from_config(c)
    ts = tiny_pebble.initial_state_for(program, hp)
    n, envs = 120, c.num_envs
    tag = jnp.broadcast_to(jnp.arange(n, dtype=jnp.float32)[:, None, None], (n, envs, program.obs_dim))
    buf = ts.buffer
    for lo in range(0, n, 40):
        z = jnp.zeros((40, envs))
        buf = buf.add(tag[lo:lo + 40], jnp.zeros((40, envs, program.act_dim)), tag[lo:lo + 40], z,
                      z.astype(bool), z.astype(bool))
    ts = ts.replace(buffer=buf)
    segs = program.recent_segments(ts, jax.random.PRNGKey(1))
    seg_tags = np.asarray(segs.x[..., 0])[np.asarray(segs.valid)]
    assert seg_tags.min() >= n - 30  # queries only from the newest 30 rows
    batch, _, _ = program.sample_batch(ts, hp, jax.random.PRNGKey(2), jnp.int32(0), ts.entropy_stats)
    k = qpa.hybrid_count(c)
    assert k == round(0.25 * c.sac.batch_size)
    assert np.asarray(batch.obs[:k, 0]).min() >= n - 30  # the hybrid part: from the window
    assert np.asarray(batch.obs[k:, 0]).min() < n - 30  # the rest: from the whole buffer
    # once the budget is asked, QPA's plain `agent.update`: the whole batch uniform over the buffer
    spent = ts.replace(labels_used=jnp.int32(c.feedback.budget))
    batch, _, _ = program.sample_batch(spent, hp, jax.random.PRNGKey(2), jnp.int32(0), ts.entropy_stats)
    row, env = spent.buffer.sample_index(jax.random.split(jax.random.PRNGKey(2))[0], c.sac.batch_size)
    np.testing.assert_array_equal(np.asarray(batch.obs), np.asarray(spent.buffer.obs[row, env]))
    assert np.asarray(batch.obs[:, 0]).min() < n - 30


def test_prefppo_qpa_queries_come_from_the_newest_pool_slots():
    idx = np.asarray(qpa.newest_slots(jnp.int32(3), 10, 4))
    assert list(idx) == [2, 1, 0, 9]
    c = tiny_config()
    c.qpa.enabled, c.qpa.window = True, 2 * c.rollout_length  # two iterations' segments
    k = 2 * c.feedback.segments_per_iter
    assert qpa.recent_slots(c) == k
    program = pbrl_jax.make_train(c)
    ts = jax.eval_shape(program.init, jax.random.PRNGKey(0), hparams_from_config(c))
    pool = ts.pool
    cap, s, d = pool.x.shape
    tag = jnp.arange(cap, dtype=jnp.float32)  # slot i's segments carry i
    ptr = 5  # the newest write was slot 4: the k newest are 4, 3, …, wrapping to the end
    full = pool.replace(x=jnp.broadcast_to(tag[:, None, None], (cap, s, d)), gt_reward=jnp.zeros((cap, s)),
                        valid=jnp.ones(cap, bool), ptr=jnp.int32(ptr), count=jnp.int32(cap))
    segs = program.segments(ts.replace(pool=full))  # what a session's queries are drawn from
    np.testing.assert_array_equal(np.asarray(segs.x[:, 0, 0]), (ptr - 1 - np.arange(k)) % cap)
    assert int(segs.count) == k


# --- composition, validation, off = today, one compile per static structure --------------------
def test_methods_switch_on_their_hooks_and_validate():
    c = tiny_pebble_config()
    assert fit_hook_names(c) == () and "surf.threshold" not in traced_fields(c)
    c.crop.enabled, c.surf.enabled, c.rime.enabled = True, True, True
    assert fit_hook_names(c) == ("temporal_crop", "rime", "surf")  # augment, filter, extra loss
    assert {"surf.threshold", "surf.weight", "rime.alpha", "rime.tau"} <= set(traced_fields(c))
    assert set(hparams_from_config(c).extra) == {"surf", "rime"}
    c.surf.threshold, c.crop.range, c.crop.window = 1.5, 20, 3
    with pytest.raises(ConfigError) as e:
        pbrl_jax.validate(c)
    assert "surf.threshold must be in [0, 1]" in str(e.value)
    assert "crop.range (20) reaches past the stored context: at most 2 × crop.window (6)" in str(e.value)
    old = pbrl_jax.default_config("sac")
    for block in ("crop", "surf", "rime", "rune", "qpa"):
        del old[block]  # a config saved before the methods existed: valid, methods off
    pbrl_jax.validate(old)
    assert fit_hook_names(old) == () and hparams_from_config(old).extra == {}


def test_stored_segments_carry_the_crop_context_and_the_teacher_sees_the_core():
    h, w, d, s_count, q = 4, 2, 3, 12, 3
    cfg = ml_collections.ConfigDict({
        "feedback": dict(budget=6, queries_per_session=q, candidates_factor=2, query_method="uniform",
                         segment_length=h, source="scripted"),
        "reward_model": dict(fit="steps", max_epochs=1, updates_per_session=3, fit_hooks=()),
        "crop": dict(enabled=True, window=w, range=1)})
    rm = RewardModel(d, ensemble_size=2, hidden=(8,), batch_size=4)
    fb = Feedback(rm, cfg.feedback, cfg.reward_model, config=cfg)
    assert fb.stored_length == h + 2 * w and fb.create_prefs(d).pairs.shape == (6 + q, 2, h + 2 * w, d)
    gt = jnp.tile(jnp.arange(h + 2 * w, dtype=jnp.float32), (s_count, 1)) * jnp.arange(s_count)[:, None]
    segs = Segments(x=jax.random.normal(jax.random.PRNGKey(0), (s_count, h + 2 * w, d)), gt=gt,
                    valid=jnp.ones(s_count, bool), count=jnp.int32(s_count))
    st = FeedbackState(reward=rm.init(jax.random.PRNGKey(1), jnp.float32(1e-3)), prefs=fb.create_prefs(d),
                       labels_used=jnp.int32(0), hooks=fb.init_hook_states())
    queries = fb.select(st, segs, (jax.random.PRNGKey(2), jax.random.PRNGKey(3)), jnp.int32(0))
    np.testing.assert_array_equal(queries.gt, np.asarray(gt)[np.asarray(queries.index)][..., w:w + h])
    assert queries.pairs.shape == (q, 2, h + 2 * w, d)
    hp = type("HP", (), {"teacher": teachers.preset("oracle"), "reward_lr": jnp.float32(1e-3),
                         "reward_stop_acc": 0.97, "extra": {}})()
    st, m = jax.jit(lambda st: fb.session(st, segs, hp, jax.random.PRNGKey(4), jnp.int32(0)))(st)
    assert np.isfinite(float(m["reward_loss"])) and int(st.labels_used) == q


@pytest.mark.parametrize("learner", ["ppo", "sac"])
def test_both_learners_store_segments_with_context_and_keep_the_hook_states(learner):
    c = tiny_config() if learner == "ppo" else tiny_pebble_config()
    c.crop.enabled, c.crop.window, c.crop.range, c.rime.enabled = True, 2, 2, True
    if learner == "sac":
        c.feedback.query_window = max(c.feedback.query_window, c.feedback.segment_length + 4)
    pbrl_jax.validate(c)
    program = pbrl_jax.make_train(c)
    ts = jax.eval_shape(program.init, jax.random.PRNGKey(0), hparams_from_config(c))
    stored = c.feedback.segment_length + 4
    assert program.fb.stored_length == stored and ts.prefs.pairs.shape[2] == stored
    if learner == "ppo":
        assert ts.pool.x.shape[1] == stored  # the pool's segments carry the context
    # the hooks' states live in the train state (crop: none, RIME: its statistics)
    assert ts.fit_state[0] == () and isinstance(ts.fit_state[1], rime.RIMEState)


def test_all_methods_together_train_and_a_traced_coefficient_sweeps_without_recompiling():
    """PEBBLE + crop + SURF + RIME (with its warm start) + RUNE + QPA compose; two values of each
    method's traced coefficients run as one vmapped program (one trace). 80 iterations: the warm
    start in the pre-training iterations 5 … 24 (chunk 0), the five sessions at 25, 35, …, 65.
    The networks, batches and fits are shrunk: this test checks that the pieces compose, not
    that they learn (the tiny PEBBLE's sizes cost ~20x its run time)."""
    c = tiny_pebble_config()
    c.sac.hidden, c.sac.batch_size, c.reward_model.hidden = (16, 16), 32, (16, 16)
    c.reward_model.updates_per_session, c.pebble.knn_samples = 20, 64
    for block in ("crop", "surf", "rime", "rune", "qpa"):
        c[block].enabled = True
    c.rime.warm_start, c.rime.warm_start_steps = True, 1  # RIME's 5 steps cost 5 k-NN searches each
    c.crop.window, c.crop.range, c.surf.ratio, c.qpa.window = 2, 2, 2, 60
    c.total_env_steps, c.eval_every, c.feedback.session_every = 6400, 40, 10
    pbrl_jax.validate(c)
    program = pbrl_jax.make_train(c)
    traces = []

    def train(key, hp):
        traces.append(1)
        return program.train(key, hp)

    hps = [hparams_from_config(c)]
    c2 = ml_collections.ConfigDict(c.to_dict())
    c2.surf.weight, c2.rime.alpha, c2.rune.beta0, c2.rime.warm_start_lr = 0.3, 0.8, 0.2, 1e-3
    hps.append(hparams_from_config(c2))
    hp = jax.tree.map(lambda *x: jnp.stack(x), *hps)
    _, m = jax.jit(jax.vmap(train))(jax.random.split(jax.random.PRNGKey(0), 2), hp)
    assert len(traces) == 1
    warm = np.asarray(m["warm_start_loss"])  # [run, chunk]: only pre-training warm-starts
    assert np.isfinite(warm[:, 0]).all() and np.isnan(warm[:, 1:]).all() and warm[0, 0] != warm[1, 0]
    assert np.isfinite(np.asarray(m["eval_gt_return"])).all()
    assert int(np.asarray(m["labels_used"])[:, -1].max()) == c.feedback.budget
    trusted = np.asarray(m["rime_trusted"])
    assert np.nanmin(trusted) >= 0 and np.nanmax(trusted) <= 1 and np.isfinite(trusted).any()
    assert not np.array_equal(np.asarray(m["eval_gt_return"])[0], np.asarray(m["eval_gt_return"])[1])


def test_a_method_grid_axis_runs_one_sweep_per_method_and_joins_them(tiny, tmp_path):
    teachers_axis = ["oracle", "mistake"]
    grid = {"method": ["prefppo", "rune"], "teacher": teachers_axis}
    r = pbrl_jax.sweep(tiny.config, seeds=2, grid=grid, progress=False, out_dir=str(tmp_path))
    plain = pbrl_jax.sweep(tiny.config, seeds=2, grid={"teacher": teachers_axis}, progress=False)
    assert r.grid == {"method": ["prefppo", "rune"], "teacher": teachers_axis}
    assert sorted(r.runs["run"]) == list(range(8))
    assert list(r.runs["method"]) == ["prefppo"] * 4 + ["rune"] * 4
    cols = ["teacher", "seed", "chunk", "eval_gt_return", "labels_used"]
    same = r.metrics[r.metrics["method"] == "prefppo"][cols].reset_index(drop=True)
    pd.testing.assert_frame_equal(same, plain.metrics[cols].reset_index(drop=True))  # the plain learner
    rune_rows = r.metrics[r.metrics["method"] == "rune"][cols].reset_index(drop=True)
    assert not np.array_equal(rune_rows["eval_gt_return"], same["eval_gt_return"])  # the bonus acted
    summary = r.summary()
    assert list(summary["method"]) == ["prefppo", "prefppo", "rune", "rune"]
    assert r.info["num_runs"] == 8 and set(r.info["methods"]) == {"prefppo", "rune"}  # what the CLI prints
    assert (tmp_path / "method-rune").is_dir() and (tmp_path / "metrics.csv").exists()
    with pytest.raises(ConfigError, match="unknown method 'surff'"):
        pbrl_jax.sweep(tiny.config, seeds=2, grid={"method": ["surff"]}, progress=False)
