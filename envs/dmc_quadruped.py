"""dm_control's quadruped-walk (B-Pref's third DMC task) in MJX: this package's own code.

MuJoCo Playground 0.2.0 has no quadruped, so this env builds dm_control's model and task itself.
The model is dm_control's `suite/quadruped.xml` (with `suite/common/*.xml`), read at runtime, never
copied into this repository, from the directory `$PBRL_DM_CONTROL_SUITE` names, else from an
installed `dm-control` package (found without importing it: `pip install dm-control==1.0.52`, the
newest that accepts mujoco 4.0.1, or the `[dmc]` extra). A machine without the 56 MB dm-control
wheel gets the four XML files (16 kB) by `python -m envs.dmc_quadruped --export DIR` on a machine
with it, DIR carried along and named by `PBRL_DM_CONTROL_SUITE`.

Model: dm_control's walk edits of the XML (their `make_model(floor_size=10)`), redone here with
ElementTree: floor 10 x 10 m (time limit 20 s x 0.5 m/s); walls, ball, target site, the
heightfield terrain geom and the rangefinder sensors removed. MJX (impl "jax") loads it with its
contacts (capsule / sphere / ellipsoid / cylinder against the plane); 200 physics steps of random
controls stay within 4e-6 of C MuJoCo's qpos (checked when this env was written).

Time: physics 0.005 s (the XML's), 4 substeps per env step (dm_control's 0.02 s control step);
recommended episode_length 1000 (20 s).

Action a in [-1, 1]^12 (clipped) is mapped linearly onto each actuator's ctrlrange, as dmc2gym
does (the lift and extend actuators' ranges are [-1, 1.1] and [-0.8, 0.8]).

Reset (dm_control's `Move.initialize_episode`): joints at qpos0, zero velocity and activation,
root at x = y = 0 with a uniformly random orientation (a normalised Gaussian quaternion), at the
lowest height on dm_control's 1 cm grid (0, 0.01, 0.02, ...) at which nothing touches the floor.
dm_control finds it by stepping the height and running collision detection; here the height is
computed in closed form from each collidable geom's lowest point (geom types sphere, capsule,
cylinder, ellipsoid, box), the floor being the plane z = 0.

Observation (78,), dm_control's `_common_observations` in their order: hinge qpos (16), hinge qvel
(16), actuator activations (12), torso velocimeter (3), torso upright (xmat zz, 1), imu
(accelerometer and gyro, in sensor order, 6), arcsinh of the toe force and torque sensors (24).

Reward (dm_control's `Move.get_reward`, desired speed 0.5 m/s):
    upright = tolerance(torso_zz, bounds=(1, inf), margin=2, sigmoid='linear', value_at_margin=0)
            = (1 + torso_zz) / 2
    move    = tolerance(velocimeter_x, bounds=(0.5, inf), margin=0.5, sigmoid='linear',
                        value_at_margin=0.5)
    reward  = upright * move
Metrics: reward/upright, reward/move; no success metric (as the other dmc_* envs). done = 1 only
if the physics state turned NaN.

Like Playground's DMC envs, observation and reward read the `mjx.Data` after `mjx.step`, whose
derived quantities (xmat, sensors) are those computed at the start of the last substep (one
5 ms substep older than qpos / qvel); dm_control's legacy stepping refreshes positions and
velocities after the last substep. The difference is one substep of lag in the observation,
not a different task.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import xml.etree.ElementTree as ET
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from envs._common import COMMON_CONFIG, carried, merge_config, tolerance

SUITE_DIR_VAR = "PBRL_DM_CONTROL_SUITE"
DM_CONTROL_PIP = "dm-control==1.0.52"
COMMON_FILES = ("materials.xml", "skybox.xml", "visual.xml")
_WALLS = ("wall_px", "wall_py", "wall_nx", "wall_ny")
_CONTROL_DT = 0.02  # dm_control's quadruped control timestep (s)
_HEIGHT_GRID = 0.01  # dm_control's height search step (m)
_WALK_SPEED = 0.5  # m/s
_TIME_LIMIT = 20  # s


def suite_dir() -> str:
    """The directory holding dm_control's quadruped.xml and common/: `$PBRL_DM_CONTROL_SUITE`, else
    the installed dm_control's `suite/` (found without importing dm_control)."""
    path = os.environ.get(SUITE_DIR_VAR)
    if not path:
        spec = importlib.util.find_spec("dm_control")
        if spec is not None and spec.submodule_search_locations:
            path = os.path.join(list(spec.submodule_search_locations)[0], "suite")
    if not path or not os.path.isfile(os.path.join(path, "quadruped.xml")):
        raise ImportError(
            f"dmc_quadruped_walk needs dm_control's suite/quadruped.xml: pip install {DM_CONTROL_PIP} "
            f"(or pip install -e '.[dmc]'), or set {SUITE_DIR_VAR} to a directory with quadruped.xml and "
            f"common/{{{','.join(COMMON_FILES)}}} (python -m envs.dmc_quadruped --export DIR writes one "
            f"from an installed dm_control); looked in {path!r}")
    return path


