"""Experts trained in-tool: a ground-truth-reward SAC run exported as an *expert bundle* — the
policy and Q-function parameters, the SAC shapes, the training config and the success the expert
reached — that intervention feedback (``intervention.py``, the ``rlif`` / ``hgdagger`` learners)
loads to act and to judge the agent's actions.

    pbrl expert --env arm_reach [--checkpoints 4] [--out DIR]          # the command line
    run = pbrl_jax.expert.train_expert(expert_config("arm_reach"), checkpoints=4, out_dir=DIR)
    expert = load_expert(run.final)                                     # DIR/expert
    a = expert.act(obs)                  # deterministic (mean) action  [..., a]
    q = expert.q(obs, a)                 # Q(s, a): min of the twin critics  [...]

Training is the PEBBLE program with ``reward_source = "ground_truth"`` (plain SAC on the true
reward, ``pebble.py``; nothing here is a new learner). The run directory is an ordinary
``pbrl train`` directory (config, metrics, summary, orbax checkpoints of the full train state);
the bundles are written next to it:

    DIR/expert/                 the final expert (the seed with the highest final success)
    DIR/experts/chunk_0005/     intermediate experts (``checkpoints`` > 0), same seed
    DIR/experts.json            every bundle: chunk, env steps, success, fraction of the final's

A bundle is one orbax directory with two items: ``params`` (``{"actor", "critic"}``, the SAC
actor and twin-critic parameters) and ``meta`` (JSON: env, shapes, network sizes, seed, chunk,
env steps, the success measured when it was exported over ``eval_episodes`` fresh episodes,
the training config). ``load_expert`` rebuilds the SAC networks from ``meta`` and restores the
parameters into their shapes, so a loaded expert acts bit for bit as the saved one.

Host code except ``expert_action`` / ``expert_q`` and ``Expert.act`` / ``Expert.q``, which are
pure and jittable (the intervention teacher calls them inside the compiled rollout).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import struct

from pbrl_jax.agents.sac import SAC

VERSION = 1
FINAL_DIR, INTERMEDIATE_DIR, INDEX = "expert", "experts", "experts.json"
DEFAULT_EVAL_EPISODES = 128  # fresh episodes each bundle's success is measured over at export


@struct.dataclass
class ExpertParams:
    """The parameters an expert acts and judges with (a pytree: it can live in a train state)."""

    actor: Any  # SAC actor parameters
    critic: Any  # twin critics, every leaf [2, ...]


def expert_action(sac: SAC, params: ExpertParams, obs: jax.Array) -> jax.Array:
    """The expert's deterministic action ``tanh(μ(obs))`` ``[..., a]`` for ``obs [..., o]``."""
    return sac.deterministic_action(params.actor, obs)


def expert_q(sac: SAC, params: ExpertParams, obs: jax.Array, action: jax.Array) -> jax.Array:
    """The expert's Q(obs, action) ``[B]`` for ``obs [B, o]``, ``action [B, a]``: the minimum of
    its twin critics (the value SAC's actor maximises)."""
    return sac.q_values(params.critic, obs, action).min(0)


