"""Stepping any brax ``Env`` for training and evaluation.

The trainer owns the episode logic, so any brax ``Env`` (``reset(rng)``, ``step(state, action)``)
plugs in: a fixed time limit ``episode_length`` (done, with ``truncated`` set, at the limit) and
auto-reset to *fresh* random states. Fresh states are drawn once per unroll (one batched reset
per ``T`` steps, not per step), so every episode starts from a new random reset at a cost of
1/T of a step. Where a reset costs many steps (Playground's cheetah settles for 200 physics steps)
and ``T`` is short, ``reset(..., keep_fresh=True)`` keeps the drawn states in the carry and
redraws them once every ``episode_length // T`` unrolls instead (``fresh_for``): each env still
restarts from a state of its own, used once, as long as its episodes end only at the time limit
(at most one end per env between two draws); an env that terminates early twice between two
draws restarts from the same state twice.

Staggered episodes (``reset(..., stagger=True)``, the trainer's default): each env's episode clock
starts at a uniform random ``t ∈ [0, episode_length)``, so truncations are spread over time
instead of every env ending on the same step. Without it, a rollout of ``T`` steps always covers
the same episode times in every env (e.g. times 0–49 or 50–99 for T = 50, episode 100), so PPO
batches alternate between halves of the episode and segments cut from one rollout can only
start at some episode times. The price: each env's *first* episode is shorter (episode_length −
t₀ steps from a fresh reset, then truncated and bootstrapped like any time limit); from the
second episode on, an env's clock equals its steps since reset and the phases stay uniform.
"""

from __future__ import annotations

import weakref
from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EnvCarry:
    state: object  # batched brax State, [N, ...]
    t: jax.Array  # [N] int32 steps into the current episode
    # batched reset states ended episodes restart from, kept between unrolls (``keep_fresh``);
    # None: drawn in every unroll
    fresh: object = None


@struct.dataclass
class Transition:
    """One step of N envs (``[T, N, ...]`` after an unroll)."""

    obs: jax.Array  # [N, obs_dim] observation the action was taken in
    next_obs: jax.Array  # [N, obs_dim] observation after the step (before any reset)
    action: jax.Array  # [N, act_dim] as executed, clipped to [-1, 1]
    raw_action: jax.Array  # [N, act_dim] as the policy sampled it (for its log-probability)
    gt_reward: jax.Array  # [N] ground-truth reward (teacher and evaluation only)
    done: jax.Array  # [N] episode ended after this step (terminated or truncated)
    truncated: jax.Array  # [N] ended by the time limit, not by the env
    success: jax.Array  # [N] the env's success metric after this step (0 if it has none)


def reset(env, key: jax.Array, num_envs: int, episode_length: int = 0, stagger: bool = False,
          keep_fresh: bool = False) -> EnvCarry:
    """``num_envs`` fresh episodes. ``stagger``: each env's clock starts at an independent
    uniform ``t ∈ [0, episode_length)`` (else every clock starts at 0). ``keep_fresh``: the carry
    keeps the states ended episodes restart from between unrolls (``fresh_for``; until the first
    draw it holds the initial states, which no episode restarts from)."""
    key_state, key_t = jax.random.split(key)
    if stagger:
        t = jax.random.randint(key_t, (num_envs,), 0, episode_length, jnp.int32)
    else:
        t = jnp.zeros((num_envs,), jnp.int32)
    state = fresh_states(env, key_state, num_envs)
    return EnvCarry(state=state, t=t, fresh=state if keep_fresh else None)


