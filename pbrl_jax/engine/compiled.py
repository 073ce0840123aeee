"""Compiled programs of one static config: the learner's ``init`` / ``evaluate_either`` (the
policy's or the random baseline's evaluation) / guarded ``chunk``, vmapped over the run axis,
sharded over every device, compiled ahead of time behind a memory guard and cached. Host code
(it builds and compiles programs).

**Devices.** The ``R`` runs are padded to a multiple of the device count (padded runs repeat
real runs ``0, 1, …`` and are dropped from the results) and laid over a 1-D
``Mesh(jax.devices(), ("runs",))`` with ``NamedSharding(mesh, P("runs"))``; each program is
``shard_map`` of the vmapped learner, so every device trains its block of runs with no
communication. Multi-host (``jax.distributed.initialize()`` first): ``jax.devices()`` lists
every host's devices and the mesh spans them all; inputs are built with
``jax.make_array_from_callback`` (each process places only its own shards, ``to_global``),
outputs gathered with ``multihost_utils.process_allgather`` (``fetch``), and the processes meet
at a barrier after compiling (``sync_processes``), before their first collective.

**Cache.** Compiled programs are kept (in this process, the last ``CACHE_SIZE``) per static
config: the config minus its traced fields, seed, seed count and host fields, plus the env,
padded run count and devices. A later sweep or ``train`` of the same static config — other grid
values, other teachers — runs without compiling; ``clear_cache()`` forgets. Across processes,
``compile_cache`` keeps them on disk (serialized executables, keyed by the static config, the
inputs, the devices and the source): a later process loads them without tracing anything.

**Memory guard.** Before compiling, the vmapped train state (``jax.eval_shape``, no FLOPs) must
fit one device's ``memory_stats()["bytes_limit"]``; after compiling (ahead of time, so nothing is
allocated yet), XLA's ``memory_analysis()`` of each program — arguments + outputs − donated
aliases + temporaries, per device — must fit too. Otherwise ``ConfigError`` gives the estimate
and the limit. CPU devices (no ``memory_stats``) share the host's memory. Entry points run the
first check (``check_fits``) before they compile or write anything.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import dataclasses
import itertools
import json
import math
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from pbrl_jax import learners
from pbrl_jax.config import HOST_FIELDS, ConfigError, flat_keys, is_host_key, static_fields
from pbrl_jax.engine import compile_cache
from pbrl_jax.engine.nan_guard import guarded_chunk

RUN_AXIS = "runs"  # mesh axis the runs are laid over


# --- the run axis over devices -----------------------------------------------------------------
def runs_sharding() -> NamedSharding:
    """The run axis over every device JAX sees (all hosts')."""
    return NamedSharding(Mesh(np.array(jax.devices()), (RUN_AXIS,)), P(RUN_AXIS))


def padded_count(num_runs: int) -> int:
    """``num_runs`` rounded up to a multiple of the device count."""
    num_devices = len(jax.devices())
    return math.ceil(num_runs / num_devices) * num_devices


def pad(x: np.ndarray, n: int) -> np.ndarray:
    """Pad the leading axis to ``n`` by repeating rows ``0, 1, …`` (they are dropped later)."""
    return x[np.arange(n) % len(x)]


def to_global(x: np.ndarray, sharding: NamedSharding) -> jax.Array:
    """A global array from a host array every process holds in full (multi-host safe)."""
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def put_runs(tree: Any, num_padded: int, sharding: NamedSharding) -> Any:
    """A host pytree with a leading run axis, padded to ``num_padded`` runs and sharded."""
    return jax.tree.map(lambda x: to_global(pad(np.asarray(x), num_padded), sharding), tree)


BARRIER_TIMEOUT_S = 3600  # how long a process waits for the others to finish compiling
_barriers = itertools.count()  # every process calls sync_processes in the same order


def sync_processes(what: str) -> None:
    """Wait until every process has got here (multi-host; a no-op in one process).

    A barrier of the coordination service, not a device collective: processes may arrive far
    apart (compiles of uneven length), and gloo, JAX's CPU collectives, gives up setting up its
    first collective after 30 s. (``jax._src.distributed`` is private; orbax's barriers use the
    same client.)"""
    if jax.process_count() == 1:
        return
    from jax._src import distributed

    distributed.global_state.client.wait_at_barrier(f"pbrl_jax/{what}/{next(_barriers)}",
                                                    BARRIER_TIMEOUT_S * 1000)


def fetch(tree):
    """Device → host numpy of a run-sharded pytree, gathered from every process (a collective
    when there are several: every process must call it)."""
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


# --- compiled programs -------------------------------------------------------------------------
@dataclasses.dataclass
class Compiled:
    """The three sharded, compiled programs of one static config at one padded run count."""

    program: Any  # the learner's program (``learners.build``)
    init: Any  # (key_init [R], hp [R]) -> state [R]
    evaluate: Any  # (state [R], key [R], use_random scalar bool) -> eval metrics [R] of the policy
    #               (False) or of the uniform-random baseline (True): ``Program.evaluate_either``
    chunk: Any  # (state [R] (donated), hp [R], active [R], it0 scalar int32)
    #            -> (state [R], metrics [R] but eval_*, finite flags [R], evaluation key [R]);
    #            see ``guarded_chunk`` (the host loop then runs ``evaluate`` with that key)
    state_bytes: int  # per device, of the train state (eval_shape)
    program_bytes: dict[str, int]  # per device, XLA's memory_analysis of each program


_CACHE: collections.OrderedDict = collections.OrderedDict()
CACHE_SIZE = 4  # compiled static configs kept in this process (least recently used dropped)


def clear_cache() -> None:
    """Forget every compiled program (the next sweep or train compiles afresh)."""
    _CACHE.clear()


def _static_key(config: ml_collections.ConfigDict, env: Any, num_padded: int) -> tuple:
    """What fixes a compile: the config minus its traced fields (they enter as hparams; with what
    they fix all the same: ``config.static_fields``), minus seed / num_seeds (keys and counts
    enter as inputs) and the host-loop fields; the env, the run count and the devices. Traced
    fields must reach the program only through hparams (their contract)."""
    static = static_fields(config, dropped={"seed", "num_seeds", *HOST_FIELDS,
                                            *(k for k in flat_keys(config) if is_host_key(k))})
    env_key = ("name", config.env) if env is None else ("instance", id(env))
    return (json.dumps(static, sort_keys=True, default=repr), env_key, num_padded,
            tuple(d.id for d in jax.devices()))


def compiled_programs(config: ml_collections.ConfigDict, env: Any, hp: Any, keys: jax.Array,
                      num_padded: int, what: str = "sweep") -> Compiled:
    """The compiled programs for ``config`` at ``num_padded`` runs, from the cache or compiled
    ahead of time (nothing allocated) after the memory guard's first check (done already where
    ``check_fits`` prepared them)."""
    key = _static_key(config, env, num_padded)
    if key in _CACHE:
        _CACHE.move_to_end(key)
        return _CACHE[key][0]
    pre = _PREPARED.pop(key, None) or _prepare(config, env, hp, keys, num_padded, key, what)
    program, disk_key, state_bytes = pre.program, pre.disk_key, pre.state_bytes
    if pre.loaded is not None:
        compiled, _ = pre.loaded
    else:
        lowered = pre.lowered
        # XLA compiles release the GIL, tracing and lowering (Python) do not: each program's
        # compile starts as soon as it is lowered, so the next one's lowering overlaps it and
        # the compiles run side by side. Programs that will be stored whole are compiled afresh
        # (compile_cache.fresh_compiles says why).
        fresh = compile_cache.fresh_compiles() if disk_key is not None else contextlib.nullcontext()
        with fresh, concurrent.futures.ThreadPoolExecutor(len(lowered)) as pool:
            futures = {k: pool.submit(low().compile) for k, low in lowered.items()}
            compiled = {k: f.result() for k, f in futures.items()}
        compile_cache.store_programs(disk_key, compiled, {"state_bytes": int(state_bytes)})
    estimates = {k: v for k, v in ((k, _compiled_bytes(c)) for k, c in compiled.items()) if v is not None}
    out = Compiled(program=program, state_bytes=int(state_bytes), program_bytes=estimates, **compiled)
    _CACHE[key] = (out, env)  # the env reference keeps id(env) from being reused
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return out


@dataclasses.dataclass
class _Prepared:
    """A static config's program up to its compile: built, its compiled programs loaded from
    disk (``loaded``) or lowering thunks (``lowered``), its train state's bytes per device."""

    program: Any
    disk_key: Any
    loaded: tuple | None
    lowered: dict | None
    state_bytes: int
    env: Any  # keeps id(env) from being reused while the entry waits


_PREPARED: collections.OrderedDict = collections.OrderedDict()  # static key -> _Prepared (check_fits')


def _prepare(config, env, hp, keys, num_padded: int, key: tuple, what: str) -> _Prepared:
    program = learners.build(config, env)  # validated by the entry point
    # Whole compiled programs from disk (compile_cache: no trace, lowering or compile), else built.
    disk_key = compile_cache.program_key(key[0], env, (hp, keys), num_padded)
    loaded = compile_cache.load_programs(disk_key)
    if loaded is not None:
        state_bytes = loaded[1]["state_bytes"]
        check_memory({"train state": state_bytes}, num_padded, what)
        return _Prepared(program, disk_key, loaded, None, state_bytes, env)
    lowered = lowered_programs(program, hp, keys, num_padded, what)  # memory guard, part 1
    _, state_bytes = lowered.pop("state")
    return _Prepared(program, disk_key, None, lowered, state_bytes, env)


def check_fits(config: ml_collections.ConfigDict, env: Any, hp: Any, keys: jax.Array, num_padded: int,
               what: str = "sweep") -> float:
    """The memory guard before anything compiles (or an entry point writes): the train state of
    ``num_padded`` runs (``jax.eval_shape``, nothing computed) must fit one device, and, for
    programs compiled already, every program. ``ConfigError`` otherwise. What it builds on the
    way (the program, its lowering or the programs loaded from disk) is kept for
    ``compiled_programs``, so nothing is done twice. Returns the seconds that took (part of
    the compile time)."""
    if device_memory_limit() is None:
        return 0.0
    key = _static_key(config, env, num_padded)
    if key in _CACHE:
        cp = _CACHE[key][0]
        check_memory({"train state": cp.state_bytes,
                      **{f"{k} program": v for k, v in cp.program_bytes.items()}}, num_padded, what)
        return 0.0
    t0 = time.time()
    if key not in _PREPARED:
        _PREPARED[key] = _prepare(config, env, hp, keys, num_padded, key, what)
        while len(_PREPARED) > CACHE_SIZE:
            _PREPARED.popitem(last=False)
    return time.time() - t0


def lowered_programs(program, hp: Any, keys: jax.Array, num_padded: int,
                     what: str = "sweep") -> dict[str, Any]:
    """The sharded programs of ``program`` at ``num_padded`` runs, each as a thunk that traces and
    lowers it: ``{"evaluate", "chunk", "init"}``, plus ``"state"``: (the vmapped
    train state's shapes, its bytes per device), checked against the device memory before
    anything is lowered (memory guard, part 1). ``benchmarks/compile_s.py`` times each."""
    devices = jax.devices()
    sharding = runs_sharding()
    mesh = sharding.mesh

    def sharded(f, num_batched: int, name: str, donate=()):
        """jit(shard_map(vmap(f))): the first ``num_batched`` args carry the run axis, the rest
        (``chunk``'s ``it0``) are unbatched and replicated; outputs carry the run axis. Named
        ``pbrl_<name>`` (JAX's compile logs and events, XLA's module name ``jit_pbrl_<name>``)."""
        def local(*args):  # one device's block of runs
            return jax.vmap(lambda *b: f(*b, *args[num_batched:]))(*args[:num_batched])

        def wrapped(*args):
            specs = (P(RUN_AXIS),) * num_batched + (P(),) * (len(args) - num_batched)
            # check_vma=False: the learner has no collectives, and the varying-axis check trips
            # over scan carries that start from constants (e.g. env reset states).
            return jax.shard_map(local, mesh=mesh, in_specs=specs, out_specs=P(RUN_AXIS),
                                 check_vma=False)(*args)

        wrapped.__name__ = wrapped.__qualname__ = f"pbrl_{name}"
        return jax.jit(wrapped, out_shardings=sharding, donate_argnums=donate)

    init = sharded(program.init, 2, "init")
    # The policy's and the random baseline's evaluations are one program (``use_random``
    # unbatched): the env's step and reset compile once for both.
    evaluate = sharded(program.evaluate_either, 2, "evaluate")
    chunk = sharded(lambda ts, hp, active, it0: guarded_chunk(program, ts, hp, active, it0), 3,
                    "chunk", donate=(0,))

    # Memory guard, part 1 (before any compile): the train state alone must fit.
    state_shape = jax.eval_shape(init, keys, hp)
    state_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(state_shape)) // len(devices)
    check_memory({"train state (before compiling)": state_bytes}, num_padded, what)

    it0 = jax.ShapeDtypeStruct((), jnp.int32, sharding=NamedSharding(mesh, P()))
    use_random = jax.ShapeDtypeStruct((), jnp.bool_, sharding=NamedSharding(mesh, P()))
    active = jax.ShapeDtypeStruct((num_padded,), jnp.bool_, sharding=sharding)
    # In the order ``compiled_programs`` lowers them, each compile starting as soon as its program
    # is lowered: evaluate first (the longest trace for its compile: MJX's reset and step), then
    # the chunk's trace overlaps evaluate's compile. Measured on 2 CPU cores, default config:
    # 42.5 s for the three against 44.0 s with the chunk first.
    return {"state": (state_shape, state_bytes),
            "evaluate": lambda: evaluate.lower(state_shape, keys, use_random),
            "chunk": lambda: chunk.lower(state_shape, hp, active, it0),
            "init": lambda: init.lower(keys, hp)}


