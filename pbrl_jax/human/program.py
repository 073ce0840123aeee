"""PrefPPO for human feedback: the same learner (``prefppo.PrefPPO``, its iteration unchanged) with
the feedback session taken off the device and the physics states of the pool's segments kept for
rendering.

- ``feedback`` is a no-op in the compiled iteration: the host loop (``human.loop``) stops the
  learner before each due session and runs it as ``select`` → a person → ``record`` → ``fit``.
- ``iteration`` runs PrefPPO's iteration, then replays the same rollout (same keys, same agent:
  the same transitions) collecting each step's *render state* — the fields a renderer needs
  (``qpos``, ``mocap_pos``, ``mocap_quat`` of an MJX env; the ``pipeline_state`` dict of a
  pure-JAX one such as point_mass) — and cuts them with PrefPPO's own ``cut_segments`` and key,
  so ``render_pool`` slot ``i`` holds the states of ``pool`` slot ``i``'s segment. This doubles
  the env steps of an iteration (only in human mode); the scripted learner is untouched.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from pbrl_jax.config import is_host_key
from pbrl_jax.feedback.buffers import SegmentPool
from pbrl_jax.learners import rollout
from pbrl_jax.learners.prefppo import PrefPPO, TrainState, cut_segments
from pbrl_jax.report.outputs import to_jsonable

MJX_RENDER_FIELDS = ("qpos", "mocap_pos", "mocap_quat")  # what envs.render needs to draw a pose


@struct.dataclass
class HumanTrainState(TrainState):
    render_pool: SegmentPool  # x [C, H, s]: flattened render states of pool slot c's H steps


def render_tree(pipeline_state: Any) -> dict[str, jax.Array]:
    """The render state of a (batched) env state: MJX fields, or a pure-JAX env's state dict."""
    if hasattr(pipeline_state, "qpos"):
        return {f: getattr(pipeline_state, f) for f in MJX_RENDER_FIELDS
                if getattr(pipeline_state, f, None) is not None and getattr(pipeline_state, f).size}
    if isinstance(pipeline_state, dict):
        return dict(pipeline_state)
    raise TypeError("human feedback needs an env whose pipeline_state is an mjx.Data or a dict of arrays")


