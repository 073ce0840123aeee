"""Learners on intervention feedback: RLIF (Luo et al. 2023) and HG-DAgger (Kelly et al. 2019).

An expert bundle (``intervention/bundle.py``, trained by ``intervention/expert.py``) watches every
rollout step; the intervention teacher (``intervention/teacher.py``, traced threshold /
probability / duration) decides
when it takes over, and while it does, its deterministic action is executed instead of the
agent's. The replay buffer (``buffers.InterventionReplayBuffer``) marks every step: the executed
action, the agent's proposal, ``intervened``, ``onset``. No ground-truth reward is stored or read:
the buffer's ``gt_reward`` column holds zeros, and the programs refuse any ``reward_source`` but
``"intervention"``.

- **RLIF** (``learner = "rlif"``): SAC (``agents/sac.py``, the PEBBLE program's networks and
  update) on the reward −1 at each intervention onset and 0 otherwise, every transition —
  the agent's and the expert's intervention steps — sampled uniformly from one buffer. An
  onset row holds two transitions: the agent's proposal that the expert rejected,
  ``(s, a_agent, −1, terminal)`` — the takeover ends the agent's control, so its next state is
  not the agent's to bootstrap from — and the expert's executed step ``(s, a_E, 0, s')``; a
  sampled onset row is the first with probability ``ONSET_PENALTY_SHARE``, else the second.
  Every other row is its executed step with reward 0.
- **HG-DAgger** (``learner = "hgdagger"``): the agent acts with its deterministic action; the
  expert's intervention steps go to an aggregated data set (``buffers.DemoBuffer``) and the
  actor is trained by behaviour cloning on it (mean squared error of ``tanh(μ(s))`` to the
  expert's action), ``round(utd × rollout_length)`` Adam steps per iteration.

One iteration: ``rollout_length`` steps of ``num_envs`` envs under the teacher (uniform random
agent actions during the first ``rlif.random_steps``, no updates then) → buffer → updates.
Effort (``effort`` in the metrics, ``Program.effort``) = env steps under expert control so far.

Their config blocks, declared below (before the learners) and registered with
``config.components``:

- run fields (order 10): sizes as PEBBLE's CPU default (2 seeds × 16 envs, rollout 10), 60k env
  steps, ``reward_source = "intervention"`` — the only one these learners accept;
- ``sac`` (20): the PEBBLE program's SAC block (``agents/sac.py``; HG-DAgger uses its actor,
  ``actor_lr`` and ``batch_size``);
- ``rlif`` (30): ``random_steps`` of uniform agent actions before any update;
- ``intervention`` (55): the expert bundle and the teacher's traced parameters, which reach the
  program as ``hp.extra["intervention"]`` (``InterventionHParams``: the teacher's
  ``intervention.InterventionParams`` and the expert's parameters). ``intervention.expert`` is
  traced too: the program reads the bundle's parameters from hparams, so one compile serves any
  expert of the same networks (``static``: their shapes are what it fixes), and a sweep may vary
  the expert per run (``grid={"intervention.expert": [path_a, path_b]}``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct

from pbrl_jax.agents.sac import Batch, SACConfig, SACHParams, SACState, sac_hparams
from pbrl_jax.config import LEARNER_REWARD_SOURCES
from pbrl_jax.config.components import (
    Block,
    Component,
    allow_infinite,
    block,
    register_component,
    static,
    traced,
)
from pbrl_jax.feedback.buffers import DemoBuffer, InterventionReplayBuffer
from pbrl_jax.intervention import teacher as intervention
from pbrl_jax.intervention.bundle import NETWORK_META, ExpertParams, expert_action, expert_q, sac_from_config
from pbrl_jax.learners import rollout
from pbrl_jax.learners.base import Program
from pbrl_jax.learners.pebble import check_sac_run, run_fields

# --- config: the components of the learners on intervention feedback ------------------------------
LEARNERS = ("rlif", "hgdagger")
REWARD_SOURCE = "intervention"  # the only reward source of these learners
INTERVENTION_TRACED = tuple(f.name for f in dataclasses.fields(intervention.InterventionParams))


@struct.dataclass
class RLIFHParams:
    """Traced hyperparameters of one RLIF / HG-DAgger run; ``extra["intervention"]`` holds the
    teacher's ``InterventionParams``."""

    sac: SACHParams
    extra: dict[str, Any] = struct.field(default_factory=dict)


