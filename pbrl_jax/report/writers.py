"""Where a run's metrics go: one small writer interface behind the host loops, chosen by the
host-only config field ``outputs`` (``"csv"``, ``"csv,tensorboard"``, ``"csv,wandb"``, …; the
names in ``config.OUTPUTS``). Host code; nothing here is traced, and ``outputs`` fixes no compile.

A host loop (``api.train``, ``engine.sweep``, ``human.loop``) drives every selected writer alike:

    out = writers.outputs_for(config, "train")   # "train", "sweep" or "human": the files' layout
    out.open(run_dir, config, runs)              # runs: one row per run (run, grid values, seed)
    out.write_rows(rows)                         # after each evaluation chunk: the rows so far
    out.close(summary)                           # at the end: summary.json's dict (a sweep: Results)

``rows`` are the host loop's metric rows as ``report.rows`` builds them (``run``, ``chunk``,
``iteration``, ``wall_s``, ``env_steps``, metrics, ``diverged``): every call gets all rows so far
(a resumed loop's first call includes the restored ones) and each writer writes what it has not.

- ``csv`` (``Files``): the run directory's own files, as ever — a train's ``config.json``,
  ``metrics.csv`` (rewritten after every chunk), ``summary.json`` and ``curve.png``; a sweep's
  ``metrics.csv`` and, at the end, ``Results.save`` and ``curves.png`` (its start files:
  ``engine.sweep.describe_start``); a human run's
  ``config.json``, ``metrics.csv`` and ``summary.json``.
- ``tensorboard`` (``TensorBoard``, tensorboardX): event files under ``RUN_DIR/tb/<run name>/``,
  one TensorBoard run per pbrl run (``run_names``: ``seed=0`` for a train, the grid point and seed
  for a sweep), one scalar per metric column, step = env steps.
- ``wandb`` (``WandB``, optional: ``pip install wandb``): one W&B run per pbrl run (same names,
  grouped by the run directory), the config and the run's grid values logged as its config, one
  value per metric column, step = env steps; ``WANDB_MODE=offline`` works without a network.
"""

from __future__ import annotations

import json
import math
import os
import time
from typing import Any, Protocol

import ml_collections
import numpy as np
import pandas as pd

from pbrl_jax.config import ConfigError, output_names
from pbrl_jax.engine import run_io
from pbrl_jax.report import outputs as plog
from pbrl_jax.report import rows as prows

KINDS = ("train", "sweep", "human")  # host loops, each with its own run-directory files
NOT_LOGGED = (*prows.HEAD, "seed", "env_steps")  # row columns that are no metric (env_steps: the step)
TB_DIR = "tb"
WANDB_IDS = "wandb_runs.json"  # under the run directory: each pbrl run's W&B id and last chunk logged


class Writer(Protocol):
    """Where a host loop's metrics go (see the module docstring)."""

    def open(self, run_dir: str, config: ml_collections.ConfigDict, runs: pd.DataFrame) -> None: ...

    def write_rows(self, rows: pd.DataFrame) -> None: ...

    def close(self, summary: Any) -> None: ...


def run_names(runs: pd.DataFrame) -> dict[int, str]:
    """``{run id: name}`` of a TensorBoard / W&B run: the run's grid values as ``key=value`` (full
    dotted keys) then ``seed=N``, comma-separated (``teacher=oracle,seed=1``; a train's:
    ``seed=0``); path separators and blanks become ``_``, and a name two runs share gets
    ``,run=N``."""
    labels = [c for c in runs.columns if c not in ("run", "seed")]
    names = {}
    for r in runs.to_dict("records"):
        parts = [f"{c}={r[c]}" for c in labels] + [f"seed={r['seed']}"]
        names[int(r["run"])] = "".join(ch if ch not in "/\\ \t\n" else "_" for ch in ",".join(parts))
    counts = pd.Series(list(names.values())).value_counts()
    return {run: (f"{n},run={run}" if counts[n] > 1 else n) for run, n in names.items()}


