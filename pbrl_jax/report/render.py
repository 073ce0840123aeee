"""Rendering a trained policy: one run's state from a run or sweep directory's newest intact
checkpoint (``checkpoint.newest_intact``, as ``--resume`` reads it, a broken newer one skipped
with the reason; ``restore.restore_runs``), one deterministic episode, and a GIF of it (``pbrl
render``). Host code around one jitted episode."""

from __future__ import annotations

import os
import sys
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from pbrl_jax.config import ConfigError, config_from_dict
from pbrl_jax.engine import checkpoint, run_io
from pbrl_jax.engine.restore import restore_runs
from pbrl_jax.learners import make_train


def load_run_state(path: str, run: int = 0, env: Any = None, say=None, doing: str = "load"):
    """(config, program, state of run ``run``) from the newest intact checkpoint of a run or sweep
    directory (``checkpoint.newest_intact``: a newer one that does not read whole is skipped,
    saying why through ``say``, default stderr, under ``doing``). A run directory's run ``r`` is
    seed ``r``; a sweep's is row ``r`` of runs.csv. No intact checkpoint: ``ConfigError``."""
    config, program, state, step, skipped = _load(path, run, env, say, doing)
    if skipped:
        (say or _stderr)(f"pbrl: {doing}: using checkpoint {step} "
                         f"({os.path.join(checkpoint.directory(path), str(step))}), the newest intact one")
    return config, program, state


def _load(path, run, env, say, doing):
    """``load_run_state``'s (config, program, state), the step of the checkpoint read and
    whether a newer one was skipped."""
    found = checkpoint.newest_intact(path, say=say, doing=doing)
    if found is None:
        raise ConfigError(f"no complete checkpoint in {checkpoint.directory(path)!r}: train with an "
                          "output directory first (every train writes a final checkpoint)")
    step, meta = found["step"], found["meta"]
    config = config_from_dict(meta["config"])
    num_runs = meta["num_runs"]
    if not 0 <= run < num_runs:
        raise ConfigError(f"run {run} is not in {path!r}: it holds runs 0 … {num_runs - 1}")
    program = make_train(config, env)
    state, _, _ = restore_runs(path, step, program, num_runs, arrays=found["arrays"])
    return config, program, jax.tree.map(lambda x: x[run], state), step, bool(found["skipped"])


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def policy_episode(program, agent_state, key: jax.Array, length: int):
    """One episode of the deterministic policy (``agent.mean_action``) from ``env.reset(key)``:
    the env states ``[length + 1, ...]`` (reset state first) and the ground-truth return."""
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
               camera: str | int = "front", fps: float = 25.0, say=None) -> tuple[str, float, int]:
    """Roll out run ``seed``'s deterministic policy from the run's newest intact checkpoint for
    one episode and write it as a GIF (default ``<path>/seed<seed>.gif``). Which checkpoint is
    said through ``say`` (default stderr), with any newer one skipped and why; a GIF that cannot
    be written is ``run_io.RunIOError`` (nothing but the GIF is written). MuJoCo envs are drawn by
    ``envs.render`` (an offscreen GL backend: ``MUJOCO_GL=egl`` before mujoco is imported);
    envs without a MuJoCo model whose ``pipeline_state`` has ``pos`` and ``goal`` (point_mass)
    are drawn as a 2-D top view. Returns (GIF path, ground-truth return of the episode, number
    of frames: the reset state and one per step; the GIF merges identical consecutive frames)."""
    import envs

    if out is not None and not out.lower().endswith(".gif"):
        raise ConfigError(f"--out must name a .gif file (a render writes an animated GIF), got {out!r}")
    say = say or _stderr
    config, program, state, step, skipped = _load(path, seed, None, say, "render")
    say(f"pbrl: render: checkpoint {step} ({os.path.join(checkpoint.directory(path), str(step))})"
        + (", the newest intact one" if skipped else ""))
    states, ret = policy_episode(program, state.agent, jax.random.PRNGKey(seed), config.episode_length)
    if hasattr(program.env, "mj_model"):
        cams = [program.env.mj_model.camera(i).name for i in range(program.env.mj_model.ncam)]
        frames = envs.render(program.env, states, width=width, height=height,
                             camera=camera if camera in cams or not isinstance(camera, str) else -1)
    else:
        frames = draw_planar(states.pipeline_state, width, height)
    out = out or os.path.join(checkpoint.run_directory(path), f"seed{seed}.gif")
    with run_io.writing(f"the video {os.path.basename(out)}", out, kept="the run directory as it was "
                        "(a render writes only its video)", on_failure=lambda: _remove_partial(out)):
        envs.save_video(frames, out, fps=fps)
    return out, ret, len(frames)


def _remove_partial(path: str) -> None:
    """A video file left half written (not a device such as /dev/full)."""
    if os.path.isfile(path):
        os.remove(path)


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
