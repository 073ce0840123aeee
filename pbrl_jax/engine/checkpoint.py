"""Checkpoints of a train or sweep with orbax: everything needed to continue it exactly.

A checkpoint is one orbax step directory ``<out_dir>/checkpoints/<chunk>/`` with two items:

- ``arrays`` (``StandardSave``): the train state of every real run (leading axis = run; buffers,
  optimiser states, PRNG keys, label counts, env states — all of the program's state pytree),
  the runs' traced hparams and their raw seed keys, each pytree flattened to
  ``{"00000": leaf, …}`` (orbax refuses zero-size arrays, so those are left out and rebuilt
  from the target's shapes);
- ``meta`` (``JsonSave``): the chunk index, the resolved config and grid as JSON, seeds, the
  metrics rows so far (exact: JSON floats round-trip float64), the random-policy baseline, the
  runs found non-finite so far, the host-side wall time.

Saving is orbax's own: written to a temporary directory (``<chunk>.orbax-checkpoint-tmp*``) and
renamed when complete, so a process killed mid-save leaves the previous checkpoint as the latest;
the newest ``keep`` are kept (orbax deletes the oldest only once a newer one is complete). Saves
are asynchronous (the host copy of the state is taken at once; the write overlaps the next
chunk); ``close`` waits for the last one. A write that fails (a full disk, no permission, a
read-only file system) raises ``run_io.RunIOError`` naming the checkpoint and what was kept, and
its temporary directory is removed.

**Verified resume.** A checkpoint counts once orbax finalised it (renamed from its temporary
directory) and both its items read back: ``newest_intact`` walks the checkpoints newest first,
reads each one's ``meta`` and every array (a truncated or deleted array file, garbage in
``meta/metadata``: orbax's read fails) and returns the first that reads whole, with its arrays
(the resume uses them: nothing is read twice), saying in one line each which it skipped and why.
A resume into the same directory moves the skipped ones to ``checkpoints.skipped/`` (``set_aside``)
and removes what orbax left unfinished (``clean_tmp``).

Padded runs (a run count that is not a multiple of the device count) are not saved: they repeat
real runs ``0, 1, …`` bit for bit, so re-padding on resume rebuilds them, on any device count.
Host code; nothing here is traced.
"""

from __future__ import annotations

import os
import shutil
import sys
import time
from typing import Any

import jax
import numpy as np

from pbrl_jax.engine import run_io

SUBDIR = "checkpoints"
VERSION = 1
ITEMS = ("arrays", "meta")
TMP_MARK = ".orbax-checkpoint-tmp"  # in the name of a checkpoint orbax has not finalised


def directory(out_dir: str) -> str:
    """The checkpoint directory of a run or sweep directory (absolute; orbax needs it)."""
    out_dir = os.path.abspath(out_dir)
    return out_dir if os.path.basename(out_dir) == SUBDIR else os.path.join(out_dir, SUBDIR)


def run_directory(path: str) -> str:
    """The run / sweep directory of ``path`` (that directory or its ``checkpoints``)."""
    path = os.path.abspath(path)
    return os.path.dirname(path) if os.path.basename(path) == SUBDIR else path


def _manager(out_dir: str, keep: int | None = None, read_only: bool = False):
    import orbax.checkpoint as ocp

    # Readers open the directory without creating it and without async writes (orbax's
    # read_only mode only adds log noise).
    # Multi-host: the state is gathered to every process and only process 0 writes (untested
    # beyond one process), so orbax must not wait for the others at its barriers.
    multi = ({"multiprocessing_options": ocp.options.MultiprocessingOptions(
        primary_host=jax.process_index(), active_processes={jax.process_index()})}
        if jax.process_count() > 1 else {})
    options = ocp.CheckpointManagerOptions(max_to_keep=keep, create=not read_only,
                                           enable_async_checkpointing=not read_only, **multi)
    return ocp.CheckpointManager(directory(out_dir), options=options, item_names=ITEMS)


def flatten(tree: Any) -> dict[str, np.ndarray]:
    """A pytree's non-empty leaves as ``{"00000": array, …}`` (host numpy copies)."""
    leaves = jax.tree.leaves(tree)
    return {f"{i:05d}": np.array(x) for i, x in enumerate(leaves) if np.size(x) > 0}


