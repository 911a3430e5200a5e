"""Concentration ellipsoids (Cramer 1951): the states of method 1.

A cluster of m-dimensional vectors is modelled as the uniform distribution inside
the ellipsoid (x - mu)^T Sigma^-1 (x - mu) = m + 2, where mu and Sigma are the
cluster's mean and covariance: that ellipsoid has exactly this mean and covariance.

Degenerate clusters (guard): a cluster with fewer than `min_points` (>= m + 1)
points gives no ellipsoid, and Sigma gets a ridge (ridge * feature_scale)^2 on its
diagonal so an axis with zero variance (e.g. a feature that is constant in the
cluster) stays invertible: the ellipsoid is then thin, not infinite.

Distances use the whitening matrix W = chol(Sigma)^-1, Delta = |W x - W mu|^2, so
many points against many ellipsoids is one matrix product (no per-pair solves).
Each ellipsoid has a `rank` (method 1: its stage): where ellipsoids of different
rank overlap, the lowest rank owns the vector; within a rank the smallest Delta.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.reduce import first_argmin


@pytree_dataclass
class Ellipsoids:
    """K slots of ellipsoids; inactive slots are ignored everywhere."""

    mean: jnp.ndarray  # f32[K, m]
    cov: jnp.ndarray  # f32[K, m, m]
    whiten: jnp.ndarray  # f32[K, m, m], W = chol(cov)^-1, so W cov W^T = I
    active: jnp.ndarray  # bool[K]
    rank: jnp.ndarray  # i32[K], lower rank wins overlaps (method 1: the stage)

    @property
    def dim(self) -> int:
        return self.mean.shape[-1]

    @property
    def boundary(self) -> float:
        return self.dim + 2.0


def empty(capacity: int, dim: int) -> Ellipsoids:
    # Made in numpy and device_put: jnp.zeros / jnp.eye / jnp.asarray outside a trace each
    # compile a small XLA program (0.05-1 s apiece, below the persistent cache's threshold).
    eye = jax.device_put(np.broadcast_to(np.eye(dim, dtype=np.float32), (capacity, dim, dim)))
    return Ellipsoids(
        mean=jax.device_put(np.zeros((capacity, dim), np.float32)),
        cov=eye,
        whiten=eye,
        active=jax.device_put(np.zeros(capacity, bool)),
        rank=jax.device_put(np.zeros(capacity, np.int32)),
    )


def fit(points, mask, scale, ridge: float = 1e-3, min_points: int | None = None):
    """Masked mean and unbiased covariance of `points[mask]`; returns (mean, cov, whiten, ok)."""
    m = points.shape[-1]
    min_points = m + 1 if min_points is None else max(min_points, m + 1)
    w = mask.astype(points.dtype)
    n = jnp.sum(w)
    mean = jnp.sum(points * w[:, None], axis=0) / jnp.maximum(n, 1.0)
    centred = (points - mean) * w[:, None]
    cov = centred.T @ centred / jnp.maximum(n - 1.0, 1.0)
    cov = cov + jnp.diag((ridge * jnp.asarray(scale, points.dtype)) ** 2)
    ok = n >= min_points
    whiten = jax.scipy.linalg.solve_triangular(jnp.linalg.cholesky(cov), jnp.eye(m), lower=True)
    return mean, cov, whiten, ok


def mahalanobis(ells: Ellipsoids, x):
    """Delta_j = (x - mu_j)^T Sigma_j^-1 (x - mu_j) for every slot j (inf where inactive).

    Written for XLA on CPU, where it runs inside every batched rollout tick: one matmul of
    the stacked whitening matrices, and the squares summed feature by feature (a reduction
    over the short last axis is an unvectorised loop there: this is 6x faster at 16 slots).
    """
    K, m, _ = ells.whiten.shape
    z = (ells.whiten.reshape(K * m, m) @ x).reshape(K, m) - jnp.einsum(
        "kij,kj->ki", ells.whiten, ells.mean
    )
    delta = z[:, 0] * z[:, 0]
    for i in range(1, m):
        delta = delta + z[:, i] * z[:, i]
    return jnp.where(ells.active, delta, jnp.inf)


def inside_any(ells: Ellipsoids, x):
    return jnp.any(mahalanobis(ells, x) <= ells.boundary)


def classify(ells: Ellipsoids, x):
    """(slot, inside): the owner of x.

    Among ellipsoids containing x the lowest rank wins, then the smallest Delta
    (the paper's overlap rule); a vector inside none gets the nearest ellipsoid by
    Delta, with inside=False.
    """
    delta = mahalanobis(ells, x)
    inside = delta <= ells.boundary
    score = jnp.where(inside, ells.rank.astype(delta.dtype) * 1e6 + delta, jnp.inf)
    any_inside = jnp.any(inside)
    slot = first_argmin(jnp.where(any_inside, score, delta))
    return slot, any_inside


MIN_COMPACT_SIZE = 16  # the smallest compact size: a build's first stages share one compiled shape


def compact_size(ells: Ellipsoids) -> int:
    """The number of active slots rounded up to a power of two, at least MIN_COMPACT_SIZE
    (host-side): a compact size that keeps the number of distinct compiled shapes small (each
    size compiles the construction's stage again, ~10-30 s on a 2-core CPU). For ellipsoids
    stacked over a batch, the largest member's: one shape serves the whole batch."""
    most = int(np.max(np.sum(np.asarray(ells.active), axis=-1)))
    return max(MIN_COMPACT_SIZE, 1 << max(most - 1, 0).bit_length())


def host_or_traced(*arrays):
    """numpy for concrete arrays (host-side glue: the same integers, and no small XLA program
    compiled per call), jax.numpy under a trace (jit, vmap)."""
    return jnp if any(isinstance(a, jax.core.Tracer) for a in arrays) else np


def take(a, order):
    """`a[order]`: on the host for concrete arrays (a copy, the same bits), else a gather."""
    if host_or_traced(a, order) is np:
        return jax.device_put(np.asarray(a)[np.asarray(order)])
    return a[order]


def compact_order(ells: Ellipsoids, size: int):
    """Slot indices with the active ones first, cut to `size`."""
    xp = host_or_traced(ells.active)
    return xp.argsort(~xp.asarray(ells.active), stable=True)[:size].astype(xp.int32)


def compact(ells: Ellipsoids, size: int) -> Ellipsoids:
    """The active slots first, cut to `size` slots: a cheaper zone with the same union."""
    order = compact_order(ells, size)
    return jax.tree.map(lambda a: take(a, order), ells)


# Batched versions: many points against many ellipsoids.
mahalanobis_batch = jax.vmap(mahalanobis, in_axes=(None, 0))
classify_batch = jax.vmap(classify, in_axes=(None, 0))
inside_any_batch = jax.vmap(inside_any, in_axes=(None, 0))
