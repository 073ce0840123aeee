"""PEBBLE: SAC pieces against closed forms, the replay buffer and k-NN bonus against plain
numpy, rewards computed at sample time from the current model, exact label accounting, bad
configs, and a tiny run on point_mass that must learn; that run and the tiny PrefPPO equal the
golden runs (the methods off) bit for bit."""

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import DATA, assert_equals_a_golden_variant, golden_runs, tiny_pebble_config

import pbrl_jax
from pbrl_jax.agents.sac import SAC, SACHParams
from pbrl_jax.config import ConfigError, apply_overrides, hparams_from_config
from pbrl_jax.feedback.buffers import ReplayBuffer
from pbrl_jax.feedback.reward_model import step_features
from pbrl_jax.learners import exploration


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    sac = SAC(3, 2, hidden=(8,))
    hp = SACHParams()
    state = sac.init(jax.random.PRNGKey(0), hp)
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 3))
    key = jax.random.PRNGKey(2)
    action, log_prob = sac.sample_with_log_prob(state.actor, key, obs)
    mean, log_std = sac._dist(state.actor, obs)
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape)
    u, mean, std = (np.asarray(v, np.float64) for v in (u, mean, jnp.exp(log_std)))
    gauss = (-0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * np.log(2 * np.pi)).sum(-1)
    expected = gauss - np.log(1 - np.tanh(u) ** 2).sum(-1)
    np.testing.assert_allclose(np.asarray(action), np.tanh(u), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(log_prob), expected, rtol=1e-4, atol=1e-4)
    assert np.all(np.abs(np.asarray(sac.mean_action(state, obs))) < 1)


