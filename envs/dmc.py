"""DeepMind Control Suite tasks (MuJoCo Playground's MJX ports) as pbrl_jax envs.

One adapter, `DmcEnv`, wraps an env of Google DeepMind's MuJoCo Playground
(PyPI `playground==0.2.0`, Apache-2.0; `mujoco_playground.dm_control_suite.load`)
built with `config.impl = "jax"` (plain MJX: no NVIDIA Warp needed, on CPU or
GPU) in the brax `Env` interface the learners use.  `envs/__init__.py` registers
one name per task (`DMC_TASKS`), each a thin subclass setting `NAME` and
`PLAYGROUND_NAME`.  Playground is imported when an env is built, not when
`envs` is imported; `envs.make("dmc_...")` without it raises ImportError naming
`pip install playground==0.2.0`.

What the adapter does, and nothing more:
  * reset / step call Playground's own `reset` / `step`; reward and done are
    Playground's (its DMC rewards follow dm_control's formulas), and done is 1
    only when the physics state turned NaN (a termination).  Like the other
    envs here, time limits are the trainer's: `default_config()['episode_length']`
    (1000 control steps, dm_control's 20-25 s at action_repeat 1, as B-Pref's
    dmc2gym setting) is the recommendation for its `episode_length`.
  * the observation is Playground's, flattened to a float32 vector.
  * `State.pipeline_state` is Playground's `mjx.Data`, its physics state only
    unless `full_state=True` (`envs._common.physics_only`); `State.info` is
    Playground's info (e.g. its `rng`); `State.metrics` are Playground's reward
    terms (`reward/upright`, ...), kept together with any key a brax wrapper
    added.  There is no `success` metric: DMC tasks have none, and
    `pbrl_jax.rollout.evaluate` then reports no success at all (no
    `eval_success` column) rather than a misleading 0.
  * actions: every registered task's actuators have ctrlrange [-1, 1] (checked
    at construction), so the action is the control, as in dm_control and
    dmc2gym; the trainer clips actions to [-1, 1].
  * `mj_model` is Playground's, so `envs.render` draws these states.

Fidelity notes (Playground's choices, not this adapter's): HumanoidStand runs its
physics at 0.005 s (dm_control 0.0025 s) and resets every episode to the same
initial pose (dm_control randomises the joints).

Not here: quadruped_walk (B-Pref's third DMC task) is not in Playground 0.2.0;
see `QUADRUPED_WALK` below for what was found.
"""

from __future__ import annotations

import importlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from envs._common import COMMON_CONFIG, carried, merge_config

PLAYGROUND_PIP = "playground==0.2.0"

# Filled in by the quadruped investigation (see the report); kept as data so the
# registry and docs can cite it.
QUADRUPED_WALK = "not implemented (see envs/dmc.py docstring)"


def import_playground():
    """`mujoco_playground.dm_control_suite`, or ImportError naming the pip package."""
    try:
        import envs._quiet as quiet

        quiet.import_mjx()  # mujoco.mjx without its Warp notices, before Playground imports it
        return importlib.import_module("mujoco_playground").dm_control_suite
    except ImportError as e:
        raise ImportError(
            f"The DeepMind Control Suite envs (dmc_*) need MuJoCo Playground: pip install "
            f"{PLAYGROUND_PIP} (a dependency of pbrl_jax; on a machine without a registry, its wheel "
            f"and lxml's with pip install --no-deps: the MJX path needs no warp-lang); importing it "
            f"failed: {e}") from e


class DmcEnv(Env):
    """A MuJoCo Playground DMC task (`PLAYGROUND_NAME`) as a brax `Env`; see the module docstring.
    Subclasses (made by `task`) set `NAME` and `PLAYGROUND_NAME`."""

    NAME = ""
    PLAYGROUND_NAME = ""

    @staticmethod
    def default_config() -> dict[str, Any]:
        return dict(
            **COMMON_CONFIG,
            # Recommendation for the trainer's episode_length (unused by the env itself):
            # dm_control's time limit in control steps, with action_repeat 1.
            episode_length=1000,
        )

    @classmethod
    def task(cls, name: str, playground_name: str, goal: str) -> type[DmcEnv]:
        """The registrable subclass for Playground's task `playground_name` under `name`; `goal`:
        one line saying what the task asks (`GOAL`, shown to a person labelling it)."""
        title = "".join(part.title() for part in name.split("_"))
        return type(title, (cls,), {"NAME": name, "PLAYGROUND_NAME": playground_name, "GOAL": goal,
                                     "__doc__": f"Playground's {playground_name} (`envs.dmc.DmcEnv`)."})

    def __init__(self, **overrides: Any):
        if not self.PLAYGROUND_NAME:
            raise TypeError("DmcEnv is built through a registered subclass: envs.make('dmc_...')")
        self.config = merge_config(self.default_config(), overrides, self.NAME)
        suite = import_playground()
        pg_config = suite.get_default_config(self.PLAYGROUND_NAME)
        pg_config.impl = "jax"
        pg_config.episode_length = int(self.config["episode_length"])
        self._env = suite.load(self.PLAYGROUND_NAME, config=pg_config)
        ctrl_range = np.asarray(self._env.mj_model.actuator_ctrlrange)
        limited = np.asarray(self._env.mj_model.actuator_ctrllimited, bool)
        if not (limited.all() and np.all(ctrl_range == np.array([-1.0, 1.0]))):
            raise ValueError(f"{self.PLAYGROUND_NAME}: actuators are not all limited to [-1, 1], so "
                             "actions would not be controls as dmc2gym maps them")
        self._obs_size = int(np.prod(jax.eval_shape(self._env.reset, jax.random.PRNGKey(0)).obs.shape))

    @property
    def playground_env(self):
        """The wrapped `mujoco_playground.MjxEnv`."""
        return self._env

    # -- brax Env interface ---------------------------------------------------

    @property
    def observation_size(self) -> int:
        return self._obs_size

    @property
    def action_size(self) -> int:
        return int(self._env.action_size)

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def dt(self) -> float:
        """Seconds per env step (Playground's ctrl_dt)."""
        return float(self._env.dt)

    @property
    def mj_model(self):
        """The CPU MuJoCo model (for `envs.render`)."""
        return self._env.mj_model

    @property
    def mjx_model(self):
        return self._env.mjx_model

    def reset(self, rng: jax.Array) -> State:
        return self._to_brax(self._env.reset(rng))

    def step(self, state: State, action: jax.Array) -> State:
        from mujoco_playground import State as PgState

        # Copies: Playground's step writes its reward terms into the metrics dict it is given
        # (and returns that dict); keys a brax wrapper added pass through untouched.
        pg_state = PgState(data=state.pipeline_state, obs=state.obs, reward=state.reward,
                           done=state.done, metrics=dict(state.metrics), info=dict(state.info))
        return self._to_brax(self._env.step(pg_state, action))

    def _to_brax(self, pg_state) -> State:
        f32 = lambda x: jnp.asarray(x, jnp.float32)
        # Playground's obs and reward read the data mjx.step returned, whose derived fields that
        # step's own forward computed: carrying the physics state only changes nothing it reads.
        return State(pipeline_state=carried(pg_state.data, self.config), obs=f32(pg_state.obs).reshape(-1),
                     reward=f32(pg_state.reward), done=f32(pg_state.done),
                     metrics=dict(pg_state.metrics),
                     info=dict(pg_state.info))
