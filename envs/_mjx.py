"""`MjxEnv`: the brax `Env` plumbing every MJX task shares (arm_reach and the gripper suite).

It loads the MJCF model, validates `n_substeps`, exposes the brax properties and writes the
step once: clip the action, set the servo targets, run `n_substeps` physics steps, refresh
kinematics, then observation and reward.  A task supplies `_ctrl`, `_obs` and `_reward`, and
`_model` where the physics model depends on the state (the gripper suite's fixtures).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import Env, State
from mujoco import mjx

from envs._common import carried, initial_state, merge_config, next_state

ACTION_LIMIT = 1.0  # actions are clipped to [-ACTION_LIMIT, ACTION_LIMIT]


class MjxEnv(Env):
    """Base of the MJX tasks; subclasses set `NAME`, `default_config()` (with `n_substeps` and
    `mjx_impl`) and the `_ctrl` / `_obs` / `_reward` hooks, and call `super().__init__` with
    their XML path and overrides."""

    NAME = ""

    def __init__(self, xml_path: str, overrides: dict[str, Any]):
        self.config = cfg = merge_config(self.default_config(), overrides, self.NAME)
        if int(cfg["n_substeps"]) < 1:
            raise ValueError(f"n_substeps must be >= 1, got {cfg['n_substeps']}")
        self._xml_path = xml_path
        self._mj_model = mujoco.MjModel.from_xml_path(xml_path)
        self._mjx_model = mjx.put_model(self._mj_model, impl=cfg["mjx_impl"])

    def _id(self, obj: mujoco.mjtObj, name: str) -> int:
        """Id of the model's object `name` of type `obj`; ValueError if the XML lacks it."""
        i = mujoco.mj_name2id(self._mj_model, obj, name)
        if i < 0:
            raise ValueError(f"{self._xml_path} lacks {obj.name} {name!r}")
        return int(i)

    # -- task hooks ---------------------------------------------------------------

    def _ctrl(self, data: mjx.Data, action: jax.Array) -> jax.Array:
        """Actuator controls (nu,) for the clipped `action` (action_size,) in state `data`."""
        raise NotImplementedError

    def _obs(self, data: mjx.Data) -> jax.Array:
        """Observation (observation_size,)."""
        raise NotImplementedError

    def _reward(self, data: mjx.Data, action: jax.Array) -> tuple[jax.Array, dict[str, jax.Array]]:
        """(reward (), metrics {name: ()}) after the clipped `action`."""
        raise NotImplementedError

    def _model(self, data: mjx.Data) -> mjx.Model:
        """The MJX model that steps `data` (by default the loaded one)."""
        return self._mjx_model

    # -- brax Env interface -------------------------------------------------------

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def mj_model(self) -> mujoco.MjModel:
        """The CPU MuJoCo model (rendering, scripted controllers)."""
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    @property
    def dt(self) -> float:
        """Seconds per env step."""
        return float(self._mj_model.opt.timestep) * int(self.config["n_substeps"])

    def _make_data(self) -> mjx.Data:
        """Fresh MJX data at the model's defaults (qpos0, zero velocities and controls)."""
        return mjx.make_data(self._mjx_model, impl=self.config["mjx_impl"])

    def _initial_state(self, data: mjx.Data) -> State:
        """The reset `State` for `data` (poses already computed): reward 0, metrics as for a
        zero action."""
        _, metrics = self._reward(data, jnp.zeros(self.action_size))
        return initial_state(self._carried(data), self._obs(data), metrics)

    def _carried(self, data: mjx.Data) -> mjx.Data:
        """What the returned state carries of `data` (obs and reward already read it)."""
        return carried(data, self.config)

    def step(self, state: State, action: jax.Array) -> State:
        action = jnp.clip(action, -ACTION_LIMIT, ACTION_LIMIT)
        data = state.pipeline_state
        data = data.replace(ctrl=self._ctrl(data, action))
        model = self._model(data)  # constant over the substeps

        def substep(d, _):
            return mjx.step(model, d), None

        data, _ = jax.lax.scan(substep, data, None, length=int(self.config["n_substeps"]))
        # mjx.step computes positions before integrating: refresh kinematics so
        # site / body poses match the final qpos used by obs and reward.
        data = mjx.kinematics(model, data)
        reward, metrics = self._reward(data, action)
        return next_state(state, self._carried(data), self._obs(data), reward, metrics)
