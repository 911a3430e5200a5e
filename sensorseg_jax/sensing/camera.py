"""The projective image-feature model (paper Fig. 5): world poses -> x1..x5.

A horizontal pinhole camera at the robot centre, image origin at the centre, u to
the right and v up. Pure jnp on one env; `vmap` batches it.

x1  ball diameter in px (f * D / depth)
x2  image u of the ball centre; the ball counts as seen while any part is in view
x3  goal size: mean projected height of its two ends in the image (a post, or the
    point where the goal line leaves the image), each clipped to the image rows
x4  goal position: mean u of the two ends
x5  goal orientation: (h_left - h_right) / x3
"""

from __future__ import annotations

import jax.numpy as jnp

from sensorseg_jax.params import ViewConstants, soccer_constants
from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.sensing.obs import Obs

FEATURE_NAMES = (
    "ball size x1",
    "ball position x2",
    "goal size x3",
    "goal position x4",
    "goal orientation x5",
)
# Nominal ranges (paper's text) used for scales, plots and the hand-designed grid.
FEATURE_RANGES = ((0.0, 270.0), (-270.0, 270.0), (0.0, 480.0), (-256.0, 256.0), (-1.0, 1.0))


@pytree_dataclass
class CameraView:
    """Features of one frame before the lost-side memory is applied."""

    x: jnp.ndarray  # f32[5], zeros for objects not in view
    visible: jnp.ndarray  # bool[2]: ball, goal
    bearing_side: jnp.ndarray  # i32[2]: -1 / +1 by the sign of the lateral offset


def to_camera(robot_xy, theta, point_xy, cos_sin=None):
    """World point -> (lateral X to the right, depth Z along the optical axis)."""
    d = point_xy - robot_xy
    c, s = (jnp.cos(theta), jnp.sin(theta)) if cos_sin is None else cos_sin
    depth = d[..., 0] * c + d[..., 1] * s
    lateral = d[..., 0] * s - d[..., 1] * c
    return lateral, depth


def _ball_features(robot_xy, theta, ball_xy, k: ViewConstants, cos_sin=None):
    lateral, depth = to_camera(robot_xy, theta, ball_xy, cos_sin)
    safe = jnp.maximum(depth, k.near)
    u = k.focal * lateral / safe
    v = k.ball_v / safe
    r_px = k.ball_r / safe
    visible = (
        (depth > k.near) & (jnp.abs(u) - r_px < k.half_width) & (jnp.abs(v) - r_px < k.half_height)
    )
    return 2.0 * r_px, u, visible, lateral


def _clip_interval(constraints):
    """Interval [lo, hi] of t in [0, 1] on a segment a + t (b - a) where every g(t) >= 0.

    `constraints` are pairs (g(0), g(1)) of functions linear in t.
    """
    lo, hi = jnp.float32(0.0), jnp.float32(1.0)
    for g0, g1 in constraints:
        denom = g0 - g1
        cross = g0 / jnp.where(denom == 0, 1.0, denom)
        lo = jnp.where((g0 < 0) & (g1 >= 0), jnp.maximum(lo, cross), lo)
        hi = jnp.where((g0 >= 0) & (g1 < 0), jnp.minimum(hi, cross), hi)
        empty = (g0 < 0) & (g1 < 0)
        lo = jnp.where(empty, 1.0, lo)
        hi = jnp.where(empty, 0.0, hi)
    return lo, hi


