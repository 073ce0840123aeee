"""Batched sweeps: teachers × seeds × hyperparameters as ONE compiled program, its run axis
sharded over every device JAX can see.

    results = pbrl_jax.sweep(config, seeds=8, grid={"teacher": ["oracle", "mistake"],
                                                    "reward_model.learning_rate": [3e-4, 1e-3]})
    results.summary()            # B-Pref table: one row per grid point, mean ± std and 95% CI
    results.plot("curves.png")   # learning curves per grid point
    results.save("runs/sweep")   # CSV + JSON; Results.load("runs/sweep")

**Grid.** Every axis is a traced field of the config's learner (``config.traced_fields(config)``),
so the whole grid shares one compile; a static field (shapes, loop lengths, method choices) is
refused. The special axis ``"teacher"`` takes B-Pref preset names (``teachers.PRESETS``); it is
applied first, so ``teacher.*`` axes override single fields of the preset. Runs are
``product(grid) × seeds`` in that order: run ``r`` is grid point ``r // seeds``, seed ``r % seeds``.

**Keys.** Seed ``s`` of every grid point uses key ``jax.random.split(PRNGKey(config.seed), seeds)[s]``
— the key ``pbrl_jax.train`` gives seed ``s`` with ``num_seeds=seeds`` — split as ``train``
splits it (init / first evaluation / random-policy baseline). So a sweep row is reproduced by a
single ``pbrl_jax.train`` of that grid point's config. (With JAX's default
``jax_threefry_partitionable=True``, ``split(k, n)[s]`` does not depend on ``n``, so any
``num_seeds > s`` reproduces it.) ``pbrl_jax.train`` is this machinery with an empty grid.

**Devices.** The ``R`` runs are padded to a multiple of the device count (padded runs repeat
real runs ``0, 1, …`` and are dropped from the results) and laid over a 1-D
``Mesh(jax.devices(), ("runs",))`` with ``NamedSharding(mesh, P("runs"))``; each program is
``shard_map`` of the vmapped learner, so every device trains its block of runs with no
communication. One jitted call per chunk of ``eval_every`` iterations; between chunks the host
draws one progress bar for the whole sweep.

**Multi-host.** Start the same command on every host and call ``jax.distributed.initialize()``
first (``pbrl sweep --distributed``; on SLURM / TPU pods it finds the coordinator itself, else
pass ``coordinator_address``, ``num_processes``, ``process_id``). ``jax.devices()`` then lists
every host's devices and the mesh spans them all; inputs are built with
``jax.make_array_from_callback`` (each process places only its own shards), metrics are gathered
with ``multihost_utils.process_allgather`` and only process 0 writes files.

**Compiled programs are cached** (in this process, the last ``CACHE_SIZE``) per static config:
the config minus its traced fields, seed and seed count, plus the env, padded run count and
devices. A later sweep or ``train`` of the same static config — other grid values, other
teachers — runs without compiling (``Results.info["compile_s"]`` ≈ 0); ``clear_cache()`` forgets.

**Checkpoints and resume.** With an output directory, the state of every run (all of the
program's state pytree), hparams, keys, metrics rows and random baseline are saved with orbax
to ``out_dir/checkpoints`` every ``config.checkpoint_every`` chunks (0, the default: only at
the end) and after the last chunk, keeping ``config.keep_checkpoints``; ``sweep(resume=DIR)`` /
``train(resume=DIR)`` / ``pbrl_jax.resume(DIR)`` continue from the latest complete one, bit for
bit (``run_batch``). ``Results.info`` reports ``checkpoint_bytes`` and ``checkpoint_save_s``.

**NaN guard.** Each compiled chunk checks, per run, that the agent and reward-model states and
the chunk's metrics are finite (``guarded_chunk``); a run that fails is frozen at its last
finite state, reported, and flagged ``diverged`` in the metrics (``config.on_nan``:
``"stop_run"`` goes on with the other runs, ``"stop_sweep"`` stops after that chunk).

**Memory guard.** Before compiling, the vmapped train state (``jax.eval_shape``, no FLOPs) must
fit one device's ``memory_stats()["bytes_limit"]``; after compiling (ahead of time, so nothing is
allocated yet), XLA's ``memory_analysis()`` of each program — arguments + outputs − donated
aliases + temporaries, per device — must fit too. Otherwise ``ConfigError`` gives the estimate
and the limit. Devices without ``memory_stats`` (CPU) are not checked.
"""

from __future__ import annotations

import collections
import concurrent.futures
import dataclasses
import difflib
import itertools
import json
import math
import os
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pandas as pd
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from pbrl_jax import checkpoint, learners, teachers
from pbrl_jax.config import (
    HOST_FIELDS,
    ConfigError,
    config_from_dict,
    flat_keys,
    hparams_from_config,
    traced_fields,
    validate,
)
from pbrl_jax.results import Results