def metric_values(row: dict, columns) -> dict[str, float]:
    """The metrics of one row that a logger gets: every numeric column but ``NOT_LOGGED`` (a flag
    such as ``diverged`` as 0 / 1), NaN (a metric not measured that chunk) left out."""
    out = {}
    for c in columns:
        v = row[c]
        if c in NOT_LOGGED or not isinstance(v, (int, float, bool, np.number, np.bool_)):
            continue
        v = float(v)
        if not math.isnan(v):
            out[c] = v
    return out


def _new_rows(rows: pd.DataFrame, done: dict[int, int]):
    """``(run, [row dicts])`` of each run's rows after the last chunk written (``done[run]``)."""
    for run, group in rows.groupby("run", sort=True):
        new = group[group["chunk"] > done.get(int(run), -1)]
        if len(new):
            yield int(run), new.to_dict("records")


class Files:
    """``csv``: the run directory's files (config JSON, metrics CSV, summary JSON, curves PNG),
    byte for byte those the host loops always wrote."""

    def __init__(self, kind: str):
        self.kind = kind

    def open(self, run_dir, config, runs) -> None:
        self.dir, self.config, self.runs = run_dir, config, runs
        with run_io.writing("the run directory", run_dir, run_dir):
            os.makedirs(run_dir, exist_ok=True)
        if self.kind != "sweep":  # a sweep's config.json comes with Results.save
            self._write("config.json", plog.write_json, config.to_dict())

    def _write(self, name: str, write, *args) -> None:
        """``write(path, *args)`` for the file ``name`` of the run directory; an I/O failure is one
        ``run_io.RunIOError`` (what, where, the checkpoint kept)."""
        path = os.path.join(self.dir, name)
        with run_io.writing(name, path, self.dir):
            write(path, *args)

    def table(self, rows: pd.DataFrame) -> pd.DataFrame:
        """The rows as ``metrics.csv`` holds them: a train's by seed, a sweep's with each run's
        grid values and seed, a human run's as its loop built them."""
        if self.kind == "train":
            return prows.seed_table(rows)
        if self.kind == "sweep":
            return prows.labelled(rows, self.runs)
        return rows.drop(columns="run")

    def write_rows(self, rows) -> None:
        self.last = self.table(rows)
        self._write("metrics.csv", lambda path: plog.write_csv(self.last, path))  # replaced whole

    def close(self, summary) -> None:
        if self.kind == "sweep":  # summary: the sweep's Results
            with run_io.writing("the results", self.dir, self.dir):
                summary.save(self.dir)
            self._write("curves.png", lambda path: summary.plot(path))
            return
        self._write("summary.json", plog.write_json, summary)
        if self.kind == "train":
            self._curve(summary)

    def _curve(self, summary: dict) -> None:
        c, df = self.config, self.last
        title = (f"{summary['env']} {c.learner} ({c.reward_source} reward, "
                 f"{summary['labels_used']:.0f} labels), {summary['num_seeds']} seeds")
        baselines = {prows.EVAL_PREFIX + k.removeprefix(prows.RANDOM_PREFIX): v for k, v in summary.items()
                     if k.startswith(prows.RANDOM_PREFIX)}
        self._write("curve.png", lambda path: plog.plot_curves(
            df, path, title=title, columns=prows.curve_columns(df, c.reward_source == "learned"),
            baselines=baselines))


class TensorBoard:
    """``tensorboard``: one tensorboardX event file per pbrl run under ``RUN_DIR/tb/<name>/``.

    Each run's writer starts with a purge at the first step this process writes, so a resumed
    loop (whose first rows include the restored ones) replaces what the interrupted process
    wrote from there on, as TensorBoard reads it. Values are stored as float32 (TensorBoard's)."""

    def open(self, run_dir, config, runs) -> None:
        from tensorboardX import SummaryWriter  # a dependency; imported only when selected

        self._summary_writer = SummaryWriter
        self.dir = os.path.join(run_dir, TB_DIR)
        self.names = run_names(runs)
        self.writers: dict[int, Any] = {}
        self.done: dict[int, int] = {}

    def _writer(self, run: int, first_step: int):
        if run not in self.writers:
            # tensorboardX names a file by the second: a suffix keeps a second file of the same
            # second (a resume) from overwriting the first, in the order written
            self.writers[run] = self._summary_writer(os.path.join(self.dir, self.names[run]),
                                                     purge_step=first_step, flush_secs=3600,
                                                     filename_suffix=f".{time.time_ns()}")
        return self.writers[run]

    def write_rows(self, rows) -> None:
        for run, new in _new_rows(rows, self.done):
            w = self._writer(run, int(new[0]["env_steps"]))
            for row in new:
                for tag, v in metric_values(row, rows.columns).items():
                    w.add_scalar(tag, v, global_step=int(row["env_steps"]))
            self.done[run] = int(new[-1]["chunk"])
            w.flush()

    def close(self, summary) -> None:
        for w in self.writers.values():
            w.close()
        self.writers = {}


