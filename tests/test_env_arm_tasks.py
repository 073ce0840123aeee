"""Tests of the MJX arm manipulation suite (envs/arm_manip.py and its five tasks).

CPU compile time dominates, so each task compiles two programs, shared by
every test through a module-level cache (one test compiles arm_pick_place's rollout a third
time, with the full carried state): the batched reset, and one jitted
`lax.scan` of N_STEPS vmapped env steps in which every env runs the policy its
`mode` selects (random actions, a scripted "good" policy or a scripted "bad"
one).  The scripted policies are P-controllers on the end-effector position
read from the observation, phased by the step index.
"""

import functools
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers.training import EvalWrapper
from brax.envs.wrappers.training import wrap as training_wrap

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from envs import arm_manip  # noqa: E402
from envs.arm_drawer_open import OPEN_DIRECTION  # noqa: E402

TASKS = [cls.NAME for cls in envs.ARM_TASKS]
N_STEPS = 200  # random-rollout length (the scripted episodes are the first EPISODE steps)
EPISODE = 100  # the recommended episode_length
RANDOM, GOOD, BAD = 0, 1, 2
MODES = jnp.asarray([RANDOM, RANDOM, GOOD, GOOD, BAD, BAD])
BATCH = MODES.shape[0]
REWARD_TERMS = {
    "arm_push": ("reach", "push"),
    "arm_pick_place": ("reach", "grasp", "lift", "place"),
    "arm_button_press": ("reach", "press"),
    "arm_drawer_open": ("reach", "grasp", "open"),
    "arm_door_open": ("reach", "grasp", "open"),
}

OPEN, CLOSE = -1.0, 1.0
PAD_REACH = 0.025  # m, the pads extend this far below the ee
APPROACH_HEIGHT = 0.07  # m above a grasp point while approaching it


# -- scripted policies: (env, obs [24], t) -> action [4] ---------------------------------


def _move(env, obs, target, grip, speed=1.0):
    """P-controller: the ee moves about max_delta * a per step, so this is deadbeat;
    |a| <= speed."""
    delta = (target - obs[arm_manip.OBS_EE]) / env.config["max_delta"]
    return jnp.concatenate([jnp.clip(delta, -speed, speed), jnp.asarray([grip])])


def _phased(t, phases, default):
    """The value of the first (t_end, value) in `phases` with t < t_end, else `default`."""
    out = default
    for t_end, value in reversed(phases):
        out = jax.tree.map(lambda a, b, t_end=t_end: jnp.where(t < t_end, a, b), value, out)
    return out


def _up(z):
    return jnp.asarray([0.0, 0.0, z])


def _grasp_then(env, obs, t, grasp_point, then_target, then_grip=CLOSE, then_speed=1.0):
    """Above the grasp point (open), descend, close, then go to `then_target`."""
    target, grip, speed = _phased(t, [
        (20, (grasp_point + _up(APPROACH_HEIGHT), OPEN, 1.0)),
        (30, (grasp_point, OPEN, 1.0)),
        (36, (grasp_point, CLOSE, 1.0)),
    ], (then_target, then_grip, then_speed))
    return _move(env, obs, target, grip, speed)


def push_good(env, obs, t):
    """Grasps the cube where it rests and slides it along the table to the goal."""
    cube, goal = obs[arm_manip.OBS_OBJECT_POS], obs[arm_manip.OBS_GOAL]
    return _grasp_then(env, obs, t, cube, goal.at[2].set(cube[2]))


def stay_put(env, obs, t):
    return jnp.zeros(env.action_size)


def pick_good(env, obs, t):
    cube = obs[arm_manip.OBS_OBJECT_POS]
    return _grasp_then(env, obs, t, cube, obs[arm_manip.OBS_GOAL])


def pick_bad(env, obs, t):
    """Hovers over the cube with the gripper closed: near, but never grasps."""
    cube = obs[arm_manip.OBS_OBJECT_POS]
    return _move(env, obs, cube + _up(0.06), CLOSE)