def _run_fields(learner: str) -> ml_collections.ConfigDict:
    """PEBBLE's run sizes (``pebble.run_fields``) over 60k env steps; no reward from the env."""
    c = ml_collections.ConfigDict({"reward_source": REWARD_SOURCE})  # the learner never sees an env reward
    for k, v in run_fields(learner).items():
        c[k] = v
    c.total_env_steps = 60_000  # per run; rounded up to whole evaluation chunks
    return c


def _check_rlif(c, v) -> None:
    v.non_negative("rlif.random_steps")
    v.rel(("rlif.random_steps", "total_env_steps"), lambda: c.rlif.random_steps >= c.total_env_steps,
          lambda: f"rlif.random_steps ({c.rlif.random_steps}) is not shorter than the run "
                  f"(total_env_steps = {c.total_env_steps})")


def _is_bundle(path: str) -> bool:
    return all(os.path.isdir(os.path.join(path, item)) for item in ("meta", "params"))


def _check_intervention(c, v) -> None:
    v.unit("intervention.random_prob")
    v.rule("intervention.threshold", lambda x: isinstance(x, (int, float)) and not isinstance(x, bool)
           and x == x, "{name} must be a number (1e9: no value-based interventions), got {v!r}")
    v.rule("intervention.duration", lambda x: isinstance(x, (int, float)) and x >= 1,
           "{name} must be ≥ 1 (steps the expert acts per intervention), got {v!r}")
    v.rule("intervention.expert", lambda x: isinstance(x, str) and _is_bundle(x),
           "{name} must be the path of an expert bundle (train one with `pbrl expert --env NAME`: "
           "DIR/expert), got {v!r}")


@struct.dataclass
class InterventionHParams:
    """``hp.extra["intervention"]`` of a run: the teacher's traced parameters and the expert's."""

    teacher: intervention.InterventionParams
    expert: ExpertParams


def rlif_hparams(c) -> RLIFHParams:
    return RLIFHParams(sac=sac_hparams(c.sac))


def _bundle_stamp(path: str) -> tuple:
    """What identifies a bundle's contents on disk: its path and its items' modification times."""
    path = os.path.abspath(path)
    return (path, *(os.stat(os.path.join(path, item)).st_mtime_ns for item in ("meta", "params")))


@functools.lru_cache(maxsize=16)
def _expert_at(stamp: tuple):
    from pbrl_jax.intervention.bundle import load_expert

    return load_expert(stamp[0])


def loaded_expert(path: str):
    """The expert bundle at ``path`` (``bundle.load_expert``), read once per version on disk:
    a sweep's hparams name it once per run."""
    return _expert_at(_bundle_stamp(path))


def intervention_hparams(c) -> InterventionHParams:
    f32 = lambda x: jnp.asarray(x, jnp.float32)
    return InterventionHParams(
        teacher=intervention.InterventionParams(**{f: f32(c.intervention[f]) for f in INTERVENTION_TRACED}),
        expert=loaded_expert(c.intervention.expert).params)


def expert_networks(c) -> dict:
    """What ``intervention.expert`` fixes of the compiled program: its networks' shapes
    (``bundle.NETWORK_META``); the path itself where it is no bundle (``validate`` says so)."""
    if not _is_bundle(c.intervention.expert):
        return {"expert": c.intervention.expert}
    meta = loaded_expert(c.intervention.expert).meta
    return {k: meta[k] for k in NETWORK_META}


def teacher_params(hp) -> intervention.InterventionParams:
    """The intervention teacher's traced parameters of a run's hparams."""
    return hp.extra["intervention"].teacher


def expert_params(hp) -> ExpertParams:
    """The expert's parameters of a run's hparams."""
    return hp.extra["intervention"].expert


LEARNER_REWARD_SOURCES.update({learner: (REWARD_SOURCE,) for learner in LEARNERS})
register_component(Component(name="", defaults=_run_fields, learners=LEARNERS, order=10,
                             hparams=rlif_hparams))
register_component(SACConfig.component("sac", learners=LEARNERS, order=20, check=check_sac_run, hparams=None))