TEACHER_AXIS = "teacher"  # grid axis of B-Pref preset names
RUN_AXIS = "runs"  # mesh axis the runs are laid over


def sweep(config: ml_collections.ConfigDict | None = None, seeds: int | None = None,
          grid: dict[str, list] | None = None, env: Any = None, out_dir: str | None = None,
          progress: bool = True, resume: str | None = None) -> Results:
    """Train ``product(grid) × seeds`` runs of ``config`` in one compiled program.

    Args:
      config: base config; grid values override its fields. With ``resume``: None (use the
        checkpoint's) or the same config (refused if a field other than ``config.HOST_FIELDS``
        differs).
      seeds: seeds per grid point (default ``config.num_seeds``).
      grid: ``{dotted traced field or "teacher": [values]}``; empty or None: one grid point.
      env: optional brax ``Env`` instance instead of ``envs.make(config.env)``.
      out_dir: if given, ``metrics.csv`` is rewritten there after every chunk, checkpoints go
        to ``out_dir/checkpoints`` (every ``config.checkpoint_every`` chunks and at the end),
        and at the end the results (``Results.save``) and ``curves.png`` are written.
      progress: draw one progress bar for the whole sweep.
      resume: a sweep directory (or its ``checkpoints``): continue from its latest complete
        checkpoint, rebuilding config, grid and seeds from it; the default ``out_dir`` is that
        directory. The continued sweep ends with the same metrics and state as one never
        stopped (bitwise on CPU; see ``run_batch``).

    Returns:
      ``Results``: tidy metrics (one row per run per evaluation), per-run table, summary, plots.
      Runs that turned non-finite are listed in ``info["diverged"]`` (``config.on_nan``).
    """
    t_start = time.time()
    saved = None
    if resume is not None:
        config, grid, seeds, saved = resume_inputs(resume, "sweep", config, grid, seeds)
        out_dir = out_dir or checkpoint.run_directory(resume)
    if config is None:
        raise ConfigError("sweep needs a config (or resume=DIR)")
    seeds = config.num_seeds if seeds is None else seeds
    if not isinstance(seeds, int) or isinstance(seeds, bool) or seeds < 1:
        raise ConfigError(f"seeds must be a positive integer, got {seeds!r}")
    validate(config)
    axes, points = expand_grid(config, grid or {})
    runs = pd.DataFrame([{"run": g * seeds + s, **p, "seed": s}
                         for g, p in enumerate(points) for s in range(seeds)])
    hps = [hparams_from_config(point_config(config, p)) for p in points for _ in range(seeds)]
    keys = np.tile(np.asarray(seed_keys(config, seeds)), (len(points), 1))

    labelled = lambda rows: _labelled(rows, runs)
    writer = None
    if out_dir and jax.process_index() == 0:  # a killed sweep still leaves its curves
        os.makedirs(out_dir, exist_ok=True)
        writer = lambda rows: labelled(rows).to_csv(os.path.join(out_dir, "metrics.csv"), index=False)
    meta = {"kind": "sweep", "config": config_json(config), "grid": axes, "seeds": seeds}
    batch = run_batch(config, env, stack_hparams(hps), keys, progress=progress,
                      desc=f"sweep {len(runs)} runs", on_chunk=writer, t_start=t_start,
                      out_dir=out_dir, meta=meta, resume_from=saved, runs=runs)
    metrics = labelled(batch.rows)
    runs = pd.concat([runs, pd.DataFrame(batch.random)], axis=1)
    results = Results(metrics=metrics, runs=runs, grid=axes, config=config.to_dict(),
                      info=batch.info, state=batch.state)
    if out_dir and jax.process_index() == 0:
        results.save(out_dir)
        results.plot(os.path.join(out_dir, "curves.png"))
    return results