def unflatten(target: Any, flat: dict[str, np.ndarray]) -> Any:
    """The pytree ``target`` (leaves: arrays or ``ShapeDtypeStruct``) with the leaves of
    ``flat``; zero-size leaves are rebuilt empty."""
    leaves, treedef = jax.tree.flatten(target)
    out = []
    for i, t in enumerate(leaves):
        name = f"{i:05d}"
        if name in flat:
            x = np.asarray(flat[name])
            if x.shape != tuple(t.shape) or x.dtype != t.dtype:
                raise ValueError(f"checkpoint leaf {i} is {x.dtype}{list(x.shape)}, the program "
                                 f"expects {t.dtype}{list(t.shape)}")
            out.append(x)
        else:
            out.append(np.zeros(t.shape, t.dtype))
    return jax.tree.unflatten(treedef, out)


def _target(tree: Any) -> dict[str, jax.ShapeDtypeStruct]:
    leaves = jax.tree.leaves(tree)
    return {f"{i:05d}": jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype if not hasattr(x, "dtype")
                                             else x.dtype)
            for i, x in enumerate(leaves) if int(np.prod(np.shape(x))) > 0}


def due(chunk: int, every: int, num_chunks: int) -> bool:
    """Whether a checkpoint is due after ``chunk`` (of ``num_chunks``; every ``every``, 0: only
    after the last)."""
    return chunk == num_chunks or (every > 0 and chunk % every == 0)


class Checkpointer:
    """Saves a batch of runs every ``every`` chunks (0: only the last) and after the last chunk,
    keeping the newest ``keep``. Collects the save time and the checkpoint size. A failed write
    raises ``run_io.RunIOError`` (from ``save``, ``wait`` or ``close``: the write is
    asynchronous) after removing the unfinished checkpoint."""

    def __init__(self, out_dir: str, every: int, keep: int, num_chunks: int):
        self.out_dir, self.every, self.num_chunks = out_dir, every, num_chunks
        run_io.quiet_orbax_io_errors()
        run_io.quiet_closed_loop_callbacks()
        with self._writing("the checkpoint directory"):
            self.manager = _manager(out_dir, keep=keep)
        self.save_s, self.saved, self.last_step = 0.0, 0, None
        self._pending = None  # the step whose asynchronous write may still be running

    def due(self, chunk: int) -> bool:
        return due(chunk, self.every, self.num_chunks)

    def _writing(self, what: str):
        return run_io.writing(what, directory(self.out_dir), self.out_dir,
                              on_failure=lambda: clean_tmp(self.out_dir))

    def save(self, chunk: int, arrays: dict[str, Any], meta: dict[str, Any]) -> None:
        """Save ``arrays`` (``{name: pytree}``, host or device arrays) and ``meta`` (JSON-able)
        as step ``chunk``. Blocks only for the host copy (and the previous save, as orbax does);
        the write is asynchronous."""
        import orbax.checkpoint as ocp

        t0 = time.time()
        flat = {name: flatten(tree) for name, tree in arrays.items()}
        self.wait()  # a failure of the previous write is reported as that checkpoint's
        with self._writing(f"checkpoint {chunk}"):
            self.manager.save(chunk, args=ocp.args.Composite(
                arrays=ocp.args.StandardSave(flat),
                meta=ocp.args.JsonSave({**meta, "version": VERSION, "chunk": chunk})), force=True)
        self._pending = chunk
        self.save_s += time.time() - t0
        self.saved += 1
        self.last_step = chunk

    def wait(self) -> None:
        """Wait for the last save's write (``RunIOError`` if it failed)."""
        step, self._pending = self._pending, None
        if step is None:
            return
        with self._writing(f"checkpoint {step}"):
            self.manager.wait_until_finished()

    def close(self) -> dict[str, Any]:
        """Wait for the last save; returns ``checkpoint_*`` info (dir, saves, seconds, bytes)."""
        t0 = time.time()
        self.wait()
        with self._writing("the checkpoint directory"):
            self.manager.close()
        self.save_s += time.time() - t0
        step_dir = os.path.join(directory(self.out_dir), str(self.last_step)) if self.saved else None
        return {"checkpoint_dir": directory(self.out_dir), "checkpoints_saved": self.saved,
                "checkpoint_save_s": round(self.save_s, 3),
                "checkpoint_bytes": dir_bytes(step_dir) if step_dir else 0}

    def abort(self) -> None:
        """After a failure elsewhere: let the last write finish if it can (a complete checkpoint
        is kept), close, and remove what orbax left unfinished; raises nothing."""
        self._pending = None
        try:
            self.manager.close()
        except Exception:
            pass
        clean_tmp(self.out_dir)