@block("rlif", learners=LEARNERS, order=30, check=_check_rlif)
class RLIFConfig(Block):
    """The ``rlif`` block."""

    # env steps of uniform random agent actions (the teacher watches), no updates
    random_steps: int = static(1_000)


# hparams: the teacher's fields as InterventionParams and the expert's parameters loaded from its
# path; traced_order: the teacher's fields first, as the traced list had them.
@block("intervention", learners=LEARNERS, order=55, check=_check_intervention, hparams=intervention_hparams,
       static=expert_networks)
class InterventionConfig(Block, traced_order=(*INTERVENTION_TRACED, "expert")):
    """The ``intervention`` block: the expert and the intervention teacher (every field traced)."""

    # path of an expert bundle (pbrl expert --env NAME → DIR/expert); its parameters reach the
    # program through hparams (one compile for its networks)
    expert: str = traced("")
    # intervene when Q_E(s, a_E) − Q_E(s, a_agent) > threshold (1e9: never by value). In the
    # expert's Q units; on arm_reach (Q_E ≈ 35) a uniform-random action's gap has median 0.83, a
    # 0.8-success policy's 0.10 (measured; README "Intervention feedback").
    threshold: float = traced(0.5)
    random_prob: float = traced(0.0)  # per-step probability of a random intervention (0: off)
    duration: float = traced(5.0)  # steps the expert acts once it intervenes (rounded, ≥ 1)


allow_infinite("intervention.threshold")  # inf: no value-based interventions (as 1e9)

# --- the learners -------------------------------------------------------------------------------
ONSET_PENALTY_SHARE = 0.5  # probability that a sampled onset row is its penalty transition
PENALTY = -1.0  # the RLIF reward of the agent's rejected proposal


@struct.dataclass
class TrainState:
    key: jax.Array
    env: rollout.EnvCarry
    agent: SACState
    buffer: InterventionReplayBuffer
    demos: DemoBuffer  # the expert's intervention steps (HG-DAgger's data set)
    remaining: jax.Array  # [N] int32: steps of the current intervention left (intervention.step)
    intervention_steps: jax.Array  # int32: env steps under expert control so far (the effort)
    onsets: jax.Array  # int32: interventions so far
    labels_used: jax.Array  # int32, always 0 (the Program interface's label count)
    env_steps: jax.Array  # int32


def batch_from_rows(buf: InterventionReplayBuffer, row: jax.Array, env: jax.Array, penalty_view: jax.Array
                    ) -> Batch:
    """RLIF's SAC batch from buffer rows ``(row [B], env [B])``: an onset row whose
    ``penalty_view [B]`` is set is ``(s, a_agent, PENALTY, s', discount 0)``; every other row is
    its executed step ``(s, a, 0, s', 1 − terminated)``. Reads no ground truth."""
    pen = buf.onset[row, env] & penalty_view
    action = jnp.where(pen[:, None], buf.agent_action[row, env], buf.action[row, env])
    discount = jnp.where(pen, 0.0, 1.0 - buf.terminated[row, env].astype(jnp.float32))
    return Batch(obs=buf.obs[row, env], action=action, reward=jnp.where(pen, PENALTY, 0.0),
                 next_obs=buf.next_obs[row, env], discount=discount)