def button_good(env, obs, t):
    top, goal = obs[arm_manip.OBS_OBJECT_POS], obs[arm_manip.OBS_GOAL]
    press = goal + _up(PAD_REACH - 0.008)  # pads a little below the fully-pressed cap top
    target = _phased(t, [(25, top + _up(APPROACH_HEIGHT))], press)
    return _move(env, obs, target, CLOSE)


def button_bad(env, obs, t):
    """Grasps the cap from the sides and pulls it up."""
    top = obs[arm_manip.OBS_OBJECT_POS]
    grasp = top - _up(0.012)
    return _grasp_then(env, obs, t, grasp, grasp + _up(0.12))


def drawer_good(env, obs, t):
    handle = obs[arm_manip.OBS_OBJECT_POS]
    return _grasp_then(env, obs, t, handle, obs[arm_manip.OBS_GOAL], then_speed=0.5)


def drawer_bad(env, obs, t):
    """Comes at the handle from the side and pushes the drawer sideways (+x)."""
    # Where the handle is with the drawer closed: a fixed point (the goal is fixed).
    closed = obs[arm_manip.OBS_GOAL] - env.config["target_opening"] * jnp.asarray(OPEN_DIRECTION)
    side = closed + jnp.asarray([-0.05, 0.0, 0.0])
    push = closed + jnp.asarray([0.1, 0.0, 0.0])
    target = _phased(t, [(20, side + _up(APPROACH_HEIGHT)), (30, side)], push)
    return _move(env, obs, target, CLOSE)


def _door_arc_target(env, obs, ahead):
    """The handle's position `ahead` rad further open than now (geometry from the env)."""
    handle, quat = obs[arm_manip.OBS_OBJECT_POS], obs[arm_manip.OBS_OBJECT_QUAT]
    angle = 2.0 * jnp.arctan2(-quat[3], quat[0])  # rotation about -z
    offset = env._handle_offset
    hinge = handle - envs.arm_door_open.rotate_z(offset, -angle)
    goal_angle = jnp.minimum(angle + ahead, env.config["target_angle"] + 0.1)
    return hinge + envs.arm_door_open.rotate_z(offset, -goal_angle)


def door_good(env, obs, t):
    handle = obs[arm_manip.OBS_OBJECT_POS]
    return _grasp_then(env, obs, t, handle, _door_arc_target(env, obs, 0.3), then_speed=0.5)


def door_bad(env, obs, t):
    """The same motion with the gripper left open: the handle slips through."""
    handle = obs[arm_manip.OBS_OBJECT_POS]
    target = _phased(t, [(20, handle + _up(APPROACH_HEIGHT)), (30, handle)],
                     _door_arc_target(env, obs, 0.3))
    return _move(env, obs, target, OPEN)


POLICIES = {
    "arm_push": (push_good, stay_put),
    "arm_pick_place": (pick_good, pick_bad),
    "arm_button_press": (button_good, button_bad),
    "arm_drawer_open": (drawer_good, drawer_bad),
    "arm_door_open": (door_good, door_bad),
}


# -- compiled programs, one set per task -------------------------------------------------


class Compiled:
    """Task `name` with its jitted batched reset and N_STEPS rollout."""

    def __init__(self, name, **overrides):
        self.name = name
        self.env = env = envs.make(name, **overrides)
        good, bad = POLICIES[name]

        def policy(obs, t, mode, key):
            random = jax.random.uniform(key, (env.action_size,), minval=-1.0, maxval=1.0)
            actions = jnp.stack([random, good(env, obs, t), bad(env, obs, t)])
            return actions[mode]

        def rollout(keys, modes):
            """-> (initial state, final state, rewards [T, B], metrics {k: [T, B]}, finite [T])."""
            key_reset, key_act = keys[:, 0], keys[:, 1]
            state = state0 = jax.vmap(env.reset)(key_reset)

            def body(carry, t):
                state, key_act = carry
                split = jax.vmap(jax.random.split)(key_act)
                actions = jax.vmap(policy, in_axes=(0, None, 0, 0))(state.obs, t, modes, split[:, 1])
                state = jax.vmap(env.step)(state, actions)
                finite = jnp.isfinite(state.obs).all() & jnp.isfinite(state.reward).all()
                return (state, split[:, 0]), (state.reward, state.metrics, finite)

            (state, _), (rewards, metrics, finite) = jax.lax.scan(
                body, (state, key_act), jnp.arange(N_STEPS))
            return state0, state, rewards, metrics, finite

        self.rollout = jax.jit(rollout)  # compiled fast: tests/conftest.py's FAST_XLA_FLAGS

    def keys(self, seed):
        return jax.random.split(jax.random.PRNGKey(seed), (BATCH, 2))

    @functools.cached_property
    def run0(self):
        """The rollout from seed 0 (host numpy arrays)."""
        return jax.tree.map(np.asarray, self.rollout(self.keys(0), MODES))


