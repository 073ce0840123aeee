"""Offline PbRL (pbrl_jax/offline: prefs, pt, ipl, cpl): labels saved beside the dataset and
refused on another one; each learner's loss on its real batch path against plain NumPy; a tiny
run of each finite, with two values of a traced coefficient in one compiled program."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from pbrl_jax.offline import base, cpl, ipl, iql, prefs, pt, train
from pbrl_jax.offline import dataset as ds


def _episodes(rng, lengths, o=3, a=2):
    return [ds.episode(rng.normal(size=(t + 1, o)), rng.uniform(-1, 1, (t, a)), rng.normal(size=t),
                       np.arange(t) == t - 1 if i % 2 == 0 else None) for i, t in enumerate(lengths)]


# --- labels beside the dataset ---------------------------------------------------------------------
def test_labels_round_trip_beside_the_dataset_and_match_the_teacher(tmp_path):
    path = str(tmp_path / "toy")
    eps = _episodes(np.random.default_rng(0), [6, 2, 9])
    ds.write(path, eps, {})
    data = ds.load(path)
    labels, file, made = prefs.labels_for(path, data, 30, 3, "oracle", seed=1)
    assert made and file == os.path.join(path, "labels", "oracle-n30-h3-s1.npz")
    # every segment lies inside one episode (the 2-step episode holds none) and the oracle's label
    # is the higher true return of the two, recomputed here from the episodes by index
    assert (labels.episode != 1).all()
    for q in range(30):
        ret = [eps[labels.episode[q, j]].rewards[labels.start[q, j]:labels.start[q, j] + 3].sum()
               for j in (0, 1)]
        assert labels.y[q] == float(ret[1] > ret[0])
    again, _, made = prefs.labels_for(path, data, 30, 3, "oracle", seed=1)  # reloaded, not remade
    assert not made
    for k in ("episode", "start", "y", "labelled"):
        np.testing.assert_array_equal(getattr(again, k), getattr(labels, k))
    assert (again.teacher, again.horizon, again.seed) == ("oracle", 3, 1)
    assert again.teacher_params["eps_mistake"] == 0.0
    pairs = prefs.pairs_of(data, again)
    np.testing.assert_array_equal(pairs["obs"][4, 1], eps[labels.episode[4, 1]].observations[
        labels.start[4, 1]:labels.start[4, 1] + 3])
    # B-Pref's skip teacher: a pair is skipped where neither return exceeds 0.1 × the mean return
    for i, e in enumerate(data.episodes):
        e.rewards[:] = np.abs(e.rewards) * (0.01 if i == 0 else 1.0)  # episode 0's segments are skipped
    skip = prefs.make_labels(data, 200, 3, "skip", seed=0)
    ret = np.array([[data.episodes[skip.episode[q, j]].rewards[skip.start[q, j]:skip.start[q, j] + 3].sum()
                     for j in (0, 1)] for q in range(200)])
    np.testing.assert_array_equal(skip.labelled, ret.max(1) > 0.1 * ret.mean())
    assert 0 < int((~skip.labelled).sum()) < 200


def test_labels_of_another_dataset_are_refused_saying_why(tmp_path):
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    ds.write(a, _episodes(np.random.default_rng(0), [6, 9]), {})
    ds.write(b, _episodes(np.random.default_rng(1), [6, 9]), {})  # same shapes, other contents
    ds.write(str(tmp_path / "short"), _episodes(np.random.default_rng(0), [6, 3]), {})
    data_a = ds.load(a)
    labels = prefs.make_labels(data_a, 20, 4, "oracle")
    file = prefs.save_labels(a, labels)
    with pytest.raises(prefs.LabelsError, match="was made on another dataset"):
        prefs.load_labels(file, ds.load(b))
    with pytest.raises(prefs.LabelsError, match="does not fit its 3 steps"):
        prefs.load_labels(file, ds.load(str(tmp_path / "short")))
    with pytest.raises(prefs.LabelsError, match="names episode 1; the dataset has 1"):
        prefs.load_labels(file, ds.Dataset(data_a.episodes[:1], {}))
    np.save(str(tmp_path / "junk.npy"), np.zeros(3))
    with pytest.raises(prefs.LabelsError, match="is not a labels file"):
        prefs.load_labels(str(tmp_path / "junk.npy"), data_a)


# --- each learner's loss on its real batch path, against NumPy --------------------------------------
ENV = envs.make("point_mass")  # obs 6, action 2; only the tiny runs step it
TINY = ["num_updates=20", "eval_every=10", "hidden=(16, 16)", "batch_size=8", "num_seeds=2",
        "num_eval_envs=2", "episode_length=5"]


def _np_softplus(x):
    return np.log1p(np.exp(-np.abs(x))) + np.maximum(x, 0)


def _np_biased_bt(s0, s1, y, bias, mask):
    loss = y * _np_softplus(-(s1 - bias * s0)) + (1 - y) * _np_softplus(-(s0 - bias * s1))
    return (loss * mask).sum() / max(mask.sum(), 1.0)


@pytest.fixture(scope="module")
def toy():
    """A point_mass-shaped dataset (no env steps: random arrays) and 40 oracle labels on it."""
    eps = _episodes(np.random.default_rng(5), [12, 9, 15, 12], o=6, a=2)
    data = ds.Dataset(eps, {"pbrl_env": "point_mass"})
    labels = prefs.make_labels(data, 40, 4, "oracle", seed=3)
    labels.labelled = labels.labelled.copy()
    labels.labelled[[2, 7]] = False  # two skipped pairs: never drawn
    return data, labels, base.device_data(ds.transitions(data), prefs.pairs_of(data, labels))


def _np(x):
    return np.asarray(x, np.float64)


def test_ipl_critic_loss_on_its_batch_against_numpy(toy):
    data, labels, device = toy
    c = train.offline_config("point_mass", "ipl", TINY + ["pair_batch=5", "chi2=10.0", "gamma=0.5",
                                                          "replay_weight=0.3", "target_clip=1.0"])
    prog = ipl.IPL(c, ENV)
    hp = prog.hparams(c)
    state = prog.init(jax.random.PRNGKey(0), hp)
    state = state.replace(value=jax.tree.map(lambda x: 3.0 * x, state.value))  # V(s') beyond the clip
    batch = prog.sample(device, jax.random.PRNGKey(1), hp)
    fb = batch.prefs
    assert fb.obs.shape == (5, 2, 4, 6) and batch.obs.shape == (8, 6)
    got = float(prog.critic_loss(state.critic, state.value, hp, batch))
    # NumPy: feedback steps first, then the replay transitions
    obs = np.concatenate([_np(fb.obs).reshape(-1, 6), _np(batch.obs)])
    act = np.concatenate([_np(fb.action).reshape(-1, 2), _np(batch.action)])
    nobs = np.concatenate([_np(fb.next_obs).reshape(-1, 6), _np(batch.next_obs)])
    term = np.concatenate([_np(fb.terminal).ravel(), _np(batch.terminal)])
    q = _np(prog.sac.q_values(state.critic, jnp.asarray(obs, jnp.float32), jnp.asarray(act, jnp.float32)))
    v_next = _np(prog.v(state.value, jnp.asarray(nobs, jnp.float32)))
    lim = 1.0 / (10.0 * (1 - 0.5))
    assert np.abs(v_next).max() > lim  # the clip is exercised
    v_next = np.clip(v_next, -lim, lim)
    n_fb = 5 * 2 * 4
    y, mask = _np(fb.y), _np(fb.labelled)
    want = []
    for m in range(2):
        r = q[m] - 0.5 * (1 - term) * v_next
        seg = r[:n_fb].reshape(5, 2, 4).sum(-1)
        bt = _np_biased_bt(seg[:, 0], seg[:, 1], y, 1.0, mask)
        want.append(bt + 10.0 * (0.7 * (r[:n_fb] ** 2).mean() + 0.3 * (r[n_fb:] ** 2).mean()))
    assert got == pytest.approx(np.mean(want), rel=1e-5)
    # the pairs drawn are usable ones only: never the two the teacher skipped
    for q_ in range(5):
        hits = [i for i in range(40) if np.array_equal(_np(device.prefs.obs[i]), _np(fb.obs[q_]))]
        assert hits and not set(hits) & {2, 7}


def test_cpl_losses_on_their_batch_against_numpy_and_bc_first(toy):
    data, labels, device = toy
    c = train.offline_config("point_mass", "cpl", TINY + ["pair_batch=6", "alpha=0.3", "bias=0.5",
                                                          "gamma=0.9", "bc_coeff=0.25", "bc_fraction=0.5"])
    prog = cpl.CPL(c, ENV)
    hp = prog.hparams(c)
    state = prog.init(jax.random.PRNGKey(0), hp)
    batch = prog.sample(device, jax.random.PRNGKey(2), hp.replace(num_labels=jnp.float32(10)))
    fb = batch.prefs
    got_cpl, got_bc = (float(x) for x in prog.losses(state.actor, hp, batch))
    mean = lambda o: _np(prog.policy(state.actor, o)[0])
    lp = -((mean(fb.obs) - _np(fb.action)) ** 2).sum(-1)  # [6, 2, 4]
    score = 0.3 * (lp * 0.9 ** np.arange(4)).sum(-1)
    assert got_cpl == pytest.approx(_np_biased_bt(score[:, 0], score[:, 1], _np(fb.y), 0.5, _np(fb.labelled)),
                                    rel=1e-5)
    assert got_bc == pytest.approx(((mean(batch.obs) - _np(batch.action)) ** 2).sum(-1).mean(), rel=1e-5)
    # num_labels = 10: only the first 10 pairs (less the skipped 2 and 7) are drawn
    for q_ in range(6):
        hits = [i for i in range(40) if np.array_equal(_np(device.prefs.obs[i]), _np(fb.obs[q_]))]
        assert hits and all(i < 10 and i not in (2, 7) for i in hits)
    # BC alone for the first bc_fraction × num_updates = 10 updates, then CPL + bc_coeff · BC
    _, m = prog.update(state, hp, batch, jax.random.PRNGKey(0))
    assert float(m["loss"]) == pytest.approx(got_bc, rel=1e-5) and float(m["pretrain"]) == 1.0
    _, m = prog.update(state.replace(step=jnp.int32(10)), hp, batch, jax.random.PRNGKey(0))
    assert float(m["loss"]) == pytest.approx(got_cpl + 0.25 * got_bc, rel=1e-5)
    assert float(m["pretrain"]) == 0.0


def test_pt_reward_fit_batch_and_relabelling_against_numpy(toy):
    data, labels, device = toy
    c = train.offline_config("point_mass", "pt", TINY + ["reward_batch=7", "reward_hidden=(8,)",
                                                         "reward_ensemble=2", "reward_updates=3"])
    prog = pt.PT(c, ENV)
    hp = prog.hparams(c)
    rm = prog.reward_model
    x_all = jnp.concatenate([device.obs, device.action], -1)
    state = rm.set_normalizer(rm.init(jax.random.PRNGKey(0), hp.reward_lr), x_all, jnp.ones(x_all.shape[0]),
                              preserve=False)
    pairs, y, w = prog.reward_batch(device, hp, jax.random.PRNGKey(4))
    assert pairs.shape == (2, 7, 2, 4, 8) and float(w.min()) == 1.0  # usable pairs only
    _, metrics = rm.update(state, pairs, y, w)
    # NumPy: every member's Bradley–Terry loss on its own 7 pairs, member returns from its rewards
    want = []
    for e in range(2):
        r = _np(rm.apply(state, pairs[e])[e])  # [7, 2, 4]
        ret = r.sum(-1)
        want.append(_np_biased_bt(ret[:, 0], ret[:, 1], _np(y[e]), 1.0, _np(w[e])))
    assert float(metrics["reward_loss"]) == pytest.approx(np.mean(want), rel=1e-5)
    # relabelling: the ensemble mean; IQL's normalisation then rescales it so the dataset's
    # episode returns span T = 5 (what PT's IQL trains on)
    r = _np(rm.predict(state, x_all)[0])
    np.testing.assert_array_equal(_np(prog.relabel(state, device)), r)
    got = _np(iql.returns_rescale(jnp.asarray(r), device.episode, c.episode_length))
    ids = _np(device.episode).astype(int)
    returns = np.array([r[ids == i].sum() for i in range(4)])
    np.testing.assert_allclose(got, r * 5 / (returns.max() - returns.min()), rtol=1e-5)
    rescaled = np.array([got[ids == i].sum() for i in range(4)])
    assert rescaled.max() - rescaled.min() == pytest.approx(5.0, rel=1e-5)


def test_iql_trains_on_returns_normalised_as_pt_s_and_off_on_the_raw_reward(toy):
    """normalize_returns: IQL trains on r · T / (max R − min R) — the same updates as IQL without
    it on rewards rescaled here in NumPy; the reward_scale factor multiplies after it."""
    _, _, device = toy
    device = device.replace(prefs=None, reward=device.reward * 7.0 + 2.0)
    r, ids = _np(device.reward), _np(device.episode).astype(int)
    returns = np.array([r[ids == i].sum() for i in range(4)])
    rescaled = jnp.asarray(r * 5 / (returns.max() - returns.min()), jnp.float32)

    def fit(normalize, data, scale=1.0):
        c = train.offline_config("point_mass", "iql", TINY + [f"normalize_returns={normalize}",
                                                              f"reward_scale={scale}"])
        prog = iql.IQL(c, ENV)
        prog.evaluate = lambda state, key: {}  # updates only: no env steps
        state, m = jax.jit(prog.train)(jax.random.PRNGKey(0), prog.hparams(c), data)
        return _np(m["critic_loss"]), state

    on, s_on = fit(True, device)
    off, s_off = fit(False, device.replace(reward=rescaled))
    np.testing.assert_allclose(on, off, rtol=1e-4)
    for a, b in zip(jax.tree.leaves(s_on.critic), jax.tree.leaves(s_off.critic), strict=True):
        np.testing.assert_allclose(_np(a), _np(b), rtol=1e-4, atol=1e-6)
    # off on the raw rewards: 20 updates barely move Q and V from ~0, so the critic's squared error
    # is ~ E[r²], here (spread / T)² times the normalised rewards'
    raw, _ = fit(False, device)
    want = np.mean(r**2) / np.mean(_np(rescaled) ** 2)
    assert 0.5 * want < raw[0] / on[0] < 2 * want, (raw, on, want)
    half, _ = fit(True, device, scale=0.5)
    assert 0.5 * 0.25 < half[0] / on[0] < 2 * 0.25


# --- a tiny run of each: finite, and two values of a traced coefficient in one compiled program -----
@pytest.mark.parametrize("learner, extra, coef, values, again", [
    ("pt", ["reward_batch=4", "reward_hidden=(8,)", "reward_ensemble=2", "reward_updates=10"],
     "reward_lr", [3e-4, 3e-2], [1e-3, 1e-2]),
    ("ipl", ["pair_batch=3"], "chi2", [0.5, 3.0], [1.0, 2.0]),
    ("cpl", ["pair_batch=3", "bc_fraction=0.25"], "bias", [0.5, 1.0], [0.25, 0.75]),
])
def test_a_tiny_run_of_each_is_finite_and_its_coefficient_is_traced(toy, learner, extra, coef, values, again):
    data, labels, _ = toy
    c = train.offline_config("point_mass", learner, TINY + extra)
    prog = base.learner_class(learner)(c, ENV)
    fn = train.compiled(prog)
    first = train.train_offline(c, data, grid={coef: values}, labels=labels, train_fn=fn)
    table = first.table()
    assert len(table) == 4 and sorted(set(table[coef])) == pytest.approx(values)
    for k, v in first.metrics.items():
        assert v.shape == (4, 2) and np.isfinite(v).all(), k
    # the same seed under the two values trains differently: the coefficient reaches the program
    loss = {"pt": "reward_loss", "ipl": "critic_loss", "cpl": "loss"}[learner]
    assert first.metrics[loss][0, -1] != first.metrics[loss][2, -1]
    second = train.train_offline(c, data, grid={coef: again}, labels=labels, train_fn=fn)
    assert fn._cache_size() == 1  # other values, no recompile
    assert np.isfinite(second.metrics[loss]).all()


# --- the command line --------------------------------------------------------------------------------
def test_pbrl_offline_prints_a_table_per_learner_and_saves_the_labels(tmp_path, capsys):
    from pbrl_jax import cli

    path = str(tmp_path / "toy")
    ds.write(path, _episodes(np.random.default_rng(5), [12, 9, 15, 12], o=6, a=2), {"pbrl_env": "point_mass"})
    argv = ["offline", "--dataset", path, "--learner", "bc,cpl", "--labels", "30", "--horizon", "4",
            "--teacher", "mistake", "--grid", "num_labels=10,30", "--out", str(tmp_path / "out"),
            "--no-compile-cache", "--set", *TINY, "cpl.pair_batch=3"]
    assert cli.main(argv) == 0
    out = capsys.readouterr().out
    assert "30 pairs of 4 steps by mistake" in out and "made:" in out
    # a line as each learner's program starts (its runs: seeds × grid points) and ends
    assert "bc: 2 runs × 20 updates in one program" in out and "cpl: 4 runs × 20 updates" in out
    assert out.index("cpl: 4 runs") < out.index("cpl: done in") < out.index("| learner")
    rows = [line for line in out.splitlines() if line.startswith("| bc") or line.startswith("| cpl")]
    assert len(rows) == 3  # bc; cpl at 10 and at 30 labels (one program)
    assert os.path.isfile(os.path.join(path, "labels", "mistake-n30-h4-s0.npz"))
    import pandas as pd

    runs = pd.read_csv(tmp_path / "out" / "offline_runs.csv")
    assert sorted(runs.learner.value_counts().items()) == [("bc", 2), ("cpl", 4)]
    assert np.isfinite(runs.eval_gt_return).all()


@pytest.mark.parametrize("argv, message", [
    (["--learner", "cpl"], "cpl learn from preference labels: give --labels N"),
    (["--learner", "dqn", "--labels", "5"], r"no offline learner 'dqn'"),
    (["--learner", "iql", "--set", "cpl.bias=2", "bias=1"], "unknown config key 'bias'"),
    ([], "give --learner"),
])
def test_pbrl_offline_refuses_before_compiling(tmp_path, capsys, argv, message):
    import re

    from pbrl_jax import cli

    path = str(tmp_path / "toy")
    ds.write(path, _episodes(np.random.default_rng(5), [12, 9], o=6, a=2), {"pbrl_env": "point_mass"})
    assert cli.main(["offline", "--dataset", path, "--no-compile-cache", *argv]) == 2
    assert re.search(message, capsys.readouterr().err)


def test_run_offline_reuses_a_learner_s_program_on_a_second_dataset_of_the_same_shapes(tmp_path):
    """``train_fns``: the second dataset (same sizes, other numbers) runs the first one's compiled
    program, traced once, and gets what a fresh program gets, bit for bit."""
    paths = []
    for i in range(2):
        paths.append(str(tmp_path / f"d{i}"))
        ds.write(paths[-1], _episodes(np.random.default_rng(10 + i), [12, 9, 15, 12], o=6, a=2),
                 {"pbrl_env": "point_mass"})
    fns = {}
    runs = [train.run_offline(p, ["cpl"], TINY + ["pair_batch=3"], num_labels=20, horizon=4,
                              grid={"num_labels": [10.0, 20.0]}, train_fns=fns)[1]["cpl"] for p in paths]
    ((key, fn),) = fns.items()
    assert key[0] == "cpl" and fn._cache_size() == 1  # one trace for both datasets
    fresh = train.run_offline(paths[1], ["cpl"], TINY + ["pair_batch=3"], num_labels=20, horizon=4,
                              grid={"num_labels": [10.0, 20.0]})[1]["cpl"]
    assert runs[1].metrics.keys() == fresh.metrics.keys()
    for k, v in fresh.metrics.items():
        np.testing.assert_array_equal(runs[1].metrics[k], v, err_msg=k)
    assert not np.array_equal(runs[0].metrics["bc_loss"], runs[1].metrics["bc_loss"])  # the data differ
