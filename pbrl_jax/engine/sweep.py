"""``pbrl_jax.sweep``: teachers × seeds × hyperparameters as ONE compiled program, its run axis
sharded over every device JAX can see — a thin entry point over the host loop.

    results = pbrl_jax.sweep(config, seeds=8, grid={"teacher": ["oracle", "mistake"],
                                                    "reward_model.learning_rate": [3e-4, 1e-3]})
    results.summary()            # B-Pref table: one row per grid point, mean ± std and 95% CI
    results.plot("curves.png")   # learning curves per grid point
    results.save("runs/sweep")   # CSV + JSON; Results.load("runs/sweep")

Where each part lives: the grid, its keys and hparams — ``grid.py``; compiled programs, the
device mesh, the program cache and the memory guard — ``compiled.py``; the chunked host loop
with checkpoints and resume — ``hostloop.py``; the NaN guard — ``nan_guard.py``; metric rows —
``rows.py``; the results table — ``results.py``. ``pbrl_jax.train`` (``api.py``) is the same
loop with an empty grid.

**Methods side by side.** ``grid={"method": ["pebble", "surf", "rune", "qpa", "rime"]}`` (or
``pbrl sweep --grid method=pebble,surf``) applies each method's preset (``pbrl_jax.methods.apply``;
``"surf+rime"`` composes) and runs one sweep per method — a method changes the program's static
structure, so each compiles once — over the rest of the grid × seeds, then joins them into one
``Results`` with a ``method`` column (each method's own results and checkpoints in
``out_dir/method-<name>``).

**Multi-host.** Start the same command on every host and call ``jax.distributed.initialize()``
first (``pbrl sweep --distributed``; on SLURM / TPU pods it finds the coordinator itself, else
pass ``coordinator_address``, ``num_processes``, ``process_id``). The mesh then spans every
host's devices, metrics are gathered to every process and only process 0 writes files.
"""

from __future__ import annotations

import os
import time
from typing import Any

import jax
import ml_collections
import pandas as pd

from pbrl_jax.config import ConfigError
from pbrl_jax.engine import checkpoint, hostloop, run_io, run_lock
from pbrl_jax.engine import compile_cache as _compile_cache
from pbrl_jax.report import outputs as plog
from pbrl_jax.report import rows, writers
from pbrl_jax.report.results import Results

METHOD_AXIS = "method"  # a grid axis over method presets (pbrl_jax.methods.PRESETS): one sweep each


def sweep(config: ml_collections.ConfigDict | None = None, seeds: int | None = None,
          grid: dict[str, list] | list[dict] | None = None, env: Any = None, out_dir: str | None = None,
          progress: bool = True, resume: str | None = None, compile_cache: bool = True) -> Results:
    """Train ``product(grid) × seeds`` (or ``points × seeds``) runs of ``config`` in one compiled
    program.

    Args:
      config: base config; grid values override its fields. With ``resume``: None (use the
        checkpoint's) or the same config (refused if a field other than ``config.HOST_FIELDS``
        differs).
      seeds: seeds per grid point (default ``config.num_seeds``).
      grid: ``{dotted traced field or "teacher": [values]}`` (their product), or a list of grid
        points ``[{field: value, ...}, ...]`` with the same keys (those points only, in that
        order); empty or None: one grid point.
      env: optional brax ``Env`` instance instead of ``envs.make(config.env)``.
      out_dir: if given, ``config.json``, ``grid.json``, ``runs.csv`` and a first ``info.json``
        are written there at the start (``describe_start``: a cut sweep is self-describing),
        ``metrics.csv`` is rewritten there after every chunk, checkpoints go
        to ``out_dir/checkpoints`` (every ``config.checkpoint_every`` chunks and at the end),
        and at the end the results (``Results.save``) and ``curves.png`` are written
        (``config.outputs`` "csv"; "tensorboard" / "wandb" add ``out_dir/tb`` / W&B runs, a run
        each per grid point and seed: ``report.writers``).
      progress: draw one progress bar for the whole sweep.
      compile_cache: load/store compiled programs in the persistent cache (``compile_cache``).
      resume: a sweep directory (or its ``checkpoints``): continue from its newest intact
        checkpoint (``checkpoint.newest_intact``), rebuilding config, grid and seeds from it; the
        default ``out_dir`` is that
        directory. The continued sweep ends with the same metrics and state as one never
        stopped (bitwise on CPU; see ``hostloop``).

    Returns:
      ``Results``: tidy metrics (one row per run per evaluation), per-run table, summary, plots.
      Runs that turned non-finite are listed in ``info["diverged"]`` (``config.on_nan``).
    """
    if grid and METHOD_AXIS in grid:
        return _method_sweep(config, seeds, grid, env, out_dir, progress, resume, compile_cache)
    _compile_cache.enable(compile_cache)
    t_start = time.time()
    # the run directory's lock, as pbrl_jax.train takes it (api.py): early where it exists
    given = out_dir or (checkpoint.run_directory(resume) if resume is not None else None)
    with run_lock.hold(given if given and os.path.isdir(given) else None):
        plan = hostloop.prepare("sweep", config, seeds=seeds, grid=grid, env=env, out_dir=out_dir,
                                resume=resume)
        hostloop.check_fits(plan)  # the memory guard, before anything compiles or is written
        with run_lock.hold(plan.out_dir):
            return _sweep(plan, progress, t_start)


