"""Small factorisations on CPU run as XLA ops, not jaxlib 0.10's LAPACK kernels, which can deadlock
XLA's CPU thread pool (sensorseg_jax/linalg.py): method 1's ellipsoid fit (Cholesky + triangular
solve) and method 2's local-model solve (LU) included, and they cannot hang under load."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax import linalg
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import local_models as lm

LAPACK = re.compile(r'custom_call_target="[^"]*(potrf|trsm|getrf|lapack)', re.I)


def _jaxlib_before_0_11() -> bool:
    """The criterion of linalg.lapack_can_deadlock, written independently: the installed
    distribution's version (not jaxlib.__version__), compared as release numbers."""
    from importlib.metadata import version

    release = re.match(r"(\d+)\.(\d+)", version("jaxlib"))
    return (int(release[1]), int(release[2])) < (0, 11)


OLD_JAXLIB = _jaxlib_before_0_11()


@pytest.mark.parametrize(
    "version, can_deadlock",
    [
        ("0.10.2", True),
        ("0.10.0", True),
        ("0.4.38", True),
        ("0.9.9", True),
        ("0.10.2.dev20250101", True),
        ("0.11.0", False),
        ("0.11.2", False),
        ("0.12.1", False),
        ("1.0.0", False),
        ("1.2", False),
    ],
)
def test_lapack_can_deadlock_before_jaxlib_0_11_only(version, can_deadlock):
    assert linalg.lapack_can_deadlock(version) is can_deadlock


def test_the_package_installs_the_lowering_on_import():
    assert linalg._installed is OLD_JAXLIB
    from sensorseg_jax.scenes import cpu_linalg

    assert cpu_linalg is linalg  # the old name


@pytest.mark.skipif(not OLD_JAXLIB, reason="jaxlib >= 0.11: LAPACK kept")
def test_method1_fit_and_method2_solve_compile_without_lapack_and_match_numpy():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(16, 40, 5)).astype(np.float32) * np.array(
        [1, 10, 100, 0.1, 3], np.float32
    )
    mask = rng.random((16, 40)) < 0.7
    fit = jax.jit(jax.vmap(lambda p, m: E.fit(p, m, jnp.ones(5))))
    assert not LAPACK.findall(fit.lower(pts, mask).compile().as_text())
    mean, cov, whiten, ok = (np.asarray(a) for a in fit(pts, mask))
    for k in range(16):  # W cov W^T = I, W lower triangular
        assert np.allclose(
            whiten[k] @ cov[k].astype(np.float64) @ whiten[k].T, np.eye(5), atol=2e-4
        )
        assert np.allclose(np.triu(whiten[k], 1), 0)

    g = rng.normal(size=(32, 6, 6)).astype(np.float32)
    G = g @ np.swapaxes(g, -1, -2)
    H = rng.normal(size=(32, 6, 5)).astype(np.float32)
    solve = jax.jit(lambda G, H: lm._solve(G, H, 1e-3, jnp.zeros_like(H)))
    assert not LAPACK.findall(solve.lower(G, H).compile().as_text())
    want = np.linalg.solve(G.astype(np.float64) + 1e-3 * np.eye(6), H.astype(np.float64))
    assert np.allclose(np.asarray(solve(G, H)), want, rtol=1e-3, atol=1e-3)
    # pivoting: a matrix that needs row swaps (zero leading entry)
    P = np.array([[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 1.0]], np.float32)
    x = np.asarray(jax.jit(jnp.linalg.solve)(P, np.eye(3, dtype=np.float32)))
    assert np.allclose(x, np.linalg.inv(P.astype(np.float64)), atol=1e-5)


# Far past a sweep: a sweep's method 1 fit is one vmapped Cholesky over 8 actions x (configs x seeds)
# points, a few hundred matrices per call. Here: 8 independent fits and 8 independent LU solves of
# 8192 matrices each in one program (XLA may run them all at once), called from 4 Python threads at
# the same time, on 2 CPU threads. With jaxlib 0.10.2's LAPACK kernels the Cholesky half of this
# hangs for good at 0 % CPU (measured on the 2-core dev machine: killed after 120 s; 3 s with the
# XLA lowering); the subprocess timeout turns a hang into a failure instead of a stuck CI job.
STRESS = textwrap.dedent("""
    import os, sys, threading, time
    cpus = sorted(os.sched_getaffinity(0))[:2]
    os.sched_setaffinity(0, cpus)            # before jax starts XLA's thread pool
    import jax, jax.numpy as jnp, numpy as np
    from sensorseg_jax.methods import ellipsoids as E
    from sensorseg_jax.methods import local_models as lm

    B, NPAR, N, M = 8192, 8, 12, 5
    def program(points, masks, grams, rhs):
        total = 0.0
        for i in range(NPAR):
            mean, cov, whiten, ok = jax.vmap(lambda p, m: E.fit(p, m, jnp.ones(M)))(points[i], masks[i])
            total = total + whiten.sum()
            total = total + lm._solve(grams[i], rhs[i], 1e-3, jnp.zeros_like(rhs[i])).sum()
        return total
    f = jax.jit(program)
    rng = np.random.default_rng(0)
    points = jnp.asarray(rng.normal(size=(NPAR, B, N, M)), jnp.float32)
    masks = jnp.asarray(rng.random((NPAR, B, N)) < 0.8)
    g = rng.normal(size=(NPAR, B, M + 1, M + 1)).astype(np.float32)
    grams = jnp.asarray(g @ np.swapaxes(g, -1, -2))
    rhs = jnp.asarray(rng.normal(size=(NPAR, B, M + 1, M)), jnp.float32)
    f(points, masks, grams, rhs).block_until_ready()
    t0 = time.perf_counter()
    def work():
        for _ in range(5):
            f(points, masks, grams, rhs).block_until_ready()
    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    print(f"ok {len(cpus)} cpus, 20 calls of {2 * NPAR} x {B} factorisations in {time.perf_counter() - t0:.1f} s")
""")


@pytest.mark.slow
def test_many_concurrent_vmapped_fits_on_two_threads_do_not_hang():
    root = Path(__file__).resolve().parents[1]
    env = {
        **os.environ,
        "JAX_PLATFORMS": "cpu",
        "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""),
    }
    try:
        run = subprocess.run(
            [sys.executable, "-c", STRESS], env=env, capture_output=True, text=True, timeout=600
        )
    except subprocess.TimeoutExpired:
        pytest.fail(
            "concurrent vmapped factorisations did not finish in 600 s (LAPACK thread-pool deadlock?)"
        )
    assert run.returncode == 0 and run.stdout.startswith("ok"), run.stdout + run.stderr[-3000:]
