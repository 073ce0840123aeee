"""``pbrl_jax.train(config)``: trains ``config.num_seeds`` runs at once (one vmapped, jitted
program, the runs sharded over every device) in chunks of ``eval_every`` iterations; between
chunks the host draws progress and writes the run directory. The host loop itself is
``sweep.run_batch`` (a train is a sweep with an empty grid). Not jittable (the host wrapper)."""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import jax
import ml_collections
import numpy as np
import pandas as pd

from pbrl_jax import checkpoint
from pbrl_jax import logging as plog
from pbrl_jax.config import ConfigError, hparams_from_config, validate
from pbrl_jax.sweep import config_json, resume_inputs, run_batch, seed_keys, stack_hparams


@dataclasses.dataclass
class RunResult:
    out_dir: str
    summary: dict[str, Any]
    metrics: pd.DataFrame  # one row per evaluation per seed
    state: Any  # final TrainState, leading axis = seed


def default_out_dir(config) -> str:
    env_name = config.env if isinstance(config.env, str) else type(config.env).__name__
    return os.path.join("runs", f"{env_name}-{config.learner}-{time.strftime('%Y%m%d-%H%M%S')}")


def train(config: ml_collections.ConfigDict | None = None, env: Any = None, out_dir: str | None = None,
          progress: bool = True, resume: str | None = None) -> RunResult:
    """Train ``config.num_seeds`` seeds of ``config`` at once and write the run directory.

    The same machinery as ``pbrl_jax.sweep`` with an empty grid (one host loop, one compiled
    program per static config, runs sharded over every device): seed ``s`` here is seed ``s``
    of a sweep of ``config``. The run directory gets ``config.json``, ``metrics.csv`` (rewritten
    after every chunk), ``summary.json``, ``curve.png`` and ``checkpoints/`` (orbax; every
    ``config.checkpoint_every`` chunks and at the end: ``pbrl render`` and ``resume`` read it).

    Args:
      config: a config from ``pbrl_jax.default_config()`` or a ``configs/*.py`` file; with
        ``resume``, None (the checkpoint's) or the same config (host fields may differ).
      env: optional brax ``Env`` instance to train on instead of ``envs.make(config.env)``.
      out_dir: run directory; default ``config.out`` or ``runs/<env>-<learner>-<time>``
        (resuming: the resumed directory).
      progress: draw a progress bar.
      resume: a run directory: continue from its latest complete checkpoint (exactly: the
        result equals the uninterrupted run's, see ``sweep.run_batch``).
    """
    t_start = time.time()
    saved = None
    if resume is not None:
        config, _, _, saved = resume_inputs(resume, "train", config, None, None)
        out_dir = out_dir or checkpoint.run_directory(resume)
    if config is None:
        raise ConfigError("train needs a config (or resume=DIR)")
    validate(config)  # before anything is written or traced
    out_dir = out_dir or config.out or default_out_dir(config)
    os.makedirs(out_dir, exist_ok=True)
    plog.write_json(os.path.join(out_dir, "config.json"), config.to_dict())

    n = config.num_seeds
    hps = stack_hparams([hparams_from_config(config)] * n)
    metrics_path = os.path.join(out_dir, "metrics.csv")
    write = lambda rows: _seed_table(rows).to_csv(metrics_path, index=False)
    meta = {"kind": "train", "config": config_json(config), "grid": {}, "seeds": n}
    batch = run_batch(config, env, hps, np.asarray(seed_keys(config, n)), progress=progress,
                      desc="train", on_chunk=write, t_start=t_start, out_dir=out_dir, meta=meta,
                      resume_from=saved)
    df = _seed_table(batch.rows)
    df.to_csv(metrics_path, index=False)
    random_return = float(np.mean(batch.random["random_gt_return"]))

    last = df[df["chunk"] == df["chunk"].max()]
    final = last[~last["diverged"]] if (~last["diverged"]).any() else last  # diverged seeds left out
    env_name = config.env if isinstance(config.env, str) else type(env or config.env).__name__
    summary = {
        "env": env_name, "learner": config.learner, "reward_source": config.reward_source,
        "num_seeds": n, "num_envs": config.num_envs, "env_steps": int(final["env_steps"].iloc[0]),
        "labels_used": float(final["labels_used"].mean()), "label_budget": config.feedback.budget,
        "final_gt_return": float(final["eval_gt_return"].mean()),
        "final_gt_return_std": float(final["eval_gt_return"].std(ddof=0)),
        "final_success": float(final["eval_success"].mean()),
        "final_success_std": float(final["eval_success"].std(ddof=0)),
        "random_gt_return": random_return,
        "random_success": float(np.mean(batch.random["random_success"])),
        "device": batch.info["device"], "num_devices": batch.info["num_devices"],
        "jax_version": jax.__version__, "compile_s": batch.info["compile_s"],
        "wall_s": round(time.time() - t_start, 2),
        "diverged_seeds": [d["run"] for d in batch.info["diverged"]],
        **{k: v for k, v in batch.info.items() if k.startswith("checkpoint")},
    }
    if saved is not None:
        summary["wall_s"] = batch.info["wall_s"]  # across the interrupted and the resumed process
        summary["resumed_from_chunk"] = batch.info["resumed_from_chunk"]
    if config.reward_source == "ground_truth":
        summary["labels_used"] = 0.0
    plog.write_json(os.path.join(out_dir, "summary.json"), summary)
    title = (f"{env_name} {config.learner} ({config.reward_source} reward, "
             f"{summary['labels_used']:.0f} labels), {n} seeds")
    plog.plot_curves(df, os.path.join(out_dir, "curve.png"), random_return, title)
    return RunResult(out_dir=out_dir, summary=summary, metrics=df, state=batch.state)


