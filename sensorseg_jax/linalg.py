"""Small factorisations on CPU as plain XLA ops, not jaxlib's LAPACK kernels.

Why: jaxlib 0.10's CPU LAPACK kernels (potrf, trsm, getrf, ...) split a batch over
XLA's intra-op thread pool and block until the pieces finish. When XLA runs as many
independent such calls at once as the pool has threads (2 on a 2-core machine), every
thread waits for work queued behind it and the program hangs for good, at 0 % CPU.
MJX calls batched Cholesky factorisations and solves several times per physics step
(mass matrix, Newton Hessian, implicit integrator), and a `python -m experiments.table1
--scene mjx --smoke` run hung that way (all threads idle in `ParallelBatchMap`). Method 1
fits its ellipsoids with a vmapped Cholesky and triangular solve
(`methods.ellipsoids.fit`), method 2 its local models with a vmapped LU solve
(`methods.local_models`); eight independent jitted Cholesky + solve calls on 8192
5 x 5 matrices each hang the same way on 2 cores (tests/test_linalg.py has the stress
test). jaxlib 0.11.2 compiles that parallel path out, but 0.10.2 is the newest jaxlib
offered here; until then this module lowers `cholesky`, `triangular_solve` and `lu` of
small real matrices (n <= MAX_N) on CPU to elementwise XLA code: Cholesky and
triangular solves unrolled, LU as jax's own pivoted loop (`lax.linalg._lu_python`, the
same partial pivoting as LAPACK's getrf). That is also faster for the 12 x 12 matrices
of the MJX scene (4.0 ms vs 5.4 ms for 4096 of them here). Larger or complex matrices
keep jaxlib's lowering. The results agree with LAPACK's to rounding (not bit for bit).

`install()` is idempotent and process-wide (lowering rules are global); `import
sensorseg_jax` calls it, so every computation of the package sees it. Only computations
traced after it see the new lowering. (`sensorseg_jax.scenes.cpu_linalg` is this module
under its old name.)
"""

from __future__ import annotations

import functools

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
            s = s - c * c[..., j : j + 1]
        cols.append(jnp.where(rows >= j, s / jnp.sqrt(s[..., j : j + 1]), 0.0))
    return jnp.stack(cols, axis=-1)


def triangular_solve_unrolled(a, b, *, left_side, lower, transpose_a, conjugate_a, unit_diagonal):
    """`lax.linalg.triangular_solve` for real a[..., m, m] by substitution (reads one triangle)."""
    del conjugate_a  # real only
    if not left_side:  # x op(a) = b  <=>  op(a)^T x^T = b^T
        x = triangular_solve_unrolled(
            a,
            jnp.swapaxes(b, -1, -2),
            left_side=True,
            lower=lower,
            transpose_a=not transpose_a,
            conjugate_a=False,
            unit_diagonal=unit_diagonal,
        )
        return jnp.swapaxes(x, -1, -2)
    m = a.shape[-1]
    t = jnp.swapaxes(a, -1, -2) if transpose_a else a  # the matrix actually solved with
    forward = lower != transpose_a
    xs = [None] * m
    for i in range(m) if forward else range(m - 1, -1, -1):
        r = b[..., i, :]
        for k in range(i) if forward else range(i + 1, m):
            r = r - t[..., i, k, None] * xs[k]
        xs[i] = r if unit_diagonal else r / t[..., i, i, None]
    return jnp.stack(xs, axis=-2)


def _small_real(aval) -> bool:
    return aval.shape[-1] <= MAX_N and np.issubdtype(aval.dtype, np.floating)


def lapack_can_deadlock(jaxlib_version: str) -> bool:
    """jaxlib before 0.11 runs its CPU LAPACK kernels through the thread pool that can deadlock."""
    return tuple(int(v) for v in jaxlib_version.split(".")[:2]) < (0, 11)


def install() -> None:
    """Use the XLA lowerings on CPU for small real matrices (jaxlib < 0.11 only)."""
    global _installed
    import jaxlib
    from jax._src.interpreters import mlir
    from jax._src.lax import linalg

    if _installed or not lapack_can_deadlock(jaxlib.__version__):
        return
    chol_fast = mlir.lower_fun(cholesky_unrolled, multiple_results=False)
    trsm_fast = mlir.lower_fun(triangular_solve_unrolled, multiple_results=False)
    lu_fast = mlir.lower_fun(linalg._lu_python, multiple_results=True)
    chol_lapack, trsm_lapack = linalg._cholesky_cpu_lowering, linalg._triangular_solve_cpu_lower
    lu_lapack = functools.partial(linalg._lu_cpu_gpu_lowering, target_name_prefix="cpu")

    def cholesky_rule(ctx, x):
        rule = chol_fast if _small_real(ctx.avals_in[0]) else chol_lapack
        return rule(ctx, x)

    def triangular_solve_rule(ctx, a, b, **params):
        rule = trsm_fast if _small_real(ctx.avals_in[0]) else trsm_lapack
        return rule(ctx, a, b, **params)

    def lu_rule(ctx, x):
        aval = ctx.avals_in[0]
        square = aval.shape[-1] == aval.shape[-2]
        rule = lu_fast if square and _small_real(aval) else lu_lapack
        return rule(ctx, x)

    mlir.register_lowering(linalg.cholesky_p, cholesky_rule, platform="cpu")
    mlir.register_lowering(linalg.lu_p, lu_rule, platform="cpu")
    mlir.register_lowering(linalg.triangular_solve_p, triangular_solve_rule, platform="cpu")
    _installed = True


__all__ = [
    "install",
    "lapack_can_deadlock",
    "cholesky_unrolled",
    "triangular_solve_unrolled",
    "MAX_N",
]