def test_sac_update_polyak_targets_and_temperature():
    sac = SAC(3, 2, hidden=(8,))
    hp = SACHParams(tau=0.25)
    state = sac.init(jax.random.PRNGKey(0), hp)
    np.testing.assert_allclose(float(jnp.exp(state.log_alpha)), 0.1, rtol=1e-6)
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    from pbrl_jax.agents.sac import Batch

    batch = Batch(obs=jax.random.normal(k[0], (32, 3)), action=jnp.tanh(jax.random.normal(k[1], (32, 2))),
                  reward=jax.random.normal(k[2], (32,)), next_obs=jax.random.normal(k[0], (32, 3)),
                  discount=jnp.ones(32))
    new, metrics = jax.jit(sac.update)(state, hp, batch, jax.random.PRNGKey(3))
    # targets move a quarter of the way to the updated critics
    expected = jax.tree.map(lambda c, t: 0.25 * c + 0.75 * t, new.critic, state.target_critic)
    for a, b in zip(jax.tree.leaves(new.target_critic), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    # twin critics differ (independent inits) and both moved
    kernels = state.critic["params"]["Dense_0"]["kernel"]
    assert not np.allclose(kernels[0], kernels[1])
    # temperature: Adam's first step moves log α by −lr·sign(entropy − target)
    step = float(new.log_alpha - state.log_alpha)
    sign = np.sign(float(metrics["entropy"]) - sac.target_entropy)
    np.testing.assert_allclose(step, -sign * 3e-4, rtol=1e-3)
    assert np.isfinite(float(metrics["critic_loss"])) and np.isfinite(float(metrics["actor_loss"]))


def test_bfloat16_compute_keeps_float32_state_and_tracks_the_float32_update():
    """``compute_dtype="bfloat16"``: the layers compute in bf16 (their outputs are rounded to bf16's
    8-bit mantissa), but parameters, optimiser state and every output stay float32, and one update
    from the same state lands within bf16's rounding of the float32 update."""
    from pbrl_jax.agents.sac import Batch

    f32, bf16 = SAC(3, 2, hidden=(16, 16)), SAC(3, 2, hidden=(16, 16), compute_dtype="bfloat16")
    hp = SACHParams()
    state = f32.init(jax.random.PRNGKey(0), hp)
    assert jax.tree.structure(state) == jax.tree.structure(bf16.init(jax.random.PRNGKey(0), hp))
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = Batch(obs=jax.random.normal(k[0], (64, 3)), action=jnp.tanh(jax.random.normal(k[1], (64, 2))),
                  reward=jax.random.normal(k[2], (64,)), next_obs=jax.random.normal(k[0], (64, 3)),
                  discount=jnp.ones(64))
    q32 = f32.q_values(state.critic, batch.obs, batch.action)
    q16 = bf16.q_values(state.critic, batch.obs, batch.action)
    assert q16.dtype == jnp.float32
    assert not np.array_equal(np.asarray(q32), np.asarray(q16))  # bf16 really computed
    # bf16 keeps 8 bits of mantissa: relative rounding 2^-8 a layer, three layers
    scale = float(jnp.abs(q32).max())
    np.testing.assert_allclose(np.asarray(q16), np.asarray(q32), rtol=0.05, atol=0.05 * scale)
    new32, m32 = jax.jit(f32.update)(state, hp, batch, jax.random.PRNGKey(3))
    new16, m16 = jax.jit(bf16.update)(state, hp, batch, jax.random.PRNGKey(3))
    leaves = jax.tree.leaves(new16.critic) + jax.tree.leaves(new16.actor) + jax.tree.leaves(new16.critic_opt)
    assert all(leaf.dtype in (jnp.float32, jnp.int32) for leaf in leaves)
    # one Adam step moves each weight by about lr = 3e-4, whatever the gradient's size: the two
    # updates differ by less than that step
    for a, b in zip(jax.tree.leaves(new16.critic), jax.tree.leaves(new32.critic), strict=True):
        assert float(jnp.abs(a - b).max()) <= 3e-4 * 2.01
    np.testing.assert_allclose(float(m16["critic_loss"]), float(m32["critic_loss"]), rtol=0.05)


def test_targets_take_a_polyak_step_every_second_update():
    """PEBBLE's critic_target_update_frequency = 2: updates 0, 2, 4 move the targets by τ
    towards the critics of that moment; updates 1, 3 leave them (hand-computed recursion)."""
    sac = SAC(3, 2, hidden=(8,), target_update_every=2)
    hp = SACHParams(tau=0.25)
    state = sac.init(jax.random.PRNGKey(0), hp)
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    from pbrl_jax.agents.sac import Batch

    batch = Batch(obs=jax.random.normal(k[0], (16, 3)), action=jnp.tanh(jax.random.normal(k[1], (16, 2))),
                  reward=jax.random.normal(k[2], (16,)), next_obs=jax.random.normal(k[1], (16, 3)),
                  discount=jnp.ones(16))
    update = jax.jit(sac.update)
    expected = jax.tree.map(np.asarray, state.target_critic)
    for i in range(5):
        state, _ = update(state, hp, batch, jax.random.PRNGKey(10 + i))
        if i % 2 == 0:
            expected = jax.tree.map(lambda c, t: 0.25 * np.asarray(c) + 0.75 * t, state.critic, expected)
        for a, b in zip(jax.tree.leaves(state.target_critic), jax.tree.leaves(expected), strict=True):
            np.testing.assert_allclose(np.asarray(a), b, rtol=1e-5, atol=1e-6, err_msg=f"update {i}")
        assert int(state.step) == i + 1
    assert not np.allclose(jax.tree.leaves(state.critic)[0], jax.tree.leaves(state.target_critic)[0])


def test_reset_critic_reinitialises_critic_and_targets_only():
    sac = SAC(3, 2, hidden=(8,))
    hp = SACHParams()
    state = sac.init(jax.random.PRNGKey(0), hp)
    state = state.replace(critic=jax.tree.map(lambda x: x + 1.0, state.critic))
    reset = sac.reset_critic(state, jax.random.PRNGKey(5), hp)
    for a, b in zip(jax.tree.leaves(reset.critic), jax.tree.leaves(reset.target_critic), strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.allclose(jax.tree.leaves(reset.critic)[0], jax.tree.leaves(state.critic)[0])
    assert jax.tree.all(jax.tree.map(lambda a, b: bool(jnp.all(a == b)), reset.actor, state.actor))


# --- replay buffer and k-NN bonus --------------------------------------------------------------
def _filled_buffer(rows=12, envs=3, steps=17, seed=0):
    """Buffer whose obs feature 0 holds the global step and feature 1 the env index; returns
    the buffer and the done matrix [steps, envs] written."""
    rng = np.random.default_rng(seed)
    done = rng.random((steps, envs)) < 0.15
    buf = ReplayBuffer.create(rows, envs, 2, 1)
    obs = np.stack(np.broadcast_arrays(np.arange(steps)[:, None], np.arange(envs)[None, :]), -1)
    obs = obs.astype(np.float32)
    for t0 in range(0, steps, 5):  # blocks of 5 rows, the last partial, with wrap-around
        sl = slice(t0, min(t0 + 5, steps))
        buf = buf.add(obs[sl], np.zeros_like(obs[sl, :, :1]), obs[sl] + 1, obs[sl, :, 0] * 10,
                      done[sl], done[sl])
    return buf, done, obs


def test_replay_buffer_ring_matches_numpy():
    buf, done, obs = _filled_buffer()
    steps, rows = obs.shape[0], buf.rows
    assert int(buf.count) == rows and int(buf.ptr) == steps % rows
    for t in range(steps - rows, steps):  # the newest `rows` steps live at row t % rows
        np.testing.assert_array_equal(np.asarray(buf.obs[t % rows]), obs[t])
        np.testing.assert_array_equal(np.asarray(buf.done[t % rows]), done[t])
    row, env = buf.sample_index(jax.random.PRNGKey(0), 500)
    assert int(row.max()) < rows and int(env.max()) < 3


def test_buffer_segments_stay_inside_one_episode_and_the_window():
    buf, done, obs = _filled_buffer(rows=12, envs=3, steps=17)
    horizon, window = 4, 10
    segments = jax.jit(buf.segments, static_argnums=(1, 2, 3))
    x, gt, valid = segments(jax.random.PRNGKey(1), 200, horizon, window)
    x, gt, valid = map(np.asarray, (x, gt, valid))
    steps = obs.shape[0]
    # reference: the set of valid (env, first step) windows, by brute force
    allowed = {(n, s) for n in range(3) for s in range(steps - window, steps - horizon + 1)
               if not done[s: s + horizon - 1, n].any()}
    assert valid.any()
    for k in range(len(valid)):
        t, n = x[k, :, 0].astype(int), int(x[k, 0, 1])
        if valid[k]:
            assert (n, t[0]) in allowed
            np.testing.assert_array_equal(t, t[0] + np.arange(horizon))  # time order, contiguous
            np.testing.assert_array_equal(gt[k], t * 10.0)
    # an env with at least one valid window is always given a valid segment
    envs_with_window = {n for n, _ in allowed}
    assert all(valid[k] for k in range(len(valid)) if int(x[k, 0, 1]) in envs_with_window)


def test_knn_distance_matches_brute_force():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(7, 4)).astype(np.float32)
    ref = rng.normal(size=(50, 4)).astype(np.float32)
    ref[3] = x[2]  # a duplicate counts as a neighbour at distance 0
    dist = np.sqrt(((x[:, None] - ref[None]) ** 2).sum(-1))
    for k in (1, 5):
        np.testing.assert_allclose(np.asarray(exploration.knn_distance(x, ref, k)),
                                   np.sort(dist, 1)[:, k - 1], rtol=1e-4, atol=1e-4)
    assert float(exploration.knn_distance(x, ref, 1)[2]) < 1e-3


def test_running_mean_std_matches_numpy():
    rng = np.random.default_rng(0)
    chunks = [rng.normal(2.0, 3.0, size=n) for n in (5, 17, 40)]
    stats = exploration.RunningMeanStd.create()
    for c in chunks:
        stats = stats.update(jnp.asarray(c, jnp.float32))
    allx = np.concatenate(chunks)
    np.testing.assert_allclose(float(stats.mean), allx.mean(), rtol=1e-3)
    np.testing.assert_allclose(float(stats.std), allx.std(), rtol=1e-3)


# --- the program --------------------------------------------------------------------------------
@functools.cache
def _state_with_data(tiny_pebble):
    """An init state whose buffer holds 150 rows of random transitions (episodes of 50 steps),
    written directly: no env step needs compiling. Built once (the tests only read it), from the
    session's jitted init (``tiny_pebble.initial_state``; op by op, init and the buffer write
    cost ~180 small compiles)."""
    p = tiny_pebble.program
    ts = tiny_pebble.initial_state
    rows, n = 150, p.config.num_envs
    k = jax.random.split(jax.random.PRNGKey(1), 4)
    obs = jax.random.normal(k[0], (rows, n, p.obs_dim))
    action = jax.random.uniform(k[1], (rows, n, p.act_dim), minval=-1, maxval=1)
    done = jnp.broadcast_to((jnp.arange(rows) % 50 == 49)[:, None], (rows, n))
    buffer = jax.jit(type(ts.buffer).add)(ts.buffer, obs, action, jax.random.normal(k[2], obs.shape),
                                          jax.random.normal(k[3], (rows, n)), done, jnp.zeros_like(done))
    return ts.replace(buffer=buffer)


def test_batch_rewards_come_from_the_current_model(tiny_pebble):
    """After a reward update every sampled batch reward equals the *new* ensemble mean on that
    batch's (obs, action); before the end of pre-training it is the normalised k-NN bonus."""
    p, hp = tiny_pebble.program, tiny_pebble.hparams
    ts = _state_with_data(tiny_pebble)
    sample = jax.jit(p.sample_batch)
    key = jax.random.PRNGKey(3)
    after = jnp.int32(p.pretrain_end)
    batch0, _, _ = sample(ts, hp, key, after, ts.entropy_stats)
    ts1, _ = jax.jit(p.feedback)(ts, hp, jax.random.PRNGKey(4), jnp.int32(0))  # fits the model
    batch1, _, gt1 = sample(ts1, hp, key, after, ts1.entropy_stats)
    # the batch's true reward (a metric's input only) is the buffer's at the sampled transitions
    row, env = ts1.buffer.sample_index(jax.random.split(key)[0], p.config.sac.batch_size)
    np.testing.assert_array_equal(gt1, ts1.buffer.gt_reward[row, env])
    want = np.corrcoef(np.asarray(batch1.reward, np.float64), np.asarray(gt1, np.float64))[0, 1]
    np.testing.assert_allclose(float(p._batch_metrics(batch1, gt1)["batch_reward_corr"]), want, rtol=1e-4)
    np.testing.assert_array_equal(batch0.obs, batch1.obs)  # the same transitions…
    for b, st in ((batch0, ts.reward), (batch1, ts1.reward)):  # …rewarded by the model of the moment
        expected = jax.jit(p.rm.predict)(st, step_features(b.obs, b.action))[0]
        np.testing.assert_allclose(b.reward, expected, rtol=1e-5, atol=1e-6)
    assert not np.allclose(batch0.reward, batch1.reward)
    # pre-training: bonus = scale × k-NN distance / running std (stats include this batch)
    hp2 = hp.replace(entropy_scale=jnp.float32(2.0))
    batch, stats, _ = sample(ts, hp2, key, jnp.int32(p.random_iters), ts.entropy_stats)
    ratio = np.asarray(batch.reward) * float(stats.std) / 2.0
    assert np.all(ratio > 0) and int(stats.count) > 0
    _, key_ref = jax.random.split(key)
    ref_row, ref_env = ts.buffer.sample_index(key_ref, p.config.pebble.knn_samples)
    ref = ts.buffer.next_obs[ref_row, ref_env]
    raw = jax.jit(exploration.knn_distance, static_argnums=2)(batch.next_obs, ref, p.config.pebble.knn_k)
    np.testing.assert_allclose(ratio, np.asarray(raw), rtol=1e-4, atol=1e-5)


def test_tiny_pebble_learns_and_spends_exactly_the_budget(tiny_pebble):
    ts, m = tiny_pebble.run
    p = tiny_pebble.program
    random = jax.jit(p.evaluate_random)(jax.random.PRNGKey(9))["gt_return"]
    first, final = float(m["eval_gt_return"][0]), float(m["eval_gt_return"][-1])
    # point_mass rewards are −distance (random ≈ −45 over 50 steps): demand a third of the gap to 0
    assert final > float(random) + abs(float(random)) / 3, (final, float(random), first)
    assert int(ts.labels_used) == tiny_pebble.config.feedback.budget
    assert int(ts.prefs.size) == tiny_pebble.config.feedback.budget
    assert np.all(np.diff(np.asarray(m["labels_used"])) >= 0)
    assert np.isfinite(np.asarray(m["critic_loss"][1:])).all()
    # the batch reward's correlation with the true one: a chunk mean wherever SAC updated
    corr = np.asarray(m["batch_reward_corr"])
    np.testing.assert_array_equal(np.isnan(corr), np.isnan(np.asarray(m["batch_reward"])))
    assert np.isfinite(corr[1:]).all() and (np.abs(corr[1:]) <= 1).all()


def test_methods_off_give_todays_learners_bit_for_bit(tiny, tiny_pebble):
    """The tiny PrefPPO (2 seeds) and PEBBLE runs equal, bit for bit, those of the code before the
    methods and the per-component config (``tests/data/golden_tiny_runs.json``, written by the
    commit it names on the same JAX version, one variant per kind of machine). Here, not in
    test_methods.py: this file runs the tiny PEBBLE anyway (its 400 iterations are ~15 CPU s),
    and the PrefPPO program is loaded from the suite's compile cache where another file compiled it."""
    assert_equals_a_golden_variant(os.path.join(DATA, "golden_tiny_runs.json"),
                                   {"prefppo_two_seed": golden_runs(tiny.two_seed_run[3]),
                                    "pebble": golden_runs(tiny_pebble.run[1])})


def test_reset_iteration_runs_the_extra_updates(tiny_pebble):
    """Every iteration after the random phase runs round(utd × rollout_length) updates; the
    critic-reset iteration runs pebble.reset_update more (PEBBLE's update_after_reset)."""
    ts, _ = tiny_pebble.run
    p, c = tiny_pebble.program, tiny_pebble.config
    assert p.reset_at == p.pretrain_end and c.pebble.reset_update == 100
    expected = (p.num_iterations - p.random_iters) * p.updates_per_iter + c.pebble.reset_update
    assert int(ts.agent.step) == expected
    assert int(p.num_updates(jnp.int32(p.pretrain_end))) == p.updates_per_iter + 100
    assert int(p.num_updates(jnp.int32(p.pretrain_end + 1))) == p.updates_per_iter


def _primitives(jaxpr) -> set[str]:
    """Every primitive in a closed jaxpr, sub-jaxprs (cond branches, loops) included."""
    out = set()
    for eqn in jaxpr.eqns:
        out.add(eqn.primitive.name)
        for v in eqn.params.values():
            for sub in v if isinstance(v, (tuple, list)) else (v,):
                if hasattr(sub, "jaxpr"):
                    out |= _primitives(sub.jaxpr if hasattr(sub.jaxpr, "eqns") else sub.jaxpr.jaxpr)
                elif hasattr(sub, "eqns"):
                    out |= _primitives(sub)
    return out


@pytest.mark.parametrize("keep_phases", [False, True])
def test_ground_truth_sac_is_plain_sac_by_default(tiny_pebble, keep_phases):
    """reward_source=ground_truth: no k-NN bonus anywhere in the program (no top_k), no critic
    reset or extra updates, GT rewards from the first update; pebble.ground_truth_pretrain
    restores PEBBLE's phases (the old behaviour)."""
    c = apply_overrides(tiny_pebble_config(), ["reward_source='ground_truth'",
                                               f"pebble.ground_truth_pretrain={keep_phases}"])
    p = pbrl_jax.make_train(c)
    hp = hparams_from_config(c)
    ts = _state_with_data(tiny_pebble)
    jaxpr = jax.make_jaxpr(p.iteration)(ts, hp, jnp.int32(p.random_iters))
    learned = jax.make_jaxpr(tiny_pebble.program.iteration)(ts, tiny_pebble.hparams, jnp.int32(0))
    assert "top_k" in _primitives(learned.jaxpr)  # the detector sees PEBBLE's k-NN bonus
    assert ("top_k" in _primitives(jaxpr.jaxpr)) == keep_phases
    assert (p.reset_at is not None) == keep_phases
    # top-level conds: the random phase, plus the critic reset only when the phases are kept
    assert [e.primitive.name for e in jaxpr.jaxpr.eqns].count("cond") == 1 + keep_phases
    assert (p.pretrain_end == p.random_iters) != keep_phases
    first_update = p.random_iters
    assert int(p.num_updates(jnp.int32(tiny_pebble.program.pretrain_end))) == (
        p.updates_per_iter + (100 if keep_phases else 0))
    if not keep_phases:  # the first SAC batch is already rewarded by the ground truth
        batch, _, gt = jax.jit(p.sample_batch)(ts, hp, jax.random.PRNGKey(3), jnp.int32(first_update),
                                               ts.entropy_stats)
        row, env = ts.buffer.sample_index(jax.random.split(jax.random.PRNGKey(3))[0], c.sac.batch_size)
        np.testing.assert_array_equal(batch.reward, ts.buffer.gt_reward[row, env])
        np.testing.assert_array_equal(gt, batch.reward)  # so its batch_reward_corr is 1
        assert float(p._batch_metrics(batch, gt)["batch_reward_corr"]) == pytest.approx(1.0, abs=1e-6)


def test_second_pebble_train_does_not_recompile(tiny_pebble):
    _ = tiny_pebble.run
    count = tiny_pebble.trace_count
    hp = tiny_pebble.hparams
    hp = hp.replace(entropy_scale=jnp.float32(0.5), sac=hp.sac.replace(actor_lr=jnp.float32(1e-3)))
    tiny_pebble.train(jax.random.PRNGKey(1), hp)
    assert tiny_pebble.trace_count == count and tiny_pebble.train._cache_size() == 1


def test_feedback_and_phase_switches_are_conds_under_vmap(tiny_pebble):
    """The iteration number is unbatched: sessions, the critic reset and the random phase must
    stay ``cond``s in the vmapped program (a ``select`` would run them every iteration)."""
    p = tiny_pebble.program
    hp = jax.tree.map(lambda x: jnp.stack([x, x]), tiny_pebble.hparams)
    ts = jax.eval_shape(jax.vmap(p.init), jax.random.split(jax.random.PRNGKey(0), 2), hp)
    jaxpr = jax.make_jaxpr(jax.vmap(p.iteration, in_axes=(0, 0, None)))(ts, hp, jnp.int32(0))
    top = [e.primitive.name for e in jaxpr.jaxpr.eqns]
    assert top.count("cond") >= 3, top


@pytest.mark.parametrize("changes, message", [
    ({"sac.buffer_capacity": 800}, "fewer than feedback.query_window"),
    ({"feedback.query_window": 20}, "shorter than one segment"),
    ({"sac.utd": 0.0}, "sac.utd must be a positive number"),
    ({"sac.utd": 0.01}, "rounds to 0 gradient updates"),
    ({"pebble.knn_k": 256}, "pebble.knn_k (256) must be smaller than pebble.knn_samples (256)"),
    ({"pebble.pretrain_steps": 40_000}, "is not shorter than the run"),
    ({"sac.gamma": 1.5}, "sac.gamma must be in [0, 1]"),
    ({"pebble.random_steps": -1}, "pebble.random_steps must be an integer ≥ 0"),
    ({"feedback.budget": 5000}, "sessions"),
])
def test_bad_pebble_configs_fail_before_compiling(changes, message):
    c = tiny_pebble_config()
    c = apply_overrides(c, [f"{k}={v!r}" for k, v in changes.items()])
    with pytest.raises(ConfigError) as err:
        pbrl_jax.make_train(c)
    assert message in str(err.value)


def test_steps_per_sec_counts_a_pebble_windows_flops_by_hand():
    """benchmarks/steps_per_sec.py's FLOP count of a window (what `model_tflops_per_s` divides):
    41 iterations of the tiny PEBBLE config from the end of pre-training hold sessions at its
    iterations 0, 20 and 40 and the critic reset's extra updates at 0; the reward model's FLOPs by
    hand (2 × rows × fan-in × fan-out a layer; backward = weight gradients + input gradients of
    every layer but the first); GT-SAC counts the SAC updates alone."""
    import os
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                    "benchmarks"))
    try:
        import steps_per_sec
    finally:
        sys.path.pop(0)
    c = tiny_pebble_config()
    program = pbrl_jax.make_train(c)
    hp = hparams_from_config(c)
    it0 = program.pretrain_end
    r = steps_per_sec.sac_window_flops(program, c, hp, it0, 41)
    per_iter = round(c.sac.utd * c.rollout_length)
    assert r["grad_updates_in_window"] == 41 * per_iter + c.pebble.reset_update
    assert r["feedback_sessions_in_window"] == 3
    d = program.obs_dim + program.act_dim
    E, B, h = c.reward_model.ensemble_size, c.sac.batch_size, 64
    fwd_row = 2 * (d * h + h * h + h * h + h * 1)
    assert r["reward_inference_gflop_per_update"] * 1e9 == pytest.approx(E * B * fwd_row)
    rows = E * c.reward_model.batch_size * 2 * c.feedback.segment_length
    step = rows * (2 * fwd_row + 2 * (h * h + h * h + h * 1))
    fit = c.reward_model.updates_per_session * step
    assert r["reward_fit_tflop_per_session"] * 1e12 == pytest.approx(fit)
    assert r["sac_update_gflop"] > 0
    updates, sac = r["grad_updates_in_window"], r["sac_update_gflop"] * 1e9
    assert r["model_tflop_per_seed"] * 1e12 == pytest.approx(
        updates * sac + updates * E * B * fwd_row + 3 * fit)
    c.reward_source = "ground_truth"
    gt = steps_per_sec.sac_window_flops(pbrl_jax.make_train(c), c, hp, it0, 41)
    assert gt["grad_updates_in_window"] == 41 * per_iter and "feedback_sessions_in_window" not in gt
    assert gt["model_tflop_per_seed"] * 1e12 == pytest.approx(41 * per_iter * sac)
    c.reward_source, c.reward_model.fit = "learned", "epochs"  # a data-dependent fit length: no total
    assert steps_per_sec.sac_window_flops(program, c, hp, it0, 41)["model_tflop_per_seed"] is None
    c.reward_model.fit, c.surf.enabled = "steps", True  # SURF's fit does more work: no total either
    assert steps_per_sec.sac_window_flops(program, c, hp, it0, 41)["model_tflop_per_seed"] is None