@dataclasses.dataclass(frozen=True)
class RenderLayout:
    """Where each render-state field sits in the flat vector ``[s]``: (name, shape) in order."""

    fields: tuple[tuple[str, tuple[int, ...]], ...]

    @property
    def size(self) -> int:
        return int(sum(np.prod(shape, dtype=int) for _, shape in self.fields))

    def flatten(self, tree: dict[str, jax.Array], batch_dims: int) -> jax.Array:
        """``{name: [*batch, *shape]}`` → ``[*batch, s]``."""
        parts = [jnp.reshape(tree[n], tree[n].shape[:batch_dims] + (-1,)).astype(jnp.float32)
                 for n, _ in self.fields]
        return jnp.concatenate(parts, axis=-1)

    def unflatten(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        """``[*batch, s]`` (host) → ``{name: [*batch, *shape]}``."""
        out, i = {}, 0
        for name, shape in self.fields:
            n = int(np.prod(shape, dtype=int))
            out[name] = np.asarray(flat[..., i:i + n]).reshape(flat.shape[:-1] + shape)
            i += n
        return out


class HumanPrefPPO(PrefPPO):
    """PrefPPO with host-side feedback sessions (``select`` / ``record_and_fit``) and a render pool."""

    def __init__(self, config, env):
        super().__init__(config, env)
        if not self.learned:
            raise ValueError("human feedback trains on the learned reward (reward_source='learned')")
        probe = jax.eval_shape(lambda k: render_tree(env.reset(k).pipeline_state), jax.random.PRNGKey(0))
        self.layout = RenderLayout(tuple((n, tuple(probe[n].shape)) for n in sorted(probe)))

    def init(self, key: jax.Array, hp) -> HumanTrainState:
        ts = super().init(key, hp)
        fcfg = self.config.feedback
        pool = SegmentPool.create(fcfg.pool_capacity, fcfg.segment_length, self.layout.size)
        return HumanTrainState(**{f.name: getattr(ts, f.name) for f in dataclasses.fields(ts)},
                               render_pool=pool)

    def feedback(self, ts, hp, key, session):
        """No session on device: the host loop holds them between iterations."""
        return ts, self.fb.skipped_metrics()

    def iteration(self, ts: HumanTrainState, hp, it: jax.Array):
        new, metrics = super().iteration(ts, hp, it)
        fcfg = self.config.feedback
        # PrefPPO's key use in its iteration: (key, roll, seg, fcfg, ppo, knn, value).
        _, key_roll, key_seg, *_ = jax.random.split(ts.key, 7)
        tr, states = self.unroll_with_states(ts, key_roll, it)
        # cut_segments cuts obs ⊕ action: with the render states as obs and no action, the same
        # windows (same key, same episode ends) of render states.
        flat = tr.replace(obs=states, action=jnp.zeros(states.shape[:2] + (0,)))
        x, gt, valid = cut_segments(key_seg, flat, fcfg.segments_per_iter, fcfg.segment_length)
        return new.replace(render_pool=ts.render_pool.add(x, gt, valid)), metrics

    def unroll_with_states(self, ts: TrainState, key_roll: jax.Array, it: jax.Array):
        """``rollout.unroll`` of ``ts``'s policy and envs with ``key_roll`` at iteration ``it``, as
        PrefPPO's iteration runs it, also returning each step's flat render state (before the
        step) ``[T, N, s]``."""
        c, agent = self.config, ts.agent
        key_reset, key_steps = jax.random.split(key_roll)
        fresh, env_c = rollout.fresh_for(self.env, ts.env, key_reset, it, c.rollout_length, c.episode_length)

        def step(carry, k):
            flat = self.layout.flatten(render_tree(carry.state.pipeline_state), 1)
            carry, tr = rollout.env_step(self.env, carry, self.agent.sample(agent, k, carry.state.obs),
                                         fresh, c.episode_length)
            return carry, (tr, flat)

        _, (tr, states) = jax.lax.scan(step, env_c, jax.random.split(key_steps, c.rollout_length))
        return tr, states

    # --- the session, in pieces the host calls -----------------------------------------------
    def select(self, ts: HumanTrainState, session: jax.Array):
        """Session ``session``'s queries (``Feedback.select``, the config's query method) and the
        state with its key advanced. Returns (state, queries)."""
        key, key_cand, key_sel = jax.random.split(ts.key, 3)
        q = self.fb.select(self.feedback_state(ts), self.segments(ts), (key_cand, key_sel), session)
        return ts.replace(key=key), q

    def record_and_fit(self, ts: HumanTrainState, hp, q, labels, session: jax.Array):
        """Store the session's labels (``Feedback.record``: asked queries count against the
        budget, skipped or not) and refit the ensemble (``Feedback.fit``). Returns (state, metrics)."""
        key, key_fit = jax.random.split(ts.key)
        st = self.fb.record(self.feedback_state(ts), q, labels)
        st, metrics = self.fb.fit(st, self.segments(ts), hp, key_fit, session)
        return self.with_feedback_state(ts, st).replace(key=key), metrics


class Pieces:
    """The human learner of a core config and its jitted pieces, built once per process for each
    (config, env) — a second run of the same config (a replay after a human run) traces and
    compiles nothing again."""

    _CACHE: dict[tuple, Pieces] = {}

    def __init__(self, core, env):
        self.program = p = HumanPrefPPO(core, env)
        self.init = jax.jit(p.init)
        self.evaluate = jax.jit(lambda ts, k, use_random: p.evaluate_either(ts, k, use_random))
        self.select = jax.jit(p.select)
        self.fit = jax.jit(p.record_and_fit)
        self.run = jax.jit(self._iterations)

    @classmethod
    def of(cls, core, env, by_name: bool) -> Pieces:
        """The cached pieces of ``core`` on ``env`` (made by name from ``core.env`` if ``by_name``,
        else a given instance, keyed by identity)."""
        fields = {k: v for k, v in core.to_dict().items() if not is_host_key(k)}  # e.g. not ``out``
        key = (json.dumps(to_jsonable(fields), sort_keys=True), core.env if by_name else id(env))
        if key not in cls._CACHE:
            cls._CACHE[key] = cls(core, env)
        return cls._CACHE[key]

    def _iterations(self, ts, hp, it0, it1):
        """Iterations ``it0 … it1 − 1`` (traced bounds); returns the state and, per metric, the
        sum and count of its finite values (NaN-aware: sparse metrics are NaN off-session)."""
        shapes = jax.eval_shape(self.program.iteration, ts, hp, jnp.int32(0))[1]
        zeros = {k: (jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32)) for k in shapes}

        def body(it, carry):
            ts, acc = carry
            ts, m = self.program.iteration(ts, hp, it)
            acc = {k: (s + jnp.where(jnp.isnan(m[k]), 0.0, m[k]), n + (~jnp.isnan(m[k])))
                   for k, (s, n) in acc.items()}
            return ts, acc

        return jax.lax.fori_loop(it0, it1, body, (ts, zeros))
