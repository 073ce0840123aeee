"""SAC updates per second at B-Pref's DMC sizes, vmapped over runs, at several matmul precisions.

    python benchmarks/sac_update_rate.py --runs 1 4 16 32 --precisions float32 tensorfloat32 bfloat16 \
        --out benchmarks/results/gpu/sac_update_rate_h200.json

B-Pref's SAC on the DeepMind Control Suite (2 × 1024 MLPs, batch 1024, one update per env step)
makes the update the wall of a PEBBLE run: a 500k-step walker_walk run is 500k updates. This
times ``--updates`` sequential updates (one ``lax.scan``, as the learner runs them) of ``R``
independent runs vmapped together — the shape of a sweep — on batches drawn from a random buffer
(the cost does not depend on the values), for each matmul precision
(``jax.default_matmul_precision``: ``float32`` is true float32, ``tensorfloat32`` TF32 on the
tensor cores, ``bfloat16`` bf16 inputs with float32 accumulation), best of ``--repeats``.

It reports ms per update step (all R runs), updates/s per run, the matmul FLOPs of one update
(``update_matmul_flops``, counted from the shapes: XLA's cost analysis of the vmapped step,
``xla_flop_per_update_step``, undercounts it about fourfold on GPU) and the rate they were done
at, beside a plain ``--matmul-n`` matmul at the same precision measured in the same process: the
ratio says how far the update is from what the device's matmuls reach at that precision. The
observation and action sizes default to walker_walk's (24, 6). Writes one JSON record per
(R, precision) with the device, JAX version and command.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from pbrl_jax.agents.sac import SAC, Batch, SACHParams  # noqa: E402
from pbrl_jax.report.outputs import write_json  # noqa: E402


def _buffer(key, size: int, obs: int, act: int) -> Batch:
    k = jax.random.split(key, 4)
    return Batch(obs=jax.random.normal(k[0], (size, obs)),
                 action=jnp.tanh(jax.random.normal(k[1], (size, act))),
                 reward=jax.random.uniform(k[2], (size,)), next_obs=jax.random.normal(k[3], (size, obs)),
                 discount=jnp.full((size,), 0.99))


def build(runs: int, obs: int, act: int, hidden: tuple[int, ...], batch: int, updates: int, buffer: int,
          compute_dtype: str = "float32"):
    """(jitted ``updates`` steps of ``runs`` vmapped runs, its inputs, jitted single step, its inputs)."""
    sac = SAC(obs, act, hidden=hidden, activation="relu", compute_dtype=compute_dtype)
    hp = SACHParams(actor_lr=jnp.float32(5e-4), critic_lr=jnp.float32(5e-4), alpha_lr=jnp.float32(1e-4))
    buf = _buffer(jax.random.PRNGKey(3), buffer, obs, act)
    states = jax.vmap(lambda k: sac.init(k, hp))(jax.random.split(jax.random.PRNGKey(0), runs))

    def step(st, key):
        k_idx, k_up = jax.random.split(key)
        idx = jax.random.randint(k_idx, (batch,), 0, buffer)
        return sac.update(st, hp, jax.tree.map(lambda x: x[idx], buf), k_up)[0]

    def one(states, keys):  # one update of every run
        return jax.vmap(step)(states, keys)

    @jax.jit
    def loop(states, key):
        keys = jax.random.split(key, (updates, runs))
        return jax.lax.scan(lambda s, k: (one(s, k), None), states, keys)[0]

    keys = jax.random.split(jax.random.PRNGKey(1), runs)
    return loop, (states, jax.random.PRNGKey(2)), jax.jit(one), (states, keys)


def _best(fn, args, repeats: int) -> float:
    out = fn(*args)
    jax.block_until_ready(out)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def mlp_flops(sizes: list[int], batch: int) -> int:
    """Forward matmul FLOPs of an MLP with layer sizes ``sizes`` on ``batch`` rows."""
    return sum(2 * batch * a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))


def update_matmul_flops(obs: int, act: int, hidden: tuple[int, ...], batch: int) -> int:
    """Matmul FLOPs of one SAC update of one run (a backward pass counted as twice its forward):
    the twin critics' loss (forward and backward), the target critics and the actor's next action
    on ``next_obs`` (forward), and the actor's loss through the actor and both critics (forward and
    backward; the critics' weight gradients are not needed there but are counted, as autodiff of
    the whole loss computes the input gradients through them)."""
    critic = mlp_flops([obs + act, *hidden, 1], batch)
    actor = mlp_flops([obs, *hidden, 2 * act], batch)
    return 2 * critic * 3 + 2 * critic + actor + (actor + 2 * critic) * 3


def flops(jitted, args) -> float:
    cost = jitted.lower(*args).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost.get("flops", float("nan")))


def matmul_tflops(n: int, repeats: int, dtype=jnp.float32) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n)).astype(dtype)
    f = jax.jit(lambda x: x @ x)
    return 2 * n**3 / _best(f, (a,), repeats) / 1e12


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, nargs="+", default=[1, 4])
    p.add_argument("--precisions", nargs="+", default=["float32", "tensorfloat32", "bfloat16"])
    p.add_argument("--dtypes", nargs="+", default=["float32"], choices=["float32", "bfloat16"],
                   help="the SAC networks' compute dtype (sac.compute_dtype): bfloat16 computes the "
                        "layers in bf16 with float32 parameters; its reference matmul is bf16 too")
    p.add_argument("--obs", type=int, default=24)
    p.add_argument("--act", type=int, default=6)
    p.add_argument("--hidden", type=int, nargs="+", default=[1024, 1024])
    p.add_argument("--batch", type=int, default=1024)
    p.add_argument("--updates", type=int, default=200)
    p.add_argument("--buffer", type=int, default=100_000)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--matmul-n", type=int, default=4096)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    dev = jax.devices()[0]
    command = "python " + " ".join([os.path.relpath(__file__)] + sys.argv[1:])
    records = []
    for dtype, prec in itertools.product(a.dtypes, a.precisions):
        with jax.default_matmul_precision(prec):
            mm = matmul_tflops(a.matmul_n, a.repeats, jnp.bfloat16 if dtype == "bfloat16" else jnp.float32)
            for runs in a.runs:
                loop, args, one, one_args = build(runs, a.obs, a.act, tuple(a.hidden), a.batch, a.updates,
                                                  a.buffer, dtype)
                t0 = time.perf_counter()
                jax.block_until_ready(loop(*args))
                first = time.perf_counter() - t0
                dt = _best(loop, args, a.repeats) / a.updates
                f = runs * update_matmul_flops(a.obs, a.act, tuple(a.hidden), a.batch)
                rec = {"compute_dtype": dtype, "precision": prec, "runs": runs,
                       "ms_per_update_step": dt * 1e3,
                       "updates_per_s_per_run": 1.0 / dt, "updates_per_s_all_runs": runs / dt,
                       "update_matmul_flops": f, "xla_flop_per_update_step": flops(one, one_args),
                       "tflops": f / dt / 1e12, "matmul_tflops": mm,
                       "share_of_matmul_rate": f / dt / 1e12 / mm, "first_call_s": first,
                       "hidden": a.hidden, "batch": a.batch, "obs": a.obs, "act": a.act}
                records.append(rec)
                print(f"{dtype} {prec:14s} runs {runs:3d}: {dt * 1e3:7.3f} ms/update step, "
                      f"{runs / dt:9.0f} updates/s, {f / dt / 1e12:6.1f} TFLOP/s "
                      f"(matmul {mm:6.1f}), first call {first:5.1f} s", flush=True)
                if a.out:  # after every record: a cut run keeps what it measured
                    write_json(a.out, {"device": dev.device_kind, "platform": dev.platform,
                                       "jax": jax.__version__, "records": records,
                                       "command": command})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
