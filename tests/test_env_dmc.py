"""The DeepMind Control Suite envs (envs/dmc.py: MuJoCo Playground's MJX ports behind one adapter).

Each env compiles one program (module cache): a batched reset and a scan of a few steps of the
adapter and, beside it, of Playground's own env from the same keys with the same actions (the
adapter carries the physics state only, Playground every field), so the adapter's reward, done,
observation and physics state are checked against Playground's, step by step. The time
limit and the success-free evaluation are the trainer's (pbrl_jax.rollout), the same for every
env: they are checked on the cheapest one (cartpole). Only the walker's rollout runs in the default suite
(`-m slow` adds the others).
"""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

import envs  # noqa: E402
from pbrl_jax.learners import rollout  # noqa: E402

pytest.importorskip("mujoco_playground")

BATCH = 2
STEPS = 3
DMC = sorted(envs.DMC_TASKS)
# (obs size, action size) of dm_control's tasks (dm_control's observation specs, flattened).
SIZES = {
    "dmc_walker_walk": (24, 6), "dmc_walker_run": (24, 6), "dmc_walker_stand": (24, 6),
    "dmc_cheetah_run": (17, 6), "dmc_hopper_hop": (15, 4), "dmc_hopper_stand": (15, 4),
    "dmc_humanoid_stand": (67, 21), "dmc_cartpole_swingup": (5, 1), "dmc_finger_spin": (9, 2),
}
_CACHE = {}


def _program(env):
    """jit(key, actions [STEPS, B, a]) -> (reset states, adapter states [STEPS], Playground's
    states [STEPS]): the adapter's rollout (its carried state the physics state only) and
    Playground's own from the same keys (its full mjx.Data carried)."""
    pg = env.playground_env

    def run(key, actions):
        keys = jax.random.split(key, BATCH)
        s0, p0 = jax.vmap(env.reset)(keys), jax.vmap(pg.reset)(keys)

        def body(carry, a):
            s, p = carry
            s, p = jax.vmap(env.step)(s, a), jax.vmap(pg.step)(p, a)
            return (s, p), (s, p)

        _, (ours, theirs) = jax.lax.scan(body, (s0, p0), actions)
        return s0, ours, theirs

    return jax.jit(run)


def rolled(name):
    """(env, reset states, adapter states, Playground's states) of `name`, compiled once."""
    if name not in _CACHE:
        env = envs.make(name)
        rng = np.random.default_rng(0)
        actions = jnp.asarray(rng.uniform(-1, 1, (STEPS, BATCH, env.action_size)), jnp.float32)
        _CACHE[name] = (env, *_program(env)(jax.random.PRNGKey(1), actions))
    return _CACHE[name]


def test_registry_table():
    assert set(SIZES) == set(envs.DMC_TASKS)
    assert set(DMC) <= set(envs.registered())
    for name in DMC:
        assert envs.default_config(name) == {"episode_length": 1000, "full_state": False}
        cls = envs._lookup(name)
        assert issubclass(cls, envs.DmcEnv) and cls.NAME == name
        assert cls.PLAYGROUND_NAME == envs.DMC_TASKS[name][0]


# In the default suite: the walker (the papers' task); the others, cartpole included (37 s of the
# suite's wall on 2 quiet cores, 2026-12-25, as much as the walker's), compile for 30-95 s each on
# 2 CPU cores: `pytest -m slow tests/test_env_dmc.py` runs them.
IN_SUITE = ("dmc_walker_walk",)


@pytest.mark.parametrize("name", [n if n in IN_SUITE else pytest.param(n, marks=pytest.mark.slow)
                                  for n in DMC])
