"""4-DoF MJX robot arm reaching a randomised 3-D goal.

Model: `envs/assets/arm_reach.xml` (see the comment at its top).  Joints, in
order: base_yaw (about z), shoulder_pitch, elbow_pitch, wrist_pitch (about
y).  Link lengths 0.30 / 0.25 / 0.10 m above a 0.12 m base column, so the
fingertip site "ee" reaches 0.65 m from the shoulder.  Gravity is off (the
arm is treated as gravity-compensated) and contacts / joint limits are
disabled, so no constraint solver runs.

Action semantics (absolute joint-position targets): the action a in
[-1, 1]^4 (clipped inside `step`) is mapped linearly onto each position
actuator's ctrlrange, which equals the joint range:

    target_i = center_i + a_i * half_range_i

and held for `n_substeps` physics steps.  a = 0 is the home pose (the centre
of every joint range, fingertip at about (0.37, 0, 0.22)).  Absolute targets
were chosen over delta targets because reaching then reduces to learning a
static map goal -> joint targets (plus feedback from goal - ee); the
actuators (kp 20, damping 4, armature 0.1) bring the fingertip within
0.05 m of any goal in the box in about 9 env steps (0.36 s) without
overshoot.

Time: physics timestep 0.02 s (from the XML) x n_substeps 2 = 0.04 s per env
step; the recommended episode_length 100 (4 s) leaves >10x the reach time.

Goal: uniform in the box goal_low..goal_high, default x in [0.2, 0.5],
y in [-0.3, 0.3], z in [0.05, 0.35] m relative to the base (which sits at the
world origin on the table plane z = 0).  Every point in the box is reachable
within the joint ranges (checked by damped-least-squares IK on a grid of
corners and 500 random samples, error < 1e-4 m).  The goal is stored as the
position of the mocap body "goal" (`State.pipeline_state.mocap_pos[0]`), so
brax's AutoResetWrapper restores it together with the physics state; it is
also in the observation.  It is intentionally not kept in `State.info`
(AutoResetWrapper does not reset info, so a copy there would go stale).

Initial state: qpos = home + U[-init_qpos_noise, init_qpos_noise] per joint,
qvel = 0, ctrl = home.

Observation (17,):
    [0:4]   joint qpos (rad)
    [4:8]   joint qvel (rad/s)
    [8:11]  fingertip (site "ee") position (m, world = base frame)
    [11:14] goal position (m)
    [14:17] goal - fingertip (m)

Reward: reward = reward_reach + reward_ctrl with
    reward_reach = reach_weight * tolerance(distance, bounds=(0, reach_bound),
                                            margin=reach_margin,
                                            sigmoid=reach_sigmoid)  in [0, 1]
    reward_ctrl  = -ctrl_cost_weight * |a|^2                        in [-0.04, 0]
Metrics: reward_reach, reward_ctrl, distance (m), success (float 0/1,
distance < success_threshold).

The env never sets done (done stays 0.0); the trainer wraps it with brax's
EpisodeWrapper.  `step` updates (never replaces) `State.metrics` and keeps
`State.info`, so brax's Episode/AutoReset/Eval wrappers work on top of it.
Note that per-step `success` averaged over an episode is capped below 1 by
the ~5-9 steps the arm needs to get there; final-step success is the cleaner
success-rate measure.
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

from envs._common import COMMON_CONFIG, goal_reward, reach_term
from envs._mjx import ACTION_LIMIT, MjxEnv

ASSET_PATH = os.path.join(os.path.dirname(__file__), "assets", "arm_reach.xml")

_EE_SITE = "ee"  # fingertip site name in the XML
_GOAL_BODY = "goal"  # mocap body holding the goal
_DIM = 3  # Cartesian dimension of ee / goal


class ArmReach(MjxEnv):
    """MJX 4-DoF arm reaching a goal; see the module docstring."""

    NAME = "arm_reach"
    GOAL = "Bring the arm's red fingertip to the green goal sphere and hold it there."

    @staticmethod
    def default_config() -> dict[str, Any]:
        return dict(
            **COMMON_CONFIG,
            # Physics steps (of the XML timestep, 0.02 s) per env step.
            n_substeps=2,
            # Goal box (m, base frame): goal ~ U[goal_low, goal_high].
            goal_low=(0.2, -0.3, 0.05),
            goal_high=(0.5, 0.3, 0.35),
            # Half-width (rad) of the uniform noise around the home pose at reset.
            init_qpos_noise=0.1,
            # reward_reach = reach_weight * tolerance(distance, ...), in [0, 1].
            reach_weight=1.0,
            # Distance (m) at or below which the reach term is maximal (1).
            reach_bound=0.01,
            # Distance (m) beyond reach_bound at which the reach term falls to
            # 0.1; about the largest home-to-goal distance.
            reach_margin=0.3,
            # Tolerance sigmoid; 'long_tail' keeps a gradient at any distance.
            reach_sigmoid="long_tail",
            # reward_ctrl = -ctrl_cost_weight * |a|^2 (a in [-1, 1]^4).
            ctrl_cost_weight=0.01,
            # success = distance < success_threshold (m).
            success_threshold=0.05,
            # Recommendation for the trainer's EpisodeWrapper (unused here).
            episode_length=100,
            # MJX implementation passed to mjx.put_model / mjx.make_data.
            mjx_impl="jax",
        )

    def __init__(self, **overrides: Any):
        super().__init__(ASSET_PATH, overrides)
        cfg, m = self.config, self._mj_model
        self._ee_site_id = self._id(mujoco.mjtObj.mjOBJ_SITE, _EE_SITE)
        self._goal_mocap_id = int(m.body_mocapid[self._id(mujoco.mjtObj.mjOBJ_BODY, _GOAL_BODY)])

        ctrl_range = np.asarray(m.actuator_ctrlrange, dtype=np.float32)
        self._ctrl_center = jnp.asarray(ctrl_range.mean(axis=1))
        self._ctrl_half_range = jnp.asarray(0.5 * (ctrl_range[:, 1] - ctrl_range[:, 0]))
        self._home_qpos = self._ctrl_center  # home pose = centre of joint ranges
        self._goal_low = jnp.asarray(cfg["goal_low"], dtype=jnp.float32)
        self._goal_high = jnp.asarray(cfg["goal_high"], dtype=jnp.float32)
        if self._goal_low.shape != (_DIM,) or self._goal_high.shape != (_DIM,):
            raise ValueError("goal_low / goal_high must have 3 entries.")

    # -- brax Env interface ---------------------------------------------------

    @property
    def observation_size(self) -> int:
        return 2 * self._mj_model.nq + 3 * _DIM

    @property
    def action_size(self) -> int:
        return self._mj_model.nu

    def action_to_ctrl(self, action: jax.Array) -> jax.Array:
        """Maps an action in [-1, 1]^nu (clipped) to joint-position targets."""
        action = jnp.clip(action, -ACTION_LIMIT, ACTION_LIMIT)
        return self._ctrl_center + action * self._ctrl_half_range

    def ctrl_to_action(self, ctrl: jax.Array) -> jax.Array:
        """Inverse of `action_to_ctrl` (no clipping)."""
        return (ctrl - self._ctrl_center) / self._ctrl_half_range

    def reset(self, rng: jax.Array) -> State:
        cfg = self.config
        rng_q, rng_goal = jax.random.split(rng)
        noise = cfg["init_qpos_noise"]
        qpos = self._home_qpos + jax.random.uniform(
            rng_q, (self._mj_model.nq,), minval=-noise, maxval=noise
        )
        goal = jax.random.uniform(rng_goal, (_DIM,), minval=self._goal_low, maxval=self._goal_high)
        data = self._make_data()
        data = data.replace(
            qpos=qpos,
            qvel=jnp.zeros(self._mj_model.nv),
            ctrl=self._home_qpos,
            mocap_pos=data.mocap_pos.at[self._goal_mocap_id].set(goal),
        )
        # Kinematics (poses for obs and reward) suffice, as in arm_manip: mjx.step recomputes
        # everything else from qpos / qvel / ctrl / mocap (the solver's warm start is set by the
        # integrator, not by forward), and mjx.forward here held 3,654 more StableHLO ops in the
        # chunk and in init (benchmarks/results/hlo_breakdown_cpu.md).
        return self._initial_state(mjx.kinematics(self._mjx_model, data))

    # -- helpers (MjxEnv hooks; `step` is MjxEnv's) ------------------------------------

    def _ctrl(self, data: mjx.Data, action: jax.Array) -> jax.Array:
        return self.action_to_ctrl(action)

    def _ee_pos(self, data: mjx.Data) -> jax.Array:
        return data.site_xpos[self._ee_site_id]

    def _goal(self, data: mjx.Data) -> jax.Array:
        return data.mocap_pos[self._goal_mocap_id]

    def _obs(self, data: mjx.Data) -> jax.Array:
        ee, goal = self._ee_pos(data), self._goal(data)
        return jnp.concatenate([data.qpos, data.qvel, ee, goal, goal - ee])

    def _reward(self, data: mjx.Data, action: jax.Array):
        distance = jnp.linalg.norm(self._goal(data) - self._ee_pos(data))
        return goal_reward("reach", reach_term(distance, self.config), distance, action, self.config)
