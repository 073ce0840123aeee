"""Cold compile seconds of each program a default ``pbrl train`` compiles (issue 12).

    python benchmarks/compile_s.py                     # default PrefPPO config, 2 seeds
    python benchmarks/compile_s.py --config configs/arm_reach_pebble.py

Builds the sweep's programs exactly as ``pbrl train`` does (``compiled.compiled_programs``'s
jit(shard_map(vmap(...))) of each), with JAX's persistent compilation cache off, and for each
program times tracing + lowering and the XLA compile one at a time (no other compile running),
and counts its optimised HLO instructions and while loops; the two evaluation programs the host
loop compiled before issue 12 (policy, random baseline) are timed too, for the comparison. Then
the whole set is built the way
``pbrl train`` builds it (lowered in turn, compiled side by side in threads), which is the
``compile_s`` a run reports. Writes a JSON list of records (device, jax version, command in
each).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding  # noqa: E402
from jax.sharding import PartitionSpec as P  # noqa: E402

import pbrl_jax  # noqa: E402
from pbrl_jax import compiled, grid  # noqa: E402
from pbrl_jax.cli import load_config  # noqa: E402
from pbrl_jax.config import hparams_from_config  # noqa: E402
from pbrl_jax.logging import write_json  # noqa: E402


def hlo_stats(compiled) -> dict:
    text = compiled.as_text() or ""
    lines = [ln for ln in text.splitlines() if " = " in ln]
    return {"hlo_instructions": len(lines), "hlo_while_loops": sum(" while(" in ln for ln in lines)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default=None)
    p.add_argument("--num-seeds", type=int, default=None, help="default: the config's")
    p.add_argument("--label", default="")
    p.add_argument("--skip-parallel", action="store_true", help="only the one-at-a-time compiles")
    p.add_argument("--out", default=None,
                   help="JSON path (default benchmarks/results/compile_s_<device>.json)")
    args = p.parse_args(argv)
    jax.config.update("jax_enable_compilation_cache", False)
    config = load_config(args.config)
    seeds = args.num_seeds or config.num_seeds
    device = jax.devices()[0]
    out = args.out or os.path.join("benchmarks", "results",
                                   f"compile_s_{device.device_kind.replace(' ', '_')}.json")
    command = "python benchmarks/compile_s.py " + " ".join(argv if argv is not None else sys.argv[1:])
    common = {"device": device.device_kind, "platform": device.platform, "jax_version": jax.__version__,
              "learner": config.learner, "num_seeds": seeds, "label": args.label, "command": command}

    mesh = Mesh(np.array(jax.devices()), (compiled.RUN_AXIS,))
    runs = NamedSharding(mesh, P(compiled.RUN_AXIS))
    put = lambda tree: jax.tree.map(lambda x: compiled.to_global(np.asarray(x), runs), tree)
    hp = put(grid.stack_hparams([hparams_from_config(config)] * seeds))
    keys = put(np.asarray(grid.seed_keys(config, seeds)))

    program = pbrl_jax.make_train(config)
    lowered = compiled.lowered_programs(program, hp, keys, seeds)
    state_shape, _ = lowered.pop("state")
    # Before issue 12 the host loop compiled the policy's and the random baseline's evaluations
    # as two programs; compiled here the same way for the comparison.
    def legacy(f, num_batched):
        def wrapped(*args):
            local = lambda *b: jax.vmap(f)(*b)
            return jax.shard_map(local, mesh=mesh, in_specs=(P(compiled.RUN_AXIS),) * num_batched,
                                 out_specs=P(compiled.RUN_AXIS), check_vma=False)(*args)
        return jax.jit(wrapped, out_shardings=runs)

    legacy_programs = {
        "evaluate (policy only, before)": lambda: legacy(program.evaluate, 2).lower(state_shape, keys),
        "evaluate_random (before)": lambda: legacy(program.evaluate_random, 1).lower(keys)}
    records, lowered_all = [], {**lowered, **legacy_programs}
    for name, lower in lowered_all.items():
        t = time.perf_counter()
        low = lower()
        lower_s = time.perf_counter() - t
        t = time.perf_counter()
        exe = low.compile()
        compile_s = time.perf_counter() - t
        rec = {**common, "program": name, "lower_s": lower_s, "compile_s": compile_s,
               **hlo_stats(exe)}
        records.append(rec)
        print(f"{name:32} trace+lower {lower_s:6.1f} s  compile {compile_s:6.1f} s  "
              f"{rec['hlo_instructions']:6d} HLO instructions, {rec['hlo_while_loops']} while loops",
              flush=True)
    by_name = {r["program"]: r for r in records}
    sets = {"now (chunk, init, evaluate)": list(lowered),
            "before (chunk, init, evaluate, evaluate_random)": ["chunk", "init", *legacy_programs]}
    for label, names in sets.items():
        total = {**common, "program": f"sum {label}, one at a time",
                 "lower_s": sum(by_name[n]["lower_s"] for n in names),
                 "compile_s": sum(by_name[n]["compile_s"] for n in names)}
        records.append(total)
        print(f"sum {label}: trace+lower {total['lower_s']:.1f} s, compile {total['compile_s']:.1f} s")
    if not args.skip_parallel:
        compiled.clear_cache()
        t = time.perf_counter()
        compiled.compiled_programs(config, None, hp, keys, seeds)
        wall = time.perf_counter() - t
        records.append({**common, "program": "compiled_programs (as pbrl train)", "wall_s": wall})
        print(f"compiled_programs as `pbrl train` builds them: {wall:.1f} s wall")
    os.makedirs(os.path.dirname(out) or ".", exist_ok=True)
    write_json(out, records)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