# --- resuming --------------------------------------------------------------------------------
def config_json(config: ml_collections.ConfigDict) -> dict:
    """The config as JSON (tuples as lists, inf/NaN kept as JSON's Infinity/NaN; a custom env
    instance as its repr: pass it again as ``env`` to resume)."""
    def plain(v):
        if isinstance(v, dict):
            return {k: plain(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, (np.integer, np.floating)):
            return v.item()
        return v if v is None or isinstance(v, (bool, int, float, str)) else repr(v)

    return plain(config.to_dict())


def config_differences(given: ml_collections.ConfigDict, saved: ml_collections.ConfigDict) -> list[str]:
    """Fields (other than ``HOST_FIELDS``) where ``given`` differs from ``saved``, static first."""
    a, b = dict(zip(*_flat(given), strict=True)), dict(zip(*_flat(saved), strict=True))
    traced = set(traced_fields(saved)) | {"seed", "num_seeds"}
    diffs = [k for k in sorted(set(a) | set(b)) if k not in HOST_FIELDS
             and json.dumps(a.get(k), default=repr) != json.dumps(b.get(k), default=repr)]
    static = [k for k in diffs if k not in traced]
    return ([f"{k} (static): {a.get(k, '<missing>')!r}, checkpoint has {b.get(k, '<missing>')!r}"
             for k in static]
            + [f"{k}: {a.get(k, '<missing>')!r}, checkpoint has {b.get(k, '<missing>')!r}"
               for k in diffs if k not in static])


def _flat(c: ml_collections.ConfigDict):
    d = config_json(c)
    keys = flat_keys(c)
    vals = []
    for k in keys:
        node = d
        for part in k.split("."):
            node = node[part]
        vals.append(node)
    return keys, vals


def resume_inputs(path: str, kind: str, config, grid, seeds):
    """(config, grid, seeds, saved) for resuming the ``kind`` ("train"/"sweep") checkpointed in
    ``path``; refuses a given config, grid or seed count that differs from the checkpoint's."""
    step = checkpoint.latest_step(path)
    if step is None:
        raise ConfigError(f"--resume {path!r}: no complete checkpoint in {checkpoint.directory(path)!r}")
    meta = checkpoint.read_meta(path, step)
    if meta.get("kind") != kind:
        raise ConfigError(f"--resume {path!r} holds a {meta.get('kind')!r} checkpoint; resume it with "
                          f"pbrl {meta.get('kind')} --resume (or pbrl_jax.resume)")
    saved_config = config_from_dict(meta["config"])
    problems = []
    if config is not None:
        problems += [f"config field {d}" for d in config_differences(config, saved_config)]
        for k in HOST_FIELDS:  # host-only fields may change on resume (e.g. checkpoint_every)
            if k in flat_keys(config):
                saved_config[k] = config[k]
    if grid is not None and expand_grid(saved_config, grid)[0] != meta["grid"]:
        problems.append(f"grid {grid!r}, checkpoint has {meta['grid']!r}")
    if seeds is not None and seeds != meta["seeds"]:
        problems.append(f"seeds {seeds}, checkpoint has {meta['seeds']}")
    if problems:
        raise ConfigError(f"cannot resume {path!r}: what was given differs from the checkpoint "
                          "(omit it to use the checkpoint's):\n  - " + "\n  - ".join(problems))
    return saved_config, meta["grid"], meta["seeds"], {"step": step, "meta": meta, "path": path}


# --- the grid --------------------------------------------------------------------------------
def expand_grid(config: ml_collections.ConfigDict, grid: dict[str, Any]):
    """Check the axes of ``grid`` and expand it.

    Returns ``(axes, points)``: ``axes`` maps each key to its list of (coerced) values, ``points``
    lists one ``{key: value}`` per grid point, ``itertools.product`` order over ``axes``.
    Raises ``ConfigError`` for unknown keys (with the closest names), static fields (listing the
    sweepable ones), bad values, and grid points that fail ``validate``.
    """
    sweepable = list(traced_fields(config))
    choices = [TEACHER_AXIS] + sweepable
    problems, axes = [], {}
    for key, values in grid.items():
        if isinstance(values, (str, int, float)):
            values = [values]
        values = list(values)
        if key not in choices:
            if key in flat_keys(config):
                problems.append(
                    f"grid key {key!r} is a static config field (it fixes shapes or the compiled "
                    f"program), so it cannot be swept in one compile; sweepable fields: "
                    f"{', '.join(choices)}")
            else:
                close = difflib.get_close_matches(key, choices + flat_keys(config), n=3)
                hint = f"; did you mean {' or '.join(repr(c) for c in close)}?" if close else ""
                problems.append(f"unknown grid key {key!r}{hint} (sweepable fields: "
                                f"{', '.join(choices)})")
            continue
        if not values:
            problems.append(f"grid key {key!r} has no values")
            continue
        if key == TEACHER_AXIS:
            bad = [v for v in values if v not in teachers.PRESETS]
            if bad:
                problems.append(f"grid key 'teacher' takes B-Pref preset names "
                                f"{sorted(teachers.PRESETS)}, got {bad}")
                continue
        else:
            bad = [v for v in values if not isinstance(v, (int, float)) or isinstance(v, bool)]
            if bad:
                problems.append(f"grid key {key!r} takes numbers, got {bad}")
                continue
            values = [float(v) for v in values]
        if len(set(values)) != len(values):
            problems.append(f"grid key {key!r} repeats a value: {values}")
            continue
        axes[key] = values
    if problems:
        raise ConfigError("invalid grid:\n  - " + "\n  - ".join(problems))
    points = [dict(zip(axes, combo, strict=True)) for combo in itertools.product(*axes.values())]
    for p in points:
        try:
            validate(point_config(config, p))
        except ConfigError as e:
            reasons = str(e).removeprefix("invalid config:").strip().removeprefix("- ")
            problems.append(f"grid point {p}: {reasons.replace(chr(10) + '  - ', '; ')}")
    if problems:
        raise ConfigError("invalid grid:\n  - " + "\n  - ".join(problems))
    return axes, points


def point_config(config: ml_collections.ConfigDict, point: dict[str, Any]) -> ml_collections.ConfigDict:
    """A copy of ``config`` with one grid point's values: the teacher preset first, then fields."""
    from pbrl_jax.config import teacher_config

    c = ml_collections.ConfigDict(config.to_dict())
    if TEACHER_AXIS in point:
        c.teacher = teacher_config(point[TEACHER_AXIS])
    for key, value in point.items():
        if key != TEACHER_AXIS:
            parent, leaf = key.rsplit(".", 1)
            node = c
            for part in parent.split("."):
                node = node[part]
            node[leaf] = value
    return c


# --- keys and inputs ----------------------------------------------------------------------------
def seed_keys(config: ml_collections.ConfigDict, seeds: int) -> jax.Array:
    """``[seeds, 2]`` run keys: key ``s`` is the one ``pbrl_jax.train`` gives seed ``s``."""
    return jax.random.split(jax.random.PRNGKey(config.seed), seeds)


def stack_hparams(hps: list) -> Any:
    """Stack per-run hparams pytrees along a new leading run axis (host numpy)."""
    return jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *hps)