def test_rollout_matches_playground(name):
    env, s0, ours, theirs = rolled(name)
    obs_size, act_size = SIZES[name]
    assert (env.observation_size, env.action_size) == (obs_size, act_size)
    assert s0.obs.shape == (BATCH, obs_size) and s0.obs.dtype == jnp.float32
    assert ours.obs.shape == (STEPS, BATCH, obs_size) and ours.obs.dtype == jnp.float32
    assert ours.reward.shape == ours.done.shape == (STEPS, BATCH)
    for leaf in jax.tree.leaves((s0.obs, ours.obs, ours.reward, ours.metrics)):
        assert np.isfinite(np.asarray(leaf)).all()
    # The adapter adds nothing: Playground's reward, done, observation and reward terms, exactly,
    # and its physics state, though it carries only that (Playground carries every field).
    for f in ("qpos", "qvel", "qacc_warmstart", "time"):
        np.testing.assert_array_equal(np.asarray(getattr(ours.pipeline_state, f)),
                                      np.asarray(getattr(theirs.data, f)), err_msg=f)
    assert not np.asarray(ours.pipeline_state.xpos).any() and np.asarray(theirs.data.xpos).any()
    np.testing.assert_array_equal(np.asarray(ours.reward), np.asarray(theirs.reward))
    np.testing.assert_array_equal(np.asarray(ours.done), np.asarray(theirs.done))
    np.testing.assert_array_equal(np.asarray(ours.obs), np.asarray(theirs.obs).reshape(STEPS, BATCH, -1))
    assert set(ours.metrics) == set(theirs.metrics) and "success" not in ours.metrics
    for k in ours.metrics:
        np.testing.assert_array_equal(np.asarray(ours.metrics[k]), np.asarray(theirs.metrics[k]))
    assert (np.asarray(ours.done) == 0).all()  # no termination in a few random steps
    # dm_control's rewards lie in [0, 1]; the two resets differ (random initial states), except
    # HumanoidStand's, which Playground resets to one fixed pose.
    assert ((np.asarray(ours.reward) >= 0) & (np.asarray(ours.reward) <= 1)).all()
    if name != "dmc_humanoid_stand":
        assert not np.array_equal(np.asarray(s0.obs[0]), np.asarray(s0.obs[1]))
    # The physics advanced: the state after each step differs from the one before.
    assert not np.array_equal(np.asarray(ours.pipeline_state.qvel[0]), np.asarray(s0.pipeline_state.qvel))


def test_render_reads_the_pipeline_state():
    """envs.render needs `mj_model` and an mjx.Data with qpos/qvel/... as `pipeline_state`."""
    env, s0, _, _ = rolled("dmc_walker_walk")  # the rollout the walker's test compiled
    assert env.mj_model.nq == s0.pipeline_state.qpos.shape[-1]
    from envs.render import _as_stacked_data

    stacked = _as_stacked_data(s0)
    assert stacked["qpos"].shape == (BATCH, env.mj_model.nq)


def test_time_limit_and_success_free_evaluation():
    """Cartpole with episode_length 3: the trainer's unroll ends (truncates) every third step, and
    its evaluation reports the first episode's return and no success keys (DMC has none)."""
    env = envs.make("dmc_cartpole_swingup", episode_length=3)
    limit = env.config["episode_length"]
    assert limit == 3 and env.playground_env._config.episode_length == 3
    zero = lambda _k, o: jnp.zeros((o.shape[0], env.action_size))

    def by_hand(key):
        """evaluate's first episode from its own reset keys, zero actions, stepped by the env alone."""
        key_reset, _ = jax.random.split(key)
        key_state, _ = jax.random.split(key_reset)
        s = jax.vmap(env.reset)(jax.random.split(key_state, BATCH))

        def step(s, _):
            s = jax.vmap(env.step)(s, jnp.zeros((BATCH, env.action_size)))
            return s, s.reward

        return jax.lax.scan(step, s, None, length=limit)[1].sum(0)  # [BATCH]

    @jax.jit  # one program (an eager reference costs hundreds of op-by-op compiles)
    def both(key):
        carry = rollout.reset(env, key, BATCH)
        _, tr = rollout.unroll(env, zero, carry, key, 7, limit)
        return tr, rollout.evaluate(env, zero, key, BATCH, limit), by_hand(key)

    key = jax.random.PRNGKey(3)
    tr, ev, total = both(key)
    expect = np.zeros((7, BATCH), bool)
    expect[[2, 5]] = True
    np.testing.assert_array_equal(np.asarray(tr.done), expect)
    np.testing.assert_array_equal(np.asarray(tr.truncated), expect)
    assert set(ev) == {"gt_return"}
    total = np.asarray(total, np.float64)
    assert total.shape == (BATCH,) and total[0] != total[1]  # two episodes, two returns
    np.testing.assert_allclose(float(ev["gt_return"]), total.mean(), rtol=1e-5)