# --- memory guard -----------------------------------------------------------------------------
def device_memory_limit() -> int | None:
    """Smallest ``bytes_limit`` over this process's devices; on CPU (no ``memory_stats``) the
    host's memory (physical, or the cgroup's limit where lower) shared by its CPU devices; None
    where unknown."""
    limits = []
    devices = jax.local_devices()
    for d in devices:
        try:
            stats = d.memory_stats()
        except Exception:  # some backends raise instead of returning None
            stats = None
        if stats and stats.get("bytes_limit"):
            limits.append(int(stats["bytes_limit"]))
        elif d.platform == "cpu":
            host = host_memory_bytes()
            if host:
                limits.append(host // sum(x.platform == "cpu" for x in devices))
    return min(limits) if limits else None


def host_memory_bytes() -> int | None:
    """This machine's memory for this process: physical memory, or the cgroup's limit (v2
    ``memory.max``, v1 ``memory.limit_in_bytes``) where lower; None where unknown."""
    try:
        total = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as f:
                raw = f.read().strip()
        except OSError:
            continue
        if raw.isdigit():
            total = min(total, int(raw))
    return total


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


def check_memory(estimates: dict[str, int], num_runs: int, what: str = "sweep") -> None:
    """Raise ``ConfigError`` if the largest per-device estimate exceeds the device limit
    (``what``: "sweep" or "train", for the message)."""
    limit, num_devices = device_memory_limit(), len(jax.devices())
    if limit is None or not estimates:
        return
    name, need = max(estimates.items(), key=lambda kv: kv[1])
    if need > limit:
        per_device = math.ceil(num_runs / num_devices)
        source = ("memory_stats()['bytes_limit']" if jax.devices()[0].platform != "cpu"
                  else "the host's memory, shared by its CPU devices")
        raise ConfigError(
            f"the {what} does not fit in device memory: its {name} needs ~{_gib(need)} per device "
            f"({per_device} runs per device, {num_runs} runs over {num_devices} devices) but the "
            f"device limit ({source}) is {_gib(limit)}; use fewer runs per "
            "device (fewer seeds or grid points, or more devices) or a smaller run (num_envs, "
            "feedback.pool_capacity, rollout_length)")


def _gib(n: int) -> str:
    if n >= 2**27:
        return f"{n / 2**30:.2f} GiB"
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n} bytes"