def _pad(x: np.ndarray, n: int) -> np.ndarray:
    """Pad the leading axis to ``n`` by repeating rows ``0, 1, …`` (they are dropped later)."""
    return x[np.arange(n) % len(x)]


def _global(x: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A global array from a host array every process holds in full (multi-host safe)."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def _fetch(tree):
    """Device → host numpy of a run-sharded pytree, gathered from every process."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


# --- compiled programs -------------------------------------------------------------------------
@dataclasses.dataclass
class Compiled:
    """The four sharded, compiled programs of one static config at one padded run count."""

    program: Any  # the learner's program (``learners.make_train``)
    init: Any  # (key_init [R], hp [R]) -> state [R]
    evaluate: Any  # (state [R], key [R]) -> eval metrics [R]
    chunk: Any  # (state [R] (donated), hp [R], active [R], it0 scalar int32)
    #            -> (state [R], metrics [R], finite flags [R]); see ``guarded_chunk``
    evaluate_random: Any  # (key [R]) -> random-policy eval metrics [R]
    state_bytes: int  # per device, of the train state (eval_shape)
    program_bytes: dict[str, int]  # per device, XLA's memory_analysis of each program


_CACHE: collections.OrderedDict = collections.OrderedDict()
CACHE_SIZE = 4  # compiled static configs kept in this process (least recently used dropped)


def clear_cache() -> None:
    """Forget every compiled program (the next sweep or train compiles afresh)."""
    _CACHE.clear()


def _static_key(config: ml_collections.ConfigDict, env: Any, num_padded: int) -> tuple:
    """What fixes a compile: the config minus its traced fields (they enter as hparams) and
    minus seed / num_seeds (keys and counts enter as inputs) and the host-loop fields, the env,
    the run count and the devices. Traced fields must reach the program only through hparams
    (their contract)."""
    d = config.to_dict()
    for dotted in list(traced_fields(config)) + ["seed", "num_seeds", *HOST_FIELDS]:
        node, parts = d, dotted.split(".")
        for part in parts[:-1]:
            node = node.get(part, {})
        node.pop(parts[-1], None)
    env_key = ("name", config.env) if env is None else ("instance", id(env))
    return (json.dumps(d, sort_keys=True, default=repr), env_key, num_padded,
            tuple(d.id for d in jax.devices()))


def compiled_programs(config: ml_collections.ConfigDict, env: Any, hp: Any, keys: jax.Array,
                      num_padded: int) -> Compiled:
    """The compiled programs for ``config`` at ``num_padded`` runs, from the cache or compiled
    ahead of time (nothing allocated) after the memory guard's first check."""
    key = _static_key(config, env, num_padded)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key][0]
    program = learners.make_train(config, env)
    devices = jax.devices()
    mesh = Mesh(np.array(devices), (RUN_AXIS,))
    runs_sharding = NamedSharding(mesh, P(RUN_AXIS))

    def sharded(f, num_batched: int, donate=()):
        """jit(shard_map(vmap(f))): the first ``num_batched`` args carry the run axis, the rest
        (``chunk``'s ``it0``) are unbatched and replicated; outputs carry the run axis."""
        def local(*args):  # one device's block of runs
            return jax.vmap(lambda *b: f(*b, *args[num_batched:]))(*args[:num_batched])

        def wrapped(*args):
            specs = (P(RUN_AXIS),) * num_batched + (P(),) * (len(args) - num_batched)
            # check_vma=False: the learner has no collectives, and the varying-axis check trips
            # over scan carries that start from constants (e.g. env reset states).
            return jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=P(RUN_AXIS),
                                 check_vma=False)(*args)

        return jax.jit(wrapped, out_shardings=runs_sharding, donate_argnums=donate)

    init = sharded(program.init, 2)
    evaluate = sharded(program.evaluate, 2)
    chunk = sharded(lambda ts, hp, active, it0: guarded_chunk(program, ts, hp, active, it0), 3,
                    donate=(0,))
    evaluate_random = sharded(program.evaluate_random, 1)

    # Memory guard, part 1 (before any compile): the train state alone must fit.
    state_shape = jax.eval_shape(init, keys, hp)
    state_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state_shape)) // len(devices)
    check_memory({"train state (before compiling)": state_bytes}, num_padded)

    it0 = jax.ShapeDtypeStruct((), jnp.int32, sharding=NamedSharding(mesh, P()))
    active = jax.ShapeDtypeStruct((num_padded,), jnp.bool_, sharding=runs_sharding)
    lowered = {"chunk": chunk.lower(state_shape, hp, active, it0), "init": init.lower(keys, hp),
               "evaluate": evaluate.lower(state_shape, keys),
               "evaluate_random": evaluate_random.lower(keys)}
    # XLA compiles release the GIL: compile the four programs side by side (biggest first).
    with concurrent.futures.ThreadPoolExecutor(len(lowered)) as pool:
        futures = {k: pool.submit(low.compile) for k, low in lowered.items()}
        compiled = {k: f.result() for k, f in futures.items()}
    estimates = {k: v for k, v in ((k, _compiled_bytes(c)) for k, c in compiled.items()) if v is not None}
    out = Compiled(program=program, state_bytes=int(state_bytes), program_bytes=estimates, **compiled)
    _CACHE[key] = (out, env)  # the env reference keeps id(env) from being reused
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return out


