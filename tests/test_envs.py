"""Tests for the envs package (CPU; one batch size so each env compiles once)."""

import os
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.wrappers.training import EvalWrapper
from brax.envs.wrappers.training import wrap as training_wrap

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402

BATCH = 8
N_RANDOM_STEPS = 100
SCRIPTED_STEPS = 50  # half the recommended arm_reach episode
REWARD_TERMS = {
    "arm_reach": ("reward_reach", "reward_ctrl"),
    "point_mass": ("reward_dist", "reward_ctrl"),
}


class Compiled:
    """An env with jitted, vmapped reset/step (compiled once per module)."""

    def __init__(self, name):
        self.name = name
        self.env = envs.make(name)
        self.reset = jax.jit(jax.vmap(self.env.reset))
        self.step = jax.jit(jax.vmap(self.env.step))

    def keys(self, seed):
        return jax.random.split(jax.random.PRNGKey(seed), BATCH)

    def rollout(self, state, policy, n_steps):
        """Runs `policy(state, t) -> actions`; returns final state, returns (B,)."""
        ret = np.zeros(BATCH)
        for t in range(n_steps):
            state = self.step(state, policy(state, t))
            ret += np.asarray(state.reward)
        return state, ret


_CACHE = {}


def compiled(name):
    if name not in _CACHE:
        _CACHE[name] = Compiled(name)
    return _CACHE[name]


# The arm manipulation suite has its own tests (tests/test_env_arm_tasks.py).
BASIC_ENVS = ["arm_reach", "point_mass"]


@pytest.fixture(scope="module", params=BASIC_ENVS)
def cenv(request):
    return compiled(request.param)


def _random_policy(c, seed):
    rng = np.random.default_rng(seed)
    return lambda s, t: jnp.asarray(
        rng.uniform(-1.0, 1.0, (BATCH, c.env.action_size)), dtype=jnp.float32
    )


def _zero_policy(c):
    return lambda s, t: jnp.zeros((BATCH, c.env.action_size))


# -- registry -----------------------------------------------------------------


def test_registered_names():
    assert {"arm_reach", "point_mass"} <= set(envs.registered())


def test_unknown_env_raises_with_choices():
    with pytest.raises(ValueError) as e:
        envs.make("no_such_env")
    for name in envs.registered():
        assert name in str(e.value)


@pytest.mark.parametrize("name", ["arm_reach", "point_mass"])
def test_unknown_override_raises_with_valid_keys(name):
    with pytest.raises(ValueError) as e:
        envs.make(name, no_such_key=1)
    msg = str(e.value)
    assert "no_such_key" in msg
    for key in envs.default_config(name):
        assert key in msg


def test_override_is_applied():
    env = envs.make("point_mass", max_speed=0.5)
    assert env.config["max_speed"] == 0.5
    assert envs.default_config("point_mass")["max_speed"] != 0.5
    assert "episode_length" in envs.default_config("arm_reach")


# -- generic env contract -----------------------------------------------------


def test_reset_shapes_and_determinism(cenv):
    s1 = cenv.reset(cenv.keys(0))
    s2 = cenv.reset(cenv.keys(0))
    assert s1.obs.shape == (BATCH, cenv.env.observation_size)
    assert s1.reward.shape == (BATCH,) and s1.done.shape == (BATCH,)
    for a, b in zip(jax.tree.leaves(s1), jax.tree.leaves(s2), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    s3 = cenv.reset(cenv.keys(1))
    assert not np.allclose(s1.obs, s3.obs)
    # Different envs in a batch get different goals.
    assert np.unique(np.asarray(s1.obs).round(6), axis=0).shape[0] == BATCH


def test_random_rollout(cenv):
    state = cenv.reset(cenv.keys(2))
    policy = _random_policy(cenv, 0)
    for t in range(N_RANDOM_STEPS):
        state = cenv.step(state, policy(state, t))
        obs, reward = np.asarray(state.obs), np.asarray(state.reward)
        assert obs.shape == (BATCH, cenv.env.observation_size)
        assert np.isfinite(obs).all() and np.isfinite(reward).all(), f"NaN at {t}"
    np.testing.assert_array_equal(np.asarray(state.done), 0.0)
    metrics = state.metrics
    terms = REWARD_TERMS[cenv.name]
    for key in terms + ("distance", "success"):
        assert key in metrics and metrics[key].shape == (BATCH,)
    assert set(np.unique(np.asarray(metrics["success"]))) <= {0.0, 1.0}
    np.testing.assert_allclose(
        sum(np.asarray(metrics[k]) for k in terms),
        np.asarray(state.reward),
        rtol=1e-5,
        atol=1e-6,
    )


def test_state_supports_where_treemap(cenv):
    """The jnp.where tree-map used by brax's AutoResetWrapper works."""
    a = cenv.reset(cenv.keys(3))
    b = cenv.reset(cenv.keys(4))
    done = jnp.arange(BATCH) % 2 == 0

    def where(x, y):
        d = jnp.reshape(done, (BATCH,) + (1,) * (x.ndim - 1))
        return jnp.where(d, x, y)

    mixed = jax.tree.map(where, a.pipeline_state, b.pipeline_state)
    for x, y, m in zip(
        jax.tree.leaves(a.pipeline_state),
        jax.tree.leaves(b.pipeline_state),
        jax.tree.leaves(mixed),
        strict=True,
    ):
        np.testing.assert_array_equal(np.asarray(m)[0], np.asarray(x)[0])
        np.testing.assert_array_equal(np.asarray(m)[1], np.asarray(y)[1])


def test_brax_training_wrappers_trace(cenv):
    """Tracing through brax's Vmap/Episode/AutoReset/Eval wrappers works.

    EvalWrapper adds a 'reward' key to metrics at reset, so step must preserve
    extra metric keys; jax.eval_shape traces without compiling.
    """
    wrapped = EvalWrapper(training_wrap(cenv.env, episode_length=10, action_repeat=2))
    keys = cenv.keys(7)
    state = jax.eval_shape(wrapped.reset, keys)
    actions = jax.ShapeDtypeStruct((BATCH, cenv.env.action_size), jnp.float32)
    nstate = jax.eval_shape(wrapped.step, state, actions)
    assert jax.tree.structure(nstate) == jax.tree.structure(state)
    assert nstate.obs.shape == (BATCH, cenv.env.observation_size)


# -- intent tests -------------------------------------------------------------


def test_point_mass_scripted_policy_succeeds():
    c = compiled("point_mass")
    state0 = c.reset(c.keys(5))
    gain = 5.0

    def go_to_goal(s, t):
        ps = s.pipeline_state
        return jnp.clip(gain * (ps["goal"] - ps["pos"]), -1.0, 1.0)

    episode = envs.default_config("point_mass")["episode_length"]
    good, good_ret = c.rollout(state0, go_to_goal, episode)
    zero, zero_ret = c.rollout(state0, _zero_policy(c), episode)
    np.testing.assert_array_equal(np.asarray(good.metrics["success"]), 1.0)
    assert (good_ret > zero_ret).all()


def _solve_ik(model, site_id, goal, q0, lo, hi, iters=200, damping=1e-3):
    """Damped-least-squares IK on the CPU MuJoCo model, clipped to [lo, hi]."""
    data = mujoco.MjData(model)
    jac = np.zeros((3, model.nv))
    q = q0.copy()
    for _ in range(iters):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err = goal - data.site_xpos[site_id]
        if np.linalg.norm(err) < 1e-4:
            break
        mujoco.mj_jacSite(model, data, jac, None, site_id)
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(3), err)
        q = np.clip(q + dq, lo, hi)
    return q


