"""What carrying only the physics state (the MJX envs' default) saves against the full ``mjx.Data``
(``full_state=True``): compile seconds and seconds per training iteration of GT-SAC.

    python benchmarks/carried_state.py --out benchmarks/results/carried_state_cpu.json   # CPU, small nets
    bash benchmarks/dmc_gpu.sh OUT carry                                                  # the GPU command

The same loop as ``benchmarks/fresh_resets.py`` (``--iters`` training iterations under ``lax.scan``,
vmapped over ``--seeds``, reset states drawn once an episode, past the random-action phase), built
twice per task: the env made with ``full_state`` False (the default) and True. The loop returns the
train state, env carry included, as a chunk does. Compile seconds are the first call's wall less a
timed call's; the two builds' calls are interleaved, best of ``--repeats``. Writes a JSON list of
records (device, jax version, command in each).
"""

from __future__ import annotations

import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from fresh_resets import _best, build, parse_loop_args  # noqa: E402  (this directory's)

from pbrl_jax.report.outputs import write_json  # noqa: E402


def main(argv=None) -> int:
    a, command = parse_loop_args(__doc__, __file__, argv, tasks=("dmc_walker_walk", "dmc_cheetah_run"))
    dev = jax.devices()[0]
    records = []
    for task in a.tasks:
        built, compile_s = {}, {}
        for full in (False, True):
            loop, args, _, c = built[full] = build(task, True, a.seeds, a.envs, a.iters, a.gpu_sizes,
                                                   env_overrides={"full_state": full})
            t = time.perf_counter()
            jax.block_until_ready(loop(*args))
            compile_s[full] = time.perf_counter() - t - _best(loop, args, 1)
        times = {full: float("inf") for full in built}
        for _ in range(a.repeats):  # interleaved
            for full, (loop, args, _, _) in built.items():
                times[full] = min(times[full], _best(loop, args, 1))
        rec = {
            "task": task, "seeds": a.seeds, "envs_per_seed": a.envs, "rollout_length": c.rollout_length,
            "iters": a.iters, "sac_hidden": list(c.sac.hidden), "sac_batch": c.sac.batch_size,
            "compile_s_physics_only": compile_s[False], "compile_s_full_state": compile_s[True],
            "s_per_iter_physics_only": times[False] / a.iters, "s_per_iter_full_state": times[True] / a.iters,
            "speedup": times[True] / times[False],
            "device": dev.device_kind, "platform": dev.platform, "jax_version": jax.__version__,
            "command": command,
        }
        records.append(rec)
        ms = {full: times[full] / a.iters * 1e3 for full in times}
        print(f"{task:18s} compile {compile_s[True]:6.1f} s full state -> {compile_s[False]:6.1f} s physics "
              f"only; per iteration {ms[True]:8.1f} -> {ms[False]:8.1f} ms ({rec['speedup']:.2f}x)",
              flush=True)
        if a.out:
            write_json(a.out, records)  # after every task: a cut run keeps what it measured
    return 0


if __name__ == "__main__":
    sys.exit(main())