@dataclasses.dataclass(frozen=True)
class Expert:
    """A loaded expert: its SAC networks (static), parameters and bundle metadata."""

    sac: SAC
    params: ExpertParams
    meta: dict

    def act(self, obs: jax.Array) -> jax.Array:
        return expert_action(self.sac, self.params, obs)

    def q(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        return expert_q(self.sac, self.params, obs, action)

    @property
    def success(self) -> float:
        return float(self.meta["success"])


# --- networks of a config ----------------------------------------------------------------------
def sac_from_config(c: ml_collections.ConfigDict, obs_dim: int, act_dim: int) -> SAC:
    """The SAC networks of a PEBBLE-style config (``c.sac``), as ``pebble.Train`` builds them."""
    s = c.sac
    return SAC(obs_dim, act_dim, hidden=tuple(s.hidden), activation=s.activation,
               log_std_min=s.log_std_min, log_std_max=s.log_std_max,
               target_update_every=s.target_update_every)


def _sac_meta(sac: SAC, c: ml_collections.ConfigDict) -> dict:
    return {"obs_dim": sac.obs_dim, "act_dim": sac.act_dim, "hidden": list(c.sac.hidden),
            "activation": c.sac.activation, "log_std_min": c.sac.log_std_min,
            "log_std_max": c.sac.log_std_max}


def _sac_of_meta(meta: dict) -> SAC:
    return SAC(meta["obs_dim"], meta["act_dim"], hidden=tuple(meta["hidden"]), activation=meta["activation"],
               log_std_min=meta["log_std_min"], log_std_max=meta["log_std_max"])


# --- bundles -----------------------------------------------------------------------------------
def _checkpointer():
    import orbax.checkpoint as ocp

    return ocp.Checkpointer(ocp.CompositeCheckpointHandler("params", "meta"))


def save_expert(path: str, sac: SAC, params: ExpertParams, meta: dict) -> str:
    """Write an expert bundle to ``path`` (overwritten if it exists). ``meta`` must hold the
    SAC shapes (``obs_dim``, ``act_dim``, ``hidden``, ``activation``, ``log_std_min/max``) and
    ``success``; anything else JSON-able is kept. Returns the absolute path."""
    import orbax.checkpoint as ocp

    from pbrl_jax.logging import to_jsonable

    missing = [k for k in ("obs_dim", "act_dim", "hidden", "activation", "log_std_min", "log_std_max",
                           "success") if k not in meta]
    if missing:
        raise ValueError(f"expert meta lacks {missing}")
    if (meta["obs_dim"], meta["act_dim"]) != (sac.obs_dim, sac.act_dim):
        raise ValueError(f"expert meta shapes {(meta['obs_dim'], meta['act_dim'])} differ from the "
                         f"networks' {(sac.obs_dim, sac.act_dim)}")
    path = os.path.abspath(path)
    tree = {"actor": jax.tree.map(np.asarray, params.actor),
            "critic": jax.tree.map(np.asarray, params.critic)}
    ckpt = _checkpointer()
    ckpt.save(path, ocp.args.Composite(params=ocp.args.StandardSave(tree),
                                       meta=ocp.args.JsonSave(to_jsonable({**meta, "version": VERSION}))),
              force=True)
    ckpt.close()
    return path


def read_expert_meta(path: str) -> dict:
    """The ``meta`` item of the bundle at ``path``."""
    import orbax.checkpoint as ocp

    from pbrl_jax.config import ConfigError

    path = os.path.abspath(path)
    if not os.path.isdir(os.path.join(path, "meta")):
        raise ConfigError(f"{path!r} is not an expert bundle (train one with `pbrl expert --env NAME`)")
    ckpt = _checkpointer()
    meta = ckpt.restore(path, ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
    ckpt.close()
    if meta.get("version") != VERSION:
        raise ConfigError(f"expert bundle {path!r} has format version {meta.get('version')}, "
                          f"this pbrl_jax reads {VERSION}")
    return meta


def load_expert(path: str) -> Expert:
    """The expert bundle at ``path``: networks rebuilt from its meta, parameters restored into
    their shapes (``jax.eval_shape`` of the networks' init; a mismatch raises)."""
    import orbax.checkpoint as ocp

    from pbrl_jax.agents.sac import SACHParams

    meta = read_expert_meta(path)
    sac = _sac_of_meta(meta)
    shapes = jax.eval_shape(lambda k: sac.init(k, SACHParams()), jax.random.PRNGKey(0))
    target = {"actor": shapes.actor, "critic": shapes.critic}
    target = jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), target)
    ckpt = _checkpointer()
    tree = ckpt.restore(os.path.abspath(path),
                        ocp.args.Composite(params=ocp.args.StandardRestore(target)))["params"]
    ckpt.close()
    params = ExpertParams(actor=jax.tree.map(jnp.asarray, tree["actor"]),
                          critic=jax.tree.map(jnp.asarray, tree["critic"]))
    return Expert(sac=sac, params=params, meta=meta)