def walk_model(floor_size: float, directory: str | None = None) -> mujoco.MjModel:
    """dm_control's quadruped model with their walk/run edits (see the module docstring)."""
    directory = directory or suite_dir()
    root = ET.parse(os.path.join(directory, "quadruped.xml")).getroot()
    parents = {child: parent for parent in root.iter() for child in parent}

    def remove(tag: str, name: str) -> None:
        found = [e for e in root.iter(tag) if e.get("name") == name]
        if len(found) != 1:
            raise ValueError(f"quadruped.xml: expected one <{tag} name={name!r}>, found {len(found)}")
        parents[found[0]].remove(found[0])

    floor = [e for e in root.iter("geom") if e.get("name") == "floor"]
    floor[0].set("size", f"{floor_size} {floor_size} .5")
    for wall in _WALLS:
        remove("geom", wall)
    remove("body", "ball")
    remove("site", "target")
    remove("geom", "terrain")
    for rf in list(root.iter("rangefinder")):
        parents[rf].remove(rf)
    assets = {}
    for name in COMMON_FILES:
        with open(os.path.join(directory, "common", name), "rb") as f:
            assets[f"./common/{name}"] = f.read()
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"), assets)


def export(dest: str) -> None:
    """Copies quadruped.xml and common/*.xml from `suite_dir()` to `dest` (for `$PBRL_DM_CONTROL_SUITE`
    on a machine without dm-control; not to be committed)."""
    src = suite_dir()
    os.makedirs(os.path.join(dest, "common"), exist_ok=True)
    shutil.copy2(os.path.join(src, "quadruped.xml"), dest)
    for name in COMMON_FILES:
        shutil.copy2(os.path.join(src, "common", name), os.path.join(dest, "common"))


def _lowest_points(model: mujoco.MjModel, geom_ids: np.ndarray):
    """f(geom_xpos [G, 3], geom_xmat [G, 3, 3]) -> lowest z of each geom in `geom_ids` [g]."""
    types = model.geom_type[geom_ids]
    size = jnp.asarray(model.geom_size[geom_ids], jnp.float32)
    kinds = {int(mujoco.mjtGeom.mjGEOM_SPHERE), int(mujoco.mjtGeom.mjGEOM_CAPSULE),
             int(mujoco.mjtGeom.mjGEOM_CYLINDER), int(mujoco.mjtGeom.mjGEOM_ELLIPSOID),
             int(mujoco.mjtGeom.mjGEOM_BOX)}
    unknown = sorted({mujoco.mjtGeom(t).name for t in types if int(t) not in kinds})
    if unknown:
        raise ValueError(f"no lowest-point formula for geom types {unknown}")
    t = jnp.asarray(types)

    def lowest(xpos, xmat):
        z, rz = xpos[geom_ids, 2], xmat[geom_ids, 2, :]  # rz[i]: world z of the geom's axis i
        axial = jnp.abs(rz[:, 2])
        drop = {
            mujoco.mjtGeom.mjGEOM_SPHERE: size[:, 0],
            mujoco.mjtGeom.mjGEOM_CAPSULE: axial * size[:, 1] + size[:, 0],
            mujoco.mjtGeom.mjGEOM_CYLINDER: axial * size[:, 1]
            + size[:, 0] * jnp.sqrt(jnp.maximum(0.0, 1.0 - axial**2)),
            mujoco.mjtGeom.mjGEOM_ELLIPSOID: jnp.sqrt(jnp.sum((rz * size) ** 2, axis=-1)),
            mujoco.mjtGeom.mjGEOM_BOX: jnp.sum(jnp.abs(rz) * size, axis=-1),
        }
        out = jnp.zeros_like(z)
        for kind, d in drop.items():
            out = jnp.where(t == int(kind), z - d, out)
        return out

    return lowest


