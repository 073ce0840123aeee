"""MRN's reward model against PEBBLE's, in the loop, at a small label budget on a cheap task.

    python benchmarks/mrn_reward_quality.py --seeds 3 \
        --out benchmarks/results/methods_cpu/mrn_reward_quality_cpu.json

Three variants, each ``--seeds`` seeds vmapped in one program: ``pebble`` (MRN off), ``mrn``
(the preset: outer weight 0.1, η = the critic's lr, a step every ``--meta-every`` env steps while
labels remain) and ``mrn_w0`` (the MRN program with ``outer_weight = 0``: the step skipped, the
same random streams as ``mrn``, so ``mrn − mrn_w0`` is the meta step's effect alone; ``pebble``
draws other random numbers, since the hook takes a key of its own every iteration).

MRN needs a critic, so unlike ``method_reward_quality.py`` these are whole PEBBLE runs (oracle
teacher, disagreement queries). At the end of each run (the labels are spent long before, so the
reward model is final) its ensemble-mean r̂ is measured against the true reward on (a) held-out
uniform-random-policy segments of the env, the same for every variant of a seed, and (b) segments
of the run's own replay buffer: the accuracy of the preference on random pairs against the true
preference (ties left out) and the per-step Pearson correlation. Also the last evaluation return
and the mean in-loop ``batch_reward_corr`` after pre-training. Mean ± sample std over seeds.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from method_reward_quality import quality, segment_pools  # noqa: E402

import envs  # noqa: E402
import pbrl_jax  # noqa: E402
from pbrl_jax import methods  # noqa: E402
from pbrl_jax.config import hparams_from_config  # noqa: E402
from pbrl_jax.feedback.session import Segments  # noqa: E402
from pbrl_jax.report.outputs import write_json  # noqa: E402

METRICS = ("held_pair_acc", "held_step_corr", "buffer_pair_acc", "buffer_step_corr", "final_eval_return",
           "batch_reward_corr")


def base_config(args) -> ml_collections.ConfigDict:
    c = pbrl_jax.default_config("sac")
    c.env, c.num_seeds, c.num_envs, c.episode_length, c.rollout_length = args.env, args.seeds, 8, 50, 10
    c.total_env_steps, c.eval_every, c.num_eval_envs = args.steps, 25, 16
    c.sac.hidden, c.sac.batch_size, c.sac.buffer_capacity = (64, 64), 128, args.steps
    c.pebble.random_steps, c.pebble.pretrain_steps, c.pebble.knn_samples = 400, 1_600, 256
    c.reward_model.hidden, c.reward_model.batch_size = (64, 64, 64), 32
    c.reward_model.updates_per_session = 200
    c.feedback.budget, c.feedback.queries_per_session = args.budget, args.queries
    c.feedback.session_every, c.feedback.segment_length, c.feedback.query_window = 25, 25, 200
    return c


def variants(args) -> dict[str, ml_collections.ConfigDict]:
    plain = base_config(args)
    mrn = methods.apply(plain, "mrn")
    mrn.mrn.meta_every = args.meta_every
    off = ml_collections.ConfigDict(mrn.to_dict())
    off.mrn.outer_weight = 0.0
    return {"pebble": plain, "mrn": mrn, "mrn_w0": off}


def measure(program, ts, held: Segments, seed: int, key) -> dict[str, float]:
    """The final reward model of run ``seed`` (index into the vmapped state)."""
    one = jax.tree.map(lambda x: x[seed], ts)
    fb, rm = program.fb, program.rm
    held_q = quality(rm, fb, one.reward, held, key)
    h = program.config.feedback.segment_length
    x, gt, valid = one.buffer.segments(jax.random.fold_in(key, 2), 2000, h, program.buffer_rows)
    own = quality(rm, fb, one.reward, Segments(x=x, gt=gt, valid=valid, count=jnp.int32(2000)), key)
    return {"held_pair_acc": held_q["pair_acc_true"], "held_step_corr": held_q["step_corr"],
            "buffer_pair_acc": own["pair_acc_true"], "buffer_step_corr": own["step_corr"]}


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="point_mass")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--steps", type=int, default=16_000, help="env steps per run (8 envs)")
    p.add_argument("--budget", type=int, default=40)
    p.add_argument("--queries", type=int, default=10)
    p.add_argument("--meta-every", type=int, default=100,
                   help="env steps per meta step (20 a session of 2,000 env steps, as MRN's 1,000 in 20,000)")
    p.add_argument("--out", default="")
    args = p.parse_args()
    env = envs.make(args.env)
    result = {"env": args.env, "device": jax.devices()[0].device_kind, "jax": jax.__version__,
              "command": " ".join(["python"] + sys.argv), "variants": {}}
    keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)
    helds = [segment_pools(env, jax.random.fold_in(k, 7), 1, 32, 50, 1600, 25)[0] for k in keys]
    for name, c in variants(args).items():
        pbrl_jax.validate(c)
        program = pbrl_jax.make_train(c)
        hp = jax.tree.map(lambda x: jnp.stack([x] * args.seeds), hparams_from_config(c))
        t0 = time.time()
        ts, m = jax.jit(jax.vmap(program.train))(keys, hp)
        jax.block_until_ready(ts)
        wall = time.time() - t0
        after = program.pretrain_end // c.eval_every  # chunks after pre-training
        records = []
        for s in range(args.seeds):
            r = measure(program, ts, helds[s], s, jax.random.fold_in(keys[s], 9))
            r["final_eval_return"] = float(np.asarray(m["eval_gt_return"])[s, -1])
            r["batch_reward_corr"] = float(np.nanmean(np.asarray(m["batch_reward_corr"])[s, after:]))
            r["labels"] = int(np.asarray(m["labels_used"])[s, -1])
            if "mrn_outer_loss" in m:
                outer = np.asarray(m["mrn_outer_loss"])[s]
                r["mrn_chunks_with_steps"] = int(np.isfinite(outer).sum())
            records.append(r)
            print(f"  {name} seed={s}: {r}", flush=True)
        summary = {}
        for k in METRICS:
            v = np.array([r[k] for r in records])
            summary[k] = {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if len(v) > 1 else 0.0}
        result["variants"][name] = {"seeds": records, "summary": summary, "wall_s": round(wall, 1),
                                    "config": {"mrn": c.mrn.to_dict() if "mrn" in c else None}}
        print(json.dumps({name: summary}, indent=1), flush=True)
        if args.out:
            os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
            write_json(args.out, result)


if __name__ == "__main__":
    main()
