"""Query videos: a segment's render states (``human.program``) drawn as frames — MuJoCo's
offscreen renderer through ``envs.render`` (``MUJOCO_GL=egl`` or ``osmesa``, set before mujoco is
imported, as ``pbrl render`` does) or the planar top view of ``pbrl_jax.report.render.draw_planar`` for
point_mass — and encoded as WebM/VP8 with PyAV (plays in every browser, no plugin). Host code."""

from __future__ import annotations

import os
import types
from typing import Any

import numpy as np

CODEC = "libvpx"  # VP8 in WebM
PIX_FMT = "yuv420p"


def segment_frames(env: Any, states: dict[str, np.ndarray], width: int, height: int,
                   camera: str | int = "front") -> np.ndarray:
    """uint8 frames ``[H, height, width, 3]`` of one segment's render states ``{field: [H, ...]}``."""
    if hasattr(env, "mj_model"):
        import envs

        model = env.mj_model
        cams = [model.camera(i).name for i in range(model.ncam)]
        cam = camera if not isinstance(camera, str) or camera in cams else -1
        return envs.render(env, types.SimpleNamespace(**states), width=width, height=height, camera=cam)
    from pbrl_jax.report.render import draw_planar

    return draw_planar(states, width, height)


def write_webm(frames: np.ndarray, path: str, fps: float) -> None:
    """Encode uint8 frames ``[T, H, W, 3]`` (H, W even) as a WebM/VP8 file, atomically (a temporary
    file renamed when complete, so the server never sends half a video; a failed write removes it
and raises as it was: an ``OSError`` for a full disk)."""
    import av

    frames = np.asarray(frames, np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[1] % 2 or frames.shape[2] % 2:
        raise ValueError(f"frames must be [T, H, W, 3] uint8 with even H and W, got {frames.shape}")
    tmp = path + ".part"
    try:
        with av.open(tmp, mode="w", format="webm") as container:
            stream = container.add_stream(CODEC, rate=round(fps))
            stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], PIX_FMT
            stream.options = {"crf": "10", "b": "1M", "deadline": "realtime"}
            for f in frames:
                for packet in stream.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
        os.replace(tmp, path)
    except BaseException:  # a full disk, say (av.error.OSError): no half video is left behind
        if os.path.lexists(tmp):
            os.remove(tmp)
        raise


def read_frames(path: str) -> np.ndarray:
    """Decode a video file to uint8 frames ``[T, H, W, 3]`` (tests)."""
    import av

    with av.open(path) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])