class RLIF(Program):
    """RLIF for one config and env (static); call ``train(key, hparams)``."""

    sparse_metrics = ("critic_loss", "q_mean", "actor_loss", "entropy", "alpha", "batch_reward", "bc_loss")
    effort_unit = "intervention_steps"

    def __init__(self, config: ml_collections.ConfigDict, env: Any, expert=None):
        from pbrl_jax.config import ConfigError

        self.config, self.env = config, env
        c = config
        if c.reward_source != REWARD_SOURCE:
            raise ConfigError(f"learner {c.learner!r} learns from interventions only: reward_source must be "
                              f"{REWARD_SOURCE!r}, got {c.reward_source!r}")
        self.obs_dim, self.act_dim = env.observation_size, env.action_size
        self.agent = sac_from_config(c, self.obs_dim, self.act_dim)
        # the expert's networks; its parameters reach the program through hparams (expert_params),
        # so an ``expert`` given here supplies networks only
        self.expert = expert if expert is not None else loaded_expert(c.intervention.expert)
        if (self.expert.sac.obs_dim, self.expert.sac.act_dim) != (self.obs_dim, self.act_dim):
            raise ConfigError(f"expert {c.intervention.expert!r} acts on obs {self.expert.sac.obs_dim} / "
                              f"action {self.expert.sac.act_dim}, the env has {self.obs_dim} / "
                              f"{self.act_dim}")
        per_iter = c.num_envs * c.rollout_length
        self.env_steps_per_iter = per_iter
        self.num_iterations = -(-c.total_env_steps // (per_iter * c.eval_every)) * c.eval_every
        self.num_chunks = self.num_iterations // c.eval_every
        self.random_iters = -(-c.rlif.random_steps // per_iter)
        self.updates_per_iter = round(c.sac.utd * c.rollout_length)
        self.buffer_rows = c.sac.buffer_capacity // c.num_envs

    # --- init ------------------------------------------------------------------------------
    def init(self, key: jax.Array, hp: RLIFHParams) -> TrainState:
        c, n = self.config, self.config.num_envs
        key, key_env, key_agent = jax.random.split(key, 3)
        zero = jnp.zeros((), jnp.int32)
        return TrainState(
            key=key, env=rollout.reset(self.env, key_env, n, c.episode_length, c.stagger_episodes,
                                       c.fresh_per_episode),
            agent=self.agent.init(key_agent, hp.sac),
            buffer=InterventionReplayBuffer.create(self.buffer_rows, n, self.obs_dim, self.act_dim),
            demos=DemoBuffer.create(self.buffer_rows * n, self.obs_dim, self.act_dim),
            remaining=jnp.zeros((n,), jnp.int32), intervention_steps=zero, onsets=zero, labels_used=zero,
            env_steps=zero)

    def effort(self, ts: TrainState) -> jax.Array:
        return ts.intervention_steps

    # --- acting under the teacher ------------------------------------------------------------
    def agent_action(self, agent: SACState, key: jax.Array, obs: jax.Array) -> jax.Array:
        """What the agent proposes (RLIF: a sample of its stochastic policy)."""
        return self.agent.sample(agent, key, obs)

    def unroll(self, ts: TrainState, hp: RLIFHParams, key: jax.Array, exploring: jax.Array, it: jax.Array):
        """``rollout_length`` steps under the intervention teacher. Returns (env carry, remaining,
        transitions ``[T, N, ...]``, agent proposals ``[T, N, a]``, intervened, onset, Q gap ``[T, N]``)."""
        c, n, a = self.config, self.config.num_envs, self.act_dim
        teacher, sac_e, expert = teacher_params(hp), self.expert.sac, expert_params(hp)
        key_reset, key_steps = jax.random.split(key)
        fresh, env_c0 = rollout.fresh_for(self.env, ts.env, key_reset, it, c.rollout_length, c.episode_length)

        def step(carry, key_t):
            env_c, remaining = carry
            obs = env_c.state.obs
            key_act, key_uniform, key_draw = jax.random.split(key_t, 3)
            uniform = jax.random.uniform(key_uniform, (n, a), minval=-1.0, maxval=1.0)
            proposal = jnp.where(exploring, uniform, self.agent_action(ts.agent, key_act, obs))
            proposal = jnp.clip(proposal, -1.0, 1.0)
            a_e = expert_action(sac_e, expert, obs)
            q = expert_q(sac_e, expert, jnp.concatenate([obs, obs]), jnp.concatenate([a_e, proposal]))
            gap = q[:n] - q[n:]
            u = jax.random.uniform(key_draw, (n,))
            left, action, acting, onset = intervention.teacher_step(teacher, remaining, gap, u, proposal, a_e)
            env_c, tr = rollout.env_step(self.env, env_c, action, fresh, c.episode_length)
            return (env_c, intervention.episode_end(left, tr.done)), (tr, proposal, acting, onset, gap)

        (env_c, remaining), out = jax.lax.scan(step, (env_c0, ts.remaining), jax.random.split(key_steps,
                                                                                             c.rollout_length))
        return (env_c, remaining) + out

    # --- updates ---------------------------------------------------------------------------
    def sample_batch(self, ts: TrainState, key: jax.Array) -> Batch:
        key_idx, key_view = jax.random.split(key)
        row, env = ts.buffer.sample_index(key_idx, self.config.sac.batch_size)
        penalty_view = jax.random.uniform(key_view, row.shape) < ONSET_PENALTY_SHARE
        return batch_from_rows(ts.buffer, row, env, penalty_view)

    def update_step(self, ts: TrainState, agent: SACState, hp: RLIFHParams, key: jax.Array):
        """One SAC update on an RLIF batch; (agent, metrics)."""
        key_batch, key_update = jax.random.split(key)
        batch = self.sample_batch(ts, key_batch)
        agent, m = self.agent.update(agent, hp.sac, batch, key_update)
        return agent, {**m, "batch_reward": batch.reward.mean()}

    def updates(self, ts: TrainState, hp: RLIFHParams, key: jax.Array):
        """``updates_per_iter`` update steps; the state and the mean metrics."""

        def step(agent, k):
            return self.update_step(ts, agent, hp, k)

        agent, m = jax.lax.scan(step, ts.agent, jax.random.split(key, self.updates_per_iter))
        return ts.replace(agent=agent), jax.tree.map(jnp.mean, m)

    # --- one iteration ---------------------------------------------------------------------
    def iteration(self, ts: TrainState, hp: RLIFHParams, it: jax.Array):
        key, key_roll, key_upd = jax.random.split(ts.key, 3)
        exploring = it < self.random_iters
        env_c, remaining, tr, proposal, acting, onset, gap = self.unroll(ts, hp, key_roll, exploring, it)
        terminated = tr.done & ~tr.truncated
        buffer = ts.buffer.add_marked(tr.obs, tr.action, tr.next_obs, tr.done, terminated, proposal, acting,
                                      onset)
        flat = lambda x: x.reshape((-1,) + x.shape[2:])
        demos = ts.demos.add(flat(tr.obs), flat(tr.action), flat(acting))
        ts = ts.replace(key=key, env=env_c, remaining=remaining, buffer=buffer, demos=demos,
                        intervention_steps=ts.intervention_steps + acting.sum(dtype=jnp.int32),
                        onsets=ts.onsets + onset.sum(dtype=jnp.int32),
                        env_steps=ts.env_steps + self.env_steps_per_iter)

        def no_updates(ts, *_):
            shapes = jax.eval_shape(lambda: self.updates(ts, hp, key_upd)[1])
            return ts, jax.tree.map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), shapes)

        ts, metrics = jax.lax.cond(exploring, no_updates, self.updates, ts, hp, key_upd)
        metrics = {**metrics, "intervention_rate": acting.mean(), "onset_rate": onset.mean(),
                   "q_gap": gap.mean(), "train_gt_reward": tr.gt_reward.mean()}  # a metric only
        return ts, metrics


