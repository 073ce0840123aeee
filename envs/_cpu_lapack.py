"""jaxlib 0.10's batched LAPACK kernels on CPU, kept from deadlocking XLA's thread pool.

MJX factorises every env's mass matrix (and the Newton solver's Hessian) with
``jax.scipy.linalg.cho_factor`` / ``cho_solve``: under vmap, one LAPACK ``potrf`` / ``trsm``
custom call over the whole batch. jaxlib 0.10.0–0.10.2 splits such a call, once its work
(batch × a per-matrix FLOP estimate) reaches 2e5, into chunks scheduled on XLA's intra-op
thread pool, and the calling thread, itself a worker of that pool, blocks until they are done
(``ParallelBatchMap`` in ``jaxlib/cpu/lapack_kernels.cc``). When XLA runs as many such calls at
once as the pool has threads, every worker waits for chunks that no free worker is left to
run: the program hangs for ever, using no CPU. On 2 cores that takes just two concurrent
calls; ``pbrl train`` of PrefPPO on arm_push with 4 seeds × 128 envs hung this way in 5 runs
of 5 (``benchmarks/results/cpu_pbrl_manip/README.md``); four independent Choleskys of 1024
11 × 11 matrices in one jitted function are enough (``tests/test_cpu_lapack.py``).
jaxlib's main branch no longer fans out in open-source builds (July 2026, after 0.10.2).

The remedy here: on CPU, with an affected jaxlib, ``cholesky`` and ``triangular_solve`` are
lowered as LAPACK calls over slices of the batch, each small enough that jaxlib runs it on the
calling thread. The matrices go through the same LAPACK routine one by one as before, so every
result is the same, bit for bit; the slices are independent ops that XLA may still run in
parallel. GPU lowerings and other jaxlib versions are untouched. jaxlib's other batched
kernels (LU, QR, eigh, SVD, …) fan out the same way; neither MJX's step nor pbrl_jax calls
them, so they are left as they are. It is installed when ``envs`` is imported (``install()``
is idempotent).
"""

from __future__ import annotations

import math

import jax.numpy as jnp
from jax._src.interpreters import mlir
from jax._src.lax import linalg

# jaxlib 0.10.2's GetLapackBatchChunkSize: a call whose batch × cost reaches this fans out.
MIN_WORK_PER_TASK = 200_000
AFFECTED = ((0, 10, 0), (0, 11, 0))  # jaxlib versions [from, to) whose CPU kernels fan out

_installed = False
ORIGINAL_RULES: dict = {}  # primitive -> jax's own CPU lowering entry, once install() replaced it


def affected(version: str | None = None) -> bool:
    """Whether this jaxlib's batched CPU LAPACK kernels can deadlock (``version``: jaxlib's)."""
    if version is None:
        import jaxlib

        version = jaxlib.__version__
    parts = tuple(int("".join(c for c in p if c.isdigit()) or 0) for p in version.split(".")[:3])
    return AFFECTED[0] <= parts < AFFECTED[1]


def slice_size(cost_per_matrix: int) -> int:
    """Matrices per LAPACK call such that jaxlib runs it inline: slice × cost < 2e5."""
    return max(1, (MIN_WORK_PER_TASK - 1) // max(1, cost_per_matrix))


def _complex_factor(dtype) -> int:
    return 3 if jnp.issubdtype(dtype, jnp.complexfloating) else 1


def cholesky_cost(aval) -> int:
    """jaxlib's FLOP estimate of one ``potrf`` (n³ / 3, × 3 for complex)."""
    n = aval.shape[-1]
    return n * n * n // 3 * _complex_factor(aval.dtype)


def triangular_solve_cost(b_aval, left_side: bool) -> int:
    """jaxlib's FLOP estimate of one ``trsm`` of ``b`` [m, k]: m·k·(m if left else k)."""
    m, k = b_aval.shape[-2:]
    return m * k * (m if left_side else k) * _complex_factor(b_aval.dtype)


def _batch(aval) -> int:
    return math.prod(aval.shape[:-2])


def _sliced(fn, operands, size):
    """``fn`` over the flattened leading batch of every operand, ``size`` matrices at a time."""
    batch_shape = operands[0].shape[:-2]
    flat = [x.reshape((-1, *x.shape[-2:])) for x in operands]
    n = flat[0].shape[0]
    outs = [fn(*(x[i:i + size] for x in flat)) for i in range(0, n, size)]
    out = jnp.concatenate(outs, axis=0)
    return out.reshape((*batch_shape, *out.shape[-2:]))


def _cholesky_rule(original):
    def rule(ctx, operand):
        aval, = ctx.avals_in
        size = slice_size(cholesky_cost(aval))
        if _batch(aval) <= size:
            return original(ctx, operand)
        return mlir.lower_fun(lambda x: _sliced(linalg.cholesky_p.bind, [x], size),
                              multiple_results=False)(ctx, operand)
    return rule


def _triangular_solve_rule(original):
    def rule(ctx, a, b, **params):
        _, b_aval = ctx.avals_in
        size = slice_size(triangular_solve_cost(b_aval, params["left_side"]))
        if _batch(b_aval) <= size or ctx.avals_in[0].shape[:-2] != b_aval.shape[:-2]:
            return original(ctx, a, b, **params)
        solve = lambda x, y: linalg.triangular_solve_p.bind(x, y, **params)  # noqa: E731
        return mlir.lower_fun(lambda x, y: _sliced(solve, [x, y], size),
                              multiple_results=False)(ctx, a, b)
    return rule


def install() -> bool:
    """Register the sliced CPU lowerings if this jaxlib needs them; returns whether they are in
    place."""
    global _installed
    if _installed:
        return True
    if not affected():
        return False
    cpu_rules = mlir._platform_specific_lowerings["cpu"]
    for prim, wrap in ((linalg.cholesky_p, _cholesky_rule),
                       (linalg.triangular_solve_p, _triangular_solve_rule)):
        entry = cpu_rules.get(prim)
        if entry is None:  # this jax lowers it another way: nothing to slice
            continue
        ORIGINAL_RULES[prim] = entry
        mlir.register_lowering(prim, wrap(entry.rule), platform="cpu", inline=entry.inline)
    _installed = True
    return True


install()
