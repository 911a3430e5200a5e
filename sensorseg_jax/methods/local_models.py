"""Method 2's data sets and local linear models (paper, "THE SECOND METHOD").

Coordinates. Every function here works in normalised sensor coordinates
z = x / scale, with `scale` the width of each feature's nominal range
(`scene.feature_scale`). The paper's weighted Euclidean norm |s_i - s_j| is then
the plain Euclidean norm of z: the weights are the inverse feature ranges, so a
distance of 0.1 is a tenth of a feature's range whatever its unit (px, or the
dimensionless goal orientation).

Fixed capacity. The data set is N slots with a `valid` mask and a region label
per datum; regions are the labels 0..R-1 (R <= region capacity). Everything is
pure jnp over fixed shapes, so a whole learner jits and vmaps.

* `add_datum`: the paper's merge rule. If |s_i - s_j| < eps and m_i = m_j for the
  nearest such datum i, then sdot_i <- (1 - beta) sdot_i + beta sdot_j; else s_j is
  registered as a new datum. Eviction rule when the capacity is full: the new
  observation is merged into the nearest datum of the same primitive however far
  it is (and dropped if there is none); both are counted in `overflow`.
* `fit_models`: sdot = A s + b per (region, primitive) by weighted least squares.
* `segment`: the paper's loop "fit; if the unbiased residual variance exceeds a
  threshold, divide the data in two by cluster analysis (2-means in the weighted
  norm) and fit again" (policy A), plus the reinforcement-signal split (policy B).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.reduce import first_argmin

_BIG = 1e30


@pytree_dataclass
class DataSet:
    """The data sets d_i = (m_i, s_i, sdot_i), N slots, plus what the learner keeps per datum."""

    s: jnp.ndarray  # f32[N, d] sensor vector (normalised)
    sdot: jnp.ndarray  # f32[N, d] its gradient per tick (normalised), running mean over merges
    m: jnp.ndarray  # i32[N] primitive
    region: jnp.ndarray  # i32[N] the region (state) the datum represents
    valid: jnp.ndarray  # bool[N] slot in use
    count: jnp.ndarray  # f32[N] observations merged into the datum (>= 1 when valid)
    observed: jnp.ndarray  # bool[N] every object was in view at s
    goal: jnp.ndarray  # f32[N] policy B: actions through the datum that ended in the goal
    other: jnp.ndarray  # f32[N] ... that ended anywhere else
    tag: jnp.ndarray  # i32[N] id of the last action that touched the datum
    overflow: jnp.ndarray  # i32 observations handled by the eviction rule (capacity full)

    @property
    def size(self):
        return jnp.sum(self.valid).astype(jnp.int32)


def empty_data(capacity: int, dim: int) -> DataSet:
    z = jnp.zeros
    return DataSet(
        s=z((capacity, dim)),
        sdot=z((capacity, dim)),
        m=z(capacity, jnp.int32),
        region=z(capacity, jnp.int32),
        valid=z(capacity, bool),
        count=z(capacity),
        observed=z(capacity, bool),
        goal=z(capacity),
        other=z(capacity),
        tag=jnp.full(capacity, -1, jnp.int32),
        overflow=jnp.int32(0),
    )


def sq_dists(points, q):
    """Squared (weighted = normalised) distances from every point to q.

    Summed one feature at a time: the vectorised axis is then the points, which runs
    about 4x faster on CPU than a reduction over the short feature axis.
    """
    return sum((points[..., k] - q[..., k]) ** 2 for k in range(points.shape[-1]))


def nearest(data: DataSet, q, mask=None, d2=None):
    """Index of the nearest valid datum (restricted to `mask`) and its squared distance.
    `d2`: the squared distances from q to every slot, when the caller has them already."""
    ok = data.valid if mask is None else data.valid & mask
    d2 = jnp.where(ok, sq_dists(data.s, q) if d2 is None else d2, _BIG)
    i = first_argmin(d2)  # argmin's own reduction is a scalar loop on CPU (sensorseg_jax.reduce)
    return i, d2[i]


def classify(data: DataSet, q, d2=None):
    """State of a sensor vector: the region of its nearest representative (0 with no data)."""
    i, _ = nearest(data, q, d2=d2)
    return jnp.where(jnp.any(data.valid), data.region[i], 0).astype(jnp.int32)


def add_datum(data: DataSet, s, sdot, m, region, observed, tag, eps, beta, enabled=True, d2=None):
    """The merge rule (module docstring). Returns (data, index touched or -1)."""
    same = data.valid & (data.m == m)
    j, d2 = nearest(data, s, data.m == m, d2)
    has_same = jnp.any(same)
    full = jnp.all(data.valid)
    merge = enabled & has_same & ((d2 < eps * eps) | full)
    register = enabled & ~merge & ~full
    free = first_argmin(data.valid.astype(jnp.float32))  # first free slot
    k = jnp.where(merge, j, free)

    def put(arr, value, when):
        return arr.at[k].set(jnp.where(when, value, arr[k]))

    touched = merge | register
    new = data.replace(
        s=put(data.s, s, register),
        sdot=put(
            data.sdot, jnp.where(merge, (1 - beta) * data.sdot[k] + beta * sdot, sdot), touched
        ),
        m=put(data.m, m, register),
        region=put(data.region, region, register),
        valid=put(data.valid, True, register),
        count=put(data.count, jnp.where(merge, data.count[k] + 1, 1.0), touched),
        observed=put(data.observed, observed, register),
        goal=put(data.goal, 0.0, register),
        other=put(data.other, 0.0, register),
        tag=put(data.tag, tag, touched),
        overflow=data.overflow + (enabled & full).astype(jnp.int32),
    )
    return new, jnp.where(touched, k, -1).astype(jnp.int32)


def label_outcome(data: DataSet, tag, goal, enabled=True, first_tag=None) -> DataSet:
    """Policy B bookkeeping: the action `tag` ended in the goal (or not); mark its data.
    With `first_tag`: the actions first_tag..tag (a whole trial) ended in the goal (or not).
    (A `cond`, so that one learner skips the pass over the data when nothing ended.)"""

    def mark(d):
        hit = d.valid & (
            (d.tag == tag) if first_tag is None else ((d.tag >= first_tag) & (d.tag <= tag))
        )
        g = jnp.asarray(goal, jnp.float32)
        return d.replace(goal=d.goal + hit * g, other=d.other + hit * (1.0 - g))

    return jax.lax.cond(jnp.asarray(enabled), mark, lambda d: d, data)


# --- local linear models ---------------------------------------------------------------


@pytree_dataclass
class LocalModels:
    """sdot = A s + b per (region, primitive); `var` is the unbiased residual variance."""

    A: jnp.ndarray  # f32[R, M, d, d]
    b: jnp.ndarray  # f32[R, M, d]
    n: jnp.ndarray  # f32[R, M] number of data behind each model
    var: jnp.ndarray  # f32[R, M]

    def predict(self, r, s):
        """Predicted gradient of every primitive in region r at s: f32[M, d]."""
        return jnp.einsum("mij,j->mi", self.A[r], s) + self.b[r]


def _design(s):
    return jnp.concatenate([s, jnp.ones(s.shape[:-1] + (1,), s.dtype)], axis=-1)


def _solve(G, H, ridge, prior):
    p = G.shape[-1]
    return jnp.linalg.solve(G + ridge * jnp.eye(p), H + ridge * prior)


def data_weights(data: DataSet, weight_cap):
    """Regression weight of a datum: the observations it summarises, capped at `weight_cap`
    (1 / beta is the memory of its running mean); 0 for empty slots."""
    return jnp.where(data.valid, jnp.minimum(data.count, weight_cap), 0.0)


def fit_models(
    data: DataSet,
    num_regions: int,
    num_primitives: int,
    ridge=1e-3,
    weight_cap=5.0,
    observed_only=False,
) -> LocalModels:
    """Weighted least squares of sdot on [s, 1] for every (region, primitive) at once.

    A small ridge pulls each regional model towards the primitive's global model
    (itself ridged towards 0), so a region with few data of a primitive still has
    a usable prediction for Eq. (3). Unbiased residual variance:
    var = (sum_i w_i |e_i|^2 / sum_i w_i) * n / (n - p), p = d + 1 parameters per
    output, n the number of data; 0 when n <= p (the model is not over-determined).
    `observed_only`: only the data with every object in view count (weight and n).
    """
    R, M = num_regions, num_primitives
    N, d = data.s.shape
    p = d + 1
    counted = data.valid & (data.observed | ~jnp.asarray(observed_only))
    w = jnp.where(counted, data_weights(data, weight_cap), 0.0)
    x = _design(data.s)
    xx = w[:, None, None] * x[:, :, None] * x[:, None, :]
    xy = w[:, None, None] * x[:, :, None] * data.sdot[:, None, :]
    m = jnp.where(data.valid, data.m, M)
    G0 = jax.ops.segment_sum(xx, m, M + 1)[:M]
    H0 = jax.ops.segment_sum(xy, m, M + 1)[:M]
    theta0 = _solve(G0, H0, ridge, jnp.zeros((M, p, d)))  # [M, p, d]
    seg = jnp.where(data.valid, data.region * M + data.m, R * M)
    G = jax.ops.segment_sum(xx, seg, R * M + 1)[:-1]
    H = jax.ops.segment_sum(xy, seg, R * M + 1)[:-1]
    theta = _solve(G, H, ridge, jnp.tile(theta0, (R, 1, 1)))  # [R*M, p, d]
    resid = data.sdot - jnp.einsum("np,npd->nd", x, theta[jnp.minimum(seg, R * M - 1)])
    sse = jax.ops.segment_sum(w * jnp.sum(resid**2, -1), seg, R * M + 1)[:-1]
    sw = jax.ops.segment_sum(w, seg, R * M + 1)[:-1]
    n = jax.ops.segment_sum(counted.astype(jnp.float32), seg, R * M + 1)[:-1]
    var = jnp.where(n > p, sse / jnp.maximum(sw, 1e-12) * n / jnp.maximum(n - p, 1.0), 0.0)
    theta = theta.reshape(R, M, p, d)
    return LocalModels(
        A=jnp.swapaxes(theta[:, :, :d, :], -1, -2),
        b=theta[:, :, d, :],
        n=n.reshape(R, M),
        var=var.reshape(R, M),
    )


# --- splitting ---------------------------------------------------------------------------


def two_means(points, mask, iters: int = 8):
    """2-means in the (normalised) Euclidean norm over the masked points.

    Deterministic start: the point farthest from the mean, then the point farthest
    from that one. Returns the two centres f32[2, d].
    """
    cnt = jnp.maximum(jnp.sum(mask), 1)
    mean = jnp.sum(jnp.where(mask[:, None], points, 0.0), 0) / cnt
    c0 = points[jnp.argmax(jnp.where(mask, sq_dists(points, mean), -1.0))]
    c1 = points[jnp.argmax(jnp.where(mask, sq_dists(points, c0), -1.0))]

    def lloyd(centres, _):
        to1 = sq_dists(points, centres[1]) < sq_dists(points, centres[0])
        new = []
        for side, c in ((~to1, centres[0]), (to1, centres[1])):
            sel = mask & side
            k = jnp.sum(sel)
            mu = jnp.sum(jnp.where(sel[:, None], points, 0.0), 0) / jnp.maximum(k, 1)
            new.append(jnp.where(k > 0, mu, c))
        return jnp.stack(new), None

    centres, _ = jax.lax.scan(lloyd, jnp.stack([c0, c1]), None, length=iters)
    return centres


def outcome_centres(data: DataSet, mask):
    """Policy B: centres of the data that led to the goal and of those that led elsewhere,
    each datum weighted by its fraction of goal (resp. other) outcomes."""
    tot = data.goal + data.other
    fg = jnp.where(mask & (tot > 0), data.goal / jnp.maximum(tot, 1e-12), 0.0)
    fo = jnp.where(mask & (tot > 0), data.other / jnp.maximum(tot, 1e-12), 0.0)
    cg = jnp.sum(fg[:, None] * data.s, 0) / jnp.maximum(jnp.sum(fg), 1e-12)
    co = jnp.sum(fo[:, None] * data.s, 0) / jnp.maximum(jnp.sum(fo), 1e-12)
    return jnp.stack([cg, co])


def goal_purity(data: DataSet, mask):
    """Fraction of goal outcomes among the outcomes recorded on the masked data."""
    g = jnp.sum(jnp.where(mask, data.goal, 0.0))
    o = jnp.sum(jnp.where(mask, data.other, 0.0))
    return g / jnp.maximum(g + o, 1e-12)


@pytree_dataclass
class SplitRule:
    """When and how `segment` divides a region (array fields: sweepable)."""

    var_threshold: float = 5e-3  # policy A: split while the residual variance exceeds this
    min_split_data: int = 16  # a model needs this many data (of its primitive) to be split
    min_child_data: int = 6  # each half of a split keeps at least this many (same primitive)
    purity_gap: float = 0.5  # policy B: goal fraction of the goal half minus the other half
    policy_b: bool = True  # use policy B at all
    ridge: float = 1e-3
    weight_cap: float = 5.0
    # Fit the models to the data with every object in view only. Under a memory, a remembered
    # object's change is the memory's own model, not a measurement: those data would dilute
    # policy A's residual test towards 0 (issue 24). False: every datum (the paper's).
    fit_observed: bool = False


@pytree_dataclass
class SegmentStats:
    splits_a: jnp.ndarray  # i32 policy A splits done
    splits_b: jnp.ndarray  # i32 policy B splits done
    refused: jnp.ndarray  # i32 candidate splits refused (a half too small or impure)
    capacity_hit: jnp.ndarray  # bool: a split was wanted but the region capacity was full


def split_candidates(data: DataSet, models: LocalModels, num_regions, rule: SplitRule):
    """Score per (region, primitive): > 1 for policy A (var / threshold + 1), in (0, 1] for
    policy B (mixed goal / elsewhere outcomes), 0 when no split is wanted."""
    R, M = models.n.shape
    active = (jnp.arange(R) < num_regions)[:, None]
    score_a = jnp.where(
        (models.n >= rule.min_split_data) & (models.var > rule.var_threshold),
        1.0 + models.var / rule.var_threshold,
        0.0,
    )
    seg = jnp.where(data.valid, data.region * M + data.m, R * M)
    g = jax.ops.segment_sum((data.goal > 0).astype(jnp.float32), seg, R * M + 1)[:-1].reshape(R, M)
    o = jax.ops.segment_sum((data.other > 0).astype(jnp.float32), seg, R * M + 1)[:-1].reshape(R, M)
    mixed = (g > 0) & (o > 0) & (models.n >= 2 * rule.min_child_data) & rule.policy_b
    score_b = jnp.where(mixed, jnp.minimum(g, o) / jnp.maximum(g + o, 1.0) + 0.5, 0.0)
    return jnp.where(active, jnp.where(score_a > 0, score_a, score_b), 0.0)


def segment(
    data: DataSet,
    num_regions,
    rule: SplitRule,
    region_capacity: int,
    num_primitives: int,
    max_splits: int = 16,
    kmeans_iters: int = 8,
    refused_at=None,
):
    """Split regions until no (region, primitive) wants a split, at most `max_splits` tries.

    Each try takes the highest-scoring candidate (policy A before B). Policy A
    divides the region's data of that primitive by 2-means; policy B divides it
    between the centres of its goal and non-goal data. Then every datum of the
    region (all primitives) goes to the nearer centre, so the regions stay one
    partition of the sensor space. A split is refused when a half would keep fewer
    than `min_child_data` data of the primitive (or, for B, when the halves' goal
    fractions differ by less than `purity_gap`). `refused_at` f32[R, M] (kept by the
    caller from call to call) holds the model's data count when it was refused, 0 if
    never: a refused candidate is tried again only once it has `min_child_data` more
    data, or its region was split. Returns (data, num_regions, models, refused_at, stats).
    """
    R, M = region_capacity, num_primitives

    def fit(d):
        return fit_models(d, R, M, rule.ridge, rule.weight_cap, rule.fit_observed)

    def scores(d, models, nr, refused):
        blocked = (refused > 0) & (models.n < refused + rule.min_child_data)
        return jnp.where(blocked, 0.0, split_candidates(d, models, nr, rule))

    def cond(c):
        d, nr, models, refused, tries, stats = c
        return (tries < max_splits) & jnp.any(scores(d, models, nr, refused) > 0) & (nr < R)

    def body(c):
        d, nr, models, refused, tries, stats = c
        score = scores(d, models, nr, refused)
        flat = jnp.argmax(score)
        r, m = flat // M, flat % M
        is_a = score[r, m] > 1.0
        sel = d.valid & (d.region == r) & (d.m == m)
        centres = jnp.where(is_a, two_means(d.s, sel, kmeans_iters), outcome_centres(d, sel))
        to1 = d.valid & (d.region == r) & (sq_dists(d.s, centres[1]) < sq_dists(d.s, centres[0]))
        stay = d.valid & (d.region == r) & ~to1
        big = (jnp.sum(sel & to1) >= rule.min_child_data) & (
            jnp.sum(sel & stay) >= rule.min_child_data
        )
        pure = is_a | (goal_purity(d, sel & stay) - goal_purity(d, sel & to1) >= rule.purity_gap)
        ok = big & pure
        d = d.replace(region=jnp.where(ok & to1, nr, d.region))
        new_models = fit(d)
        models = jax.tree.map(lambda a, b: jnp.where(ok, a, b), new_models, models)
        changed = ((jnp.arange(R) == r) | (jnp.arange(R) == nr))[:, None]
        refused = jnp.where(
            ok, jnp.where(changed, 0.0, refused), refused.at[r, m].set(models.n[r, m])
        )
        stats = SegmentStats(
            splits_a=stats.splits_a + (ok & is_a),
            splits_b=stats.splits_b + (ok & ~is_a),
            refused=stats.refused + ~ok,
            capacity_hit=stats.capacity_hit,
        )
        return d, nr + ok.astype(jnp.int32), models, refused, tries + 1, stats

    nr = jnp.asarray(num_regions, jnp.int32)
    refused = jnp.zeros((R, M)) if refused_at is None else refused_at
    stats = SegmentStats(jnp.int32(0), jnp.int32(0), jnp.int32(0), jnp.bool_(False))
    init = (data, nr, fit(data), refused, jnp.int32(0), stats)
    d, nr, models, refused, _, stats = jax.lax.while_loop(cond, body, init)
    stats = stats.replace(capacity_hit=jnp.any(scores(d, models, nr, refused) > 0) & (nr >= R))
    return d, nr, models, refused, stats


__all__ = [
    "DataSet",
    "empty_data",
    "sq_dists",
    "nearest",
    "classify",
    "add_datum",
    "label_outcome",
    "LocalModels",
    "data_weights",
    "fit_models",
    "two_means",
    "outcome_centres",
    "goal_purity",
    "SplitRule",
    "SegmentStats",
    "split_candidates",
    "segment",
]
