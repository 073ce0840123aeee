"""Raw env steps/s of every task of the arm suite (and arm_reach), one device.

    python benchmarks/env_steps_per_sec.py --num-envs 64 \
        --out benchmarks/results/env_steps_per_sec_cpu.json            # CPU (committed)
    python benchmarks/env_steps_per_sec.py --num-envs 4096 16384 \
        --out benchmarks/results/env_steps_per_sec_gpu.json            # the GPU command

For each task and batch size: ``jax.vmap(env.step)`` under ``lax.scan`` for ``--steps`` steps
with uniform random actions in [-1, 1], from a batched reset.  Compilation is excluded (one
warm-up call); the figure is the best of ``--repeats`` timed calls.  An env step is
``n_substeps`` physics steps (4 for the arm suite); both rates are recorded.  Prints a table
and writes a JSON list of records (device kind, jax version, task, num_envs, steps/s, command),
rewritten after every record so that a cut run keeps what it measured.

``--tasks brax:reacher`` (any ``brax:NAME``) times Brax's own env of that name on the MJX backend
as a reference point beside ours, with the same loop.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402

DEFAULT_TASKS = ["arm_reach"] + [cls.NAME for cls in envs.ARM_TASKS]


def bench(env, num_envs: int, steps: int, repeats: int) -> dict:
    act = env.action_size

    @jax.jit
    def run(key):
        key_reset, key_act = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(key_reset, num_envs))

        def step(s, k):
            a = jax.random.uniform(k, (num_envs, act), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.reward.mean()

        state, rewards = jax.lax.scan(step, state, jax.random.split(key_act, steps))
        return rewards, jax.numpy.isfinite(state.obs).all()

    t = time.perf_counter()
    _, finite = jax.block_until_ready(run(jax.random.PRNGKey(0)))
    first = time.perf_counter() - t
    times = []
    for i in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(run(jax.random.PRNGKey(i + 1)))
        times.append(time.perf_counter() - t)
    best = min(times)
    config = getattr(env, "config", None)
    n_substeps = int(config.get("n_substeps", 1)) if config is not None else int(getattr(env, "_n_frames", 1))
    return {
        "num_envs": num_envs,
        "steps": steps,
        "env_steps": num_envs * steps,
        "wall_s": best,
        "compile_s": first - best,
        "env_steps_per_s": num_envs * steps / best,
        "n_substeps": n_substeps,
        "physics_steps_per_s": num_envs * steps * n_substeps / best,
        "finite": bool(finite),
    }


def make_env(task: str):
    """Our registry's env, or ``brax:NAME`` for Brax's own env on the MJX backend."""
    if task.startswith("brax:"):
        from brax import envs as brax_envs

        return brax_envs.get_environment(task.split(":", 1)[1], backend="mjx")
    return envs.make(task)


def write(records: list[dict], out: str | None) -> None:
    if not out:
        return
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out + ".tmp", "w") as f:
        json.dump(records, f, indent=2)
    os.replace(out + ".tmp", out)


def main(argv=None) -> list[dict]:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", type=int, nargs="+", default=[64], help="batch sizes")
    p.add_argument("--tasks", nargs="+", default=DEFAULT_TASKS, help=f"default: {DEFAULT_TASKS}")
    p.add_argument("--steps", type=int, default=100, help="env steps per timed call")
    p.add_argument("--repeats", type=int, default=3, help="timed calls; the best is kept")
    p.add_argument("--out", default=None, help="JSON output path")
    args = p.parse_args(argv)

    device = jax.devices()[0]
    command = "python " + " ".join([os.path.relpath(sys.argv[0])] + sys.argv[1:]) if argv is None else \
        "python benchmarks/env_steps_per_sec.py " + " ".join(argv)
    records = []
    print(f"{'task':<18} {'num_envs':>8} {'env steps/s':>12} {'phys steps/s':>13} {'compile s':>9}")
    for task in args.tasks:
        env = make_env(task)
        for n in args.num_envs:
            r = bench(env, n, args.steps, args.repeats)
            rec = {
                "device": device.device_kind,
                "platform": device.platform,
                "jax_version": jax.__version__,
                "task": task,
                **r,
                "command": command,
            }
            records.append(rec)
            print(f"{task:<18} {n:>8} {r['env_steps_per_s']:>12.0f} {r['physics_steps_per_s']:>13.0f} "
                  f"{r['compile_s']:>9.1f}", flush=True)
            write(records, args.out)
    if args.out:
        print(f"wrote {args.out}")
    return records


if __name__ == "__main__":
    main()
