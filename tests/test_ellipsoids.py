"""Concentration ellipsoids: fitting recovers a known ellipsoid, membership and the overlap rule."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.reduce import first_argmin


def uniform_in_ellipsoid(rng, n, centre, shape):
    """Uniform samples in {x : (x-c)^T shape^-1 (x-c) <= 1} (direction x radius^(1/m))."""
    m = centre.size
    d = rng.normal(size=(n, m))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(size=(n, 1)) ** (1.0 / m)
    return centre + (d * r) @ np.linalg.cholesky(shape).T


def make(means, covs, rank=None):
    means = jnp.asarray(means, jnp.float32)
    covs = jnp.asarray(covs, jnp.float32)
    whiten = jnp.linalg.inv(jnp.linalg.cholesky(covs))
    k = means.shape[0]
    return E.Ellipsoids(
        mean=means,
        cov=covs,
        whiten=whiten,
        active=jnp.ones(k, bool),
        rank=jnp.zeros(k, jnp.int32) if rank is None else jnp.asarray(rank, jnp.int32),
    )


@pytest.mark.parametrize("m", [2, 5])
def test_fit_to_uniform_samples_recovers_the_boundary(m):
    rng = np.random.default_rng(m)
    a = rng.normal(size=(m, m))
    shape = a @ a.T + m * np.eye(m)  # the true ellipsoid's matrix
    centre = rng.normal(size=m) * 10
    pts = uniform_in_ellipsoid(rng, 200_000, centre, shape)
    mean, cov, whiten, ok = E.fit(
        jnp.asarray(pts, jnp.float32), jnp.ones(len(pts), bool), scale=np.ones(m), ridge=0.0
    )
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(mean), centre, atol=0.05 * np.sqrt(np.diag(shape)).max())
    # Boundary (x-mu)^T Sigma^-1 (x-mu) = m + 2  <=>  shape matrix (m + 2) Sigma.
    np.testing.assert_allclose(
        (m + 2) * np.asarray(cov), shape, rtol=0.03, atol=0.03 * np.abs(shape).max()
    )
    # Points on the true boundary sit at Delta = m + 2 of the fitted ellipsoid.
    ell = make(mean[None], cov[None])
    d = rng.normal(size=(50, m))
    d /= np.sqrt(np.einsum("ni,ij,nj->n", d, np.linalg.inv(shape), d))[:, None]
    surface = centre + d
    deltas = np.asarray(E.mahalanobis_batch(ell, jnp.asarray(surface, jnp.float32)))[:, 0]
    np.testing.assert_allclose(deltas, m + 2, rtol=0.05)


def test_whitened_distance_matches_the_precision_form():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(3, 5, 5))
    covs = a @ a.transpose(0, 2, 1) + np.eye(5)
    means = rng.normal(size=(3, 5))
    x = rng.normal(size=(7, 5))
    ells = make(means, covs)
    got = np.asarray(E.mahalanobis_batch(ells, jnp.asarray(x, jnp.float32)))
    want = np.einsum("nki,kij,nkj->nk", x[:, None] - means, np.linalg.inv(covs), x[:, None] - means)
    np.testing.assert_allclose(got, want, rtol=1e-3)


def test_degenerate_clusters_are_guarded():
    pts = jnp.zeros((3, 5))  # fewer points than needed
    *_, ok = E.fit(pts, jnp.ones(3, bool), scale=np.ones(5))
    assert not bool(ok)
    pts = jnp.asarray(np.random.default_rng(0).normal(size=(100, 5)), jnp.float32).at[:, 2].set(4.0)
    mean, cov, whiten, ok = E.fit(pts, jnp.ones(100, bool), scale=np.ones(5) * 10, ridge=1e-3)
    assert bool(ok) and np.all(np.isfinite(np.asarray(whiten)))
    assert float(cov[2, 2]) == pytest.approx((1e-3 * 10) ** 2, rel=1e-3)  # the ridge, not zero
    masked = E.fit(pts, jnp.zeros(100, bool), scale=np.ones(5))
    assert not bool(masked[3])


def test_overlap_rule_picks_the_smaller_mahalanobis_distance():
    # A wide and a narrow ellipsoid both contain x, which is nearer the narrow one's
    # centre in Euclidean terms but nearer the wide one's in Mahalanobis terms.
    ells = make([[0.0, 0.0], [1.0, 0.0]], [np.eye(2) * 100.0, np.eye(2) * 1.0])
    x = jnp.array([0.6, 0.0])
    delta = np.asarray(E.mahalanobis(ells, x))
    assert np.all(delta <= 4.0) and delta[0] < delta[1]
    slot, inside = E.classify(ells, x)
    assert bool(inside) and int(slot) == 0
    x = jnp.array([1.0, 0.1])  # at the narrow centre: the narrow one wins
    assert int(E.classify(ells, x)[0]) == 1


def test_lower_rank_owns_overlaps_and_outside_points_take_the_nearest():
    ells = make([[0.0, 0.0], [0.5, 0.0]], [np.eye(2) * 4.0, np.eye(2) * 4.0], rank=[2, 1])
    slot, inside = E.classify(ells, jnp.array([0.0, 0.0]))  # nearer slot 0, but slot 1 ranks first
    assert bool(inside) and int(slot) == 1
    slot, inside = E.classify(ells, jnp.array([-40.0, 0.0]))
    assert not bool(inside) and int(slot) == 0
    slot, inside = E.classify(ells, jnp.array([40.0, 0.0]))  # not the first slot by default
    assert not bool(inside) and int(slot) == 1


def test_inactive_slots_are_ignored_and_compact_keeps_the_union():
    ells = make([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]], [np.eye(2)] * 3)
    ells = ells.replace(active=jnp.array([False, True, True]))
    assert not bool(E.inside_any(ells, jnp.array([0.0, 0.0])))
    small = E.compact(ells, 2)
    pts = jnp.asarray(np.random.default_rng(0).uniform(-5, 25, size=(500, 2)), jnp.float32)
    np.testing.assert_array_equal(
        np.asarray(E.inside_any_batch(small, pts)), np.asarray(E.inside_any_batch(ells, pts))
    )


@pytest.mark.parametrize("k", [1, 2, 8, 72])
def test_first_argmin_is_argmin_on_ties_infinities_and_nans(k):
    """`reduce.first_argmin`, which classify and method 2's nearest datum use, gives jnp.argmin's
    index in every case they meet: ties (the first minimum), inactive slots at inf, rows all
    inf, NaN (the first NaN), and a validity mask (the first free slot, 0 when full).
    Mutations caught: the last of tied minima kept (a max of the indices), NaN not handled."""
    rng = np.random.default_rng(k)
    v = rng.integers(0, 4, size=(512, k)).astype(np.float32)  # few values: many ties
    v[rng.random(v.shape) < 0.2] = np.inf
    v[::7] = np.inf
    v[3::11, rng.integers(0, k)] = np.nan
    v[5::13, ::2], v[5::13, 1::2] = -0.0, 0.0  # signed zeros tie
    got = np.asarray(jax.jit(jax.vmap(first_argmin))(jnp.asarray(v)))
    np.testing.assert_array_equal(got, np.asarray(jnp.argmin(jnp.asarray(v), axis=-1)))
    assert got.dtype == np.int32
    valid = rng.random((64, k)) < 0.7  # method 2's first free slot: argmin of a validity mask
    valid[::5] = True  # full: slot 0, as argmin gives
    free = jax.jit(lambda m: first_argmin(m.astype(jnp.float32)))(jnp.asarray(valid))
    np.testing.assert_array_equal(np.asarray(free), np.asarray(jnp.argmin(valid, axis=-1)))