def _sweep(plan: hostloop.Plan, progress: bool, t_start: float) -> Results:
    out_dir, runs = plan.out_dir, plan.runs
    outputs = None
    if out_dir and jax.process_index() == 0:  # a killed sweep still leaves its curves
        outputs = writers.outputs_for(plan.config, "sweep")
        outputs.open(out_dir, plan.config, runs)  # before anything compiles
        if "csv" in outputs.names:
            describe_start(out_dir, plan.config.to_dict(), plan.axes, runs, plan.seeds,
                           resumed_from=plan.resume_from["step"] if plan.resume_from else None)
    batch = hostloop.run_batch(plan, progress=progress, desc=f"sweep {len(runs)} runs", t_start=t_start,
                               on_chunk=outputs.write_rows if outputs is not None else None)
    results = Results(metrics=rows.labelled(batch.rows, runs),
                      runs=pd.concat([runs, pd.DataFrame(batch.random)], axis=1), grid=plan.axes,
                      config=plan.config.to_dict(), info=batch.info, state=batch.state)
    if outputs is not None:
        outputs.close(results)  # csv: Results.save and curves.png
    return results


def describe_start(out_dir: str, config: dict, grid: dict | None, runs: pd.DataFrame | None, seeds,
                   resumed_from: int | None = None, **known) -> None:
    """What a sweep directory says of itself from the start, so that a sweep cut short (a
    timeout, a kill) is self-describing: ``config.json`` and ``grid.json`` as the end writes
    them (``Results.save``), ``runs.csv`` (run, grid values, seed: the end adds each run's
    random-policy baseline) and an ``info.json`` of what is known before training (``complete``:
    false; the end replaces it with the full info). ``grid`` / ``runs`` None: not written (a
    method sweep's joined grid is known at its end). With ``metrics.csv`` (rewritten after every
    chunk) a cut directory reads back with ``Results.load``."""
    devices = jax.devices()
    info = {"complete": False, "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "num_runs": None if runs is None else len(runs), "seeds": seeds,
            "device": devices[0].device_kind, "platform": devices[0].platform,
            "num_devices": len(devices), "num_processes": jax.process_count(),
            "jax_version": jax.__version__, "resumed_from_chunk": resumed_from, **known,
            "note": "written at the start of the sweep; its end replaces this file with the full info"}
    files = [("config.json", plog.write_json, config), ("info.json", plog.write_json, info)]
    if grid is not None:
        files.insert(1, ("grid.json", plog.write_json, grid))
    if runs is not None:
        files.insert(2, ("runs.csv", lambda path, df: plog.write_csv(df, path), runs))
    for name, write, obj in files:
        path = os.path.join(out_dir, name)
        with run_io.writing(name, path, out_dir):
            write(path, obj)


def _save(results: Results, out_dir: str) -> None:
    """The results and their curves into ``out_dir`` (an I/O failure: ``run_io.RunIOError``)."""
    with run_io.writing("the results", out_dir, out_dir):
        results.save(out_dir)
    with run_io.writing("curves.png", os.path.join(out_dir, "curves.png"), out_dir):
        results.plot(os.path.join(out_dir, "curves.png"))


