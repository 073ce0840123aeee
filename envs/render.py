"""Host-side rendering of env states with `mujoco.Renderer` (not jittable).

The offscreen GL backend is MuJoCo's choice from the MUJOCO_GL environment
variable, which must be set before mujoco is first imported: `egl` on GPU
machines (and on CPU hosts with Mesa's libEGL, which renders with llvmpipe),
`osmesa` on CPU hosts with libosmesa6, `glfw` with a display.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

# The mjx.Data fields copied into mujoco.MjData before mj_forward; together
# they fix every pose the renderer draws.
_STATE_FIELDS = ("qpos", "qvel", "mocap_pos", "mocap_quat", "ctrl")


def _as_stacked_data(states: Any) -> dict[str, np.ndarray]:
    """{field: array [T, ...]} from one brax State / mjx.Data, a State with a
    leading time axis, or a sequence of either."""
    if isinstance(states, Sequence) and not hasattr(states, "qpos"):
        parts = [_as_stacked_data(s) for s in states]
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    data = getattr(states, "pipeline_state", states)
    out = {}
    for field in _STATE_FIELDS:
        value = getattr(data, field, None)
        if value is not None:
            out[field] = np.asarray(value)
    qpos = out["qpos"]
    if qpos.ndim == 1:
        out = {k: v[None] for k, v in out.items()}
    elif qpos.ndim != 2:
        raise ValueError(
            f"render expects states with qpos [T, nq] (got {qpos.shape}); index a batch first, "
            "e.g. jax.tree.map(lambda x: x[:, 0], states)")
    return out


def render(env: Any, states: Any, width: int = 320, height: int = 240,
           camera: str | int = -1) -> np.ndarray:
    """Renders `states` of `env` to uint8 frames [T, height, width, 3].

    Args:
      env: an env with `mj_model` (every MJX env of this package).
      states: a brax State (or mjx.Data) whose leaves have a leading time axis
        [T, ...] (e.g. stacked by lax.scan), a single unbatched one, or a
        sequence of either.  Batched rollouts: select one env first.
      width, height: pixels; at most the model's offscreen buffer
        (<visual><global offwidth/offheight>, 640 x 480 in the arm scenes).
      camera: a camera name of the model (the arm scenes have 'front' and
        'top') or id; -1 is MuJoCo's default free camera.
    """
    model = env.mj_model
    stacked = _as_stacked_data(states)
    data = mujoco.MjData(model)
    frames = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        for t in range(stacked["qpos"].shape[0]):
            for field, value in stacked.items():
                getattr(data, field)[...] = value[t]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            frames.append(renderer.render().copy())
    return np.stack(frames).astype(np.uint8)


def save_video(frames: np.ndarray, path: str | os.PathLike, fps: float = 25.0) -> None:
    """Writes uint8 frames [T, H, W, 3] as an animated GIF at `path` (Pillow,
    a dependency of matplotlib)."""
    from PIL import Image

    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"frames must be [T, H, W, 3] uint8, got {frames.shape}")
    images = [Image.fromarray(f) for f in frames]
    images[0].save(os.fspath(path), save_all=True, append_images=images[1:],
                   duration=max(1, round(1000.0 / fps)), loop=0)