def _goal_features(robot_xy, theta, k: ViewConstants, cos_sin=None):
    lat, dep = to_camera(robot_xy, theta, k.posts, cos_sin)
    # Inside the horizontal frustum and in front: k*Z - X >= 0, k*Z + X >= 0, Z - near >= 0.
    tan_half = k.tan_half
    constraints = [
        (tan_half * dep[0] - lat[0], tan_half * dep[1] - lat[1]),
        (tan_half * dep[0] + lat[0], tan_half * dep[1] + lat[1]),
        (dep[0] - k.near, dep[1] - k.near),
    ]
    lo, hi = _clip_interval(constraints)
    visible = hi - lo > 1e-6
    t = jnp.stack([lo, hi])
    end_lat = lat[0] + t * (lat[1] - lat[0])
    end_dep = jnp.maximum(dep[0] + t * (dep[1] - dep[0]), k.near)
    half_w, half_h = k.half_width, k.half_height
    u = jnp.clip(k.focal * end_lat / end_dep, -half_w, half_w)
    top = jnp.clip(k.goal_top / end_dep, -half_h, half_h)
    bottom = jnp.clip(k.goal_bottom / end_dep, -half_h, half_h)
    height = top - bottom
    left_first = u[0] <= u[1]
    h_left = jnp.where(left_first, height[0], height[1])
    h_right = jnp.where(left_first, height[1], height[0])
    x3 = 0.5 * (h_left + h_right)
    x4 = 0.5 * (u[0] + u[1])
    x5 = (h_left - h_right) / jnp.where(x3 > 0, x3, 1.0)
    centre_lat, _ = to_camera(robot_xy, theta, k.goal_centre, cos_sin)
    return x3, x4, x5, visible, centre_lat


def project_scene(robot_xy, theta, ball_xy, params, cos_sin=None, view=None) -> CameraView:
    """The five features, visibility and bearing side of ball and goal for one pose.

    `cos_sin`: (cos theta, sin theta) when the caller already has them. `view`: the camera's
    constants when not those of `params` (`soccer_constants(params).view`).
    """
    k = soccer_constants(params).view if view is None else view
    x1, x2, ball_vis, ball_lat = _ball_features(robot_xy, theta, ball_xy, k, cos_sin)
    x3, x4, x5, goal_vis, goal_lat = _goal_features(robot_xy, theta, k, cos_sin)
    x = jnp.stack(
        [
            jnp.where(ball_vis, x1, 0.0),
            jnp.where(ball_vis, x2, 0.0),
            jnp.where(goal_vis, x3, 0.0),
            jnp.where(goal_vis, x4, 0.0),
            jnp.where(goal_vis, x5, 0.0),
        ]
    ).astype(jnp.float32)
    visible = jnp.stack([ball_vis, goal_vis])
    bearing = jnp.where(jnp.stack([ball_lat, goal_lat]) < 0, -1, 1).astype(jnp.int32)
    return CameraView(x=x, visible=visible, bearing_side=bearing)


def update_memory(prev_side, view: CameraView) -> Obs:
    """Remember the side of the last sighting; `prev_side` None starts from the bearing."""
    # x2 and x4 as one strided slice, not a gather or a stack of two slices (XLA on CPU would
    # recompute the camera inside the [B, 2] stack; docs/results.md, Performance).
    seen_side = jnp.where(view.x[1:4:2] < 0, -1, 1).astype(jnp.int32)
    fallback = view.bearing_side if prev_side is None else prev_side
    # A 0 / 1 blend, not a select on `visible`: XLA on CPU emits the select on the bool [B, 2]
    # (transposed from its [2, B] compute layout) as a slow loop; the blend gives the same
    # integers, faster (docs/results.md, Performance).
    seen = view.visible.astype(jnp.int32)
    side = seen * seen_side + (1 - seen) * fallback
    return Obs(x=view.x, visible=view.visible, side=side)


def seen_through(scene, starts, params):
    """Starts (a batch of the paper scene's SceneStates at t = 0, as drawn) with their first
    observation re-projected through `params`' camera: the same poses seen through another view.

    A reset observes its pose through the camera it was drawn with; this gives exactly what a
    reset with `params` would have observed at those poses (no lost-side memory yet). The
    wide-view test (issue 22) draws the Table 1 starts with the 36 deg camera and lets the robot
    see them through a widened one (`params.widened`).
    """
    import jax

    from sensorseg_jax.params import ParamError

    if getattr(scene, "name", None) != "paper":
        raise ParamError(
            f"seen_through: the scene {getattr(scene, 'name', scene)!r} has no analytic camera "
            f"to re-project through (the paper scene only)"
        )
    obs = jax.jit(jax.vmap(lambda w: update_memory(None, scene.view(w, params))))(starts.world)
    return starts.replace(obs=obs)
