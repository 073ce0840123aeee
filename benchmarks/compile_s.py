"""Compile seconds of each program a default ``pbrl train`` compiles, cold and warm (issue 12).

    python benchmarks/compile_s.py                     # default PrefPPO config, 2 seeds
    python benchmarks/compile_s.py --config configs/arm_reach_pebble.py

Builds the sweep's programs exactly as ``pbrl train`` does (``compiled.compiled_programs``'s
jit(shard_map(vmap(...))) of each), with JAX's persistent compilation cache off, and for each
program (``chunk``, ``init``, ``evaluate``) times tracing + lowering and the XLA compile one at a
time (no other compile running; wall and process CPU seconds: on a shared machine the CPU seconds
are the steadier figure), tracing apart from lowering (JAX's ``jaxpr_trace_duration`` and
``jaxpr_to_mlir_module_duration`` events), and counts its program before XLA (StableHLO ops and
text size) and after (optimised HLO instructions, while loops, text size).
With ``--whole-run``, a cold ``pbrl_jax.train`` of the config (what ``pbrl train`` runs; all
caches off) is stopped at its second chunk, and every program it compiled on the way — the three
above and the host loop's small helpers — is listed with its tracing, lowering and compile
seconds (JAX's events, by function name).
Then the whole set is built the way ``pbrl train`` builds it (lowered in turn, compiled side by
side in threads), which is the cold ``compile_s`` a run reports; with ``--warm`` it is built
again with the persistent caches on in a fresh directory: once cold (compiled and written),
then, after ``compiled.clear_cache()``, warm — as a second ``pbrl train`` process builds it
(loaded whole, ``compile_cache.load_programs``, where the code has that cache). Writes a JSON
list of records (device, jax version, command in each).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import sys
import tempfile
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

import pbrl_jax  # noqa: E402
from pbrl_jax import api  # noqa: E402
from pbrl_jax.cli import apply_overrides, load_config  # noqa: E402
from pbrl_jax.config import hparams_from_config  # noqa: E402
from pbrl_jax.engine import compile_cache, compiled, grid
from pbrl_jax.report.outputs import write_json  # noqa: E402


def sharded_inputs(config, seeds: int):
    """(hparams, seed keys) of ``seeds`` runs of ``config``, laid over the run axis as ``pbrl
    train`` lays them (``compiled.runs_sharding``)."""
    runs = compiled.runs_sharding()
    put = lambda tree: jax.tree.map(lambda x: compiled.to_global(np.asarray(x), runs), tree)
    return (put(grid.stack_hparams([hparams_from_config(config)] * seeds)),
            put(np.asarray(grid.seed_keys(config, seeds))))


def hlo_stats(compiled) -> dict:
    text = compiled.as_text() or ""
    lines = [ln for ln in text.splitlines() if " = " in ln]
    return {"hlo_instructions": len(lines), "hlo_while_loops": sum(" while(" in ln for ln in lines),
            "hlo_text_kib": len(text) / 1024}


_MLIR_OP = re.compile(r'\s*(?:%[^=]+= )?"?[a-z_]+\.[a-z_]')  # an MLIR op line: [%x = ]dialect.op


def stablehlo_stats(lowered) -> dict:
    """The program as lowered (before XLA's passes): its StableHLO ops and text size."""
    text = lowered.as_text() or ""
    ops = [ln for ln in text.splitlines() if _MLIR_OP.match(ln)]
    return {"stablehlo_ops": len(ops), "stablehlo_text_kib": len(text) / 1024}


TRACE, LOWER, COMPILE = ("/jax/core/compile/jaxpr_trace_duration",
                         "/jax/core/compile/jaxpr_to_mlir_module_duration",
                         "/jax/core/compile/backend_compile_duration")


class Events:
    """JAX's compile-stage durations while active: ``records`` of (stage, function name, seconds)."""

    _active: list = []
    _registered = False

    def __init__(self):
        self.records = []

    @classmethod
    def _listener(cls, event, duration, fun_name="?", **kwargs):
        stage = {TRACE: "trace", LOWER: "lower", COMPILE: "compile"}.get(event)
        for e in cls._active if stage else ():
            e.records.append((stage, str(fun_name), duration))

    def __enter__(self):
        if not Events._registered:
            jax.monitoring.register_event_duration_secs_listener(Events._listener)
            Events._registered = True
        Events._active.append(self)
        return self

    def __exit__(self, *exc):
        Events._active.remove(self)

    def total(self, stage: str) -> float:
        return sum(d for s, _, d in self.records if s == stage)

    def by_function(self) -> dict:
        """{function name: {"trace_s", "lower_s", "compile_s", "traces", "lowerings", "compiles"}}."""
        out = {}
        plural = {"trace": "traces", "lower": "lowerings", "compile": "compiles"}
        for stage, name, d in self.records:
            name = re.sub(r"^jit\((.*)\)$|^jit_(.*)$", lambda m: m[1] or m[2], name)  # jit(f) / jit_f: f
            r = out.setdefault(name, {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0,
                                      "traces": 0, "lowerings": 0, "compiles": 0})
            r[f"{stage}_s"] += d
            r[plural[stage]] += 1
        return out


class _Stop(Exception):
    """Raised at the whole run's second chunk (its cold start and first chunk are done)."""


def whole_run(config, common) -> list[dict]:
    """A cold ``pbrl_jax.train`` up to its second chunk: every program it compiled, by name."""
    original = compiled.compiled_programs

    def stopping_programs(*args, **kwargs):
        cp = original(*args, **kwargs)
        calls = []

        def chunk(*a):
            calls.append(1)
            if len(calls) > 1:
                raise _Stop
            return cp.chunk(*a)

        return dataclasses.replace(cp, chunk=chunk)

    compiled.clear_cache()
    compiled.compiled_programs = stopping_programs
    t, c = time.perf_counter(), time.process_time()
    try:
        with Events() as events, tempfile.TemporaryDirectory() as out_dir:
            try:
                api.train(config, out_dir=out_dir, progress=False, compile_cache=False)
            except _Stop:
                pass
    finally:
        compiled.compiled_programs = original
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    rows = sorted(events.by_function().items(), key=lambda kv: -sum(kv[1][k] for k in
                                                                    ("trace_s", "lower_s", "compile_s")))
    records = [{**common, "program": f"whole run: {name}", **r} for name, r in rows]
    print(f"\ncold pbrl_jax.train up to its second chunk: {wall:.1f} s wall, {cpu:.1f} s CPU; "
          f"{len(rows)} functions traced/lowered/compiled:")
    print(f"{'function':40} {'trace s':>8} {'lower s':>8} {'compile s':>9}  (traces/lowerings/compiles)")
    for name, r in rows:
        print(f"{name[:40]:40} {r['trace_s']:8.2f} {r['lower_s']:8.2f} {r['compile_s']:9.2f}  "
              f"({r['traces']}/{r['lowerings']}/{r['compiles']})")
    sums = {k: sum(r[k] for _, r in rows) for k in ("trace_s", "lower_s", "compile_s")}
    print(f"{'all':40} {sums['trace_s']:8.2f} {sums['lower_s']:8.2f} {sums['compile_s']:9.2f}  "
          "(compiles overlap in threads: their sum exceeds their wall time)")
    records.append({**common, "program": "whole run to its second chunk (cold pbrl_jax.train)",
                    "wall_s": wall, "cpu_s": cpu, **sums})
    return records


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default=None)
    p.add_argument("--num-seeds", type=int, default=None, help="default: the config's")
    p.add_argument("--label", default="")
    p.add_argument("--note", default="", help="measurement note (commit, machine load) for every record")
    p.add_argument("--skip-parallel", action="store_true", help="only the one-at-a-time compiles")
    p.add_argument("--whole-run", action="store_true",
                   help="also list every program a cold pbrl_jax.train compiles (to its 2nd chunk)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override config fields")
    p.add_argument("--warm", action="store_true",
                   help="also build the set with the persistent caches on: cold, then warm")
    p.add_argument("--out", default=None,
                   help="JSON path (default benchmarks/results/compile_s_<device>.json)")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)
    config = apply_overrides(load_config(args.config), args.set)
    seeds = args.num_seeds or config.num_seeds
    device = jax.devices()[0]
    out = args.out or os.path.join("benchmarks", "results",
                                   f"compile_s_{device.device_kind.replace(' ', '_')}.json")
    command = "python benchmarks/compile_s.py " + " ".join(argv if argv is not None else sys.argv[1:])
    common = {"device": device.device_kind, "platform": device.platform, "jax_version": jax.__version__,
              "learner": config.learner, "num_seeds": seeds, "label": args.label, "command": command,
              "xla_flags": os.environ.get("XLA_FLAGS", ""),
              **({"measurement_note": args.note} if args.note else {})}
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    save = lambda: write_json(out, records)  # after every record: a cut run keeps what it measured

    hp, keys = sharded_inputs(config, seeds)

    program = pbrl_jax.make_train(config)
    t, c = time.perf_counter(), time.process_time()
    with Events() as events:
        lowered = compiled.lowered_programs(program, hp, keys, seeds)
    lowered.pop("state")
    records = [{**common, "program": "memory guard (eval_shape of init: init's trace)",
                "lower_s": time.perf_counter() - t, "lower_cpu_s": time.process_time() - c,
                "jaxpr_trace_s": events.total("trace")}]
    print(f"memory guard: eval_shape of init (its trace, reused when init is lowered) "
          f"{records[0]['lower_s']:.1f} s (JAX's trace events {records[0]['jaxpr_trace_s']:.1f} s)")
    save()
    for name, lower in lowered.items():
        t, c = time.perf_counter(), time.process_time()
        with Events() as events:
            low = lower()
        lower_s, lower_cpu_s = time.perf_counter() - t, time.process_time() - c
        t, c = time.perf_counter(), time.process_time()
        exe = low.compile()
        compile_s, compile_cpu_s = time.perf_counter() - t, time.process_time() - c
        rec = {**common, "program": name, "lower_s": lower_s, "compile_s": compile_s,
               "lower_cpu_s": lower_cpu_s, "compile_cpu_s": compile_cpu_s,
               "jaxpr_trace_s": events.total("trace"), "jaxpr_to_mlir_s": events.total("lower"),
               **stablehlo_stats(low), **hlo_stats(exe)}
        records.append(rec)
        save()
        print(f"{name:10} trace+lower {lower_s:6.1f} s (trace {rec['jaxpr_trace_s']:5.1f}, to MLIR "
              f"{rec['jaxpr_to_mlir_s']:5.1f})  compile {compile_s:6.1f} s (CPU {compile_cpu_s:6.1f})  "
              f"StableHLO {rec['stablehlo_ops']:6d} ops {rec['stablehlo_text_kib']:7.0f} KiB  "
              f"HLO {rec['hlo_instructions']:6d} instructions {rec['hlo_text_kib']:6.0f} KiB, "
              f"{rec['hlo_while_loops']} while loops", flush=True)
    total = {**common, "program": "sum (evaluate, chunk, init), one at a time",
             **{k: sum(r[k] for r in records[1:])
                for k in ("lower_s", "compile_s", "lower_cpu_s", "compile_cpu_s", "jaxpr_trace_s",
                          "jaxpr_to_mlir_s") if all(k in r for r in records[1:])}}
    records.append(total)
    save()
    print(f"sum: trace+lower {total['lower_s']:.1f} s, compile {total['compile_s']:.1f} s "
          f"(CPU {total['lower_cpu_s']:.1f} s, {total['compile_cpu_s']:.1f} s)")
    if not args.skip_parallel:
        compiled.clear_cache()
        t, c = time.perf_counter(), time.process_time()
        compiled.compiled_programs(config, None, hp, keys, seeds)
        wall = time.perf_counter() - t
        records.append({**common, "program": "compiled_programs (as pbrl train)", "wall_s": wall,
                        "cpu_s": time.process_time() - c})
        print(f"compiled_programs as `pbrl train` builds them: {wall:.1f} s wall")
        save()
    if args.whole_run:
        records += whole_run(config, common)
        save()
    if args.warm:
        with tempfile.TemporaryDirectory() as cache:
            os.environ[compile_cache.ENV_VAR] = cache
            jax.config.update("jax_enable_compilation_cache", True)
            compile_cache.enable()
            for label in ("cold", "warm"):
                compiled.clear_cache()
                t, c = time.perf_counter(), time.process_time()
                compiled.compiled_programs(config, None, hp, keys, seeds)
                wall = time.perf_counter() - t
                records.append({**common, "program": f"compiled_programs (as pbrl train), cache {label}",
                                "wall_s": wall, "cpu_s": time.process_time() - c})
                print(f"compiled_programs, persistent caches {label}: {wall:.1f} s wall", flush=True)
                save()
    save()
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
