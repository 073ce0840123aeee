"""Shared base of the MJX arm manipulation suite (push, pick-place, button, drawer, door).

One robot, many scenes.  The robot (`envs/assets/arm_gripper.xml`, included by
every scene XML) is a 3-axis Cartesian (gantry) arm carrying a parallel
two-finger gripper; each task adds its objects and its explicit contact pairs.
`ArmManipEnv` builds on `envs._mjx.MjxEnv` (the step); `FixtureTaskEnv` places
a task's fixture; drawer and door share `envs.arm_handle.HandleFixtureEnv`.
Dimensions (workspace, finger targets, table height, object sizes, joint
ranges and axes) are read from the compiled model, not repeated in Python;
the numbers quoted in these docstrings are the XML's.

Action space (Meta-World style), a in [-1, 1]^4, clipped inside `step`:

    a[0:3]  end-effector position delta: the arm's position servos get the
            target  clip(ee + max_delta * a[0:3], workspace)  each env step
            (ee = current tool-centre position), so the hand moves about
            max_delta * a per step (default 0.02 m, i.e. up to 0.5 m/s).
            This is Meta-World's mocap scheme (`mocap_pos = hand + a / 100`)
            realised with operational-space position actuators on three
            orthogonal slide joints, which MJX steps faster than a mocap
            weld (no equality constraint rows).
    a[3]    gripper: -1 = fully open (pad gap 0.08 m), +1 = closed (the finger
            servo target lies past contact, so a grasp squeezes); linear in
            between.

Workspace of the tool-centre site "ee" (m, world frame, table top z = 0):
x in [-0.3, 0.3], y in [-0.3, 0.35], z in [0.025, 0.35] (the pads reach
0.025 m below the ee, so they never enter the table).

Time: physics timestep 0.01 s (XML) x n_substeps 4 = 0.04 s per env step;
the recommended episode_length 100 is 4 s.

Initial state: ee at init_ee + U[-init_ee_noise, init_ee_noise]^3 (default
(0, -0.15, 0.2) +- 0.02 m), gripper open, everything at rest; each task then
places its objects / fixtures (ranges in its docstring).

Observation (24,), the same layout for every task of the suite:
    [0:5]   robot joint qpos: arm_x, arm_y, arm_z (m), finger_left, finger_right (m)
    [5:10]  robot joint qvel (m/s)
    [10:13] end-effector (site "ee") position (m)
    [13]    gripper opening = pad gap (m; ~0.08 open, < 0 closed on nothing)
    [14:17] object position (m): the cube / button cap top / drawer handle / door handle
    [17:21] object orientation quaternion (w, x, y, z) of its body
    [21:24] goal position (m): where the task wants the object (see each task)
This is what Meta-World exposes (hand, gripper, object pose, goal), minus
its previous-frame copy (velocities are given instead).  Joint states of the
fixtures (button depth, drawer opening, door angle) are not observed
directly; they follow from the object pose.

Rewards: each task's `default_config()` names every weighted term; the
reward is their sum (dense, in [0, 10] per step), and every term is logged in
`State.metrics` under `reward_<term>` together with task diagnostics and
`success` (float 0/1, threshold in the task's docstring and config).  Shaping
uses `envs._common.tolerance` as Meta-World does; every task's reach term is
`envs._common.reach_term`, its grasp term `ArmManipEnv.grasped`.

Contacts: only the explicit <pair>s of each scene (pads vs the object or
handle, cube vs table); the hand, finger links and fixture bodies are
visual.  The env never sets done; the trainer owns the time limit and
auto-reset.  `step` updates (never replaces) `State.metrics` and keeps
`State.info`, so brax's Episode/AutoReset/Eval wrappers work on top.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import State
from mujoco import mjx

from envs._common import COMMON_CONFIG, tolerance
from envs._mjx import ACTION_LIMIT, MjxEnv

ASSET_DIR = os.path.join(os.path.dirname(__file__), "assets")

_DIM = 3  # Cartesian dimension
ARM_JOINTS = ("arm_x", "arm_y", "arm_z")
FINGER_JOINTS = ("finger_left", "finger_right")
ROBOT_JOINTS = ARM_JOINTS + FINGER_JOINTS
EE_SITE = "ee"
TABLE_GEOM = "table"

# Observation layout (see the module docstring).
OBS_QPOS = slice(0, 5)
OBS_QVEL = slice(5, 10)
OBS_EE = slice(10, 13)
OBS_OPENING = 13
OBS_OBJECT_POS = slice(14, 17)
OBS_OBJECT_QUAT = slice(17, 21)
OBS_GOAL = slice(21, 24)
OBS_SIZE = 24


def base_config() -> dict[str, Any]:
    """Settings shared by every task of the suite (tasks add their own)."""
    return dict(
        **COMMON_CONFIG,
        # Physics steps (of the XML timestep, 0.01 s) per env step.
        n_substeps=4,
        # End-effector displacement (m) commanded by a unit action per env step.
        max_delta=0.02,
        # Mean initial ee position (m) and half-width of its uniform noise (m).
        init_ee=(0.0, -0.15, 0.2),
        init_ee_noise=0.02,
        # Recommendation for the trainer's time limit (unused here).
        episode_length=100,
        # MJX implementation passed to mjx.put_model / mjx.make_data.
        mjx_impl="jax",
    )


def reach_config(bound: float) -> dict[str, Any]:
    """The reach term's settings (`envs._common.reach_term`), as every task of the suite pays it."""
    return dict(
        # reward_reach = reach_weight * tolerance(|ee - object|): bound (m), margin (m).
        reach_weight=1.0,
        reach_bound=bound,
        reach_margin=0.3,
    )


