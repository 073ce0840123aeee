"""What drawing fresh reset states every unroll costs, against once an episode (``fresh_per_episode``).

    python benchmarks/fresh_resets.py --out benchmarks/results/fresh_resets_cpu.json     # CPU, small nets
    bash benchmarks/dmc_gpu.sh OUT resets                                                # the GPU command

An unroll of ``rollout_length`` steps draws a batch of reset states for the episodes that end in
it. Playground's CheetahRun settles each reset for 200 physics steps; at the DMC GPU settings
(``DMC_ENVS=10``: 10 envs a seed, 5 steps an unroll) that is 40 physics steps of resetting per
env step. This times ``--iters`` training iterations of GT-SAC (``program.iteration`` under
``lax.scan``, the chunk's loop, past the random-action phase so SAC updates run; vmapped over
``--seeds``) for each task, with ``fresh_per_episode`` off and on, and the env step and reset
alone; calls interleaved, best of ``--repeats``, compile excluded. Small SAC networks (64 × 64,
batch 64) unless ``--gpu-sizes`` (B-Pref's 2 × 1024, batch 1024). Writes a JSON list of records
(device, jax version, command in each).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs as env_registry  # noqa: E402
import pbrl_jax  # noqa: E402
from pbrl_jax.cli import load_config  # noqa: E402
from pbrl_jax.config import apply_overrides, hparams_from_config  # noqa: E402
from pbrl_jax.learners import rollout  # noqa: E402
from pbrl_jax.report.outputs import write_json  # noqa: E402

CONFIGS = {"dmc_cheetah_run": "configs/dmc/cheetah_run_sac.py",
           "dmc_walker_walk": "configs/dmc/walker_walk_sac.py"}


def _best(fn, args, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def build(task: str, fresh_per_episode: bool, seeds: int, envs: int, iters: int, gpu_sizes: bool,
          env_overrides: dict | None = None):
    """(jitted loop over ``iters`` iterations, its args, program, config) of GT-SAC on ``task``;
    ``env_overrides``: the env's own config keys (``envs.make(task, **env_overrides)``)."""
    sets = [f"num_envs={envs}", f"sac.utd={envs}", f"rollout_length={50 // envs}", f"num_seeds={seeds}",
            f"fresh_per_episode={fresh_per_episode}", "sac.buffer_capacity=20000",
            "feedback.query_window=2000", "total_env_steps=100000"]
    if not gpu_sizes:
        sets += ["sac.hidden=(64, 64)", "sac.batch_size=64"]
    c = apply_overrides(load_config(CONFIGS[task]), sets)
    env = env_registry.make(c.env, **env_overrides) if env_overrides else None
    program, hp = pbrl_jax.make_train(c, env=env), hparams_from_config(c)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    hps = jax.tree.map(lambda x: jnp.broadcast_to(x, (seeds,) + jnp.shape(x)), hp)
    ts = jax.jit(jax.vmap(program.init))(keys, hps)
    it0 = program.random_iters  # SAC updates from here on (GT-SAC: no pre-training phase)

    @jax.jit
    def loop(ts, hps):
        its = it0 + jnp.arange(iters, dtype=jnp.int32)
        body = lambda s, it: (jax.vmap(program.iteration, in_axes=(0, 0, None))(s, hps, it)[0], None)
        return jax.lax.scan(body, ts, its)[0]

    return loop, (ts, hps), program, c


def parse_loop_args(doc: str, script: str, argv=None, tasks=("dmc_cheetah_run", "dmc_walker_walk")):
    """(parsed args, the command line) of a script that times ``build``'s loop."""
    p = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(tasks), choices=sorted(CONFIGS))
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--envs", type=int, default=10, help="envs a seed (rollout_length = 50 // envs)")
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--gpu-sizes", action="store_true", help="B-Pref's SAC (2 x 1024, batch 1024)")
    p.add_argument("--out", default=None)
    command = "python " + " ".join([os.path.relpath(script)] + (sys.argv[1:] if argv is None else argv))
    return p.parse_args(argv), command


def main(argv=None) -> int:
    a, command = parse_loop_args(__doc__, __file__, argv)
    dev = jax.devices()[0]
    records = []
    for task in a.tasks:
        built = {on: build(task, on, a.seeds, a.envs, a.iters, a.gpu_sizes) for on in (False, True)}
        for loop, args, _, _ in built.values():
            jax.block_until_ready(loop(*args))  # compile
        times = {on: float("inf") for on in built}
        for _ in range(a.repeats):  # interleaved
            for on, (loop, args, _, _) in built.items():
                times[on] = min(times[on], _best(loop, args, 1))
        program, c = built[False][2], built[False][3]
        n = a.seeds * a.envs
        env = program.env
        reset = jax.jit(rollout.fresh_states, static_argnums=(0, 2))
        state = reset(env, jax.random.PRNGKey(1), n)
        step = jax.jit(jax.vmap(env.step))
        action = jnp.zeros((n, env.action_size))
        jax.block_until_ready(step(state, action))
        rec = {
            "task": task, "seeds": a.seeds, "envs_per_seed": a.envs, "rollout_length": c.rollout_length,
            "episode_length": c.episode_length, "iters": a.iters, "sac_hidden": list(c.sac.hidden),
            "sac_batch": c.sac.batch_size, "s_per_iter_every_unroll": times[False] / a.iters,
            "s_per_iter_per_episode": times[True] / a.iters, "speedup": times[False] / times[True],
            "reset_s": _best(reset, (env, jax.random.PRNGKey(2), n), a.repeats),
            "env_step_s": _best(step, (state, action), a.repeats),
            "device": dev.device_kind, "platform": dev.platform, "jax_version": jax.__version__,
            "command": command,
        }
        records.append(rec)
        ms = {k: rec[k] * 1e3 for k in
              ("s_per_iter_every_unroll", "s_per_iter_per_episode", "reset_s", "env_step_s")}
        print(f"{task:18s} per iteration: every unroll {ms['s_per_iter_every_unroll']:8.1f} ms, once an "
              f"episode {ms['s_per_iter_per_episode']:8.1f} ms ({rec['speedup']:.2f}x); one batched reset "
              f"{ms['reset_s']:.1f} ms, one env step {ms['env_step_s']:.2f} ms", flush=True)
        if a.out:
            write_json(a.out, records)  # after every task: a cut run keeps what it measured
    return 0


if __name__ == "__main__":
    sys.exit(main())