class QuadrupedWalk(Env):
    """dm_control's quadruped-walk in MJX; see the module docstring."""

    NAME = "dmc_quadruped_walk"
    GOAL = "walk forward, upright, at about 0.5 m/s"

    @staticmethod
    def default_config() -> dict[str, Any]:
        return dict(
            **COMMON_CONFIG,
            # Recommendation for the trainer's episode_length (unused by the env itself):
            # dm_control's 20 s time limit in 0.02 s control steps.
            episode_length=1000,
            desired_speed=_WALK_SPEED,  # m/s at and above which the move term is 1
            floor_size=_TIME_LIMIT * _WALK_SPEED,  # half-size of the floor plane (m), dm_control's
        )

    def __init__(self, **overrides: Any):
        self.config = cfg = merge_config(self.default_config(), overrides, self.NAME)
        m = self._mj_model = walk_model(float(cfg["floor_size"]))
        self._mjx_model = mjx.put_model(m, impl="jax")
        self._n_substeps = int(round(_CONTROL_DT / m.opt.timestep))
        ctrl_range = np.asarray(m.actuator_ctrlrange, np.float32)
        self._ctrl_lo, self._ctrl_hi = jnp.asarray(ctrl_range[:, 0]), jnp.asarray(ctrl_range[:, 1])

        def ids(objtype, names):
            return np.array([mujoco.mj_name2id(m, objtype, n) for n in names])

        hinges = np.nonzero(m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)[0]
        self._hinge_qpos = jnp.asarray(m.jnt_qposadr[hinges])
        self._hinge_qvel = jnp.asarray(m.jnt_dofadr[hinges])
        self._torso = int(ids(mujoco.mjtObj.mjOBJ_BODY, ["torso"])[0])
        self._root_qpos = int(m.jnt_qposadr[ids(mujoco.mjtObj.mjOBJ_JOINT, ["root"])[0]])

        def sensor_slots(*types):
            sel = np.nonzero(np.isin(m.sensor_type, types))[0]  # in sensor id order, as dm_control
            return jnp.asarray(np.concatenate([np.arange(m.sensor_adr[s], m.sensor_adr[s] + m.sensor_dim[s])
                                               for s in sel]))

        S = mujoco.mjtSensor
        self._velocimeter = sensor_slots(S.mjSENS_VELOCIMETER)
        self._imu = sensor_slots(S.mjSENS_GYRO, S.mjSENS_ACCELEROMETER)
        self._force_torque = sensor_slots(S.mjSENS_FORCE, S.mjSENS_TORQUE)

        floor = int(ids(mujoco.mjtObj.mjOBJ_GEOM, ["floor"])[0])
        touches = ((m.geom_contype & m.geom_conaffinity[floor])
                   | (m.geom_conaffinity & m.geom_contype[floor])) > 0
        touches &= m.geom_bodyid != m.geom_bodyid[floor]
        self._lowest = _lowest_points(m, np.nonzero(touches)[0])

    # -- brax Env interface ---------------------------------------------------

    @property
    def observation_size(self) -> int:
        sensors = len(self._velocimeter) + len(self._imu) + len(self._force_torque)
        return 2 * len(self._hinge_qpos) + self._mj_model.na + 1 + sensors

    @property
    def action_size(self) -> int:
        return int(self._mj_model.nu)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        return self._n_substeps * float(self._mj_model.opt.timestep)

    @property
    def mj_model(self) -> mujoco.MjModel:
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    def action_to_ctrl(self, action: jax.Array) -> jax.Array:
        """[-1, 1] (clipped) onto each actuator's ctrlrange, linearly (dmc2gym's normalisation)."""
        a = jnp.clip(action, -1.0, 1.0)
        return self._ctrl_lo + 0.5 * (a + 1.0) * (self._ctrl_hi - self._ctrl_lo)

    def start_height(self, quat: jax.Array) -> jax.Array:
        """dm_control's start height for root orientation `quat`: the first of 0, 0.01, 0.02, ... m
        at which no geom reaches the floor (z = 0)."""
        qpos = jnp.asarray(self._mj_model.qpos0, jnp.float32)
        qpos = qpos.at[self._root_qpos:self._root_qpos + 3].set(0.0)
        qpos = qpos.at[self._root_qpos + 3:self._root_qpos + 7].set(quat)
        d = mjx.kinematics(self._mjx_model, mjx.make_data(self._mjx_model).replace(qpos=qpos))
        depth = -jnp.min(self._lowest(d.geom_xpos, d.geom_xmat))  # how far the body reaches below z=0
        return _HEIGHT_GRID * jnp.maximum(0.0, jnp.floor(depth / _HEIGHT_GRID) + 1.0)

    def reset(self, rng: jax.Array) -> State:
        quat = jax.random.normal(rng, (4,))
        quat = quat / jnp.linalg.norm(quat)
        qpos = jnp.asarray(self._mj_model.qpos0, jnp.float32)
        root = jnp.array([0.0, 0.0, 1.0]) * self.start_height(quat)
        qpos = qpos.at[self._root_qpos:self._root_qpos + 3].set(root)
        qpos = qpos.at[self._root_qpos + 3:self._root_qpos + 7].set(quat)
        data = mjx.forward(self._mjx_model, mjx.make_data(self._mjx_model).replace(qpos=qpos))
        _, metrics = self._reward(data)
        zero = jnp.zeros(())
        return State(pipeline_state=carried(data, self.config), obs=self._obs(data), reward=zero, done=zero,
                     metrics=metrics, info={})

    def step(self, state: State, action: jax.Array) -> State:
        ctrl = self.action_to_ctrl(action)

        def substep(d, _):
            return mjx.step(self._mjx_model, d.replace(ctrl=ctrl)), None

        data, _ = jax.lax.scan(substep, state.pipeline_state, None, self._n_substeps)
        reward, metrics = self._reward(data)
        done = (jnp.isnan(data.qpos).any() | jnp.isnan(data.qvel).any()).astype(jnp.float32)
        return state.replace(pipeline_state=carried(data, self.config), obs=self._obs(data), reward=reward,
                             done=done, metrics={**state.metrics, **metrics})

    # -- helpers ----------------------------------------------------------------

    def _obs(self, d: mjx.Data) -> jax.Array:
        return jnp.concatenate([
            d.qpos[self._hinge_qpos], d.qvel[self._hinge_qvel], d.act,
            d.sensordata[self._velocimeter], d.xmat[self._torso, 2, 2][None],
            d.sensordata[self._imu], jnp.arcsinh(d.sensordata[self._force_torque]),
        ]).astype(jnp.float32)

    def _reward(self, d: mjx.Data) -> tuple[jax.Array, dict[str, jax.Array]]:
        upright = tolerance(d.xmat[self._torso, 2, 2], bounds=(1.0, float("inf")), margin=2.0,
                            sigmoid="linear", value_at_margin=0.0)
        speed = float(self.config["desired_speed"])
        move = tolerance(d.sensordata[self._velocimeter][0], bounds=(speed, float("inf")), margin=speed,
                         sigmoid="linear", value_at_margin=0.5)
        return (upright * move).astype(jnp.float32), {"reward/upright": upright, "reward/move": move}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="Copy dm_control's quadruped XML files (for "
                                            f"{SUITE_DIR_VAR} on a machine without dm-control).")
    p.add_argument("--export", required=True, metavar="DIR")
    export(p.parse_args(argv).export)


if __name__ == "__main__":
    main()
