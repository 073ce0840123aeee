"""REED in the loop on a manipulation task (CPU-sized), then a look inside its reward model.

    JAX_PLATFORMS=cpu python benchmarks/reed_in_loop.py --steps 64000 --seeds 3 \\
        --out benchmarks/results/methods_cpu/reed_fit/in_loop.json [--set reed.learning_rate=1e-4 ...]

The settings of ``benchmarks/results/methods_cpu/arm_button_press_mrn_reed200/`` (arm_button_press,
oracle, 200 labels in sessions of 10 every 50 iterations, SAC 128 × 128, 16 envs a seed), the
``reed`` preset (``--method``), shortened to ``--steps`` env steps. After training, per seed: the
ensemble-mean accuracy on its own labels (``reward_acc``'s measure) and the network's magnitudes
on the labelled steps (``reed_fit_diagnostic.probes``: the tanh head's pre-activation, the share of
saturated steps, the trunk's output norm). The final train state is pickled to ``--state`` for
follow-up experiments (``reed_fit_diagnostic``'s ``--from-state``).
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import time

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import reed_fit_diagnostic as diag  # noqa: E402

import envs  # noqa: E402
import pbrl_jax  # noqa: E402
from pbrl_jax.cli import load_module  # noqa: E402
from pbrl_jax.feedback.reward_model import RewardModel  # noqa: E402
from pbrl_jax.report.outputs import write_json  # noqa: E402

BASE = {"env": "arm_button_press", "sac.buffer_capacity": 300000, "num_eval_envs": 64, "eval_every": 125,
        "feedback.budget": 200, "feedback.queries_per_session": 10, "feedback.session_every": 50,
        "checkpoint_every": 0}


def parse(v: str):
    for t in (int, float):
        try:
            return t(v)
        except ValueError:
            pass
    return {"true": True, "false": False}.get(v.lower(), v)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--method", default="reed")
    p.add_argument("--steps", type=int, default=64000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--set", nargs="*", default=[])
    p.add_argument("--out", default="")
    p.add_argument("--state", default="")
    args = p.parse_args()
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    c = load_module(os.path.join(here, "configs", "arm_reach_pebble.py")).get_config()
    c = pbrl_jax.methods.apply(c, args.method)
    sets = dict(BASE, total_env_steps=args.steps, num_seeds=args.seeds)
    sets |= {k: parse(v) for k, v in (s.split("=", 1) for s in args.set)}
    for k, v in sets.items():
        node = c
        *path, leaf = k.split(".")
        for part in path:
            node = node[part]
        node[leaf] = v
    t0 = time.time()
    res = pbrl_jax.train(c, out_dir=f"/tmp/reed_in_loop_{os.getpid()}", progress=False)
    wall = time.time() - t0
    ts = res.state
    env = envs.make(c.env)
    d = env.observation_size + env.action_size
    rm = RewardModel.from_config(d, c.reward_model, obs_dim=env.observation_size)
    seeds = []
    for s in range(args.seeds):
        reward = jax.tree.map(lambda a, s=s: a[s], ts.reward)
        prefs = jax.tree.map(lambda a, s=s: a[s], ts.prefs)
        n = int(prefs.mask.sum())
        pairs, labels = prefs.pairs[:n], prefs.label[:n]
        acc, per = diag.accuracy(rm, reward, pairs, labels)
        pr = diag.probes(rm, reward, pairs.reshape(-1, d))
        seeds.append({"seed": s, "labels": n, "acc": acc, "acc_members": per, **pr})
        print(f"seed {s}: " + " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                       for k, v in seeds[-1].items()), flush=True)
    df = res.metrics
    cols = [k for k in ("seed", "env_steps", "reward_acc", "reed_loss", "batch_reward", "eval_success")
            if k in df.columns]
    curve = df[df["reward_acc"].notna()][cols] if "reward_acc" in df.columns else df[cols]
    print(curve.to_string(index=False))
    out = {"command": " ".join(["python"] + sys.argv), "device": jax.devices()[0].device_kind,
           "jax": jax.__version__, "wall_s": round(wall, 1), "sets": {k: str(v) for k, v in sets.items()},
           "final": seeds, "curve": curve.replace({np.nan: None}).to_dict(orient="records")}
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        write_json(args.out, out)
    if args.state:
        with open(args.state, "wb") as f:
            pickle.dump({"config": c.to_dict(), "reward": jax.device_get(ts.reward),
                         "prefs": jax.device_get(ts.prefs), "buffer": jax.device_get(ts.buffer),
                         "hook_states": jax.device_get(ts.hook_states)}, f)


if __name__ == "__main__":
    main()