def _seed_table(rows: pd.DataFrame) -> pd.DataFrame:
    """A batch's rows as the run directory's metrics table: run ``r`` is seed ``r``."""
    rows = rows.rename(columns={"run": "seed"})
    head = ["chunk", "iteration", "seed", "wall_s"]
    return rows[head + [c for c in rows.columns if c not in head]]




def resume(path: str, env: Any = None, progress: bool = True):
    """Continue the train or sweep checkpointed in ``path`` (its directory or ``checkpoints``)
    from its latest complete checkpoint: ``RunResult`` for a train, ``Results`` for a sweep."""
    kind = checkpoint.read_meta(path).get("kind")
    if kind == "sweep":
        from pbrl_jax.sweep import sweep

        return sweep(env=env, progress=progress, resume=path)
    return train(env=env, progress=progress, resume=path)


# --- rendering a trained policy ------------------------------------------------------------------
def load_run_state(path: str, run: int = 0, env: Any = None):
    """(config, program, state of run ``run``) from the latest checkpoint of a run or sweep
    directory. A run directory's run ``r`` is seed ``r``; a sweep's is row ``r`` of runs.csv."""
    from pbrl_jax.config import config_from_dict
    from pbrl_jax.learners import make_train

    step = checkpoint.latest_step(path)
    if step is None:
        raise ConfigError(f"no complete checkpoint in {checkpoint.directory(path)!r}: train with an "
                          "output directory first (every train writes a final checkpoint)")
    meta = checkpoint.read_meta(path, step)
    config = config_from_dict(meta["config"])
    num_runs = meta["num_runs"]
    if not 0 <= run < num_runs:
        raise ConfigError(f"run {run} is not in {path!r}: it holds runs 0 … {num_runs - 1}")
    program = make_train(config, env)
    hps = stack_hparams([hparams_from_config(config)] * num_runs)
    keys = np.zeros((num_runs, 2), np.uint32)
    target = jax.eval_shape(jax.vmap(program.init), keys, jax.tree.map(np.asarray, hps))
    state = checkpoint.restore(path, {"state": target, "hp": hps, "keys": keys}, step)["state"]
    return config, program, jax.tree.map(lambda x: x[run], state)


def policy_episode(program, agent_state, key: jax.Array, length: int):
    """One episode of the deterministic policy (``agent.mean_action``) from ``env.reset(key)``:
    the env states ``[length + 1, ...]`` (reset state first) and the ground-truth return."""
    import jax.numpy as jnp

    env = program.env

    def step(s, _):
        action = jnp.clip(program.agent.mean_action(agent_state, s.obs[None])[0], -1.0, 1.0)
        nxt = env.step(s, action)
        return nxt, (nxt, nxt.reward)

    first = env.reset(key)
    _, (states, rewards) = jax.jit(lambda s: jax.lax.scan(step, s, None, length))(first)
    states = jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, states)
    return states, float(rewards.sum())


def render_run(path: str, seed: int = 0, out: str | None = None, width: int = 320, height: int = 240,
               camera: str | int = "front", fps: float = 25.0) -> tuple[str, float, int]:
    """Roll out run ``seed``'s deterministic policy from the run's latest checkpoint for one
    episode and write it as a GIF (default ``<path>/seed<seed>.gif``). MuJoCo envs are drawn by
    ``envs.render`` (an offscreen GL backend: ``MUJOCO_GL=egl`` before mujoco is imported);
    envs without a MuJoCo model whose ``pipeline_state`` has ``pos`` and ``goal`` (point_mass)
    are drawn as a 2-D top view. Returns (GIF path, ground-truth return of the episode, number
    of frames: the reset state and one per step; the GIF merges identical consecutive frames)."""
    import envs

    config, program, state = load_run_state(path, seed)
    states, ret = policy_episode(program, state.agent, jax.random.PRNGKey(seed), config.episode_length)
    if hasattr(program.env, "mj_model"):
        cams = [program.env.mj_model.camera(i).name for i in range(program.env.mj_model.ncam)]
        frames = envs.render(program.env, states, width=width, height=height,
                             camera=camera if camera in cams or not isinstance(camera, str) else -1)
    else:
        frames = draw_planar(states.pipeline_state, width, height)
    out = out or os.path.join(checkpoint.run_directory(path), f"seed{seed}.gif")
    envs.save_video(frames, out, fps=fps)
    return out, ret, len(frames)


def draw_planar(pipeline_state, width: int, height: int) -> np.ndarray:
    """Top-view frames ``[T, H, W, 3]`` of a planar env with ``pos``/``goal`` ``[T, 2]`` in
    [-1, 1]² (point_mass): the goal as a green disc, the point as a blue one, its trail grey."""
    from PIL import Image, ImageDraw

    if not isinstance(pipeline_state, dict) or not {"pos", "goal"} <= set(pipeline_state):
        raise ConfigError("this env has neither a MuJoCo model (envs.render) nor a planar pos/goal "
                          "state to draw")
    pos, goal = np.asarray(pipeline_state["pos"]), np.asarray(pipeline_state["goal"])
    to_px = lambda p: ((p[0] + 1) / 2 * (width - 1), (1 - p[1]) / 2 * (height - 1))
    radius = max(2, min(width, height) // 40)
    frames = []
    for t in range(len(pos)):
        img = Image.new("RGB", (width, height), (245, 245, 245))
        draw = ImageDraw.Draw(img)
        if t:
            draw.line([to_px(p) for p in pos[: t + 1]], fill=(170, 170, 170), width=1)
        for p, color in ((goal[t], (40, 170, 60)), (pos[t], (40, 80, 200))):
            x, y = to_px(p)
            draw.ellipse([x - radius, y - radius, x + radius, y + radius], fill=color)
        frames.append(np.asarray(img))
    return np.stack(frames).astype(np.uint8)