SKIPPED_DIR = "checkpoints.skipped"  # beside checkpoints/: what a resume found broken


def set_aside(out_dir: str, steps: list[int]) -> list[str]:
    """Move the checkpoints ``steps`` (ones that did not read back) out of the way of the
    resumed run, which saves those steps again, into ``<run dir>/checkpoints.skipped/`` (kept, not
    deleted: what broke them may be worth a look). Only the run directory's writer may. Returns
    the new paths."""
    moved = []
    for step in steps:
        src = os.path.join(directory(out_dir), str(step))
        if not os.path.isdir(src):
            continue
        dst = os.path.join(run_directory(out_dir), SKIPPED_DIR, str(step))
        n = 1
        while os.path.exists(dst):
            n += 1
            dst = os.path.join(run_directory(out_dir), SKIPPED_DIR, f"{step}-{n}")
        os.makedirs(os.path.dirname(dst), exist_ok=True)
        os.rename(src, dst)
        moved.append(dst)
    return moved


def leftover_tmp(out_dir: str) -> list[str]:
    """The checkpoints orbax began and never finalised (their temporary directories)."""
    d = directory(out_dir)
    if not os.path.isdir(d):
        return []
    return sorted(os.path.join(d, n) for n in os.listdir(d) if TMP_MARK in n)


def clean_tmp(out_dir: str) -> list[str]:
    """Remove ``leftover_tmp``; returns their names. Only the run directory's writer may (one
    still writing has its temporary directory there: ``run_lock``)."""
    removed = []
    for path in leftover_tmp(out_dir):
        shutil.rmtree(path, ignore_errors=True)
        removed.append(os.path.basename(path))
    return removed


def dir_bytes(path: str) -> int:
    total = 0
    for root, _, files in os.walk(path):
        total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
    return total


def describe_kept(out_dir: str) -> str:
    """What ``out_dir`` holds to continue from, for an I/O failure's message (``run_io``)."""
    step = latest_step(out_dir)
    if step is None:
        return f"no checkpoint yet in {directory(out_dir)} (nothing to resume)"
    return f"checkpoint {step} in {directory(out_dir)} (--resume {run_directory(out_dir)} continues from it)"


run_io.describe_kept = describe_kept


def latest_step(out_dir: str) -> int | None:
    """The newest complete checkpoint's chunk index (None: no checkpoint)."""
    if not os.path.isdir(directory(out_dir)):
        return None
    manager = _manager(out_dir, read_only=True)
    try:
        return manager.latest_step()
    finally:
        manager.close()


def all_steps(out_dir: str) -> list[int]:
    """Every complete checkpoint's chunk index, oldest first (empty: no checkpoint)."""
    if not os.path.isdir(directory(out_dir)):
        return []
    manager = _manager(out_dir, read_only=True)
    try:
        return sorted(manager.all_steps())
    finally:
        manager.close()


def read_meta(out_dir: str, step: int | None = None) -> dict[str, Any]:
    """The ``meta`` item of checkpoint ``step`` (default: of the newest complete checkpoint whose
    ``meta`` reads: what kind of run, its config — a broken newest one is ``newest_intact``'s to
    report)."""
    from pbrl_jax.config import ConfigError

    if step is None:
        steps = all_steps(out_dir)
        if not steps:
            raise ConfigError(f"no complete checkpoint in {directory(out_dir)!r} (nothing to resume)")
        for s in reversed(steps[1:]):
            try:
                return read_meta(out_dir, s)
            except ConfigError:
                raise
            except Exception:
                continue
        step = steps[0]  # the oldest: its error, if it has one, is the one to see
    meta = _read_item(out_dir, step, "meta")
    if meta.get("version") != VERSION:
        raise ConfigError(f"checkpoint {step} in {directory(out_dir)!r} has format version "
                          f"{meta.get('version')}, this pbrl_jax reads {VERSION}")
    return meta


