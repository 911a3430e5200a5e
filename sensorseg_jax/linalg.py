"""Small Cholesky and triangular solves on CPU as plain XLA ops, not jaxlib's LAPACK kernels.

Why: jaxlib 0.10's CPU LAPACK kernels (potrf, trsm, ...) split a batch over XLA's
intra-op thread pool and block until the pieces finish. When XLA runs as many
independent such calls at once as the pool has threads (2 on a 2-core machine), every
thread waits for work queued behind it and the program hangs for good. MJX calls
batched Cholesky factorisations and solves several times per physics step (mass
matrix, Newton Hessian, implicit integrator), and a `python -m experiments.table1
--scene mjx --smoke` run hung that way (all threads idle in `ParallelBatchMap`).
jaxlib 0.11.2 compiles that parallel path out; until then this module lowers
`cholesky` and `triangular_solve` of small real matrices (n <= MAX_N) on CPU to
unrolled elementwise XLA code, which is also faster for the 12 x 12 matrices of the
MJX scene (4.0 ms vs 5.4 ms for 4096 of them here). Larger or complex matrices keep
jaxlib's lowering.

`install()` is idempotent and process-wide (lowering rules are global); the MJX scene
calls it on import. Only computations traced after it see the new lowering.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

MAX_N = 32
_installed = False


def cholesky_unrolled(a):
    """Lower Cholesky factor of the lower triangle of a[..., n, n] (upper part zero)."""
    n = a.shape[-1]
    rows = jnp.arange(n)
    cols = []
    for j in range(n):
        s = a[..., :, j]
        for c in cols:
            s = s - c * c[..., j:j + 1]
        cols.append(jnp.where(rows >= j, s / jnp.sqrt(s[..., j:j + 1]), 0.0))
    return jnp.stack(cols, axis=-1)


def triangular_solve_unrolled(a, b, *, left_side, lower, transpose_a, conjugate_a, unit_diagonal):
    """`lax.linalg.triangular_solve` for real a[..., m, m] by substitution (reads one triangle)."""
    del conjugate_a   # real only
    if not left_side:   # x op(a) = b  <=>  op(a)^T x^T = b^T
        x = triangular_solve_unrolled(a, jnp.swapaxes(b, -1, -2), left_side=True, lower=lower,
                                      transpose_a=not transpose_a, conjugate_a=False,
                                      unit_diagonal=unit_diagonal)
        return jnp.swapaxes(x, -1, -2)
    m = a.shape[-1]
    t = jnp.swapaxes(a, -1, -2) if transpose_a else a   # the matrix actually solved with
    forward = lower != transpose_a
    xs = [None] * m
    for i in (range(m) if forward else range(m - 1, -1, -1)):
        r = b[..., i, :]
        for k in (range(i) if forward else range(i + 1, m)):
            r = r - t[..., i, k, None] * xs[k]
        xs[i] = r if unit_diagonal else r / t[..., i, i, None]
    return jnp.stack(xs, axis=-2)


def _small_real(aval) -> bool:
    return aval.shape[-1] <= MAX_N and np.issubdtype(aval.dtype, np.floating)


def install() -> None:
    """Use the unrolled lowerings on CPU for small real matrices (jaxlib < 0.11 only)."""
    global _installed
    import jaxlib
    from jax._src.interpreters import mlir
    from jax._src.lax import linalg

    if _installed or tuple(int(v) for v in jaxlib.__version__.split(".")[:2]) >= (0, 11):
        return
    chol_fast = mlir.lower_fun(cholesky_unrolled, multiple_results=False)
    trsm_fast = mlir.lower_fun(triangular_solve_unrolled, multiple_results=False)
    chol_lapack, trsm_lapack = linalg._cholesky_cpu_lowering, linalg._triangular_solve_cpu_lower

    def cholesky_rule(ctx, x):
        rule = chol_fast if _small_real(ctx.avals_in[0]) else chol_lapack
        return rule(ctx, x)

    def triangular_solve_rule(ctx, a, b, **params):
        rule = trsm_fast if _small_real(ctx.avals_in[0]) else trsm_lapack
        return rule(ctx, a, b, **params)

    mlir.register_lowering(linalg.cholesky_p, cholesky_rule, platform="cpu")
    mlir.register_lowering(linalg.triangular_solve_p, triangular_solve_rule, platform="cpu")
    _installed = True


__all__ = ["install", "cholesky_unrolled", "triangular_solve_unrolled", "MAX_N"]
