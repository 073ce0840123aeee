"""arm_door_open: pinch a door's handle and swing the door open on its hinge
(Meta-World door-open).

Scene `envs/assets/arm_door.xml`; robot, action space, dt (0.04 s) and
observation layout in `envs/arm_manip.py`.  Object = the handle's centre
(site "handle") and the door body's orientation (a rotation by the door
angle about -z); goal = the handle's centre with the door at target_angle.

Randomisation per episode: hinge axis x ~ U[-0.15, -0.05], y ~ U[0.15, 0.25]
(on the table).  The handle sits 0.17 m along the closed panel (+x) and
0.05 m in front of it, 0.08 m above the table; opening swings it round the
hinge towards the robot (-y).

Reward (per step, in [0, 10]) = reach + grasp + open:
    reward_reach = reach_weight * tolerance(|ee - handle|, (0, reach_bound), reach_margin)
    reward_grasp = grasp_weight * grasp_reward(|ee - handle|, opening)
    reward_open  = open_weight  * clip(angle / target_angle, 0, 1)
with angle = q_door (rad, range [0, 1.6]); only the hinge angle pays, and
the joint range stops the door at closed.  Success: angle >= 1.0 rad.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from envs.arm_manip import FixtureTaskEnv, base_config, grasp_reward, ramp, reach_reward

HANDLE_DIAMETER = 0.016  # m


def rotate_z(v: jnp.ndarray, angle: jnp.ndarray) -> jnp.ndarray:
    """Rotates the 3-vector `v` by `angle` (rad) about +z."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    return jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


class ArmDoorOpen(FixtureTaskEnv):
    NAME = "arm_door_open"
    XML = "arm_door.xml"

    @staticmethod
    def default_config() -> dict[str, Any]:
        return dict(
            base_config(),
            # Hinge axis position ranges (m), x and y.
            fixture_low=(-0.15, 0.15),
            fixture_high=(-0.05, 0.25),
            # reward_reach = reach_weight * tolerance(|ee - handle|): bound (m), margin (m).
            reach_weight=1.0,
            reach_bound=0.01,
            reach_margin=0.3,
            # reward_grasp = grasp_weight * grasped (ee within grasp_bound of the handle,
            # gaussian over grasp_margin, pads closed to the handle's diameter).
            grasp_weight=1.0,
            grasp_bound=0.015,
            grasp_margin=0.02,
            # reward_open = open_weight * clip(door angle / target_angle); rad.
            open_weight=8.0,
            target_angle=1.2,
            # success = door angle >= success_angle (rad).
            success_angle=1.0,
        )

    def _task_setup(self) -> None:
        super()._task_setup()
        self._door_qadr = self._qadr("door")
        self._door_body = self._body_id("door")
        self._handle_site = self._site_id("handle")
        m = self._mj_model
        # Handle position relative to the hinge with the door closed (m).
        self._handle_offset = jnp.asarray(
            m.body_pos[self._door_body] + m.site_pos[self._handle_site], jnp.float32)

    def _task_object(self, data):
        return data.site_xpos[self._handle_site], data.xquat[self._door_body]

    def _task_goal(self, data):
        # The joint axis is -z: a positive door angle is a rotation by -angle about +z.
        offset = rotate_z(self._handle_offset, -self.config["target_angle"])
        return data.mocap_pos[self._fixture_mocap] + offset

    def _task_reward(self, data):
        cfg = self.config
        handle = data.site_xpos[self._handle_site]
        ee_to_handle = jnp.linalg.norm(self.ee_pos(data) - handle)
        angle = data.qpos[self._door_qadr]
        grasped = grasp_reward(ee_to_handle, self.opening(data), HANDLE_DIAMETER,
                               cfg["grasp_bound"], cfg["grasp_margin"])
        terms = {
            "reach": cfg["reach_weight"]
            * reach_reward(ee_to_handle, cfg["reach_bound"], cfg["reach_margin"]),
            "grasp": cfg["grasp_weight"] * grasped,
            "open": cfg["open_weight"] * ramp(angle, cfg["target_angle"]),
        }
        diagnostics = {
            "ee_to_object": ee_to_handle,
            "door_angle": angle,
            "grasped": grasped,
            "success": angle >= cfg["success_angle"],
        }
        return terms, diagnostics
