"""`HandleFixtureEnv`: pinch the handle of an articulated fixture and pull it open along the
fixture's one joint — the shared implementation of arm_drawer_open (slide joint) and
arm_door_open (hinge).

Scene: the fixture is the mocap body "fixture" (placed per episode by `FixtureTaskEnv`); its
child body `JOINT` moves on the joint `JOINT` (range [0, ...], 0 = closed) and carries the bar
handle (geom "handle", the only collidable part, vs the pads) with the site "handle" at its
centre.  Object = that site and the moving body's orientation; goal = the handle's centre with
the joint at target_<PROGRESS>.  The geometry (handle offset and width, joint type and axis)
is read from the model: a slide joint moves the handle along its axis, a hinge about the
vertical (axis +z or -z) through the fixture origin swings it round.

Reward (per step, in [0, 10]) = reach + grasp + open:
    reward_reach = reach_weight * tolerance(|ee - handle|, (0, reach_bound), reach_margin)
    reward_grasp = grasp_weight * grasped(|ee - handle|, opening, handle width)
    reward_open  = open_weight  * clip(q / target_<PROGRESS>, 0, 1)
with q the fixture joint's value; only q pays.  Success: q >= success_<PROGRESS>.  Metrics also
log q as `<JOINT>_<PROGRESS>`, `ee_to_object` and `grasped`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs._common import reach_term
from envs.arm_manip import FixtureTaskEnv, base_config, grasp_config, ramp, reach_config

HANDLE = "handle"  # the handle's geom and centre site in the XML


def rotate_z(v: jnp.ndarray, angle: jnp.ndarray) -> jnp.ndarray:
    """Rotates the 3-vector `v` by `angle` (rad) about +z."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def handle_config(fixture_low: tuple[float, float], fixture_high: tuple[float, float],
                  **progress: float) -> dict[str, Any]:
    """Settings of a handle task: the fixture's (x, y) range (m) and `progress`, its
    `target_<PROGRESS>` and `success_<PROGRESS>` (units of the joint), between the shared terms."""
    return dict(
        base_config(),
        fixture_low=fixture_low,
        fixture_high=fixture_high,
        **reach_config(bound=0.01),
        **grasp_config(bound=0.015),
        # reward_open = open_weight * clip(q / target_<PROGRESS>).
        open_weight=8.0,
        **progress,
    )


class HandleFixtureEnv(FixtureTaskEnv):
    """See the module docstring; a task sets `NAME`, `XML`, `JOINT`, `PROGRESS` and
    `default_config` (via `handle_config`)."""

    JOINT = ""  # the fixture's joint and the body it moves
    PROGRESS = ""  # what q measures ('opening', 'angle'): names the config keys and the metric

    def _task_setup(self) -> None:
        super()._task_setup()
        m = self._mj_model
        joint = self._id(mujoco.mjtObj.mjOBJ_JOINT, self.JOINT)
        self._joint_qadr = int(m.jnt_qposadr[joint])
        self._moving_body = self._body_id(self.JOINT)
        self._handle_site = self._site_id(HANDLE)
        # Handle position relative to the fixture origin with the fixture closed (m).
        self._handle_offset = jnp.asarray(
            m.body_pos[self._moving_body] + m.site_pos[self._handle_site], jnp.float32)
        # Handle width (m): the diameter of its capsule.
        self._handle_width = 2 * float(m.geom_size[self._id(mujoco.mjtObj.mjOBJ_GEOM, HANDLE)][0])
        axis = m.jnt_axis[joint]
        self._slide = m.jnt_type[joint] == mujoco.mjtJoint.mjJNT_SLIDE
        if self._slide:
            self._open_direction = jnp.asarray(axis, jnp.float32)
        else:
            hinge = m.body_pos[self._moving_body] + m.jnt_pos[joint]
            if abs(axis[2]) != 1.0 or np.any(hinge != 0.0):
                raise ValueError(f"{self.XML}: hinge {self.JOINT!r} must be vertical, at the fixture origin")
            # The hinge angle q is a rotation by up * q about +z.
            self._up = float(axis[2])

    def handle_at(self, fixture_pos: jax.Array, q: jax.Array | float) -> jax.Array:
        """World position (3,) of the handle's centre with the fixture at `fixture_pos` (3,) and
        its joint at `q` (m or rad)."""
        if self._slide:
            return fixture_pos + self._handle_offset + q * self._open_direction
        return fixture_pos + rotate_z(self._handle_offset, self._up * q)

    def _task_object(self, data: mjx.Data):
        return data.site_xpos[self._handle_site], data.xquat[self._moving_body]

    def _task_goal(self, data: mjx.Data):
        return self.handle_at(data.mocap_pos[self._fixture_mocap], self.config[f"target_{self.PROGRESS}"])

    def _task_reward(self, data: mjx.Data):
        cfg = self.config
        handle = data.site_xpos[self._handle_site]
        ee_to_handle = jnp.linalg.norm(self.ee_pos(data) - handle)
        q = data.qpos[self._joint_qadr]
        grasped = self.grasped(data, ee_to_handle, self._handle_width)
        terms = {
            "reach": reach_term(ee_to_handle, cfg),
            "grasp": cfg["grasp_weight"] * grasped,
            "open": cfg["open_weight"] * ramp(q, cfg[f"target_{self.PROGRESS}"]),
        }
        diagnostics = {
            "ee_to_object": ee_to_handle,
            f"{self.JOINT}_{self.PROGRESS}": q,
            "grasped": grasped,
            "success": q >= cfg[f"success_{self.PROGRESS}"],
        }
        return terms, diagnostics