def fresh_for(env, carry: EnvCarry, key: jax.Array, it, length: int, episode_length: int):
    """The states the next unroll's ended episodes restart from, and the carry holding them: drawn
    from ``key`` now if the carry keeps none; else the kept ones, redrawn when iteration ``it``
    (unbatched, so the redraw is a real branch under ``vmap``) is a multiple of
    ``episode_length // length`` — a draw at least once every ``episode_length`` steps."""
    if carry.fresh is None:
        return fresh_states(env, key, carry.t.shape[0]), carry
    if it is None:
        raise ValueError("a carry that keeps its fresh states needs the iteration (it=) to redraw them")
    every = max(1, episode_length // length)
    draw = lambda: fresh_states(env, key, carry.t.shape[0])
    fresh = jax.lax.cond(it % every == 0, draw, lambda: carry.fresh)
    return fresh, carry.replace(fresh=fresh)


def unroll(env, policy: Callable[[jax.Array, jax.Array], jax.Array], carry: EnvCarry,
           key: jax.Array, length: int, episode_length: int, fresh=None,
           it=None) -> tuple[EnvCarry, Transition]:
    """Run ``length`` steps of ``policy(key, obs [N, o]) -> action [N, a]``; ended episodes restart
    from ``fresh`` (batched states; default: ``fresh_for``'s — a batched reset drawn from ``key``,
    or the carry's kept states, redrawn by iteration ``it``).

    Returns the final carry and the stacked transitions ``[length, N, ...]``.
    """
    key_reset, key_steps = jax.random.split(key)  # split either way: the step keys stay the same
    if fresh is None:
        fresh, carry = fresh_for(env, carry, key_reset, it, length, episode_length)

    def step(c: EnvCarry, key_t):
        return env_step(env, c, policy(key_t, c.state.obs), fresh, episode_length)

    return jax.lax.scan(step, carry, jax.random.split(key_steps, length))


_JITTED: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _jitted(env, name: str):
    """``env.reset`` / ``env.step`` under one ``jax.jit`` per env instance: every place of every
    program that steps (or resets) the env then reuses one Python trace of it (the jit's trace
    cache), instead of tracing MJX's step again per call site; XLA inlines the call, so the
    compiled program is the same. The cache holds the env weakly (nothing is stored on the env,
    whose attributes key the compile cache); an env that cannot be weakly referenced, or whose
    ``name`` is not a method of its own, is used as it is."""
    method = getattr(env, name)
    if getattr(method, "__self__", None) is not env:
        return method
    try:
        fns = _JITTED.setdefault(env, {})
    except TypeError:
        return method
    if name not in fns:
        ref, func = weakref.ref(env), method.__func__
        fns[name] = jax.jit(lambda *args: func(ref(), *args))
    return fns[name]


def fresh_states(env, key: jax.Array, num_envs: int):
    """A batch of reset states to restart ended episodes from (drawn once per unroll, or kept:
    ``fresh_for``)."""
    return jax.vmap(_jitted(env, "reset"))(jax.random.split(key, num_envs))


def env_step(env, c: EnvCarry, raw_action: jax.Array, fresh, episode_length: int):
    """One step of every env with ``raw_action [N, a]`` (clipped to [-1, 1]); ended episodes
    (terminated, or at ``episode_length``) restart from ``fresh``. Returns (carry, Transition)."""
    action = jnp.clip(raw_action, -1.0, 1.0)
    nstate = jax.vmap(_jitted(env, "step"))(c.state, action)
    t = c.t + 1
    truncated = t >= episode_length
    terminated = nstate.done > 0
    done = terminated | truncated
    success = nstate.metrics.get("success", jnp.zeros_like(nstate.reward))
    tr = Transition(obs=c.state.obs, next_obs=nstate.obs, action=action, raw_action=raw_action,
                    gt_reward=nstate.reward, done=done, truncated=truncated & ~terminated, success=success)
    next_state = jax.tree.map(lambda f, s: _where_batch(done, f, s), fresh, nstate)
    return c.replace(state=next_state, t=jnp.where(done, 0, t)), tr


def _where_batch(cond: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.where(cond.reshape(cond.shape + (1,) * (a.ndim - cond.ndim)), a, b)


def evaluate(env, policy, key: jax.Array, num_envs: int, episode_length: int) -> dict[str, jax.Array]:
    """One episode of ``num_envs`` envs from fresh resets (clocks at 0, never staggered).

    Returns scalars: ``gt_return`` (mean ground-truth return of the first episode),
    ``success`` (fraction of episodes with success at *any* step — the Meta-World / PEBBLE /
    B-Pref metric) and ``success_at_end`` (success at the episode's last step); the two success
    keys only for an env whose metrics have a ``success`` (the DMC tasks have none, and report
    no success rather than 0). Steps after an env's own
    termination count in neither return nor success, so an ended env restarts from its own
    initial state rather than a new reset: one reset per evaluation, not two (a whole MJX
    forward pass fewer to trace and compile).
    """
    key_reset, key_run = jax.random.split(key)
    carry = reset(env, key_reset, num_envs)
    _, tr = unroll(env, policy, carry, key_run, episode_length, episode_length, fresh=carry.state)
    in_first = first_episode(tr.done)
    out = {"gt_return": jnp.where(in_first, tr.gt_reward, 0.0).sum(0).mean()}
    if "success" in carry.state.metrics:
        success_any, success_at_end = episode_success(tr.success, tr.done)
        out.update(success=success_any.mean(), success_at_end=success_at_end.mean())
    return out


def first_episode(done: jax.Array) -> jax.Array:
    """``[T, N]`` bool: the step belongs to the env's first episode (no episode end before it)."""
    done = done.astype(jnp.int32)
    return (jnp.cumsum(done, 0) - done) == 0


def episode_success(success: jax.Array, done: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Per-env success of the first episode of ``[T, N]`` steps that all start at t = 0: (reached
    at any step up to and including the env's first episode end ``[N]``, at the episode's last
    step ``[N]``: its terminal step if it ended, else step T − 1)."""
    in_first = first_episode(done)
    last = in_first.sum(0) - 1  # in_first is a prefix of every column
    at_end = jnp.take_along_axis(success, last[None], axis=0)[0]
    return jnp.max(jnp.where(in_first, success, 0.0), axis=0), at_end