def test_missing_playground_raises_with_pip_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "mujoco_playground", None)  # import now raises ImportError
    with pytest.raises(ImportError, match=r"pip install playground==0\.2\.0"):
        envs.make("dmc_walker_walk")


def test_import_envs_does_not_import_playground():
    code = ("import sys, envs; "
            "print('mujoco_playground' in sys.modules, 'dmc_walker_walk' in envs.registered())")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=dict(os.environ, PYTHONPATH=ROOT),
                         capture_output=True, text=True, timeout=300, check=True).stdout.split()
    assert out[-2:] == ["False", "True"]


def test_unknown_override_lists_valid_keys():
    with pytest.raises(ValueError, match="episode_length"):
        envs.make("dmc_walker_walk", n_substeps=2)


# -- dmc_quadruped_walk (own MJX code on dm_control's XML) --------------------------------------

TOES = ("front_left", "front_right", "back_right", "back_left")


@pytest.fixture(scope="module")
def quadruped():
    """(env, reset states [B], states after one step [B], the actions [B, 12]), compiled once."""
    from envs import dmc_quadruped

    try:
        dmc_quadruped.suite_dir()
    except ImportError as e:
        pytest.skip(str(e))
    env = envs.make("dmc_quadruped_walk")
    actions = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (BATCH, env.action_size)), jnp.float32)

    @jax.jit
    def run(key):
        s0 = jax.vmap(env.reset)(jax.random.split(key, BATCH))
        return s0, jax.vmap(env.step)(s0, actions)

    return (env, *run(jax.random.PRNGKey(0)), np.asarray(actions))


def _c_data(env, qpos, qvel=None, act=None):
    import mujoco

    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    if qvel is not None:
        d.qvel[:], d.act[:] = qvel, act
    mujoco.mj_forward(m, d)
    return d