_CACHE = {}


def compiled(name):
    if name not in _CACHE:
        _CACHE[name] = Compiled(name)
    return _CACHE[name]


@pytest.fixture(scope="module", params=TASKS)
def task(request):
    return compiled(request.param)


# -- registry ------------------------------------------------------------------------


def test_tasks_registered():
    assert set(TASKS) <= set(envs.registered())
    assert "arm_reach" in envs.registered()


@pytest.mark.parametrize("name", TASKS)
def test_unknown_override_raises_with_valid_keys(name):
    with pytest.raises(ValueError) as e:
        envs.make(name, no_such_key=1)
    msg = str(e.value)
    assert "no_such_key" in msg
    for key in envs.default_config(name):
        assert key in msg


def test_unknown_task_lists_every_task():
    with pytest.raises(ValueError) as e:
        envs.make("arm_no_such_task")
    for name in TASKS:
        assert name in str(e.value)


def test_shared_robot_and_spaces():
    for name in TASKS:
        env = envs.make(name)
        assert env.observation_size == arm_manip.OBS_SIZE and env.action_size == 4
        assert env.dt == pytest.approx(0.04)
        assert env.mj_model.nu == 5
        cfg = envs.default_config(name)
        assert cfg["episode_length"] == EPISODE
        for term in REWARD_TERMS[name]:
            assert f"{term}_weight" in cfg, (name, term)
        # Dense reward in [0, 10] per step: the weights sum to 10.
        assert sum(cfg[f"{t}_weight"] for t in REWARD_TERMS[name]) == pytest.approx(10.0)


def test_override_is_applied():
    env = envs.make("arm_push", max_delta=0.01, n_substeps=2)
    assert env.config["max_delta"] == 0.01 and env.dt == pytest.approx(0.02)


# -- generic contract, every task ---------------------------------------------------------


def test_reset_shapes(task):
    s0 = task.run0[0]
    assert s0.obs.shape == (BATCH, task.env.observation_size)
    assert s0.reward.shape == (BATCH,) and s0.done.shape == (BATCH,)
    np.testing.assert_array_equal(s0.reward, 0.0)
    # Every env of the batch gets its own object / goal placement.
    layout = s0.obs[:, arm_manip.OBS_OBJECT_POS.start:]
    assert np.unique(layout.round(6), axis=0).shape[0] == BATCH


def test_random_rollout_is_finite_and_logs_terms(task):
    _, state, rewards, metrics, finite = task.run0
    assert finite.all(), f"non-finite obs/reward at steps {np.flatnonzero(~finite)}"
    assert state.obs.shape == (BATCH, task.env.observation_size)
    np.testing.assert_array_equal(state.done, 0.0)
    terms = [f"reward_{t}" for t in REWARD_TERMS[task.name]]
    for key in terms + ["success"]:
        assert metrics[key].shape == (N_STEPS, BATCH), key
    assert set(np.unique(metrics["success"])) <= {0.0, 1.0}
    np.testing.assert_allclose(sum(metrics[k] for k in terms), rewards, rtol=1e-5, atol=1e-5)
    assert rewards.min() >= 0.0 and rewards.max() <= 10.0 + 1e-5
    # The ee stays inside the workspace, the pads above the table.
    ee = state.obs[:, arm_manip.OBS_EE]
    assert (ee[:, 2] > 0.02).all() and (np.abs(ee[:, 0]) < 0.31).all()


