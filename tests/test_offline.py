"""Offline RL (pbrl_jax/offline): Minari's format both ways through ``minari``'s own API, bad
datasets refused, collection checked against point_mass's dynamics by hand, IQL's losses against
NumPy on hand-sized cases, and a tiny IQL run on a mixed dataset against BC."""

import json
import os
import re
import shutil

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import XLA_DEFAULTS

import envs
from pbrl_jax.offline import collect, iql, train
from pbrl_jax.offline import dataset as ds

minari = pytest.importorskip("minari")


def _episodes(rng, lengths, o=3, a=2):
    out = []
    for i, t in enumerate(lengths):
        term = np.zeros(t, bool)
        term[-1] = i % 2 == 0  # even episodes end by the env, odd ones by the time limit
        obs, act = rng.normal(size=(t + 1, o)), rng.uniform(-1, 1, (t, a))
        out.append(ds.episode(obs, act, rng.normal(size=t), term))
    return out


def _same(e, obs, act, rew, term, trunc):
    for got, want in ((obs, e.observations), (act, e.actions), (rew, e.rewards), (term, e.terminations),
                      (trunc, e.truncations)):
        np.testing.assert_array_equal(np.asarray(got), want)


# --- the format ------------------------------------------------------------------------------------
def test_a_dataset_written_here_loads_in_minari(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    eps = _episodes(np.random.default_rng(0), [5, 1, 7])
    ds.write(str(tmp_path / "pbrl" / "toy-v0"), eps, {"pbrl_env": "toy"}, dataset_id="pbrl/toy-v0")
    m = minari.load_dataset("pbrl/toy-v0")
    assert (m.total_episodes, m.total_steps) == (3, 13)
    assert m.observation_space.shape == (3,) and m.action_space.shape == (2,)
    assert float(m.action_space.low[0]) == -1.0 and np.isinf(m.observation_space.high).all()
    for e, got in zip(eps, m.iterate_episodes(), strict=True):
        _same(e, got.observations, got.actions, got.rewards, got.terminations, got.truncations)
    # and back here, by id under MINARI_DATASETS_PATH, as minari.load_dataset finds it
    back = ds.load("pbrl/toy-v0")
    for e, got in zip(eps, back.episodes, strict=True):
        _same(e, got.observations, got.actions, got.rewards, got.terminations, got.truncations)
    assert back.metadata["pbrl_env"] == "toy"


def test_a_dataset_written_by_minari_loads_here(tmp_path, monkeypatch):
    import gymnasium as gym
    from minari.data_collector import EpisodeBuffer

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    eps = _episodes(np.random.default_rng(1), [4, 6])
    buffers = [EpisodeBuffer(observations=e.observations, actions=e.actions, rewards=e.rewards,
                             terminations=e.terminations, truncations=e.truncations) for e in eps]
    minari.create_dataset_from_buffers(
        "elsewhere/toy-v1", buffers, observation_space=gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
        action_space=gym.spaces.Box(-1.0, 1.0, (2,), np.float32), algorithm_name="test", author="t",
        author_email="t@example.org", code_permalink="none", description="toy")
    got = ds.load(str(tmp_path / "elsewhere" / "toy-v1"))
    assert "pbrl_env" not in got.metadata  # from elsewhere: checked by shapes only
    for e, g in zip(eps, got.episodes, strict=True):
        _same(e, g.observations, g.actions, g.rewards, g.terminations, g.truncations)
    tr = ds.transitions(got)  # flattened: s' of step t is s of step t + 1, terminal only where the env ended
    np.testing.assert_array_equal(tr.next_obs[:4], eps[0].observations[1:])
    np.testing.assert_array_equal(tr.obs[4:], eps[1].observations[:-1])
    np.testing.assert_array_equal(tr.terminal, [0, 0, 0, 1, 0, 0, 0, 0, 0, 0])


@pytest.fixture
def good(tmp_path):
    path = str(tmp_path / "good")
    ds.write(path, _episodes(np.random.default_rng(2), [3, 4], o=6, a=2), {"pbrl_env": "point_mass"})
    return path


def _edit(path, fn):
    with h5py.File(os.path.join(path, "data", "main_data.hdf5"), "a") as f:
        fn(f)


@pytest.mark.parametrize("break_it, message", [
    (lambda f: f["episode_1"].__delitem__("rewards"), r"episode_1 lacks \['rewards'\]"),
    (lambda f: (f["episode_0"].__delitem__("observations"),
                f["episode_0"].create_dataset("observations", data=np.zeros((3, 6)))),
     r"episode_0: observations has shape \(3, 6\), expected \(4, 6\)"),
    (lambda f: f["episode_1"]["actions"].__setitem__((2, 1), np.nan),
     r"episode_1: actions holds 1 non-finite values \(first at \[2, 1\]\)"),
    (lambda f: f["episode_0"]["observations"].__setitem__((0, 0), np.inf),
     r"observations holds 1 non-finite"),
])
def test_bad_datasets_are_refused_saying_where(good, break_it, message):
    _edit(good, break_it)
    with pytest.raises(ds.DatasetError, match=message):
        ds.load(good)


def test_env_mismatch_missing_files_and_spaces_are_refused(good, tmp_path):
    with pytest.raises(ds.DatasetError, match="collected on 'point_mass', not 'arm_reach'"):
        ds.load(good, env_name="arm_reach")
    with pytest.raises(ds.DatasetError, match="has observations of 6 and actions of 2; the env ArmReach has"):
        ds.load(good, env=envs.make("arm_reach"))  # a dataset from elsewhere is checked by its sizes
    ds.load(good, env=envs.make("point_mass"), env_name="point_mass")  # the right env passes
    with pytest.raises(ds.DatasetError, match="no dataset at"):
        ds.load(str(tmp_path / "nowhere"))
    meta_path = os.path.join(good, "data", "metadata.json")
    meta = json.load(open(meta_path))
    json.dump({**meta, "total_episodes": 5}, open(meta_path, "w"))
    with pytest.raises(ds.DatasetError, match="says 5 episodes"):
        ds.load(good)
    json.dump({k: v for k, v in meta.items() if k != "action_space"}, open(meta_path, "w"))
    with pytest.raises(ds.DatasetError, match="has no 'action_space'"):
        ds.load(good)
    os.remove(os.path.join(good, "data", "main_data.hdf5"))
    json.dump(meta, open(meta_path, "w"))
    with pytest.raises(ds.DatasetError, match="has no main_data.hdf5"):
        ds.load(good)
    with pytest.raises(ds.DatasetError, match="a dataset already exists"):
        ds.write(good, _episodes(np.random.default_rng(0), [2]))
    shutil.rmtree(good)


# --- IQL's pieces against NumPy --------------------------------------------------------------------
def test_expectile_loss_by_hand_and_its_minimiser():
    diff = jnp.array([-2.0, -0.5, 0.0, 1.0, 3.0])
    # weights 1 − τ below zero, τ at and above: (0.3·4 + 0.3·0.25 + 0.7·0 + 0.7·1 + 0.7·9) / 5
    assert float(iql.expectile_loss(diff, 0.7)) == pytest.approx(8.275 / 5, rel=1e-6)
    assert float(iql.expectile_loss(diff, 0.5)) == pytest.approx(0.5 * float((diff**2).mean()), rel=1e-6)
    # the v minimising E[L₂^τ(x − v)] is the τ-expectile: the mean at τ = 0.5, above it for τ > 0.5,
    # and it solves τ Σ_{x>v}(x − v) = (1 − τ) Σ_{x<v}(v − x) (NumPy bisection)
    x = np.random.default_rng(0).normal(size=200).astype(np.float32)
    grad = jax.grad(lambda v, tau: iql.expectile_loss(jnp.asarray(x) - v, tau))

    def expectile(tau):
        lo, hi = x.min(), x.max()
        for _ in range(60):
            v = (lo + hi) / 2
            g = tau * np.clip(x - v, 0, None).sum() - (1 - tau) * np.clip(v - x, 0, None).sum()
            lo, hi = (v, hi) if g > 0 else (lo, v)
        return v

    assert expectile(0.5) == pytest.approx(x.mean(), abs=1e-5)
    for tau in (0.5, 0.7, 0.9):
        assert abs(float(grad(jnp.float32(expectile(tau)), tau))) < 1e-4
    assert x.mean() < expectile(0.7) < expectile(0.9) < x.max()


def test_advantage_weights_by_hand():
    adv = jnp.array([-1.0, 0.0, 0.5, 2.0])
    np.testing.assert_allclose(iql.advantage_weights(adv, 3.0), [np.exp(-3.0), 1.0, np.exp(1.5), 100.0],
                               rtol=1e-6)  # exp(6) = 403 is clipped at 100
    np.testing.assert_array_equal(iql.advantage_weights(adv, 0.0), np.ones(4))  # β = 0: BC


def test_gaussian_log_prob_by_hand():
    mean, log_std = jnp.array([[0.0, 0.5]]), jnp.log(jnp.array([[1.0, 2.0]]))
    x = jnp.array([[1.0, -1.5]])
    # −½(1² + (−2/2)²) − log 2 − log 2π
    want = -0.5 * (1.0 + 1.0) - np.log(2.0) - np.log(2 * np.pi)
    assert float(iql.gaussian_log_prob(mean, log_std, x)[0]) == pytest.approx(want, rel=1e-6)


# --- collection ------------------------------------------------------------------------------------
ENV = envs.make("point_mass")


def _scripted(params, key, obs):  # point_mass: head straight for the goal, as fast as allowed
    return jnp.clip((obs[..., 4:6] - obs[..., 0:2]) * 10.0, -1.0, 1.0)


def test_collected_episodes_follow_point_mass_dynamics():
    eps = collect.rollout_episodes(ENV, collect.random_policy(2), None, jax.random.PRNGKey(3), 5, 12,
                                   noise=0.2, batch=2)  # 3 batches: 2 + 2 + 1
    assert len(eps) == 5 and all(len(e) == 12 for e in eps)
    cfg = ENV.config
    for e in eps:
        pos, vel, goal = e.observations[:, 0:2], e.observations[:, 2:4], e.observations[:, 4:6]
        a = e.actions
        assert np.abs(a).max() <= 1.0
        # vel_{t+1} = max_speed · a_t, pos_{t+1} = clip(pos_t + dt · vel_{t+1}, −1, 1); the goal stays
        np.testing.assert_allclose(vel[1:], cfg["max_speed"] * a, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(pos[1:], np.clip(pos[:-1] + cfg["dt"] * vel[1:], -1, 1), atol=1e-5)
        np.testing.assert_array_equal(goal, np.broadcast_to(goal[0], goal.shape))
        dist = np.linalg.norm(goal[1:] - pos[1:], axis=-1)
        np.testing.assert_allclose(e.rewards, -dist - cfg["ctrl_cost_weight"] * (a**2).sum(-1), atol=1e-5)
        assert not e.terminations.any() and e.truncations.tolist() == [False] * 11 + [True]


# --- a tiny IQL run on a mixed dataset, against BC --------------------------------------------------
@pytest.fixture(scope="module")
def mixed():
    good = collect.rollout_episodes(ENV, _scripted, None, jax.random.PRNGKey(0), 10, 50, noise=0.3)
    rand = collect.rollout_episodes(ENV, collect.random_policy(2), None, jax.random.PRNGKey(1), 90, 50)
    return ds.Dataset(good + rand, {"pbrl_env": "point_mass"}), good, rand


def test_iql_learns_from_a_mostly_random_dataset_where_bc_copies_it(mixed, monkeypatch):
    data, good, rand = mixed
    # 6 runs x 3000 updates: running, not compiling, is this test's cost, and XLA's defaults run
    # it faster than the suite's FAST_XLA_FLAGS (tests/conftest.py): the file took 57 CPU s instead of 72
    monkeypatch.setattr(train, "compiled", lambda program, _compiled=train.compiled: jax.jit(
        _compiled(program), compiler_options=XLA_DEFAULTS))
    c = train.offline_config("point_mass", "iql", ["num_updates=3000", "eval_every=1500", "hidden=(64, 64)",
                                                   "batch_size=128", "num_seeds=3"])
    assert (c.expectile, c.beta) == iql.FAMILIES["locomotion"]
    result = train.train_offline(c, data, grid={"beta": [0.0, 3.0]})  # BC and IQL, one program
    table = result.table()
    print(table)
    bc, iq = (table[table.beta == b].eval_gt_return.to_numpy() for b in (0.0, 3.0))
    random_return = np.mean([e.rewards.sum() for e in rand])
    good_return = np.mean([e.rewards.sum() for e in good])
    # BC imitates a dataset that is 90 % random; IQL's advantage weights pick the good 10 %:
    # over 3 seeds IQL's mean return is above BC's, and above the random episodes' mean
    assert iq.mean() > bc.mean(), (iq, bc)
    assert iq.mean() > random_return
    assert good_return > iq.max()  # the scripted controller is still the better policy
    curves = result.curves()
    assert curves.updates.max() == 3000 and np.isfinite(curves.critic_loss).all()


# --- the replay buffer as episodes (a hand-made ring buffer; no run is trained) ----------------------
def test_a_replay_buffer_becomes_episodes_in_write_order(monkeypatch):
    import types

    from pbrl_jax.feedback.buffers import ReplayBuffer

    rows, n = 5, 2
    # env 0 wrote steps 0..6 (7 > 5 rows: wrapped, ptr = 2); done after steps 1 and 4, step 4 terminated
    obs = np.arange(7, dtype=np.float32)[:, None, None] * np.ones((1, n, 1), np.float32)
    obs[:, 1] += 100.0
    done = np.zeros((7, n), bool)
    done[[1, 4], 0] = True
    term = np.zeros((7, n), bool)
    term[4, 0] = True
    order = np.arange(7) % rows  # step s sits in row s % rows; steps 5, 6 overwrote rows 0, 1
    buf = ReplayBuffer.create(rows, n, 1, 1)
    z = lambda x: np.zeros((rows,) + x.shape[1:], x.dtype)
    fields = {k: z(v) for k, v in dict(obs=obs, next_obs=obs, action=obs, gt_reward=obs[..., 0], done=done,
                                        terminated=term).items()}
    for s in range(7):
        for k, v in dict(obs=obs, next_obs=obs + 0.5, action=obs * 0.1, gt_reward=obs[..., 0], done=done,
                         terminated=term).items():
            fields[k][order[s]] = v[s]
    buf = buf.replace(**{k: jnp.asarray(v) for k, v in fields.items()}, ptr=jnp.int32(7 % rows),
                      count=jnp.int32(rows))
    state = types.SimpleNamespace(buffer=buf)
    monkeypatch.setattr(collect, "_run_state", lambda path, env: (None, None, state))
    eps = collect.replay_episodes("RUN", "point_mass")
    # rows in write order are steps 2..6; env 0: [2 3 4] (terminated at 4), [5 6] (running: truncated);
    # env 1 never ended: [2 .. 6] truncated at its last step
    got = [(e.observations[:-1, 0].tolist(), e.observations[-1, 0], e.terminations.tolist(),
            e.truncations.tolist()) for e in eps]
    assert got == [([2, 3, 4], 4.5, [False, False, True], [False, False, False]),
                   ([5, 6], 6.5, [False, False], [False, True]),
                   ([102, 103, 104, 105, 106], 106.5, [False] * 5, [False] * 4 + [True])]
    np.testing.assert_allclose(eps[0].actions[:, 0], [0.2, 0.3, 0.4], rtol=1e-6)
    np.testing.assert_array_equal(eps[1].rewards, [5, 6])


# --- an expert bundle made from data, used as a collection policy -----------------------------------
def test_an_offline_expert_is_a_bundle_that_acts_as_its_policy(mixed, tmp_path):
    from pbrl_jax import cli
    from pbrl_jax.intervention.bundle import load_expert

    data, _, _ = mixed
    path = str(tmp_path / "mixed")
    ds.write(path, data.episodes[:20], data.metadata)
    c = train.offline_config("point_mass", "bc", ["num_updates=20", "eval_every=10", "hidden=(16, 16)",
                                                  "batch_size=16", "num_seeds=2"])
    assert c.beta == 0.0
    bundle, entry, result = train.make_offline_expert(c, path, out_dir=str(tmp_path / "run"), eval_episodes=4)
    expert = load_expert(bundle)
    best = json.load(open(tmp_path / "run" / "summary.json"))["best_run"]
    state = jax.tree.map(lambda x: x[best], result.state)
    obs = jnp.asarray(data.episodes[0].observations)
    np.testing.assert_array_equal(expert.act(obs), result.program.mean_action(state, obs))
    np.testing.assert_array_equal(expert.q(obs[:-1], jnp.asarray(data.episodes[0].actions)),
                                  result.program.sac.q_values(state.critic, obs[:-1],
                                                              jnp.asarray(data.episodes[0].actions)).min(0))
    assert expert.meta["offline"]["learner"] == "bc" and expert.meta["env"] == "point_mass"
    assert json.load(open(tmp_path / "run" / "experts.json"))[0]["path"] == bundle
    # `pbrl dataset` with the bundle as policy, no noise: each action is the expert's at its observation
    out = str(tmp_path / "by-expert")
    argv = ["dataset", "--env", "point_mass", "--policy", bundle, "--episodes", "3", "--out", out]
    assert cli.main(argv) == 0
    got = ds.load(out, env_name="point_mass")
    assert len(got.episodes) == 3 and got.metadata["pbrl_policy"] == [f"expert bundle {bundle}"]
    for e in got.episodes:
        np.testing.assert_allclose(e.actions, expert.act(jnp.asarray(e.observations[:-1])), atol=1e-6)
    assert cli.main(["dataset", "--env", "arm_reach", "--policy", bundle, "--episodes", "1",
                     "--out", str(tmp_path / "x")]) == 2  # a bundle of another env is refused


# --- offline preference labels and the IPL / CPL losses against NumPy -------------------------------
def _np_softplus(x):
    return np.log1p(np.exp(-np.abs(x))) + np.maximum(x, 0)


def test_bradley_terry_cpl_and_ipl_losses_against_numpy():
    from pbrl_jax.offline import prefs

    s = jnp.array([[0.0, 1.0], [2.0, -1.0], [0.5, 0.5]])
    y = jnp.array([1.0, 0.0, 0.5])
    # by hand: −log σ(1) ; −log σ(3) ; ½(−log σ(0)) + ½(−log σ(0)) = log 2
    want = np.mean([np.log1p(np.exp(-1.0)), np.log1p(np.exp(-3.0)), np.log(2.0)])
    assert float(prefs.bradley_terry_loss(s, y)) == pytest.approx(want, rel=1e-6)
    assert float(prefs.bradley_terry_loss(s, y, jnp.array([True, False, False]))) == pytest.approx(
        np.log1p(np.exp(-1.0)), rel=1e-6)  # masked pairs count for nothing

    rng = np.random.default_rng(0)
    logp = rng.normal(size=(4, 2, 5)).astype(np.float32)
    yy = np.array([1.0, 0.0, 0.5, 1.0], np.float32)
    alpha, gamma, bias = 0.1, 0.9, 0.5
    score = alpha * (logp * gamma ** np.arange(5)).sum(-1)
    ref = np.mean(yy * _np_softplus(-(score[:, 1] - bias * score[:, 0]))
                  + (1 - yy) * _np_softplus(-(score[:, 0] - bias * score[:, 1])))
    assert float(prefs.cpl_loss(jnp.asarray(logp), jnp.asarray(yy), alpha, gamma, bias)) == pytest.approx(
        ref, rel=1e-5)

    q, v_next = rng.normal(size=(4, 2, 5)), rng.normal(size=(4, 2, 5))
    term = np.zeros((4, 2, 5))
    term[0, 1, -1] = 1.0  # no bootstrap after a termination
    r = q - 0.99 * (1 - term) * v_next
    assert r[0, 1, -1] == q[0, 1, -1]
    score = r.sum(-1)
    ref = np.mean(yy * _np_softplus(-(score[:, 1] - score[:, 0]))
                  + (1 - yy) * _np_softplus(-(score[:, 0] - score[:, 1])))
    ref += 0.5 * (r**2).mean()
    got = prefs.ipl_loss(*(jnp.asarray(a, jnp.float32) for a in (q, v_next, term, yy)), 0.99, 0.5)
    assert float(got) == pytest.approx(ref, rel=1e-5)


def test_segment_pairs_come_from_within_episodes_and_the_oracle_prefers_the_higher_return():
    from pbrl_jax.feedback import teachers
    from pbrl_jax.offline import prefs

    eps = _episodes(np.random.default_rng(4), [6, 2, 4])  # the 2-step episode holds no 3-step segment
    data = ds.Dataset(eps, {})
    pairs = prefs.segment_pairs(data, 50, 3, seed=1)
    assert pairs["obs"].shape == (50, 2, 3, 3) and pairs["action"].shape == (50, 2, 3, 2)
    for q in range(50):
        for j in range(2):
            seg = pairs["obs"][q, j]
            hits = [(i, t) for i, e in enumerate(eps) for t in range(len(e) - 2)
                    if np.array_equal(e.observations[t:t + 3], seg)]
            assert len(hits) == 1 and hits[0][0] != 1
            i, t = hits[0]
            np.testing.assert_array_equal(pairs["next_obs"][q, j], eps[i].observations[t + 1:t + 4])
            np.testing.assert_array_equal(pairs["reward"][q, j], eps[i].rewards[t:t + 3])
    reward = jnp.asarray(pairs["reward"])
    y, labelled = prefs.label_pairs(jax.random.PRNGKey(0), teachers.preset("oracle"), reward)
    np.testing.assert_array_equal(y, (pairs["reward"][:, 1].sum(-1) > pairs["reward"][:, 0].sum(-1)))
    assert bool(labelled.all())
    y, _ = prefs.label_pairs(jax.random.PRNGKey(0), teachers.preset("mistake"), reward)
    rational = pairs["reward"][:, 1].sum(-1) > pairs["reward"][:, 0].sum(-1)
    assert 0 < int((np.asarray(y) != rational).sum()) < 25  # ε = 0.1 flips some of 50, far from half


@pytest.mark.parametrize("argv, message", [
    (["expert", "--offline", "GOOD", "--checkpoints", "2"], "--offline takes --env, --learner"),
    (["expert", "--offline", "NOWHERE"], "no dataset at"),
    (["expert", "--offline", "GOOD", "--set", "bogus=1"], "unknown config key 'bogus'"),
    (["expert", "--offline", "GOOD", "--learner", "sac"],
     r"no offline learner 'sac'; registered: \['bc', 'cpl', 'ipl', 'iql', 'pt', 'ptx'\]"),
    (["expert", "--offline", "GOOD", "--set", "eval_every=3"], r"num_updates \(20000\) must be a multiple"),
    (["dataset", "--env", "point_mass", "--policy", "NOWHERE", "--out", "OUT"], "is neither 'random'"),
])
def test_cli_refuses_what_it_cannot_do_before_compiling(good, tmp_path, capsys, argv, message):
    from pbrl_jax import cli

    subst = {"GOOD": good, "NOWHERE": str(tmp_path / "nowhere"), "OUT": str(tmp_path / "out")}
    assert cli.main([subst.get(a, a) for a in argv]) == 2
    assert re.search(message, capsys.readouterr().err)
