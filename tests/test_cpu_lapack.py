"""envs/_cpu_lapack.py: on CPU with jaxlib 0.10, batched ``cholesky`` / ``triangular_solve``
are lowered as LAPACK calls over slices small enough that jaxlib runs each on the calling
thread, so they cannot deadlock XLA's thread pool; the results are jax's own, bit for bit."""

import os
import re
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax._src.interpreters import mlir
from jax._src.lax import linalg

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, REPO)

import envs  # noqa: E402, F401  (installs the sliced lowerings)
from envs import _cpu_lapack  # noqa: E402

N = 11  # arm_push's mass matrix is 11 x 11: jaxlib's potrf cost 11³ // 3 = 443
needs_patch = pytest.mark.skipif(not _cpu_lapack._installed,
                                 reason="this jaxlib's CPU LAPACK kernels do not fan out")


def spd(key, batch, n=N):
    a = jax.random.normal(key, (*batch, n, n))
    return a @ jnp.swapaxes(a, -1, -2) + n * jnp.eye(n)


def lapack_calls(fn, *args):
    """(target, operand batch size) of every LAPACK custom call in ``fn``'s lowering."""
    text = jax.jit(fn).lower(*args).as_text()
    calls = re.findall(r"custom_call @(lapack_\w+)\(.*?: \(tensor<([0-9x]+)x\w+>", text)
    return [(target, int(np.prod([int(d) for d in shape.split("x")[:-2]])))
            for target, shape in calls]


def test_affected_jaxlib_versions():
    assert _cpu_lapack.affected("0.10.0") and _cpu_lapack.affected("0.10.2")
    assert not _cpu_lapack.affected("0.9.2") and not _cpu_lapack.affected("0.11.0")
    assert _cpu_lapack._installed == _cpu_lapack.affected()
    # jaxlib's rule (lapack_kernels.cc): a call of batch × cost ≥ 2e5 fans out
    assert _cpu_lapack.cholesky_cost(jax.ShapeDtypeStruct((5, N, N), jnp.float32)) == 443
    assert _cpu_lapack.slice_size(443) == 451 and 451 * 443 < 200_000 <= 452 * 443
    assert _cpu_lapack.slice_size(10**6) == 1


@needs_patch
def test_big_batches_are_lowered_in_slices_jaxlib_runs_inline():
    x = spd(jax.random.key(0), (2, 512))  # two batch dims, 1024 matrices
    calls = lapack_calls(jnp.linalg.cholesky, x)
    assert [t for t, _ in calls] == ["lapack_spotrf_ffi"] * 3
    assert [b for _, b in calls] == [451, 451, 122]
    # a small batch is one call, as jax lowers it
    assert lapack_calls(jnp.linalg.cholesky, x[0, :64]) == [("lapack_spotrf_ffi", 64)]
    # trsm's cost: m·k·m on the left (11·4·11 = 484 → slices of 413), m·k·k on the right
    a, b = jnp.tril(x[0]), jnp.ones((512, N, 4))
    left = lambda a, b: linalg.triangular_solve(a, b, left_side=True, lower=True)  # noqa: E731
    assert lapack_calls(left, a, b) == [("lapack_strsm_ffi", 413), ("lapack_strsm_ffi", 99)]
    right = lambda a, b: linalg.triangular_solve(a, b, left_side=False, lower=True)  # noqa: E731
    assert lapack_calls(right, a, jnp.ones((512, 4, N))) == [("lapack_strsm_ffi", 413),
                                                              ("lapack_strsm_ffi", 99)]


@needs_patch
def test_sliced_results_are_jax_own_bit_for_bit(monkeypatch):
    x = spd(jax.random.key(1), (1000,))
    b = jax.random.normal(jax.random.key(2), (1000, N, 4))
    chol = lambda x: jnp.linalg.cholesky(x)  # noqa: E731
    solve = lambda a, b: linalg.triangular_solve(a, b, left_side=True, lower=True)  # noqa: E731
    sliced_l = jax.jit(chol)(x)
    sliced_s = jax.jit(solve)(sliced_l, b)
    # jax's own lowerings, one LAPACK call each (one call alone cannot deadlock)
    for prim, entry in _cpu_lapack.ORIGINAL_RULES.items():
        monkeypatch.setitem(mlir._platform_specific_lowerings["cpu"], prim, entry)
    whole_l = jax.jit(lambda x: jnp.linalg.cholesky(x))(x)
    whole_s = jax.jit(lambda a, b: linalg.triangular_solve(a, b, left_side=True, lower=True))(
        sliced_l, b)
    assert lapack_calls(lambda x: jnp.linalg.cholesky(x), x) == [("lapack_spotrf_ffi", 1000)]
    np.testing.assert_array_equal(np.asarray(sliced_l), np.asarray(whole_l))
    np.testing.assert_array_equal(np.asarray(sliced_s), np.asarray(whole_s))
    # and in the right order: numpy's Cholesky of every matrix
    np.testing.assert_allclose(np.asarray(sliced_l), np.linalg.cholesky(np.asarray(x)),
                               rtol=1e-4, atol=1e-4)


HANGS_UNPATCHED = """
import sys
sys.path.insert(0, {repo!r})
import jax, jax.numpy as jnp
import envs
keys = jax.random.split(jax.random.key(0), 4)
xs = [(lambda a: a @ jnp.swapaxes(a, -1, -2) + 11 * jnp.eye(11))(
    jax.random.normal(k, (1024, 11, 11))) for k in keys]
f = jax.jit(lambda *xs: [jnp.linalg.cholesky(x) for x in xs])
for _ in range(100):
    jax.block_until_ready(f(*xs))
print("done")
"""


@needs_patch
def test_concurrent_batched_choleskys_finish():
    """Four independent Choleskys of 1024 matrices: without the slicing this hangs on a
    2-core machine (jax 0.10.2, every try); with more cores than concurrent calls it would not
    hang either way, so the lowering test above is the one with teeth there."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(HANGS_UNPATCHED.format(repo=REPO))],
                          capture_output=True, text=True, timeout=300, cwd=REPO,
                          env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert proc.returncode == 0 and proc.stdout.strip().endswith("done"), proc.stderr[-2000:]