class HGDAgger(RLIF):
    """HG-DAgger: the same rollout under the teacher, behaviour cloning on the expert's steps."""

    def agent_action(self, agent: SACState, key: jax.Array, obs: jax.Array) -> jax.Array:
        return self.agent.mean_action(agent, obs)  # the novice acts deterministically

    def bc_loss(self, actor_params, obs: jax.Array, expert_act: jax.Array, valid: jax.Array):
        err = ((self.agent.deterministic_action(actor_params, obs) - expert_act) ** 2).sum(-1)
        return jnp.where(valid, err.mean(), 0.0)

    def update_step(self, ts: TrainState, agent: SACState, hp: RLIFHParams, key: jax.Array):
        """One Adam step of the actor on the mean squared error to a batch of expert actions
        (none while the data set is empty)."""
        obs, act = ts.demos.sample(key, self.config.sac.batch_size)
        valid = ts.demos.count > 0
        loss, grads = jax.value_and_grad(self.bc_loss)(agent.actor, obs, act, valid)
        updates, actor_opt = self.agent.tx.update(grads, agent.actor_opt, agent.actor)
        agent = agent.replace(actor=optax.apply_updates(agent.actor, updates), actor_opt=actor_opt,
                              step=agent.step + 1)
        return agent, {"bc_loss": jnp.where(valid, loss, jnp.nan)}
