"""envs.render / envs.save_video, run in a subprocess per GL backend.

MuJoCo picks its offscreen GL backend from MUJOCO_GL when its GL module is
first imported, so a fresh interpreter tries each backend (MUJOCO_GL if set,
then egl, then osmesa); the test skips, naming the missing system packages,
when none works.  egl works on CPU hosts through Mesa (libegl1 + libegl-mesa0,
llvmpipe); osmesa needs libosmesa6.
"""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
T, H, W = 3, 48, 64

_SCRIPT = rf"""
import json, os, sys
import jax
jax.config.update("jax_platforms", "cpu")
import numpy as np
import envs
from PIL import Image

env = envs.make("arm_pick_place")
# Three resets (different cube / goal placements) used as a 3-frame sequence.
states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), {T}))
frames = envs.render(env, states, width={W}, height={H}, camera="front")
single = envs.render(env, jax.tree.map(lambda x: x[0], states), width={W}, height={H}, camera="top")
listed = envs.render(env, [jax.tree.map(lambda x: x[i], states) for i in range({T})], width={W}, height={H},
                     camera="front")
path = sys.argv[1]
envs.save_video(frames, path, fps=25)
with Image.open(path) as gif:
    n_gif = gif.n_frames
print("RESULT", json.dumps(dict(
    shape=list(frames.shape), dtype=str(frames.dtype), single=list(single.shape),
    listed_equal=bool((listed == frames).all()), mean=float(frames.mean()),
    frames_differ=bool((frames[0] != frames[1]).any()), gif_frames=n_gif)))
"""


def _try_backend(backend, path):
    env = dict(os.environ, MUJOCO_GL=backend, PYTHONPATH=ROOT)
    if backend == "egl":
        env.setdefault("PYOPENGL_PLATFORM", "egl")
    elif backend == "osmesa":
        env.setdefault("PYOPENGL_PLATFORM", "osmesa")
    proc = subprocess.run([sys.executable, "-c", _SCRIPT, path], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    for line in proc.stdout.splitlines():
        if line.startswith("RESULT "):
            return json.loads(line[len("RESULT "):]), ""
    return None, (proc.stderr or proc.stdout)[-600:]


def test_render_and_save_gif(tmp_path):
    backends = [b for b in (os.environ.get("MUJOCO_GL"), "egl", "osmesa") if b]
    errors = {}
    for backend in dict.fromkeys(backends):
        result, err = _try_backend(backend, str(tmp_path / f"{backend}.gif"))
        if result is not None:
            break
        errors[backend] = err
    else:
        pytest.skip("no offscreen GL backend for mujoco.Renderer (install the Debian packages "
                    f"libegl1 libegl-mesa0 for MUJOCO_GL=egl, or libosmesa6 for osmesa): {errors}")
    assert result["shape"] == [T, H, W, 3] and result["dtype"] == "uint8"
    assert result["single"] == [1, H, W, 3]
    assert result["listed_equal"]
    assert result["frames_differ"], "different cube placements should render differently"
    assert 5.0 < result["mean"] < 250.0, "frames are blank"
    assert result["gif_frames"] == T