# --- NaN / Inf guard -------------------------------------------------------------------------
FINITE_FLAGS = ("agent", "reward", "metrics")  # what guarded_chunk checks, per run


def _all_finite(tree) -> jax.Array:
    leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack([jnp.isfinite(x).all() for x in leaves])) if leaves else jnp.bool_(True)


def guarded_chunk(program, ts, hp, active: jax.Array, it0: jax.Array):
    """``program.chunk`` of one run plus finite checks, all inside the compiled chunk.

    Checks (cheap reductions, one bool each): every float leaf of the agent state (parameters,
    optimiser state, normalisers) and of the reward model; every chunk metric — the plain ones
    must be finite, the NaN-aware ``sparse_metrics`` (NaN in chunks without a session / update)
    must not be ±inf. A run that fails, or is no longer ``active`` (it failed earlier), keeps its
    state from before the chunk: ``jnp.where(ok, new, old)`` over the whole state, so a diverged
    run stays frozen at its last finite state (and so does every later checkpoint of it).
    Returns (state, metrics, ``{flag: bool}`` for ``FINITE_FLAGS``).
    """
    new, m = program.chunk(ts, hp, it0)
    sparse = set(program.sparse_metrics)
    metric_ok = [jnp.isfinite(v) if k not in sparse else ~jnp.isinf(v) for k, v in m.items()
                 if jnp.issubdtype(jnp.asarray(v).dtype, jnp.inexact)]
    flags = {"agent": _all_finite(new.agent), "reward": _all_finite(getattr(new, "reward", None)),
             "metrics": jnp.all(jnp.stack(metric_ok))}
    ok = active & flags["agent"] & flags["reward"] & flags["metrics"]
    state = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new, ts)
    return state, m, flags


# --- the host loop --------------------------------------------------------------------------
@dataclasses.dataclass
class Batch:
    rows: pd.DataFrame  # one row per (real) run per evaluation: run, chunk, iteration, wall_s, metrics
    random: dict[str, np.ndarray]  # random-policy baseline per run: random_gt_return, random_success
    state: Any  # final train state, leading axis = run (padded runs dropped on one process)
    info: dict[str, Any]  # device, timings, throughput, memory estimate, checkpoints, divergence