def test_arm_reach_reset_needs_only_kinematics_the_steps_match_a_forwarded_reset_bit_for_bit():
    """arm_reach's reset computes poses only (mjx.kinematics, not mjx.forward: a smaller program);
    mjx.step recomputes the rest, so steps from it equal steps from the fully forwarded state."""
    from mujoco import mjx

    c = compiled("arm_reach")
    state = c.reset(c.keys(3))
    full = state.replace(pipeline_state=jax.jit(jax.vmap(lambda d: mjx.forward(c.env._mjx_model, d)))(
        state.pipeline_state))
    qacc = lambda st: np.abs(np.asarray(st.pipeline_state.qacc)).max()  # forward computes it, kinematics not
    assert qacc(full) > 0 == qacc(state)
    rng = np.random.default_rng(0)
    for _ in range(5):
        a = jnp.asarray(rng.uniform(-1, 1, (BATCH, c.env.action_size)), jnp.float32)
        state, full = c.step(state, a), c.step(full, a)
        for got, want in ((state.obs, full.obs), (state.reward, full.reward),
                          (state.pipeline_state.qpos, full.pipeline_state.qpos),
                          (state.pipeline_state.qvel, full.pipeline_state.qvel)):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_arm_reach_model_layout():
    env = envs.make("arm_reach")
    m = env.mj_model
    assert m.nu >= 4 and m.njnt == m.nu and env.action_size == m.nu
    assert (m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE).all()
    np.testing.assert_allclose(m.actuator_ctrlrange, m.jnt_range)
    assert env.observation_size == 17


def test_arm_reach_scripted_ik_policy_beats_baselines():
    c = compiled("arm_reach")
    env = c.env
    m = env.mj_model
    site_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "ee")
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    state0 = c.reset(c.keys(6))
    obs = np.asarray(state0.obs)
    goals = obs[:, 11:14]
    np.testing.assert_allclose(goals, np.asarray(state0.pipeline_state.mocap_pos[:, 0]))
    cfg = env.config
    assert (goals >= np.asarray(cfg["goal_low"]) - 1e-6).all()
    assert (goals <= np.asarray(cfg["goal_high"]) + 1e-6).all()

    q_star = np.stack(
        [_solve_ik(m, site_id, g, q, lo, hi) for g, q in zip(goals, obs[:, :4], strict=True)]
    )
    ik_action = jnp.asarray(np.asarray(env.ctrl_to_action(q_star)), jnp.float32)
    assert (np.abs(ik_action) <= 1.0).all()

    good, good_ret = c.rollout(state0, lambda s, t: ik_action, SCRIPTED_STEPS)
    zero, zero_ret = c.rollout(state0, _zero_policy(c), SCRIPTED_STEPS)
    rand, rand_ret = c.rollout(state0, _random_policy(c, 1), SCRIPTED_STEPS)

    d_good = np.asarray(good.metrics["distance"])
    d_zero = np.asarray(zero.metrics["distance"])
    d_rand = np.asarray(rand.metrics["distance"])
    np.testing.assert_array_equal(np.asarray(good.metrics["success"]), 1.0)
    assert (d_good < d_zero).all() and (d_good < d_rand).all()
    assert (good_ret > zero_ret).all() and (good_ret > rand_ret).all()
    # Reward scale: per-step reward within [-0.1, 1].
    assert good_ret.max() <= SCRIPTED_STEPS and rand_ret.min() >= -0.1 * SCRIPTED_STEPS