def test_rollout_is_deterministic_given_the_key(task):
    again = jax.tree.map(np.asarray, task.rollout(task.keys(0), MODES))
    for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(task.run0), strict=True):
        np.testing.assert_array_equal(a, b)
    other_s0 = task.rollout(task.keys(1), MODES)[0]
    assert not np.allclose(np.asarray(other_s0.obs), task.run0[0].obs)


def test_carried_state_is_the_physics_state_and_rolls_out_as_the_full_one():
    """By default reset and step carry only MJX_STATE_FIELDS of mjx.Data (the derived fields are
    zeros); with full_state=True every field. The scripted and random rollouts of the pick-place
    task (contacts, a grasp: the solver's warm start matters) are bit for bit the same: rewards,
    every metric and the finite flags at every step, obs and the carried physics state at the
    first and the last (200th) step."""
    from envs._common import MJX_STATE_FIELDS

    slim = compiled("arm_pick_place")
    full = Compiled("arm_pick_place", full_state=True)
    got, want = slim.run0, jax.tree.map(np.asarray, full.rollout(full.keys(0), MODES))
    for a, b in zip(jax.tree.leaves(got[2:]), jax.tree.leaves(want[2:]), strict=True):
        np.testing.assert_array_equal(a, b)  # rewards, metrics, finite
    for g, w in zip(got[:2], want[:2], strict=True):  # the initial and the final state
        np.testing.assert_array_equal(g.obs, w.obs)
        for f in MJX_STATE_FIELDS:
            for a, b in zip(jax.tree.leaves(getattr(g.pipeline_state, f)),
                            jax.tree.leaves(getattr(w.pipeline_state, f)), strict=True):
                np.testing.assert_array_equal(a, b, err_msg=f)
        assert not g.pipeline_state.site_xpos.any() and not g.pipeline_state.xpos.any()
        assert w.pipeline_state.site_xpos.any() and w.pipeline_state.xpos.any()


def test_the_full_state_is_carried_when_asked_or_on_mjx_warp():
    from envs._common import carried

    data = object()  # carried does not look inside it then
    assert carried(data, {"full_state": True, "mjx_impl": "jax"}) is data
    assert carried(data, {"full_state": False, "mjx_impl": "warp"}) is data  # Warp's data holds more


@pytest.mark.parametrize("name", ["arm_pick_place", "arm_door_open"])
def test_brax_training_wrappers_trace(name):
    """brax's Vmap/Episode/AutoReset/Eval wrappers trace (eval_shape: no compile). One task of each
    family (a free object: push, pick-place; a fixture: button, and its handled kin drawer, door):
    the wrappers treat the State's fields and metrics generically, and within a family tasks
    differ only in their reward terms, which the rollout tests above check for every task; each
    trace of MJX's step costs ~4 s."""
    env = envs.make(name)
    wrapped = EvalWrapper(training_wrap(env, episode_length=10, action_repeat=1))
    state = jax.eval_shape(wrapped.reset, jax.random.split(jax.random.PRNGKey(0), BATCH))
    actions = jax.ShapeDtypeStruct((BATCH, env.action_size), jnp.float32)
    nstate = jax.eval_shape(wrapped.step, state, actions)
    assert jax.tree.structure(nstate) == jax.tree.structure(state)


# -- intent: scripted good beats scripted bad on ground truth ------------------------------


def test_scripted_good_succeeds_and_beats_bad(task):
    _, _, rewards, metrics, _ = task.run0
    modes = np.asarray(MODES)
    episode_return = rewards[:EPISODE].sum(axis=0)
    success = metrics["success"][:EPISODE]
    good, bad, rand = modes == GOOD, modes == BAD, modes == RANDOM
    summary = f"{task.name}: returns {episode_return.round(1)} final success {success[-1]}"
    # The good script has succeeded by the end of the episode; the bad one never does.
    np.testing.assert_array_equal(success[-1, good], 1.0, err_msg=summary)
    np.testing.assert_array_equal(success[:, bad], 0.0, err_msg=summary)
    assert episode_return[good].min() > episode_return[bad].max(), summary
    assert episode_return[good].min() > episode_return[rand].max(), summary