def evaluate_expert(expert: Expert, env: Any, key: jax.Array, episodes: int, episode_length: int) -> dict:
    """The expert's deterministic policy over ``episodes`` fresh episodes (``rollout.evaluate``):
    ``gt_return``, ``success`` (any step), ``success_at_end`` as floats."""
    from pbrl_jax import rollout

    run = jax.jit(lambda p, k: rollout.evaluate(env, lambda _, o: expert_action(expert.sac, p, o), k,
                                                episodes, episode_length))
    return {k: float(v) for k, v in run(expert.params, key).items()}


# --- training and export -----------------------------------------------------------------------
def expert_config(env: str = "arm_reach") -> ml_collections.ConfigDict:
    """PEBBLE's CPU default on ``env`` with the ground-truth reward: plain SAC (random steps, then
    SAC on the true reward; no pre-training, critic reset or labels)."""
    from pbrl_jax.config import default_config

    c = default_config("sac")
    c.env = env
    c.reward_source = "ground_truth"
    return c


@dataclasses.dataclass
class ExpertRun:
    out_dir: str  # the GT-SAC run directory
    final: str  # path of the final expert bundle
    experts: list[dict]  # experts.json: one entry per bundle, oldest first (the final last)
    summary: dict  # the run's summary.json


def train_expert(config: ml_collections.ConfigDict | None = None, env: Any = None, out_dir: str | None = None,
                 checkpoints: int = 0, eval_episodes: int = DEFAULT_EVAL_EPISODES, progress: bool = True,
                 compile_cache: bool = True) -> ExpertRun:
    """Train a ground-truth-reward SAC expert and write its bundles (see the module docstring).

    Args:
      config: a PEBBLE (``learner = "sac"``) config, default ``expert_config()``; its
        ``reward_source`` is set to ``"ground_truth"``.
      env: optional brax ``Env`` instance (default ``envs.make(config.env)``).
      out_dir: run directory (default ``config.out`` or ``runs/<env>-expert-<time>``).
      checkpoints: keep this many intermediate experts, evenly spaced over the run (a checkpoint
        of the train state every ``num_chunks // checkpoints`` chunks, each exported), so that
        experts of graded quality are at hand; 0: only the final expert.
      eval_episodes: fresh episodes each bundle's success is measured over when it is exported.
    """
    import time

    from pbrl_jax import api
    from pbrl_jax.config import ConfigError, num_iterations

    c = ml_collections.ConfigDict((config if config is not None else expert_config()).to_dict())
    if c.learner != "sac":
        raise ConfigError(f"an expert is a SAC policy with a Q-function: use a learner='sac' config, "
                          f"got learner={c.learner!r}")
    if not (isinstance(checkpoints, int) and checkpoints >= 0):
        raise ConfigError(f"checkpoints must be an integer ≥ 0, got {checkpoints!r}")
    c.reward_source = "ground_truth"
    num_chunks = num_iterations(c) // c.eval_every
    if checkpoints:
        every = max(1, num_chunks // checkpoints)
        c.checkpoint_every, c.keep_checkpoints = every, num_chunks // every + 1
    if out_dir is None:
        env_name = c.env if isinstance(c.env, str) else type(env).__name__
        out_dir = c.out or os.path.join("runs", f"{env_name}-expert-{time.strftime('%Y%m%d-%H%M%S')}")
    result = api.train(c, env=env, out_dir=out_dir, progress=progress, compile_cache=compile_cache)
    experts = export_experts(out_dir, env=env, eval_episodes=eval_episodes)
    return ExpertRun(out_dir=out_dir, final=os.path.join(os.path.abspath(out_dir), FINAL_DIR),
                     experts=experts, summary=result.summary)


def export_experts(run_dir: str, seed: int | None = None, env: Any = None,
                   eval_episodes: int = DEFAULT_EVAL_EPISODES) -> list[dict]:
    """Export the expert bundles of a ground-truth SAC run directory: one per checkpoint of the
    train state, all of seed ``seed`` (default: the seed with the highest final success, ties
    broken by return), the latest as ``run_dir/expert``. Each bundle's success is measured over
    ``eval_episodes`` fresh episodes (one evaluation key for all, so bundles compare on the same
    episodes). Writes and returns ``experts.json``'s entries (oldest first)."""
    import pandas as pd

    from pbrl_jax import checkpoint
    from pbrl_jax.config import ConfigError, config_from_dict
    from pbrl_jax.learners import make_train
    from pbrl_jax.logging import to_jsonable, write_json
    from pbrl_jax.restore import restore_runs

    run_dir = os.path.abspath(run_dir)
    steps = checkpoint.all_steps(run_dir)
    if not steps:
        raise ConfigError(f"no checkpoint in {checkpoint.directory(run_dir)!r} to export an expert from")
    meta = checkpoint.read_meta(run_dir, steps[-1])
    config = config_from_dict(meta["config"])
    if config.learner != "sac":
        raise ConfigError(f"{run_dir!r} is a {config.learner!r} run; experts are exported from SAC runs")
    if config.reward_source != "ground_truth":
        raise ConfigError(f"{run_dir!r} trained on the {config.reward_source!r} reward; an expert is "
                          "trained on the ground truth (pbrl expert)")
    rows = pd.DataFrame(meta["rows"]).rename(columns={"run": "seed"})
    last = rows[rows["chunk"] == rows["chunk"].max()]
    if seed is None:
        seed = int(last.sort_values(["eval_success", "eval_gt_return"], ascending=False)["seed"].iloc[0])
    program = make_train(config, env)
    sac = program.agent
    key = jax.random.PRNGKey(config.seed + 1)  # evaluation episodes shared by every bundle
    entries = []
    for step in steps:
        state, _, _ = restore_runs(run_dir, step, program, meta["num_runs"])
        agent = jax.tree.map(lambda x: x[seed], state.agent)
        params = ExpertParams(actor=agent.actor, critic=agent.critic)
        measured = evaluate_expert(Expert(sac=sac, params=params, meta={}), program.env, key, eval_episodes,
                                   config.episode_length)
        row = rows[(rows["chunk"] == step) & (rows["seed"] == seed)].iloc[0]
        final = step == steps[-1]
        name = FINAL_DIR if final else os.path.join(INTERMEDIATE_DIR, f"chunk_{step:04d}")
        path = os.path.join(run_dir, name)
        bundle_meta = {
            **_sac_meta(sac, config), "env": config.env if isinstance(config.env, str) else repr(config.env),
            "seed": seed, "chunk": step, "env_steps": int(row["env_steps"]), "final": final,
            "success": measured["success"], "success_at_end": measured["success_at_end"],
            "gt_return": measured["gt_return"], "eval_episodes": eval_episodes,
            "train_eval_success": float(row["eval_success"]), "run_dir": run_dir,
            "config": to_jsonable(config.to_dict())}
        save_expert(path, sac, params, bundle_meta)
        entries.append({k: bundle_meta[k] for k in ("chunk", "env_steps", "seed", "success", "success_at_end",
                                                     "gt_return", "final")} | {"path": path})
    top = entries[-1]["success"]
    for e in entries:
        e["fraction_of_final"] = e["success"] / top if top > 0 else math.nan
    write_json(os.path.join(run_dir, INDEX), entries)
    return entries


def select_expert(run_dir: str, fraction: float) -> str:
    """The bundle of ``run_dir`` for a graded expert: the earliest whose measured success is at
    least ``fraction`` × the final expert's (``fraction = 1``: the first as good as the final)."""
    from pbrl_jax.config import ConfigError

    with open(os.path.join(run_dir, INDEX)) as f:
        entries = json.load(f)
    top = entries[-1]["success"]
    for e in entries:
        if e["success"] >= fraction * top:
            return e["path"]
    raise ConfigError(f"no expert in {run_dir!r} reaches {fraction} × the final success ({top})")