def _dm_control_obs(env, d):
    """dm_control's quadruped observation from C MuJoCo data, by the XML's sensor names."""
    import mujoco

    m = env.mj_model

    def sensor(name):
        s = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, name)
        return d.sensordata[m.sensor_adr[s]:m.sensor_adr[s] + m.sensor_dim[s]]

    hinge = [j for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    torso = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")
    ft = [sensor(f"force_toe_{t}") for t in TOES] + [sensor(f"torque_toe_{t}") for t in TOES]
    return np.concatenate([d.qpos[m.jnt_qposadr[hinge]], d.qvel[m.jnt_dofadr[hinge]], d.act,
                           sensor("velocimeter"), [d.xmat[torso].reshape(3, 3)[2, 2]],
                           sensor("imu_accel"), sensor("imu_gyro"), np.arcsinh(np.concatenate(ft))])


@pytest.mark.slow  # dm_control's quadruped compiles for ~80 s on 2 CPU cores
def test_quadruped_shapes_and_reset(quadruped):
    env, s0, s1, _ = quadruped
    m = env.mj_model
    assert (env.observation_size, env.action_size, env.dt) == (78, 12, pytest.approx(0.02))
    assert s0.obs.shape == s1.obs.shape == (BATCH, 78) and s1.obs.dtype == jnp.float32
    assert np.isfinite(np.asarray(s1.obs)).all() and (np.asarray(s1.done) == 0).all()
    for b in range(BATCH):
        qpos = np.asarray(s0.pipeline_state.qpos[b], np.float64)
        np.testing.assert_allclose(qpos[7:], m.qpos0[7:])  # joints at qpos0
        np.testing.assert_allclose(qpos[:2], 0.0)
        assert np.linalg.norm(qpos[3:7]) == pytest.approx(1.0, abs=1e-6)
        # dm_control's start height: on the 1 cm grid, the first height without any contact.
        z = qpos[2]
        assert z / 0.01 == pytest.approx(round(z / 0.01), abs=1e-3) and z > 0.1
        assert _c_data(env, qpos).ncon == 0
        lower = qpos.copy()
        lower[2] -= 0.01
        assert _c_data(env, lower).ncon > 0
        # The observation is dm_control's, in their order (C MuJoCo's forward pass of the same state).
        np.testing.assert_allclose(np.asarray(s0.obs[b]), _dm_control_obs(env, _c_data(env, qpos)),
                                   rtol=1e-4, atol=1e-4)
    assert not np.array_equal(np.asarray(s0.pipeline_state.qpos[0]), np.asarray(s0.pipeline_state.qpos[1]))


@pytest.mark.slow  # another ~80 s compile
def test_quadruped_carries_the_physics_state_and_steps_as_the_full_one(quadruped):
    """The quadruped with full_state=True (every mjx.Data field carried) resets and steps, from
    the same keys and actions, to the same obs, reward and physics state bit for bit."""
    env, s0, s1, actions = quadruped
    full = envs.make("dmc_quadruped_walk", full_state=True)

    @jax.jit
    def run(key):
        f0 = jax.vmap(full.reset)(jax.random.split(key, BATCH))
        return f0, jax.vmap(full.step)(f0, jnp.asarray(actions))

    for ours, theirs in zip((s0, s1), run(jax.random.PRNGKey(0)), strict=True):
        for a, b in ((ours.obs, theirs.obs), (ours.reward, theirs.reward),
                     (ours.pipeline_state.qpos, theirs.pipeline_state.qpos),
                     (ours.pipeline_state.qvel, theirs.pipeline_state.qvel),
                     (ours.pipeline_state.qacc_warmstart, theirs.pipeline_state.qacc_warmstart)):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert not np.asarray(ours.pipeline_state.xpos).any() and np.asarray(theirs.pipeline_state.xpos).any()


@pytest.mark.slow  # dm_control's quadruped compiles for ~80 s on 2 CPU cores
def test_quadruped_step_and_reward(quadruped):
    import mujoco

    env, s0, s1, actions = quadruped
    m = env.mj_model
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    np.testing.assert_allclose(np.asarray(env.action_to_ctrl(jnp.asarray([-1.0] * 12))), lo, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(env.action_to_ctrl(jnp.asarray([2.0] * 12))), hi, rtol=1e-6)
    for b in range(BATCH):
        # One env step = 4 C MuJoCo steps with the control dmc2gym would send.
        d = _c_data(env, np.asarray(s0.pipeline_state.qpos[b], np.float64))
        d.ctrl[:] = lo + 0.5 * (actions[b] + 1.0) * (hi - lo)
        for _ in range(4):
            mujoco.mj_step(m, d)
        np.testing.assert_allclose(np.asarray(s1.pipeline_state.qpos[b]), d.qpos, atol=1e-4)
        # dm_control's walk reward, by hand: upright (1 + zz) / 2 times move clip(vx + 0.5, 0, 1)
        # (linear tolerance, bound 0.5 m/s, margin 0.5, 0.5 at the margin). The env carries the
        # physics state only, so the torso's orientation comes from C MuJoCo's data of that step
        # (mj_step, as mjx.step, computes poses before integrating).
        zz, vx = s1.obs[b, 47], s1.obs[b, 44]  # torso upright, velocimeter x (observation layout)
        assert not np.asarray(s1.pipeline_state.xmat[b]).any()
        assert zz == pytest.approx(d.xmat[1].reshape(3, 3)[2, 2], abs=1e-4)
        expect = (1 + zz) / 2 * np.clip(vx + 0.5, 0.0, 1.0)
        assert float(s1.reward[b]) == pytest.approx(float(expect), rel=1e-5, abs=1e-7)
        assert float(s1.metrics["reward/upright"][b]) == pytest.approx(float((1 + zz) / 2), rel=1e-6)


def test_quadruped_missing_xml_raises_with_pip_hint(monkeypatch):
    from envs import dmc_quadruped

    monkeypatch.setenv(dmc_quadruped.SUITE_DIR_VAR, "/nonexistent")
    with pytest.raises(ImportError, match=r"pip install dm-control==1\.0\.52"):
        envs.make("dmc_quadruped_walk")


def test_quadruped_export_round_trip(tmp_path, monkeypatch):
    """--export copies the four XML files; the model built from the copy equals the installed one's."""
    from envs import dmc_quadruped

    try:
        src = dmc_quadruped.suite_dir()
    except ImportError as e:
        pytest.skip(str(e))
    dmc_quadruped.main(["--export", str(tmp_path)])
    assert sorted(os.listdir(tmp_path / "common")) == sorted(dmc_quadruped.COMMON_FILES)
    a, b = dmc_quadruped.walk_model(10.0, src), dmc_quadruped.walk_model(10.0, str(tmp_path))
    assert (a.nq, a.nu, a.ngeom, a.nsensor) == (b.nq, b.nu, b.ngeom, b.nsensor) == (23, 12, 20, 12)
    np.testing.assert_array_equal(a.geom_size, b.geom_size)


def test_a_tiny_pebble_run_on_walker_walk_trains_and_reports_return_only(tmp_path):
    """PEBBLE end to end on dmc_walker_walk at tiny sizes (the B-Pref base config, shrunk): every
    label of the budget is asked, the learned reward is fitted, the metrics are finite, the return
    lies in [0, episode_length] (DMC rewards are in [0, 1]) and no success column is reported."""
    import json

    import pandas as pd

    import pbrl_jax
    from pbrl_jax.cli import load_config

    c = load_config(os.path.join(ROOT, "configs", "dmc", "walker_walk_pebble.py"))
    c.num_seeds, c.num_envs, c.rollout_length, c.episode_length = 1, 2, 10, 40
    c.total_env_steps, c.eval_every, c.num_eval_envs = 2 * 10 * 8, 4, 2
    c.sac.hidden, c.sac.batch_size, c.sac.buffer_capacity = (16, 16), 16, 160
    c.pebble.random_steps, c.pebble.pretrain_steps, c.pebble.knn_samples = 20, 20, 16
    c.reward_model.hidden, c.reward_model.batch_size, c.reward_model.max_epochs = (16,), 4, 3
    c.feedback.budget, c.feedback.queries_per_session, c.feedback.session_every = 8, 4, 2
    c.feedback.segment_length, c.feedback.query_window, c.feedback.candidates_factor = 5, 80, 2
    result = pbrl_jax.train(c, out_dir=str(tmp_path / "run"), progress=False)
    summary = json.load(open(tmp_path / "run" / "summary.json"))
    metrics = pd.read_csv(tmp_path / "run" / "metrics.csv")
    assert summary["env"] == "dmc_walker_walk" and summary["labels_used"] == 8
    assert 0.0 <= summary["final_gt_return"] <= c.episode_length
    assert not any("success" in k for k in summary) and not any("success" in k for k in metrics.columns)
    assert metrics["reward_acc"].notna().any() and np.isfinite(metrics["eval_gt_return"]).all()
    assert result.summary["final_gt_return"] == summary["final_gt_return"]
