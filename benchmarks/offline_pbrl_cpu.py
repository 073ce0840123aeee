"""Offline PbRL at CPU scale on point_mass: BC, IQL (true reward), PT-style + IQL, IPL and CPL on
a medium-replay-like mix and an expert dataset, scripted labels, seeds in one program per
learner (``offline.train.run_offline``, what ``pbrl offline`` runs).

    python benchmarks/offline_pbrl_cpu.py --out benchmarks/results/offline_cpu

Datasets (Minari format, under ``--data``; regenerated bit for bit from the seeds), from a
scripted point_mass controller (head for the goal at full speed, ``pi*``):

- ``medium_replay``: what a learning run would have stored on its way to a medium policy. In
  episode i of E, each step takes a uniform random action with probability ε_i (falling linearly
  from 1 to 0.3 over the episodes), else pi* + N(0, 0.3²); clipped to [-1, 1].
- ``expert``: pi* + N(0, 0.1²).

Labels: ``--labels`` pairs of ``--horizon``-step segments per dataset labelled by ``--teacher``
(saved beside the dataset); the preference learners run the label budgets ``--budgets`` in one
program (traced ``num_labels``: the first N pairs of the file).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from pbrl_jax.offline import collect, train  # noqa: E402
from pbrl_jax.offline import dataset as ds  # noqa: E402


def expert_action(obs):
    return jnp.clip((obs[..., 4:6] - obs[..., 0:2]) * 10.0, -1.0, 1.0)


def mixed_policy(params, key, obs):
    """Per env: a uniform random action with probability ``params`` (ε, one per env), else
    pi* + N(0, 0.3²)."""
    k_pick, k_rand, k_noise = jax.random.split(key, 3)
    rand = jax.random.uniform(k_rand, obs.shape[:-1] + (2,), minval=-1.0, maxval=1.0)
    act = jnp.clip(expert_action(obs) + 0.3 * jax.random.normal(k_noise, rand.shape), -1.0, 1.0)
    pick = jax.random.uniform(k_pick, obs.shape[:-1] + (1,)) < params[..., None]
    return jnp.where(pick, rand, act)


def make_datasets(root: str, episodes: int, seed: int) -> dict[str, str]:
    env = envs.make("point_mass")
    length = int(envs.default_config("point_mass")["episode_length"])
    paths = {}
    path = os.path.join(root, "medium_replay")
    if not os.path.exists(os.path.join(path, "data")):
        eps = jnp.asarray(np.linspace(1.0, 0.3, episodes), jnp.float32)  # one ε per episode (env)
        out = collect.rollout_episodes(env, mixed_policy, eps, jax.random.PRNGKey(seed), episodes, length,
                                       batch=episodes)
        ds.write(path, out, {"pbrl_env": "point_mass", "pbrl_episode_length": length,
                             "pbrl_policy": ["eps-random / scripted + N(0, 0.3^2), eps 1 -> 0.3"]})
    paths["medium_replay"] = path
    path = os.path.join(root, "expert")
    if not os.path.exists(os.path.join(path, "data")):
        out = collect.rollout_episodes(env, lambda p, k, o: expert_action(o), None,
                                       jax.random.PRNGKey(seed + 7), episodes // 2, length, noise=0.1)
        ds.write(path, out, {"pbrl_env": "point_mass", "pbrl_episode_length": length, "pbrl_noise": 0.1,
                             "pbrl_policy": ["scripted (head for the goal at full speed)"]})
    paths["expert"] = path
    return paths


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="benchmarks/results/offline_cpu")
    p.add_argument("--data", default="/tmp/pbrl_offline_cpu_data")
    p.add_argument("--episodes", type=int, default=200, help="medium_replay episodes (expert: half)")
    p.add_argument("--learners", default="bc,iql,pt,ipl,cpl")
    p.add_argument("--labels", type=int, default=500)
    p.add_argument("--budgets", default="100,500")
    p.add_argument("--teacher", default="oracle")
    p.add_argument("--horizon", type=int, default=10)
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--set", nargs="*", default=[], help="overrides for every learner (LEARNER.key=v: one)")
    p.add_argument("--datasets", default="medium_replay,expert")
    args = p.parse_args(argv)
    from pbrl_jax.engine import compile_cache

    compile_cache.enable(True)
    t0 = time.perf_counter()
    paths = make_datasets(args.data, args.episodes, seed=0)
    learners = args.learners.split(",")
    overrides = [f"num_seeds={args.seeds}"] + args.set
    grid = {"num_labels": [float(b) for b in args.budgets.split(",")]}
    summary = {"command": "python benchmarks/offline_pbrl_cpu.py " + " ".join(argv or sys.argv[1:]),
               "device": jax.devices()[0].device_kind, "jax_version": jax.__version__, "datasets": {}}
    for name in args.datasets.split(","):
        out = os.path.join(args.out, name)
        table, results, info = train.run_offline(paths[name], learners, overrides, num_labels=args.labels,
                                                 teacher=args.teacher, horizon=args.horizon, out_dir=out,
                                                 grid=grid)
        print(f"== {name}: {info['episodes']} episodes, return {info['dataset_return_mean']:.1f} ± "
              f"{info['dataset_return_std']:.1f}")
        print(train.markdown(table), flush=True)
        summary["datasets"][name] = {**info, "table": json.loads(table.to_json(orient="records"))}
    summary["wall_s"] = time.perf_counter() - t0
    with open(os.path.join(args.out, "summary.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    print(f"total {summary['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