def run_batch(config: ml_collections.ConfigDict, env: Any, hps: Any, keys: np.ndarray,
              progress: bool = True, desc: str = "train", on_chunk=None,
              t_start: float | None = None, out_dir: str | None = None,
              meta: dict[str, Any] | None = None, resume_from: dict[str, Any] | None = None,
              runs: pd.DataFrame | None = None) -> Batch:
    """Train ``R`` runs of ``config`` (hparams ``hps`` and raw keys ``keys``, leading axis ``R``,
    host arrays) in chunks, sharded over all devices. ``on_chunk(rows)`` gets the metrics rows
    so far after each chunk (the host may write them). Host code; not jittable.

    Checkpoints (with ``out_dir``): every ``config.checkpoint_every`` chunks and after the last,
    to ``out_dir/checkpoints`` (``checkpoint.Checkpointer``; ``meta`` is stored with them).
    ``resume_from`` (from ``resume_inputs``) continues from a checkpoint instead of starting:
    the state, hparams, keys, metrics rows, random-policy baseline and divergence record are
    restored, nothing is recomputed, and the next chunk runs with the same ``it0``. As a chunk
    is a deterministic function of (state, hparams, it0), the continued batch is the
    uninterrupted one bit for bit on CPU. On GPU it is too as long as XLA picks the same
    kernels (same device kind, JAX / XLA version and flags, no autotuning differences); XLA's
    GPU reductions can be non-deterministic with ``--xla_gpu_deterministic_ops=false``
    (atomics in scatter-add), in which case an uninterrupted run is not reproducible either.

    NaN guard (``guarded_chunk``): a run whose parameters or metrics turn non-finite is frozen
    at its last finite state; its rows from that chunk on are flagged ``diverged`` (later chunks'
    metrics NaN), it is reported on stderr with its run id, seed, grid values, chunk and the
    non-finite quantities, and listed in ``info["diverged"]``. ``config.on_nan="stop_sweep"``
    ends the whole batch after that chunk (saving a checkpoint).
    """
    t_start = time.time() if t_start is None else t_start
    validate(config)
    num_runs, devices = len(keys), jax.devices()
    num_padded = math.ceil(num_runs / len(devices)) * len(devices)
    mesh = Mesh(np.array(devices), (RUN_AXIS,))
    runs_sharding = NamedSharding(mesh, P(RUN_AXIS))
    put = lambda tree: jax.tree.map(lambda x: _global(_pad(np.asarray(x), num_padded), runs_sharding), tree)

    if resume_from is not None:
        saved_meta = resume_from["meta"]
        if saved_meta["num_runs"] != num_runs:
            raise ConfigError(f"checkpoint has {saved_meta['num_runs']} runs, this batch {num_runs}")
        t_start = time.time() - saved_meta["wall_s"]  # wall_s goes on from where it stopped
    # Same per-run key use as ever: init, first evaluation, random-policy baseline.
    sub = np.asarray(jax.vmap(lambda k: jax.random.split(k, 3))(jnp.asarray(keys)))
    key_init, key_eval0, key_random = (_global(_pad(sub[:, i], num_padded), runs_sharding)
                                       for i in range(3))
    hp = put(hps)

    t_compile = time.time()
    cp = compiled_programs(config, env, hp, key_init, num_padded)
    compile_s = time.time() - t_compile
    # Memory guard, part 2 (compiled, nothing allocated yet): every program must fit.
    check_memory({"train state": cp.state_bytes,
                  **{f"{k} program": v for k, v in cp.program_bytes.items()}}, num_padded)
    program = cp.program
    on_nan = config.get("on_nan", "stop_run")

    if resume_from is None:
        random_eval = _fetch(cp.evaluate_random(key_random))
        random = {f"random_{k}": np.asarray(v)[:num_runs] for k, v in random_eval.items()}
        state = cp.init(key_init, hp)
        first = _fetch(cp.evaluate(state, key_eval0))
        rows = [_rows({"env_steps": np.zeros(num_padded), "labels_used": np.zeros(num_padded),
                       **{f"eval_{k}": v for k, v in first.items()}}, num_runs, 0, 0, time.time() - t_start)]
        rows[0]["diverged"] = False
        start, diverged = 0, []
    else:
        # The saved state, hparams and keys (not rebuilt ones); shapes from the program.
        target = jax.eval_shape(jax.vmap(program.init), jnp.asarray(sub[:, 0]),
                                jax.tree.map(jnp.asarray, hps))
        restored = checkpoint.restore(resume_from["path"], {"state": target, "hp": hps, "keys": keys},
                                      resume_from["step"])
        hps, keys = restored["hp"], restored["keys"]
        state, hp = put(restored["state"]), put(hps)
        rows = [pd.DataFrame(saved_meta["rows"])]
        random = {k: np.asarray(v, np.float32) for k, v in saved_meta["random"].items()}
        start, diverged = resume_from["step"], list(saved_meta["diverged"])
    active = np.ones(num_padded, bool)
    for d in diverged:
        active[np.arange(num_padded) % num_runs == d["run"]] = False

    ckpt = None
    if out_dir and jax.process_index() == 0:
        ckpt = checkpoint.Checkpointer(out_dir, config.get("checkpoint_every", 0),
                                       config.get("keep_checkpoints", 2), program.num_chunks)

    def save(chunk: int) -> None:
        host_state = _fetch(state)  # a host copy now: the next chunk donates the device buffers
        ckpt.save(chunk, {"state": jax.tree.map(lambda x: x[:num_runs], host_state), "hp": hps,
                          "keys": keys},
                  {**(meta or {}), "num_runs": num_runs, "num_chunks": program.num_chunks,
                   "rows": _json_rows(pd.concat(rows, ignore_index=True)),
                   "random": {k: np.asarray(v, np.float64).tolist() for k, v in random.items()},
                   "diverged": diverged, "wall_s": time.time() - t_start,
                   "jax_version": jax.__version__, "device": devices[0].device_kind})

    bar = _progress(program.num_chunks, progress, desc)
    if bar is not None and start:
        bar.update(start)
    t_train, stopped, chunks_run = time.time(), False, 0
    for i in range(start, program.num_chunks):
        chunks_run += 1
        it0 = i * config.eval_every
        state, m, flags = cp.chunk(state, hp, _global(active, runs_sharding), np.int32(it0))
        m, flags = _fetch((m, flags))  # the one host sync of the chunk
        chunk_rows = _rows(m, num_runs, i + 1, it0 + config.eval_every, time.time() - t_start)
        ok = np.all([np.asarray(flags[f]) for f in FINITE_FLAGS], axis=0)[:num_runs]
        for r in np.flatnonzero(~ok & active[:num_runs]):
            bad = [f"{f} state" for f in ("agent", "reward") if not flags[f][r]]
            bad += [k for k, v in m.items() if np.issubdtype(np.asarray(v).dtype, np.inexact)
                    and (np.isinf(v[r]) or (np.isnan(v[r]) and k not in program.sparse_metrics))]
            diverged.append(_divergence(r, runs, i + 1, it0, it0 + config.eval_every, bad))
            print(f"pbrl: {diverged[-1]['message']}", file=sys.stderr, flush=True)
            active[np.arange(num_padded) % num_runs == r] = False
        frozen_before = {d["run"] for d in diverged if d["chunk"] <= i}
        if frozen_before:  # runs frozen in an earlier chunk: no metrics, only the flag
            idx = sorted(frozen_before)
            metric_cols = [c for c in chunk_rows.columns if c not in ("run", "chunk", "iteration", "wall_s")]
            chunk_rows.loc[idx, metric_cols] = np.nan
        chunk_rows["diverged"] = ~active[:num_runs]
        rows.append(chunk_rows)
        stopped = on_nan == "stop_sweep" and bool(diverged) and i + 1 < program.num_chunks
        if ckpt is not None and (ckpt.due(i + 1) or stopped):
            save(i + 1)
        if on_chunk is not None:
            on_chunk(pd.concat(rows, ignore_index=True))
        if bar is not None:
            real = {k: v[:num_runs] for k, v in m.items()}
            bar.set_postfix(labels=f"{np.mean(real['labels_used']):.0f}",
                            steps=int(real["env_steps"][0]),
                            gt_return=f"{np.nanmean(real['eval_gt_return']):.1f}",
                            success=f"{np.nanmean(real['eval_success']):.2f}")
            bar.update(1)
        if stopped:
            print(f"pbrl: on_nan='stop_sweep': stopped after chunk {i + 1} of {program.num_chunks}",
                  file=sys.stderr, flush=True)
            break
    if bar is not None:
        bar.close()
    train_s = time.time() - t_train
    ckpt_info = ckpt.close() if ckpt is not None else {}
    if num_padded > num_runs and jax.process_count() == 1:
        state = jax.tree.map(lambda x: x[:num_runs], state)

    rows = pd.concat(rows, ignore_index=True)
    rows["diverged"] = rows["diverged"].astype(bool)
    env_steps = int(rows["env_steps"].max())
    wall_s = time.time() - t_start
    info = {
        "device": devices[0].device_kind, "platform": devices[0].platform,
        "num_devices": len(devices), "num_processes": jax.process_count(),
        "jax_version": jax.__version__, "num_runs": num_runs, "num_padded_runs": num_padded,
        "num_envs_per_run": config.num_envs, "env_steps_per_run": env_steps,
        "compile_s": round(compile_s, 2),  # ~0 when the compiled programs came from the cache
        "train_s": round(train_s, 2), "wall_s": round(wall_s, 2),
        "runs_per_s": num_runs / wall_s,
        "env_steps_per_s": num_runs * program.env_steps_per_iter * config.eval_every * chunks_run
        / max(train_s, 1e-9),  # aggregate over the chunks this process ran, compile excluded
        "state_bytes_per_device": cp.state_bytes, "program_bytes_per_device": cp.program_bytes,
        "bytes_limit_per_device": device_memory_limit(),
        "resumed_from_chunk": start if resume_from is not None else None,
        "stopped_early": stopped,
        "diverged": [{k: v for k, v in d.items() if k != "message"} for d in diverged],
        **ckpt_info,
    }
    return Batch(rows=rows, random=random, state=state, info=info)


