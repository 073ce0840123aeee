"""Shared helpers for the envs package: config merging, reward shaping and the
brax `State` bookkeeping of reset / step.

Only depends on jax / numpy / brax.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State


def merge_config(defaults: Mapping[str, Any], overrides: Mapping[str, Any], env_name: str) -> dict:
    """Returns a copy of `defaults` updated with `overrides`.

    Raises:
      ValueError: if `overrides` contains a key that `defaults` does not have;
        the message lists the valid keys.
    """
    config = copy.deepcopy(dict(defaults))
    unknown = sorted(set(overrides) - set(config))
    if unknown:
        raise ValueError(
            f"Unknown config key(s) {unknown} for env {env_name!r}; valid keys: {sorted(config)}"
        )
    config.update(overrides)
    return config


# Value the tolerance shaping takes at exactly `margin` outside the bounds
# (dm_control / Meta-World convention).
DEFAULT_VALUE_AT_MARGIN = 0.1

_SIGMOIDS = ("gaussian", "long_tail", "reciprocal", "linear")


def _sigmoid(x: jax.Array, value_at_1: float, kind: str) -> jax.Array:
    """Maps x >= 0 to (0, 1]: 1 at x = 0 and `value_at_1` at x = 1."""
    if kind == "gaussian":
        scale = np.sqrt(-2.0 * np.log(value_at_1))
        return jnp.exp(-0.5 * (x * scale) ** 2)
    if kind == "long_tail":
        scale = np.sqrt(1.0 / value_at_1 - 1.0)
        return 1.0 / ((x * scale) ** 2 + 1.0)
    if kind == "reciprocal":
        scale = 1.0 / value_at_1 - 1.0
        return 1.0 / (jnp.abs(x) * scale + 1.0)
    if kind == "linear":
        scale = 1.0 - value_at_1
        return jnp.clip(1.0 - x * scale, 0.0, 1.0)
    raise ValueError(f"Unknown sigmoid {kind!r}; valid: {list(_SIGMOIDS)}")


def tolerance(
    x: jax.Array,
    bounds: tuple[float, float] = (0.0, 0.0),
    margin: float = 0.0,
    sigmoid: str = "long_tail",
    value_at_margin: float = DEFAULT_VALUE_AT_MARGIN,
) -> jax.Array:
    """Tolerance shaping in [0, 1] (dm_control / Meta-World style).

    Returns 1 where `bounds[0] <= x <= bounds[1]`.  Outside, the value decays
    with the distance to the nearest bound, measured in units of `margin`,
    through `sigmoid`, reaching `value_at_margin` at one margin away.  With
    `margin == 0` the result is the 0/1 indicator of being inside the bounds.
    """
    lower, upper = bounds
    if lower > upper:
        raise ValueError(f"Lower bound must be <= upper bound, got {bounds}.")
    if margin < 0:
        raise ValueError(f"margin must be non-negative, got {margin}.")
    # 'linear' may reach 0 at one margin (dm_control's rule); the other sigmoids never reach 0.
    if not (0.0 <= value_at_margin < 1.0 if sigmoid == "linear" else 0.0 < value_at_margin < 1.0):
        raise ValueError(f"value_at_margin must be in (0, 1) ([0, 1) for 'linear'), got {value_at_margin}.")
    x = jnp.asarray(x)
    in_bounds = jnp.logical_and(lower <= x, x <= upper)
    if margin == 0:
        return in_bounds.astype(x.dtype)
    outside = jnp.where(x < lower, lower - x, x - upper) / margin
    return jnp.where(in_bounds, 1.0, _sigmoid(outside, value_at_margin, sigmoid))


def closeness(distance: jax.Array, config: Mapping[str, Any], term: str) -> jax.Array:
    """Distance shaping in [0, 1] configured by `config[term + '_bound' | '_margin' | '_sigmoid']`:
    `tolerance(distance, bounds=(0, bound), margin=margin, sigmoid=sigmoid)`, 1 within `bound`;
    the sigmoid defaults to 'long_tail' (Meta-World's), which keeps a gradient at any distance."""
    return tolerance(
        distance,
        bounds=(0.0, config[f"{term}_bound"]),
        margin=config[f"{term}_margin"],
        sigmoid=config.get(f"{term}_sigmoid", "long_tail"),
    )


def reach_term(distance: jax.Array, config: Mapping[str, Any]) -> jax.Array:
    """The gripper-to-target reach reward every arm task pays, in [0, reach_weight]:
    `reach_weight * closeness(distance, config, 'reach')` (`distance` in m, any shape)."""
    return config["reach_weight"] * closeness(distance, config, "reach")


def goal_reward(term: str, value: jax.Array, distance: jax.Array, action: jax.Array,
                config: Mapping[str, Any]) -> tuple[jax.Array, dict[str, jax.Array]]:
    """(reward (), metrics) of a reach-the-goal task (arm_reach, point_mass): reward =
    `value` (the distance term, logged as `reward_<term>`) + reward_ctrl, with reward_ctrl =
    -ctrl_cost_weight * |action|^2; metrics also log `distance` (m) and `success` (float 0/1,
    distance < success_threshold)."""
    reward_ctrl = -config["ctrl_cost_weight"] * jnp.sum(jnp.square(action))
    metrics = {
        f"reward_{term}": value,
        "reward_ctrl": reward_ctrl,
        "distance": distance,
        "success": (distance < config["success_threshold"]).astype(jnp.float32),
    }
    return value + reward_ctrl, metrics


# The fields of an `mjx.Data` that `mjx.step` (MJX's JAX implementation) reads as input: the
# physics state (time, positions, velocities, activations, the solver's warm start) and what
# drives it (controls, applied forces, mocap poses, active equality constraints, user data).
# Every other field (poses, com, inertias, forces, contacts, constraint rows) it recomputes from
# these before using it, except the constraint-row layout `_impl.efc_type` that `make_data` sets
# and no step reads or writes: `MJX_IMPL_KEPT`, carried as it is.
MJX_STATE_FIELDS = ("time", "qpos", "qvel", "act", "history", "qacc_warmstart", "plugin_state", "ctrl",
                    "qfrc_applied", "xfrc_applied", "eq_active", "mocap_pos", "mocap_quat", "userdata")
MJX_IMPL_KEPT = ("efc_type",)


def physics_only(data: Any) -> Any:
    """`data` (an `mjx.Data` of MJX's JAX implementation) with every field outside
    `MJX_STATE_FIELDS` (and `MJX_IMPL_KEPT` of its `_impl`) set to zeros.

    The next `mjx.step` gives the same result from it bit for bit, and a compiled rollout that
    carries it from step to step no longer computes, stores and copies the derived fields its
    observation and reward did not read (XLA drops that work: the PEBBLE GPU config's chunk has
    12 % fewer operations, the DMC walker's 36 %). Code that reads a derived field (`xpos`,
    `site_xpos`, `sensordata`, …) of a carried state sees zeros: make the env with
    `full_state=True`."""
    zero = lambda x: jax.tree.map(jnp.zeros_like, x)
    fields = {f.name: zero(getattr(data, f.name)) for f in dataclasses.fields(data)
              if f.name not in MJX_STATE_FIELDS and f.name != "_impl"}
    impl = data._impl  # zeros but for MJX_IMPL_KEPT (tree.map keeps its static counts)
    fields["_impl"] = zero(impl).replace(**{name: getattr(impl, name) for name in MJX_IMPL_KEPT})
    return data.replace(**fields)


# Config keys every MJX task's `default_config()` includes (the arm tasks, the DMC tasks).
COMMON_CONFIG = dict(
    # False: the `pipeline_state` that reset and step return carries only the physics state
    # (`physics_only`: the derived fields are zeros, recomputed by the next step), so compiled
    # rollouts hold fewer operations. True: every mjx.Data field, as mjx.step left it (for code
    # that reads xpos, site_xpos, sensordata, … of a state). An env on MJX's Warp implementation
    # (`mjx_impl="warp"`) always carries the full state: its data holds more than the JAX one's.
    full_state=False,
)


def carried(data: Any, config: Mapping[str, Any]) -> Any:
    """What an MJX env's returned state carries of `data` (after obs and reward read it): the
    physics state, or every field where `config["full_state"]` or the env is not on MJX's JAX
    implementation."""
    if config["full_state"] or config.get("mjx_impl", "jax") != "jax":
        return data
    return physics_only(data)


def initial_state(pipeline_state: Any, obs: jax.Array, metrics: dict[str, jax.Array]) -> State:
    """The brax `State` an env's `reset` returns: reward and done 0, empty `info`."""
    zero = jnp.zeros(())
    return State(pipeline_state=pipeline_state, obs=obs, reward=zero, done=zero, metrics=metrics,
                 info={})


def next_state(state: State, pipeline_state: Any, obs: jax.Array, reward: jax.Array,
               metrics: dict[str, jax.Array]) -> State:
    """`state` advanced by one `step`: done and `info` kept, `metrics` updated, not replaced
    (brax wrappers such as EvalWrapper add their own keys and need the pytree structure kept)."""
    return state.replace(pipeline_state=pipeline_state, obs=obs, reward=reward,
                         metrics={**state.metrics, **metrics})
