"""arm_drawer_open: pinch a drawer's handle and pull the drawer open
(Meta-World drawer-open).

Scene `envs/assets/arm_drawer.xml`; robot, action space, dt (0.04 s) and
observation layout in `envs/arm_manip.py`.  Object = the handle's centre
(site "handle") and the drawer body's orientation; goal = the handle's
centre with the drawer open by target_opening.

Randomisation per episode: cabinet origin x ~ U[-0.1, 0.1], y ~ U[0.2, 0.3]
(on the table); the closed handle is 0.14 m in front of it (towards the
robot, -y), 0.06 m above the table, and opens along -y.

Reward (per step, in [0, 10]) = reach + grasp + open:
    reward_reach = reach_weight * tolerance(|ee - handle|, (0, reach_bound), reach_margin)
    reward_grasp = grasp_weight * grasp_reward(|ee - handle|, opening)
    reward_open  = open_weight  * clip(opening_m / target_opening, 0, 1)
with opening_m = q_drawer, the drawer's travel along its own axis.  The
drawer is on a slide joint (range [0, 0.2] m), so pushing it sideways or in
cannot move it and pays nothing.  Success: q_drawer >= 0.12 m, i.e. the
handle within 0.03 m of the fully-open goal (0.15 m).
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from envs.arm_manip import FixtureTaskEnv, base_config, grasp_reward, ramp, reach_reward

HANDLE_DIAMETER = 0.016  # m
OPEN_DIRECTION = (0.0, -1.0, 0.0)  # the drawer joint axis (world)


class ArmDrawerOpen(FixtureTaskEnv):
    NAME = "arm_drawer_open"
    XML = "arm_drawer.xml"

    @staticmethod
    def default_config() -> dict[str, Any]:
        return dict(
            base_config(),
            # Cabinet origin ranges (m), x and y.
            fixture_low=(-0.1, 0.2),
            fixture_high=(0.1, 0.3),
            # reward_reach = reach_weight * tolerance(|ee - handle|): bound (m), margin (m).
            reach_weight=1.0,
            reach_bound=0.01,
            reach_margin=0.3,
            # reward_grasp = grasp_weight * grasped (ee within grasp_bound of the handle,
            # gaussian over grasp_margin, pads closed to the handle's diameter).
            grasp_weight=1.0,
            grasp_bound=0.015,
            grasp_margin=0.02,
            # reward_open = open_weight * clip(drawer travel / target_opening); m.
            open_weight=8.0,
            target_opening=0.15,
            # success = drawer travel >= success_opening (m).
            success_opening=0.12,
        )

    def _task_setup(self) -> None:
        super()._task_setup()
        self._drawer_qadr = self._qadr("drawer")
        self._drawer_body = self._body_id("drawer")
        self._handle_site = self._site_id("handle")
        m = self._mj_model
        # Closed handle position relative to the cabinet origin (m).
        self._handle_offset = jnp.asarray(
            m.body_pos[self._drawer_body] + m.site_pos[self._handle_site], jnp.float32)

    def _task_object(self, data):
        return data.site_xpos[self._handle_site], data.xquat[self._drawer_body]

    def _task_goal(self, data):
        shift = self.config["target_opening"] * jnp.asarray(OPEN_DIRECTION)
        return data.mocap_pos[self._fixture_mocap] + self._handle_offset + shift

    def _task_reward(self, data):
        cfg = self.config
        handle = data.site_xpos[self._handle_site]
        ee_to_handle = jnp.linalg.norm(self.ee_pos(data) - handle)
        travel = data.qpos[self._drawer_qadr]
        grasped = grasp_reward(ee_to_handle, self.opening(data), HANDLE_DIAMETER,
                               cfg["grasp_bound"], cfg["grasp_margin"])
        terms = {
            "reach": cfg["reach_weight"]
            * reach_reward(ee_to_handle, cfg["reach_bound"], cfg["reach_margin"]),
            "grasp": cfg["grasp_weight"] * grasped,
            "open": cfg["open_weight"] * ramp(travel, cfg["target_opening"]),
        }
        diagnostics = {
            "ee_to_object": ee_to_handle,
            "drawer_opening": travel,
            "grasped": grasped,
            "success": travel >= cfg["success_opening"],
        }
        return terms, diagnostics