def _divergence(run: int, runs: pd.DataFrame | None, chunk: int, it0: int, it1: int,
                bad: list[str]) -> dict[str, Any]:
    """The record (and message) of run ``run`` turning non-finite in ``chunk``."""
    labels = {}
    if runs is not None:
        record = runs.set_index("run").loc[[run]].reset_index(drop=True).to_dict("records")[0]
        labels = {k: (v.item() if hasattr(v, "item") else v) for k, v in record.items()}
    where = ", ".join(f"{k}={v}" for k, v in labels.items())
    message = (f"run {run} ({where or 'no grid'}) turned non-finite in chunk {chunk} (iterations "
               f"{it0}–{it1 - 1}): {', '.join(bad) or 'unknown'}; it is stopped and frozen at its "
               f"state after chunk {chunk - 1}, its later rows are flagged diverged")
    return {"run": int(run), **labels, "chunk": chunk, "nonfinite": bad, "message": message}


def _json_rows(rows: pd.DataFrame) -> dict[str, list]:
    """Metrics rows as JSON columns (floats round-trip exactly; NaN as JSON NaN)."""
    return {c: [v.item() if hasattr(v, "item") else v for v in rows[c].to_numpy()] for c in rows.columns}


def _rows(metrics: dict[str, np.ndarray], num_runs: int, chunk: int, iteration: int,
          wall_s: float) -> pd.DataFrame:
    """One row per real run from a chunk's metrics (each ``[padded runs]``)."""
    df = pd.DataFrame({k: np.asarray(v)[:num_runs].astype(np.float64) for k, v in metrics.items()})
    head = pd.DataFrame({"run": np.arange(num_runs), "chunk": chunk, "iteration": iteration,
                         "wall_s": round(wall_s, 3)})
    return pd.concat([head, df], axis=1)


