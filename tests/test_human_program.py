"""The human-mode learner and its videos: the render pool holds the physics states of exactly the
pool's segments, the learner's iteration is PrefPPO's, select/record_and_fit are the session's
pieces, and segments render (MuJoCo offscreen, planar) and encode to WebM."""

import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import FUSION_EMITTERS

from pbrl_jax.feedback.session import Labels
from pbrl_jax.human.program import HumanPrefPPO
from pbrl_jax.human.video import read_frames, segment_frames, write_webm

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def human(tiny):
    program = HumanPrefPPO(tiny.config, tiny.program.env)
    return program, jax.jit(program.iteration, compiler_options=FUSION_EMITTERS)  # the pools compared bitwise


def test_render_pool_holds_the_states_of_the_pool_segments(tiny, human):
    program, iteration = human
    assert program.layout.fields == (("goal", (2,)), ("pos", (2,)), ("vel", (2,)))  # point_mass
    ts = program.init(jax.random.PRNGKey(3), tiny.hparams)
    for it in range(2):
        ts, _ = iteration(ts, tiny.hparams, jnp.int32(it))
    x, r = np.asarray(ts.pool.x), np.asarray(ts.render_pool.x)
    assert int(ts.render_pool.count) == int(ts.pool.count) == 16
    np.testing.assert_array_equal(np.asarray(ts.render_pool.valid), np.asarray(ts.pool.valid))
    # point_mass obs = [pos, vel, goal]: the states cut are those of the very segments in the pool
    np.testing.assert_array_equal(r[..., 2:4], x[..., 0:2])
    np.testing.assert_array_equal(r[..., 4:6], x[..., 2:4])
    np.testing.assert_array_equal(r[..., 0:2], x[..., 4:6])


def test_select_then_record_and_fit_is_the_feedback_session(tiny, human):
    program, iteration = human
    ts = program.init(jax.random.PRNGKey(4), tiny.hparams)
    ts, _ = iteration(ts, tiny.hparams, jnp.int32(0))
    ts1, q = jax.jit(program.select)(ts, jnp.int32(0))
    q_len = tiny.config.feedback.queries_per_session
    assert q.pairs.shape[0] == q_len and bool(q.asked.all())  # budget 12 ≥ 5: every query asked
    np.testing.assert_array_equal(np.asarray(q.pairs), np.asarray(ts.pool.x)[np.asarray(q.index)])
    y = jnp.array([0.0, 1.0, 0.5, 0.0, 1.0])
    labelled = jnp.array([True, True, True, False, True])  # query 3 skipped: still counts
    labels = Labels(y=y, labelled=labelled)
    ts2, m = jax.jit(program.record_and_fit)(ts1, tiny.hparams, q, labels, jnp.int32(0))
    assert int(ts2.labels_used) == 5 and int(ts2.prefs.size) == 5
    np.testing.assert_array_equal(np.asarray(ts2.prefs.mask[:5]), np.asarray(labelled))
    np.testing.assert_array_equal(np.asarray(ts2.prefs.label[:4])[[0, 1, 2]], [0.0, 1.0, 0.5])
    assert np.isfinite(float(m["reward_loss"]))


def test_webm_round_trip_and_planar_frames(tiny):
    states = {"pos": np.array([[-0.5, 0.0], [0.0, 0.0], [0.5, 0.0]]), "goal": np.zeros((3, 2)),
              "vel": np.zeros((3, 2))}
    frames = segment_frames(tiny.program.env, states, 64, 48)
    assert frames.shape == (3, 48, 64, 3) and frames.dtype == np.uint8
    assert not np.array_equal(frames[0], frames[2])  # the point moved
    path = os.path.join(os.environ.get("TMPDIR", "/tmp"), f"pbrl_test_{os.getpid()}.webm")
    write_webm(frames, path, fps=10)
    back = read_frames(path)
    os.remove(path)
    assert back.shape == frames.shape
    assert np.abs(back.astype(float) - frames).mean() < 8.0  # lossy VP8, but the same pictures
    with pytest.raises(ValueError, match="even"):
        write_webm(frames[:, :47], path, fps=10)


_MUJOCO = r"""
import numpy as np, envs
from pbrl_jax.human.video import segment_frames
env = envs.make("arm_reach")
qpos = np.zeros((2, env.mj_model.nq)); qpos[1, 1] = 1.2  # shoulder pitched
st = {"qpos": qpos, "mocap_pos": np.tile([[[0.4, 0.1, 0.2]]], (2, 1, 1)),
      "mocap_quat": np.tile([[[1.0, 0, 0, 0]]], (2, 1, 1))}
f = segment_frames(env, st, 64, 48)
print("RESULT", f.shape, f.dtype, int(np.abs(f[1].astype(int) - f[0]).sum() > 0))
"""


def test_mujoco_segment_renders_offscreen():
    """arm_reach segment states through envs.render (a fresh interpreter: MUJOCO_GL=egl must be
    set before mujoco is imported)."""
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "PYOPENGL_PLATFORM": "egl",
           "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu"}
    if env["MUJOCO_GL"] != "egl":
        env.pop("PYOPENGL_PLATFORM")
    out = subprocess.run([sys.executable, "-c", _MUJOCO], capture_output=True, text=True, env=env,
                         timeout=120)
    assert "RESULT (2, 48, 64, 3) uint8 1" in out.stdout, out.stderr[-2000:]