def _method_sweep(config, seeds, grid, env, out_dir, progress, resume, compile_cache) -> Results:
    """One sweep per method preset over the rest of ``grid``, joined (see the module docstring)."""
    from pbrl_jax import methods

    if resume is not None:
        raise ConfigError("a method sweep is resumed one method at a time: "
                          "pbrl sweep --resume OUT/method-<name>")
    names, rest = list(grid[METHOD_AXIS]), {k: v for k, v in grid.items() if k != METHOD_AXIS}
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"grid key 'method' needs distinct method names, got {names}")
    try:
        configs = {n: methods.apply(config, n) for n in names}
    except ValueError as e:
        raise ConfigError(str(e)) from None
    with run_lock.hold(out_dir):
        if out_dir and jax.process_index() == 0 and "csv" in writers.outputs_for(config, "sweep").names:
            with run_io.writing("the run directory", out_dir, out_dir):
                os.makedirs(out_dir, exist_ok=True)
            describe_start(out_dir, config.to_dict(), None, None, seeds, methods=names,
                           method_dirs=[f"method-{n}" for n in names])
        return _method_sweeps(configs, config, seeds, rest, names, env, out_dir, progress, compile_cache)


def _method_sweeps(configs, config, seeds, rest, names, env, out_dir, progress, compile_cache) -> Results:
    parts, infos = [], {}
    for name, c in configs.items():
        sub = sweep(c, seeds=seeds, grid=rest, env=env, progress=progress, compile_cache=compile_cache,
                    out_dir=os.path.join(out_dir, f"method-{name}") if out_dir else None)
        parts.append(({METHOD_AXIS: name}, sub))
        infos[name] = sub.info
    results = join_results(parts, {METHOD_AXIS: names, **sub.grid}, config.to_dict(),
                           joined_info(infos))
    if out_dir and jax.process_index() == 0 and "csv" in writers.outputs_for(config, "sweep").names:
        results.save(out_dir)
        results.plot(os.path.join(out_dir, "curves.png"))
    return results


def join_results(parts: list[tuple[dict[str, Any], Results]], grid: dict[str, list], config: dict,
                 info: dict) -> Results:
    """Several sweeps' ``Results`` as one: each part's labels (``{column: value}``, the same
    columns for every part) become columns after ``run`` in its metrics and runs, run ids are
    renumbered consecutively, columns one part lacks (another learner's metrics) are NaN. The
    method axis (``grid={"method": [...]}``) and ``pbrl compare`` (``compare.py``) join this way.
    ``grid`` is the joined table's (the label columns first); ``info`` its info."""
    metrics, runs, offset = [], [], 0
    for labels, sub in parts:
        m, r = sub.metrics.copy(), sub.runs.copy()
        for df in (m, r):
            df["run"] += offset
            for i, (column, value) in enumerate(labels.items()):
                df.insert(1 + i, column, value)
        offset += len(r)
        metrics.append(m)
        runs.append(r)
    return Results(metrics=pd.concat(metrics, ignore_index=True), runs=pd.concat(runs, ignore_index=True),
                   grid=grid, config=config, info=info)


def joined_info(infos: dict[str, dict], key: str = "methods") -> dict:
    """The joined sweeps' info (each part's under ``key``), with the totals the CLI prints (runs,
    time, throughput)."""
    first = next(iter(infos.values()))
    wall = sum(i["wall_s"] for i in infos.values())
    steps = sum(i["env_steps_per_s"] * i["wall_s"] for i in infos.values())
    # parts trained apart (a comparison's arms, over several device calls) may name other devices
    # and JAX versions: each one is listed, in order of first appearance, not just the first part's
    distinct = lambda k: " + ".join(dict.fromkeys(str(i[k]) for i in infos.values() if k in i))
    return {"device": distinct("device"), "num_devices": first["num_devices"],
            "jax_version": distinct("jax_version") or None,
            "num_runs": sum(i["num_runs"] for i in infos.values()), "wall_s": wall,
            "compile_s": sum(i["compile_s"] for i in infos.values()),
            "env_steps_per_s": steps / wall if wall else 0.0,
            "diverged": [d for i in infos.values() for d in i.get("diverged", [])], key: infos}