def _import_wandb():
    try:
        import wandb
    except ImportError:
        raise ConfigError("outputs 'wandb' needs the wandb package, which is not installed: "
                          "pip install wandb (or pip install 'pbrl_jax[wandb]'), or leave "
                          "'wandb' out of outputs") from None
    return wandb


class WandB:
    """``wandb``: one W&B run per pbrl run, grouped by the run directory's name, its files under
    ``RUN_DIR/wandb/``. Project and entity come from ``WANDB_PROJECT`` (default ``pbrl_jax``) and
    ``WANDB_ENTITY``, the mode from ``WANDB_MODE`` (``offline``: no network; ``wandb sync`` later).
    Each run's id and last chunk logged are kept in ``RUN_DIR/wandb_runs.json``: a resumed loop
    continues the same W&B runs (``resume="allow"``) from the next chunk."""

    def open(self, run_dir, config, runs) -> None:
        wandb = _import_wandb()  # before anything compiles: the host loops open their writers first
        self.path = os.path.join(run_dir, WANDB_IDS)
        saved = {}
        if os.path.isfile(self.path):
            with open(self.path) as f:
                saved = json.load(f)
        names, labels = run_names(runs), runs.set_index("run")
        base = plog.to_jsonable(config.to_dict())
        self.runs, self.done, self.ids = {}, {}, {}
        for run, name in names.items():
            prior = saved.get(name, {})
            run_config = {**base, "pbrl_run": plog.to_jsonable({"run": run, **labels.loc[run].to_dict()})}
            self.runs[run] = wandb.init(
                project=os.environ.get("WANDB_PROJECT", "pbrl_jax"), dir=run_dir, name=name,
                group=os.path.basename(os.path.abspath(run_dir)), config=run_config,
                id=prior.get("id"), resume="allow" if prior else None, reinit="create_new",
                settings=wandb.Settings(console="off"))  # one process, many runs: no console copy
            self.ids[name], self.done[run] = self.runs[run].id, prior.get("chunk", -1)
        self.names = names
        self._save()

    def _save(self) -> None:
        record = {n: {"id": self.ids[n], "chunk": self.done[r]} for r, n in self.names.items()}
        plog.write_json(self.path, record)

    def write_rows(self, rows) -> None:
        for run, new in _new_rows(rows, self.done):
            for row in new:
                self.runs[run].log(metric_values(row, rows.columns), step=int(row["env_steps"]))
            self.done[run] = int(new[-1]["chunk"])
        self._save()

    def close(self, summary) -> None:
        for r in self.runs.values():
            r.finish()
        self.runs = {}


WRITERS = {"csv": Files, "tensorboard": lambda kind: TensorBoard(), "wandb": lambda kind: WandB()}


class Outputs:
    """The writers that ``config.outputs`` selects, driven as one ``Writer`` (in the order named)."""

    def __init__(self, names: tuple[str, ...], kind: str):
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        self.names = names
        self.writers = [WRITERS[n](kind) for n in names]

    def open(self, run_dir, config, runs) -> None:
        os.makedirs(run_dir, exist_ok=True)
        for w in self.writers:
            w.open(run_dir, config, runs)

    def write_rows(self, rows) -> None:
        for w in self.writers:
            w.write_rows(rows)

    def close(self, summary) -> None:
        for w in self.writers:
            w.close(summary)


def outputs_for(config: ml_collections.ConfigDict, kind: str) -> Outputs:
    """The writers ``config.outputs`` names (``config.output_names``; an older config without the
    field: ``csv``) for host loop ``kind``. Raises ``ConfigError`` on an unknown name."""
    return Outputs(output_names(config.get("outputs", "csv")), kind)