def grasp_config(bound: float) -> dict[str, Any]:
    """The grasp term's settings (`ArmManipEnv.grasped`)."""
    return dict(
        # reward_grasp = grasp_weight * grasped; grasped needs |ee - object| within
        # grasp_bound (m; gaussian fall-off over grasp_margin, m) and closed pads.
        grasp_weight=1.0,
        grasp_bound=bound,
        grasp_margin=0.02,
    )


def uniform(key: jax.Array, low, high) -> jax.Array:
    """Uniform sample in the box [low, high] (float32, shape of `low`)."""
    low = jnp.asarray(low, jnp.float32)
    high = jnp.asarray(high, jnp.float32)
    return jax.random.uniform(key, low.shape, minval=low, maxval=high)


def ramp(x: jax.Array, full: float) -> jax.Array:
    """Linear progress in [0, 1]: 0 at x <= 0, 1 at x >= full (no free reward at 0)."""
    return jnp.clip(x / full, 0.0, 1.0)


class ArmManipEnv(MjxEnv):
    """Base class: the gripper arm, action mapping, reset and obs; tasks
    override `XML`, `NAME`, `default_config` and the `_task_*` hooks."""

    NAME = ""
    XML = ""  # scene file in envs/assets

    @staticmethod
    def default_config() -> dict[str, Any]:
        return base_config()

    def __init__(self, **overrides: Any):
        super().__init__(os.path.join(ASSET_DIR, self.XML), overrides)
        cfg, m = self.config, self._mj_model
        self._ee_site = self._id(mujoco.mjtObj.mjOBJ_SITE, EE_SITE)
        robot_jnt = [self._id(mujoco.mjtObj.mjOBJ_JOINT, j) for j in ROBOT_JOINTS]
        self._robot_qadr = np.asarray(m.jnt_qposadr[robot_jnt])
        self._robot_dadr = np.asarray(m.jnt_dofadr[robot_jnt])
        self._arm_qadr = self._robot_qadr[:3]
        act = [self._id(mujoco.mjtObj.mjOBJ_ACTUATOR, j) for j in ROBOT_JOINTS]
        if act != list(range(m.nu)):
            raise ValueError(f"{self.XML}: actuators must be {ROBOT_JOINTS} in order")
        ws = np.asarray(m.actuator_ctrlrange[:3], np.float32)
        self._ws_low, self._ws_high = jnp.asarray(ws[:, 0]), jnp.asarray(ws[:, 1])
        # Finger servo targets (m) from the finger actuators' ctrlrange: gripper command
        # -1 -> open (upper end), +1 -> closed (lower end, past contact, so a grasp squeezes).
        self._finger_closed, self._finger_open = (float(v) for v in m.actuator_ctrlrange[act[3]])
        if tuple(m.actuator_ctrlrange[act[4]]) != (self._finger_closed, self._finger_open):
            raise ValueError(f"{self.XML}: the two finger actuators need the same ctrlrange")
        # Pad gap with the gripper fully open (m): both fingers at finger_open.
        self._max_opening = 2 * self._finger_open
        # Height of the table top (m), on which objects rest and fixtures stand.
        self._table_z = float(m.geom_pos[self._id(mujoco.mjtObj.mjOBJ_GEOM, TABLE_GEOM)][2])
        # Mocap bodies with child bodies (the fixtures of button / drawer / door).
        # MJX's kinematics poses the mocap body itself from mocap_pos but its
        # children from the model's body_pos, unlike MuJoCo, so `_model` copies
        # mocap_pos into body_pos for these bodies before every physics call.
        mocap_bodies = np.flatnonzero(m.body_mocapid >= 0)
        parents = set(m.body_parentid[1:].tolist())
        self._fixture_bodies = np.asarray([b for b in mocap_bodies if b in parents], np.int32)
        self._fixture_body_mocap = np.asarray(m.body_mocapid[self._fixture_bodies], np.int32)
        self._init_ee = jnp.asarray(cfg["init_ee"], jnp.float32)
        if self._init_ee.shape != (_DIM,):
            raise ValueError("init_ee must have 3 entries.")
        self._task_setup()

    def _qadr(self, joint: str) -> int:
        return int(self._mj_model.jnt_qposadr[self._id(mujoco.mjtObj.mjOBJ_JOINT, joint)])

    def _body_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_BODY, name)

    def _site_id(self, name: str) -> int:
        return self._id(mujoco.mjtObj.mjOBJ_SITE, name)

    def _mocap_id(self, body: str) -> int:
        return int(self._mj_model.body_mocapid[self._id(mujoco.mjtObj.mjOBJ_BODY, body)])

    # -- task hooks ---------------------------------------------------------------

    def _task_setup(self) -> None:
        """Looks up the task's ids once, after loading the model."""

    def _task_reset(self, data: mjx.Data, key: jax.Array) -> mjx.Data:
        """Places objects / fixtures / goal (qpos and mocap_pos) for a new episode."""
        raise NotImplementedError

    def _task_object(self, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
        """(position (3,), quaternion (4,)) of the task's object."""
        raise NotImplementedError

    def _task_goal(self, data: mjx.Data) -> jax.Array:
        """Goal position (3,) of the task's object."""
        raise NotImplementedError

    def _task_reward(self, data: mjx.Data) -> tuple[dict[str, jax.Array], dict[str, jax.Array]]:
        """(weighted reward terms, diagnostics including 'success')."""
        raise NotImplementedError

    # -- brax Env interface (`step` is MjxEnv's) ------------------------------------

    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return len(ARM_JOINTS) + 1

    def action_to_ctrl(self, data: mjx.Data, action: jax.Array) -> jax.Array:
        """Servo targets (nu,) for `action` (clipped) from the current state."""
        action = jnp.clip(action, -ACTION_LIMIT, ACTION_LIMIT)
        ee = data.qpos[self._arm_qadr]
        target = jnp.clip(ee + self.config["max_delta"] * action[:3], self._ws_low, self._ws_high)
        close = 0.5 * (action[3] + 1.0)  # 0 = open, 1 = closed
        finger = self._finger_open + close * (self._finger_closed - self._finger_open)
        return jnp.concatenate([target, jnp.stack([finger, finger])])

    _ctrl = action_to_ctrl

    def _model(self, data: mjx.Data) -> mjx.Model:
        """The MJX model with every fixture body placed at its mocap pose (mocap poses are
        constant within an episode)."""
        model = self._mjx_model
        if self._fixture_bodies.size == 0:
            return model
        body_pos = model.body_pos.at[self._fixture_bodies].set(data.mocap_pos[self._fixture_body_mocap])
        body_quat = model.body_quat.at[self._fixture_bodies].set(data.mocap_quat[self._fixture_body_mocap])
        return model.replace(body_pos=body_pos, body_quat=body_quat)

    def reset(self, rng: jax.Array) -> State:
        cfg = self.config
        key_ee, key_task = jax.random.split(rng)
        noise = cfg["init_ee_noise"]
        ee = self._init_ee + jax.random.uniform(key_ee, (_DIM,), minval=-noise, maxval=noise)
        ee = jnp.clip(ee, self._ws_low, self._ws_high)
        data = self._make_data()
        qpos = jnp.asarray(self._mj_model.qpos0, jnp.float32)
        qpos = qpos.at[self._arm_qadr].set(ee)
        qpos = qpos.at[self._robot_qadr[3:]].set(self._finger_open)
        data = data.replace(qpos=qpos, ctrl=jnp.concatenate([ee, jnp.full((2,), self._finger_open)]))
        data = self._task_reset(data, key_task)
        # Kinematics (poses for obs and reward) suffice: mjx.step recomputes
        # everything else from qpos / qvel / ctrl / mocap, and a full
        # mjx.forward here would double what XLA compiles for a rollout.
        return self._initial_state(mjx.kinematics(self._model(data), data))

    # -- shared helpers -------------------------------------------------------------

    def ee_pos(self, data: mjx.Data) -> jax.Array:
        return data.site_xpos[self._ee_site]

    def opening(self, data: mjx.Data) -> jax.Array:
        """Pad gap (m)."""
        return jnp.sum(data.qpos[self._robot_qadr[3:]])

    def grasped(self, data: mjx.Data, ee_to_object: jax.Array, object_width: float) -> jax.Array:
        """Soft 'holding it' indicator in [0, 1]: the ee is at the object (within
        `grasp_bound`, gaussian fall-off over `grasp_margin`) AND the pads have closed to the
        object's width (linear from fully open, 0, to `object_width`, 1).  With contacts on,
        pads closed around the object's centre can only mean a grasp."""
        cfg = self.config
        near = tolerance(ee_to_object, bounds=(0.0, cfg["grasp_bound"]), margin=cfg["grasp_margin"],
                         sigmoid="gaussian")
        closed = jnp.clip((self._max_opening - self.opening(data)) / (self._max_opening - object_width),
                          0.0, 1.0)
        return near * closed

    def _obs(self, data: mjx.Data) -> jax.Array:
        obj_pos, obj_quat = self._task_object(data)
        return jnp.concatenate([
            data.qpos[self._robot_qadr],
            data.qvel[self._robot_dadr],
            self.ee_pos(data),
            self.opening(data)[None],
            obj_pos,
            obj_quat,
            self._task_goal(data),
        ])

    def _reward(self, data: mjx.Data, action: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        """The sum of the task's terms; no term depends on `action`."""
        terms, diagnostics = self._task_reward(data)
        reward = sum(terms.values())
        metrics = {f"reward_{k}": v for k, v in terms.items()}
        metrics.update(diagnostics)
        metrics["success"] = metrics["success"].astype(jnp.float32)
        return reward, metrics


class FixtureTaskEnv(ArmManipEnv):
    """A task around an articulated fixture (button housing, cabinet, door frame) that hangs from
    the mocap body ``fixture``; every reset places it uniformly in ``fixture_low`` … ``fixture_high``
    (x, y; config) on the table."""

    def _task_setup(self) -> None:
        self._fixture_mocap = self._mocap_id("fixture")

    def _task_reset(self, data: mjx.Data, key: jax.Array) -> mjx.Data:
        cfg = self.config
        xy = uniform(key, cfg["fixture_low"], cfg["fixture_high"])
        pos = jnp.concatenate([xy, jnp.full((1,), self._table_z)])
        return data.replace(mocap_pos=data.mocap_pos.at[self._fixture_mocap].set(pos))
