"""The host loop: ``pbrl_jax.train(config)`` trains ``config.num_seeds`` runs at once (one
vmapped, jitted program), in chunks of ``eval_every`` iterations; between chunks the host draws
progress and writes the run directory. Not jittable itself (it is the host wrapper)."""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
import pandas as pd

from pbrl_jax import logging as plog
from pbrl_jax.config import hparams_from_config
from pbrl_jax.learners import make_train


@dataclasses.dataclass
class RunResult:
    out_dir: str
    summary: dict[str, Any]
    metrics: pd.DataFrame  # one row per evaluation per seed
    state: Any  # final TrainState, leading axis = seed


def default_out_dir(config) -> str:
    env_name = config.env if isinstance(config.env, str) else type(config.env).__name__
    return os.path.join("runs", f"{env_name}-{config.learner}-{time.strftime('%Y%m%d-%H%M%S')}")


def train(config: ml_collections.ConfigDict, env: Any = None, out_dir: str | None = None,
          progress: bool = True) -> RunResult:
    """Train ``config.num_seeds`` seeds of ``config`` at once and write the run directory.

    Args:
      config: a config from ``pbrl_jax.default_config()`` or a ``configs/*.py`` file.
      env: optional brax ``Env`` instance to train on instead of ``envs.make(config.env)``.
      out_dir: run directory; default ``config.out`` or ``runs/<env>-<learner>-<time>``.
      progress: draw a progress bar.
    """
    t_start = time.time()
    program = make_train(config, env)  # validates before anything is traced
    out_dir = out_dir or config.out or default_out_dir(config)
    os.makedirs(out_dir, exist_ok=True)
    plog.write_json(os.path.join(out_dir, "config.json"), config.to_dict())

    n = config.num_seeds
    keys = jax.random.split(jax.random.PRNGKey(config.seed), n)
    key_runs, key_eval0, key_random = jax.vmap(lambda k: jax.random.split(k, 3))(keys).transpose(1, 0, 2)
    hp = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), hparams_from_config(config))

    init = jax.jit(jax.vmap(program.init))
    chunk = jax.jit(jax.vmap(program.chunk, in_axes=(0, 0, None)))
    evaluate = jax.jit(jax.vmap(program.evaluate))
    random_eval = jax.device_get(jax.jit(jax.vmap(program.evaluate_random))(key_random))
    random_return = float(np.mean(random_eval["gt_return"]))

    state = init(key_runs, hp)
    first = jax.device_get(evaluate(state, key_eval0))
    rows = plog.chunk_rows({"env_steps": np.zeros(n), "labels_used": np.zeros(n),
                            **{f"eval_{k}": v for k, v in first.items()}}, 0, 0, time.time() - t_start)
    bar = _progress(program.num_chunks, progress)
    metrics_path = os.path.join(out_dir, "metrics.csv")
    for i in range(program.num_chunks):
        it0 = i * config.eval_every
        state, m = chunk(state, hp, jnp.int32(it0))
        m = jax.device_get(m)
        rows += plog.chunk_rows(m, i + 1, it0 + config.eval_every, time.time() - t_start)
        pd.DataFrame(rows).to_csv(metrics_path, index=False)
        if bar is not None:
            bar.set_postfix(labels=int(np.mean(m["labels_used"])), steps=int(m["env_steps"][0]),
                            gt_return=f"{np.mean(m['eval_gt_return']):.1f}",
                            success=f"{np.mean(m['eval_success']):.2f}")
            bar.update(1)
    if bar is not None:
        bar.close()

    df = pd.DataFrame(rows)
    final = df[df["chunk"] == df["chunk"].max()]
    env_name = config.env if isinstance(config.env, str) else type(program.env).__name__
    summary = {
        "env": env_name, "learner": config.learner, "reward_source": config.reward_source,
        "num_seeds": n, "num_envs": config.num_envs, "env_steps": int(final["env_steps"].iloc[0]),
        "labels_used": float(final["labels_used"].mean()), "label_budget": config.feedback.budget,
        "final_gt_return": float(final["eval_gt_return"].mean()),
        "final_gt_return_std": float(final["eval_gt_return"].std(ddof=0)),
        "final_success": float(final["eval_success"].mean()),
        "final_success_std": float(final["eval_success"].std(ddof=0)),
        "random_gt_return": random_return,
        "random_success": float(np.mean(random_eval["success"])),
        "device": jax.devices()[0].device_kind, "jax_version": jax.__version__,
        "wall_s": round(time.time() - t_start, 2),
    }
    if config.reward_source == "ground_truth":
        summary["labels_used"] = 0.0
    plog.write_json(os.path.join(out_dir, "summary.json"), summary)
    title = (f"{env_name} {config.learner} ({config.reward_source} reward, "
             f"{summary['labels_used']:.0f} labels), {n} seeds")
    plog.plot_curves(df, os.path.join(out_dir, "curve.png"), random_return, title)
    return RunResult(out_dir=out_dir, summary=summary, metrics=df, state=state)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc="train", unit="chunk", dynamic_ncols=True)