def _read_item(out_dir: str, step: int, item: str):
    """Item ``item`` ("meta": a dict, "arrays": ``{name: {"00000": array, …}}`` of host numpy
    arrays, as saved) of checkpoint ``step``."""
    import orbax.checkpoint as ocp

    restore_args = {"meta": ocp.args.JsonRestore, "arrays": ocp.args.StandardRestore}[item]()
    manager = _manager(out_dir, read_only=True)
    try:
        return manager.restore(step, args=ocp.args.Composite(**{item: restore_args}))[item]
    finally:
        manager.close()


def newest_intact(out_dir: str, say=None, doing: str = "resume") -> dict[str, Any] | None:
    """``{"step", "meta", "arrays", "skipped"}`` of the newest checkpoint in ``out_dir`` that
    reads whole (its ``meta`` and every array: see the module docstring); None if there is no
    complete checkpoint. ``say(line)`` gets one line per checkpoint skipped (default: stderr),
    ``doing`` (``resume``, ``render``) heads it; ``skipped`` lists ``(step, reason)``.
    ``ConfigError`` (a checkpoint of another format version) is raised, not skipped; so is the
    last checkpoint's error when none reads."""
    from pbrl_jax.config import ConfigError

    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    run_io.quiet_closed_loop_callbacks()
    steps, skipped = all_steps(out_dir), []
    for step in reversed(steps):
        try:
            meta = read_meta(out_dir, step)
            arrays = _read_item(out_dir, step, "arrays")
        except ConfigError:
            raise
        except Exception as e:
            why = unreadable(e)
            skipped.append((step, why))
            say(f"pbrl: {doing}: skipping checkpoint {step} ({os.path.join(directory(out_dir), str(step))}): "
                f"{why}")
            continue
        return {"step": step, "meta": meta, "arrays": arrays, "skipped": skipped}
    if skipped:
        raise ConfigError(f"no intact checkpoint in {directory(out_dir)!r}: every one failed to read "
                          f"({'; '.join(f'{s}: {w}' for s, w in skipped)})")
    return None


def unreadable(e: BaseException) -> str:
    """Why a checkpoint did not read, in one short line."""
    text = " ".join(str(e).split()) or type(e).__name__
    text = text.split(" [tensorstore_spec=")[0]
    if len(text) > 240:
        text = text[:120] + " … " + text[-100:]
    return f"{type(e).__name__}: {text}"


def from_flat(targets: dict[str, Any], flat: dict[str, dict], where: str = "") -> dict[str, Any]:
    """``restore``'s result from arrays already read (``newest_intact``'s ``arrays``): each of
    ``targets`` (``{name: pytree of arrays or ShapeDtypeStruct}``) with the saved leaves, the
    same checks (other arrays than the program's: ``ConfigError``)."""
    from pbrl_jax.config import ConfigError

    for name, t in targets.items():
        want, have = set(_target(t)), set(flat.get(name, {}))
        if want != have:
            raise ConfigError(
                f"checkpoint {where} holds other arrays than this program's ({name}: {len(have)} "
                f"saved arrays, the program has {len(want)}): it was written by another version of "
                "pbrl_jax (one from before a config field or a part of the train state was added) or "
                "for another config. Resume it with the version that wrote it, or start the run again.")
    return {name: unflatten(t, flat[name]) for name, t in targets.items()}


def restore(out_dir: str, targets: dict[str, Any], step: int) -> dict[str, Any]:
    """The ``arrays`` of checkpoint ``step`` as host numpy pytrees shaped like ``targets``
    (``{name: pytree of arrays or ShapeDtypeStruct}``)."""
    import orbax.checkpoint as ocp

    manager = _manager(out_dir, read_only=True)
    try:
        flat_targets = {name: _target(t) for name, t in targets.items()}
        flat = manager.restore(step, args=ocp.args.Composite(
            arrays=ocp.args.StandardRestore(flat_targets)))["arrays"]
    except ValueError as e:
        if "Structure mismatch" not in str(e):
            raise
        from pbrl_jax.config import ConfigError

        raise ConfigError(
            f"checkpoint {step} in {out_dir!r} holds other arrays than this program's "
            f"({str(e).split(' Expected')[0]}): it was written by another version of pbrl_jax (one "
            "from before a config field or a part of the train state was added) or for another "
            "config. Resume it with the version that wrote it, or start the run again.") from None
    finally:
        manager.close()
    return {name: unflatten(t, flat[name]) for name, t in targets.items()}
