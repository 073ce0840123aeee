"""Preference Transformer proper (pbrl_jax/offline/ptx.py): the preference-attention score against
NumPy on a hand-sized case, causality of the per-step rewards, padding masked, PT's relabelling
windows against a plain Python loop (and the relabelled rewards against the model run window by
window), a fit on a non-Markovian preference that the Markovian ensemble of ``pt`` cannot learn,
and the whole program with two values of its traced fields in one trace."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from pbrl_jax.config import ConfigError
from pbrl_jax.feedback.reward_model import step_features
from pbrl_jax.offline import base, iql, prefs, pt, ptx, train
from pbrl_jax.offline import dataset as ds

ENV = envs.make("point_mass")  # obs 6, action 2; only the end-to-end run steps it
TINY = ["num_updates=20", "eval_every=10", "hidden=(16, 16)", "batch_size=8", "num_seeds=2",
        "num_eval_envs=2", "episode_length=5"]
NET = ["reward_embed=16", "reward_heads=2", "reward_pref_dim=8", "reward_batch=4", "reward_updates=10",
       "eval_batch=16"]


def _np(x):
    return np.asarray(x, np.float64)


# --- the preference attention ---------------------------------------------------------------------
def test_preference_attention_score_against_numpy_on_a_hand_sized_case():
    """z_i = Σ_j softmax_j(q_i · k_j) r̂_j over unmasked j (no 1/√d, as PT's code); score = mean_i z_i."""
    d, p = 3, 2
    rng = np.random.default_rng(0)
    kernel = rng.normal(size=(d, 2 * p + 1)).round(1)
    bias = np.array([0.1, -0.2, 0.0, 0.3, 0.5])
    x = np.array([[[1.0, 0.0, 2.0], [0.5, -1.0, 0.0], [-1.0, 1.0, 1.0], [0.0, 2.0, -0.5]]])  # [1, 4, 3]
    params = {"params": {"Dense_0": {"kernel": jnp.asarray(kernel, jnp.float32),
                                     "bias": jnp.asarray(bias, jnp.float32)}}}
    layer = ptx.PreferenceAttention(p)
    for mask in ([1.0, 1.0, 1.0, 1.0], [0.0, 1.0, 1.0, 1.0]):
        r, z = layer.apply(params, jnp.asarray(x, jnp.float32), jnp.asarray([mask], jnp.float32))
        qkv = x[0] @ kernel + bias
        q, k, v = qkv[:, :p], qkv[:, p:2 * p], qkv[:, 2 * p]
        want_z = []
        for i in range(4):
            logits = np.array([q[i] @ k[j] for j in range(4)])
            w = np.where(np.array(mask) > 0, np.exp(logits - logits.max()), 0.0)
            w /= w.sum()
            want_z.append(sum(w[j] * v[j] for j in range(4)))
        np.testing.assert_allclose(_np(r[0]), v, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(_np(z[0]), want_z, rtol=1e-5, atol=1e-6)
        # the segment score: (1/H) Σ_i z_i = Σ_j w_j r̂_j with w_j the mean attention on j
        score = float(ptx.preference_score(z)[0])
        assert score == pytest.approx(np.mean(want_z), rel=1e-5)
        assert not np.allclose(np.mean(want_z), v[np.array(mask) > 0].mean())  # not a plain mean of r̂
    # a masked key gets no weight: changing its r̂ (its input) changes no z
    x2 = x.copy()
    x2[0, 0] = [9.0, -9.0, 4.0]
    _, z2 = layer.apply(params, jnp.asarray(x2, jnp.float32), jnp.asarray([[0.0, 1, 1, 1]], jnp.float32))
    np.testing.assert_allclose(_np(z2[0, 1:]), _np(z[0, 1:]), rtol=1e-6)


@pytest.fixture(scope="module")
def small_net():
    net = ptx.PreferenceTransformerNet(dim=16, layers=2, heads=2, pref_dim=8, dropout=0.1, max_timestep=10)
    t = 6
    rng = np.random.default_rng(1)
    obs = jnp.asarray(rng.normal(size=(1, t, 6)), jnp.float32)
    act = jnp.asarray(rng.uniform(-1, 1, (1, t, 2)), jnp.float32)
    ts = jnp.arange(1, t + 1, dtype=jnp.int32)[None]
    params = net.init(jax.random.PRNGKey(0), obs, act, ts, jnp.ones((1, t)))
    return net, params, jax.jit(lambda o, a, s, m: net.apply(params, o, a, s, m)), (obs, act, ts)


def test_per_step_rewards_are_causal_and_the_preference_attention_is_not(small_net):
    net, params, f, (obs, act, ts) = small_net
    mask = jnp.ones(ts.shape)
    r, z = f(obs, act, ts, mask)
    j = 3
    r_obs, z_obs = f(obs.at[0, j].add(1.5), act, ts, mask)
    r_act, _ = f(obs, act.at[0, j].add(-0.7), ts, mask)
    for r2 in (r_obs, r_act):
        np.testing.assert_allclose(_np(r2[0, :j]), _np(r[0, :j]), rtol=1e-6, atol=1e-7)
        assert np.abs(_np(r2[0, j:]) - _np(r[0, j:])).min() > 1e-6  # step j and after do see it
    # the action aₜ's token precedes sₜ's: r̂ₜ sees aₜ (asserted above); z mixes every step
    assert np.abs(_np(z_obs[0, :j]) - _np(z[0, :j])).min() > 1e-7
    # dropout: deterministic by default, random with a key
    r_drop, _ = net.apply(params, obs, act, ts, mask, deterministic=False,
                          rngs={"dropout": jax.random.PRNGKey(3)})
    assert not np.allclose(_np(r_drop), _np(r))


def test_padded_steps_are_masked(small_net):
    """A left-padded window (garbage inputs, timestep 0, mask 0) gives the same r̂ at its real steps
    as the unpadded steps alone: no positional embedding, padded keys masked."""
    _, _, f, (obs, act, ts) = small_net
    pad = 2
    garbage_o = jnp.full((1, pad, 6), 7.0)
    garbage_a = jnp.full((1, pad, 2), -3.0)
    real = 6 - pad
    o = jnp.concatenate([garbage_o, obs[:, :real]], 1)
    a = jnp.concatenate([garbage_a, act[:, :real]], 1)
    s = jnp.concatenate([jnp.zeros((1, pad), jnp.int32), ts[:, :real]], 1)
    m = jnp.concatenate([jnp.zeros((1, pad)), jnp.ones((1, real))], 1)
    r_pad, z_pad = f(o, a, s, m)
    r_alone, z_alone = f(obs[:, :real], act[:, :real], ts[:, :real], jnp.ones((1, real)))
    np.testing.assert_allclose(_np(r_pad[0, pad:]), _np(r_alone[0]), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(_np(z_pad[0, pad:]), _np(z_alone[0]), rtol=1e-5, atol=1e-6)


# --- PT's relabelling windows ----------------------------------------------------------------------
def _reference_windows(lengths, length):
    """PT's ``reward_from_preference_transformer`` rule, as a loop: per transition the transition
    indices of its window (None: a pad) and the timesteps."""
    out, first = [], 0
    for n in lengths:
        for s in range(n):
            if s < length - 1:
                idx = [None] * (length - 1 - s) + [first + t for t in range(s + 1)]
                steps = [0] * (length - 1 - s) + list(range(1, s + 2))
            else:
                idx = [first + t for t in range(s - length + 1, s + 1)]
                steps = list(range(1, length + 1))
            out.append((idx, steps))
        first += n
    return out


@pytest.mark.parametrize("length", [1, 3, 4])
def test_relabel_windows_against_a_python_loop(length):
    lengths = [3, 7, 1, 5]
    episode = jnp.asarray(np.repeat(np.arange(4), lengths), jnp.int32)
    index, valid, timestep = (np.asarray(x) for x in ptx.relabel_windows(episode, length))
    np.testing.assert_array_equal(np.asarray(ptx.episode_steps(episode)),
                                  np.concatenate([np.arange(n) for n in lengths]))
    for i, (idx, steps) in enumerate(_reference_windows(lengths, length)):
        assert valid[i].tolist() == [j is not None for j in idx], i
        assert index[i][valid[i]].tolist() == [j for j in idx if j is not None], i
        assert timestep[i].tolist() == steps, i


@pytest.fixture(scope="module")
def toy():
    rng = np.random.default_rng(5)
    eps = [ds.episode(rng.normal(size=(t + 1, 6)), rng.uniform(-1, 1, (t, 2)), rng.normal(size=t), None)
           for t in [6, 2, 9, 5]]
    data = ds.Dataset(eps, {"pbrl_env": "point_mass"})
    labels = prefs.make_labels(data, 30, 4, "oracle", seed=3)
    return data, labels, base.device_data(ds.transitions(data), prefs.pairs_of(data, labels))


def test_relabelled_rewards_are_the_model_run_on_each_window(toy):
    """``relabel``: r̂ at the last position of each transition's window (relabel_len 3 here: the
    episodes of 2 steps and the first steps of the others are padded), the model run once per
    window in a Python loop, inputs standardised by the dataset's statistics."""
    _, _, device = toy
    c = train.offline_config("point_mass", "ptx", TINY + NET + ["relabel_len=3", "eval_batch=5"])
    prog = ptx.PTX(c, ENV)
    net = prog.reward_net(device)
    t = 3
    params = net.init(jax.random.PRNGKey(2), jnp.zeros((1, t, 6)), jnp.zeros((1, t, 2)),
                      jnp.ones((1, t), jnp.int32), jnp.ones((1, t)))
    stats = prog.input_stats(device)
    got = _np(jax.jit(lambda d: prog.relabel((params, stats), d))(device))
    om, os_, am, as_ = (_np(s) for s in stats)
    obs, act = (_np(device.obs) - om) / os_, (_np(device.action) - am) / as_
    lengths = [6, 2, 9, 5]
    f = jax.jit(lambda o, a, s, m: net.apply(params, o, a, s, m)[0])
    for i, (idx, steps) in enumerate(_reference_windows(lengths, t)):
        o = np.stack([obs[j] if j is not None else np.zeros(6) for j in idx])[None]
        a = np.stack([act[j] if j is not None else np.zeros(2) for j in idx])[None]
        m = np.array([[j is not None for j in idx]], np.float32)
        want = float(f(jnp.asarray(o, jnp.float32), jnp.asarray(a, jnp.float32), jnp.asarray([steps]),
                       jnp.asarray(m))[0, -1])
        assert got[i] == pytest.approx(want, rel=1e-4, abs=1e-5), i


# --- a non-Markovian preference: the transformer learns it, the Markovian ensemble cannot -----------
def _progress_pairs(rng, q, h=6):
    """Pairs of random segments; σ¹ ≻ σ⁰ iff its obs[0] rose more: Σ_t w_t obs_t[0] with w = −1 on the
    first half, +1 on the second. Every Markovian Σ_t r(s_t, a_t) is blind to the order of i.i.d.
    steps, so no such reward predicts this better than chance."""
    obs = rng.normal(size=(q, 2, h, 6)).astype(np.float32)
    act = rng.uniform(-1, 1, (q, 2, h, 2)).astype(np.float32)
    w = np.where(np.arange(h) < h // 2, -1.0, 1.0)
    value = (obs[..., 0] * w).sum(-1)  # [q, 2]
    y = (value[:, 1] > value[:, 0]).astype(np.float32)
    f = jnp.asarray
    fb = base.Prefs(obs=f(obs), action=f(act), next_obs=f(obs), terminal=f(np.zeros((q, 2, h))),
                    reward=f(np.zeros((q, 2, h))), y=f(y), labelled=f(np.ones(q)))
    n = q * 2 * h
    data = base.Data(obs=f(obs.reshape(n, 6)), action=f(act.reshape(n, 2)), reward=f(np.zeros(n)),
                     next_obs=f(obs.reshape(n, 6)), terminal=f(np.zeros(n)),
                     episode=f(np.repeat(np.arange(q * 2), h).astype(np.int32)), prefs=fb)
    return data, fb


def test_the_transformer_learns_a_non_markovian_preference_the_markovian_ensemble_cannot():
    rng = np.random.default_rng(0)
    data, _ = _progress_pairs(rng, 1000)
    _, held = _progress_pairs(rng, 500)
    steps = ["reward_updates=300", "reward_batch=64"]
    c = train.offline_config("point_mass", "ptx", TINY + steps + [
        "reward_embed=32", "reward_heads=2", "reward_pref_dim=16", "reward_dropout=0.0", "reward_lr=3e-4"])
    prog = ptx.PTX(c, ENV)
    hp = prog.hparams(c)
    model, losses = jax.jit(prog.fit_reward)(jax.random.PRNGKey(0), hp, data)
    acc_ptx = float(prefs.pair_accuracy(prog.pair_scores(prog.reward_net(data), *model, held), held.y,
                                        held.labelled))

    cm = train.offline_config("point_mass", "pt", TINY + steps)
    mr = pt.PT(cm, ENV)
    rm_state, _ = jax.jit(mr.fit_reward)(jax.random.PRNGKey(0), mr.hparams(cm), data)
    score = mr.reward_model.predict(rm_state, step_features(held.obs, held.action))[0].sum(-1)
    acc_mr = float(prefs.pair_accuracy(score, held.y, held.labelled))
    print(f"held-out pair accuracy: transformer {acc_ptx:.3f}, Markovian ensemble {acc_mr:.3f}; "
          f"transformer loss {float(losses[0]):.3f} -> {float(losses[-1]):.3f}")
    assert acc_mr < 0.6  # chance, 500 pairs: 0.5 ± 0.022
    assert acc_ptx > acc_mr + 0.2


# --- the whole program --------------------------------------------------------------------------------
def test_ptx_trains_iql_on_its_relabelled_rewards_with_two_traced_values_in_one_trace(toy):
    """``train`` = fit, relabel, IQL's own ``train`` (its normalize_returns) on the relabelled data:
    the same critic losses as those pieces run one by one; reward_lr and num_labels traced (four
    runs of one seed, one compile; other values reuse it)."""
    data, labels, device = toy
    c = train.offline_config("point_mass", "ptx", TINY + NET + ["num_seeds=1"])
    prog = ptx.PTX(c, ENV)
    prog.evaluate = lambda state, key: {}  # updates only: no env steps
    fn = train.compiled(prog)
    grid = {"reward_lr": [1e-4, 1e-2], "num_labels": [10, 0]}
    first = train.train_offline(c, data, grid=grid, labels=labels, train_fn=fn)
    runs = [(r["reward_lr"], r["num_labels"]) for r in first.runs]
    assert runs == [(1e-4, 10), (1e-4, 0), (1e-2, 10), (1e-2, 0)]
    for k, v in first.metrics.items():
        assert v.shape == (4, 2) and np.isfinite(v).all(), k
    m = first.metrics
    assert m["reward_loss"][0, -1] != m["reward_loss"][2, -1]  # reward_lr reaches the fit
    assert m["reward_acc"][0, -1] != m["reward_acc"][1, -1]  # num_labels: the usable pairs
    second = train.train_offline(c, data, grid={"reward_lr": [3e-4, 3e-3], "num_labels": [5, 20]},
                                 labels=labels, train_fn=fn)
    assert fn._cache_size() == 1 and np.isfinite(second.metrics["critic_loss"]).all()
    # the wiring, with the fit replaced by a fixed model (a fit's r̂ offset has no gradient under
    # Bradley–Terry, so Adam walks it on rounding noise: two compiles of one fit differ in it):
    # train = IQL's own train (normalize_returns) on the relabelled rewards, the key split as
    # (fit, IQL)
    fixed = ptx.PTX(c, ENV)
    fixed.evaluate = lambda state, key: {}
    net = fixed.reward_net(device)
    params = net.init(jax.random.PRNGKey(7), jnp.zeros((1, 4, 6)), jnp.zeros((1, 4, 2)),
                      jnp.ones((1, 4), jnp.int32), jnp.ones((1, 4)))
    model = (params, fixed.input_stats(device))
    fixed.fit_reward = lambda key, hp, d: (model, jnp.zeros(3))
    hp = fixed.hparams(c)
    _, got = jax.jit(fixed.train)(jax.random.PRNGKey(0), hp, device)
    reward = jax.jit(fixed.relabel)(model, device)
    _, key = jax.random.split(jax.random.PRNGKey(0))
    iql_train = jax.jit(lambda k, h, d: iql.IQL.train(fixed, k, h, d))
    _, want = iql_train(key, hp, device.replace(reward=reward, prefs=None))
    np.testing.assert_allclose(_np(got["critic_loss"]), _np(want["critic_loss"]), rtol=1e-5)
    corr = np.corrcoef(_np(reward), _np(device.reward))[0, 1]
    assert float(got["reward_corr"][0]) == pytest.approx(corr, rel=1e-4)


def test_config_refuses_heads_that_do_not_divide_the_embedding():
    c = train.offline_config("point_mass", "ptx")
    sizes = (c.reward_embed, c.reward_layers, c.reward_heads, c.reward_pref_dim, c.reward_batch)
    assert sizes == (256, 1, 4, 256, 256)  # PT's README command
    assert c.reward_lr == 1e-4 and c.reward_dropout == 0.1 and c.normalize_returns
    with pytest.raises(ConfigError, match="multiple of reward_heads"):
        train.offline_config("point_mass", "ptx", ["reward_embed=30"])
    split = train.split_overrides(["ptx.relabel_len=5", "pt.reward_updates=3"], ["ptx"])
    assert split == {"ptx": ["relabel_len=5"]}