def _progress(total: int, enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="chunk", dynamic_ncols=True)


def _labelled(rows: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """Metrics rows with each run's grid values and seed after its ``run`` column."""
    labels = runs.set_index("run").loc[rows["run"]].reset_index(drop=True)
    return pd.concat([rows[["run"]], labels, rows.drop(columns=["run"])], axis=1)


# --- memory guard -----------------------------------------------------------------------------
def device_memory_limit() -> int | None:
    """Smallest ``bytes_limit`` over this process's devices; None where unknown (CPU)."""
    limits = []
    for d in jax.local_devices():
        try:
            stats = d.memory_stats()
        except Exception:  # some backends raise instead of returning None
            stats = None
        if stats and stats.get("bytes_limit"):
            limits.append(int(stats["bytes_limit"]))
    return min(limits) if limits else None


def _compiled_bytes(compiled) -> int | None:
    """Per-device bytes a compiled program needs: arguments + outputs − aliases + temporaries."""
    try:
        m = compiled.memory_analysis()
    except Exception:
        return None
    if m is None:
        return None
    return int(m.argument_size_in_bytes + m.output_size_in_bytes - m.alias_size_in_bytes
               + m.temp_size_in_bytes + m.generated_code_size_in_bytes)


def check_memory(estimates: dict[str, int], num_runs: int) -> None:
    """Raise ``ConfigError`` if the largest per-device estimate exceeds the device limit."""
    limit, num_devices = device_memory_limit(), len(jax.devices())
    if limit is None or not estimates:
        return
    name, need = max(estimates.items(), key=lambda kv: kv[1])
    if need > limit:
        per_device = math.ceil(num_runs / num_devices)
        raise ConfigError(
            f"the sweep does not fit in device memory: its {name} needs ~{_gib(need)} per device "
            f"({per_device} runs per device, {num_runs} runs over {num_devices} devices) but the "
            f"device limit (memory_stats()['bytes_limit']) is {_gib(limit)}; use fewer runs per "
            "device (fewer seeds or grid points, or more devices) or a smaller run (num_envs, "
            "feedback.pool_capacity, rollout_length)")


def _gib(n: int) -> str:
    if n >= 2**27:
        return f"{n / 2**30:.2f} GiB"
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n} bytes"
