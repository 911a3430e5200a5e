"""The camera model against geometry computed a second way (bearing angles and edge rays).

The reference below never uses `to_camera` or the segment clipping of the model: it
takes bearings with atan2, finds where the goal line leaves the view by casting the
two edge rays of the 36 deg frustum, and projects with f * tan(bearing).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sensorseg_jax.params import SoccerParams
from sensorseg_jax.sensing.camera import project_scene, update_memory

P = SoccerParams()
F = 256.0 / np.tan(np.deg2rad(18.0))
HALF = np.deg2rad(18.0)

_project = jax.jit(jax.vmap(lambda r, t, b: project_scene(r, t, b, P)))


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _bearing(robot, theta, point):
    """Angle of `point` from the optical axis, positive to the robot's LEFT, and its distance."""
    d = np.asarray(point, float) - robot
    return _wrap(np.arctan2(d[1], d[0]) - theta), np.hypot(d[0], d[1])


def ref_ball(robot, theta, ball, p=P):
    phi, dist = _bearing(robot, theta, ball)
    depth = dist * np.cos(phi)
    r = 0.5 * p.ball_diameter
    if depth <= p.camera.near:
        return None
    u = -F * np.tan(phi)  # image u grows to the right
    r_px = F * r / depth
    v = F * (r - p.camera.height) / depth
    if abs(u) - r_px >= 256.0 or abs(v) - r_px >= 240.0:
        return None
    return 2 * r_px, u


def ref_goal(robot, theta, p=P):
    """Ends of the visible goal: posts inside the view, else where an edge ray hits the goal line."""
    y_line = 0.5 * p.field_size
    hw = 0.5 * p.goal_width
    ends = []  # (bearing, distance)
    for post in ((-hw, y_line), (hw, y_line)):
        phi, dist = _bearing(robot, theta, post)
        if abs(phi) <= HALF:
            ends.append((phi, dist))
    for side in (-1.0, 1.0):
        direction = theta + side * HALF
        sy = np.sin(direction)
        if abs(sy) < 1e-12:
            continue
        t = (y_line - robot[1]) / sy
        if t <= 0:
            continue
        hit_x = robot[0] + t * np.cos(direction)
        if -hw <= hit_x <= hw:
            ends.append((side * HALF, t))
    if len(ends) < 2:
        return None
    assert len(ends) == 2, ends
    us, hs = [], []
    for phi, dist in ends:
        depth = dist * np.cos(phi)
        us.append(-F * np.tan(phi))
        top = np.clip(F * (p.goal_height - p.camera.height) / depth, -240, 240)
        bottom = np.clip(-F * p.camera.height / depth, -240, 240)
        hs.append(top - bottom)
    (ul, hl), (ur, hr) = sorted(zip(us, hs))
    x3 = 0.5 * (hl + hr)
    return x3, 0.5 * (ul + ur), (hl - hr) / x3, (ul, ur)


def _random_poses(rng, n):
    robot = np.stack([rng.uniform(-1.45, 1.45, n), rng.uniform(-1.45, 1.35, n)], 1)
    theta = rng.uniform(-np.pi, np.pi, n)
    ball = np.stack([rng.uniform(-1.5, 1.5, n), rng.uniform(-1.5, 1.5, n)], 1)
    return robot, theta, ball


def _edge_poses(rng, n):
    """Poses with the ball near an image edge and with a goal post near an image edge."""
    robot = np.stack([rng.uniform(-1.4, 1.4, n), rng.uniform(-1.4, 0.8, n)], 1)
    side = rng.choice([-1.0, 1.0], n)
    # Ball at a random distance and at a bearing within about one ball radius of the edge.
    dist = rng.uniform(0.3, 2.0, n)
    beta = np.arcsin(0.5 * P.ball_diameter / dist)
    phi_ball = side * (HALF + rng.uniform(-2.0, 2.0, n) * beta)
    # Heading that puts one post just inside or just outside the view.
    post_x = rng.choice([-0.45, 0.45], n)
    to_post = np.arctan2(1.5 - robot[:, 1], post_x - robot[:, 0])
    theta = _wrap(to_post + side * (HALF + rng.uniform(-0.1, 0.1, n)))
    ball_dir = theta + phi_ball
    ball = robot + dist[:, None] * np.stack([np.cos(ball_dir), np.sin(ball_dir)], 1)
    return robot, theta, ball


def _check_against_reference(robot, theta, ball):
    view = _project(
        jnp.asarray(robot, jnp.float32),
        jnp.asarray(theta, jnp.float32),
        jnp.asarray(ball, jnp.float32),
    )
    x, vis = np.asarray(view.x, float), np.asarray(view.visible)
    counts = dict(ball=0, ball_partial=0, goal=0, goal_cut=0, goal_both_cut=0)
    for i in range(len(theta)):
        rb = ref_ball(robot[i], theta[i], ball[i])
        assert vis[i, 0] == (rb is not None), (i, robot[i], theta[i], ball[i], x[i], rb)
        if rb is None:
            np.testing.assert_array_equal(x[i, :2], 0.0)
        else:
            np.testing.assert_allclose(x[i, :2], rb, rtol=1e-4, atol=2e-2, err_msg=str(i))
            counts["ball"] += 1
            counts["ball_partial"] += abs(rb[1]) + 0.5 * rb[0] > 256.0
        rg = ref_goal(robot[i], theta[i])
        assert vis[i, 1] == (rg is not None), (i, robot[i], theta[i], x[i], rg)
        if rg is None:
            np.testing.assert_array_equal(x[i, 2:], 0.0)
        else:
            np.testing.assert_allclose(x[i, 2:4], rg[:2], rtol=1e-4, atol=2e-2, err_msg=str(i))
            np.testing.assert_allclose(x[i, 4], rg[2], atol=2e-4, err_msg=str(i))
            counts["goal"] += 1
            cut = np.isclose(np.abs(rg[3]), 256.0)
            counts["goal_cut"] += int(cut.any())
            counts["goal_both_cut"] += int(cut.all())
    return counts


def test_features_match_ray_geometry_on_random_poses():
    counts = _check_against_reference(*_random_poses(np.random.default_rng(0), 3000))
    # The sample must exercise every branch, or the test proves little.
    assert counts["ball"] > 300 and counts["goal"] > 300, counts
    assert counts["goal_cut"] > 50 and counts["goal_both_cut"] > 5, counts


def test_features_match_ray_geometry_at_image_edges():
    counts = _check_against_reference(*_edge_poses(np.random.default_rng(1), 2000))
    assert counts["ball_partial"] > 200, counts  # ball seen with part of it outside the image
    assert counts["goal_cut"] > 200, counts  # one end of the goal is the image edge
    assert counts["goal"] < 1900, counts  # and some goals are just out of view


def test_partial_ball_visibility_matches_angular_extent():
    """The pixel-disc test of visibility agrees with the ball's true angular extent up to a few px."""
    rng = np.random.default_rng(2)
    robot, theta, ball = _edge_poses(rng, 3000)
    view = _project(
        jnp.asarray(robot, jnp.float32),
        jnp.asarray(theta, jnp.float32),
        jnp.asarray(ball, jnp.float32),
    )
    vis = np.asarray(view.visible[:, 0])
    for i in range(len(theta)):
        phi, dist = _bearing(robot[i], theta[i], ball[i])
        beta = np.arcsin(0.5 * P.ball_diameter / dist)
        inner_edge = abs(phi) - beta  # angle of the ball's edge nearest the axis
        if abs(inner_edge - HALF) > np.deg2rad(0.5):  # 0.5 deg ~ 11 px
            assert vis[i] == (inner_edge < HALF), (i, np.rad2deg(inner_edge))


def test_x1_inversely_proportional_to_depth():
    robot = np.zeros((40, 2))
    theta = np.full(40, np.pi / 2)
    depth = np.linspace(0.3, 2.8, 40)
    lateral = np.where(np.arange(40) % 2 == 0, 0.0, 0.25 * depth)  # on the axis and 14 deg off it
    ball = np.stack([lateral, depth - 1.4], 1)
    robot[:, 1] = -1.4
    view = _project(
        jnp.asarray(robot, jnp.float32),
        jnp.asarray(theta, jnp.float32),
        jnp.asarray(ball, jnp.float32),
    )
    x1 = np.asarray(view.x[:, 0], float)
    assert np.all(np.asarray(view.visible[:, 0]))
    np.testing.assert_allclose(x1 * depth, F * P.ball_diameter, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(view.x[:, 1]), F * lateral / depth, rtol=1e-5, atol=1e-3)


def test_goal_not_visible_facing_away_and_ball_behind_not_visible():
    thetas = np.linspace(-np.pi + 0.4, -0.4, 25)  # facing down the field, away from the goal
    robot = np.zeros((25, 2))
    ball = -0.5 * np.stack([np.cos(thetas), np.sin(thetas)], 1)  # 0.5 m behind the camera
    view = _project(
        jnp.asarray(robot, jnp.float32),
        jnp.asarray(thetas, jnp.float32),
        jnp.asarray(ball, jnp.float32),
    )
    assert not np.any(np.asarray(view.visible))
    np.testing.assert_array_equal(np.asarray(view.x), 0.0)
    # The ball far to one side: outside the 36 deg view though in front.
    side_ball = np.array([[1.0, 1.0]])
    v = _project(jnp.zeros((1, 2)), jnp.full((1,), np.pi / 2), jnp.asarray(side_ball, jnp.float32))
    assert not bool(v.visible[0, 0])


def test_facing_the_goal_centred():
    """Straight in front of the goal centre: symmetric posts, x4 = x5 = 0, x3 = f * 0.23 / depth."""
    view = project_scene(jnp.array([0.0, 0.0]), jnp.float32(np.pi / 2), jnp.array([0.0, 0.5]), P)
    x = np.asarray(view.x)
    assert bool(view.visible.all())
    assert x[1] == pytest.approx(0.0, abs=1e-3) and x[3] == pytest.approx(0.0, abs=1e-3)
    assert x[4] == pytest.approx(0.0, abs=1e-6)
    assert x[2] == pytest.approx(F * P.goal_height / 1.5, rel=1e-5)
    # Seen from the left of the goal the left post is nearer, hence taller: x5 > 0.
    left = project_scene(jnp.array([-0.8, 0.0]), jnp.float32(np.arctan2(1.5, 0.8)), jnp.zeros(2), P)
    assert bool(left.visible[1]) and float(left.x[4]) > 0.0


def _mirror_check(robot, theta, ball):
    mr, mt, mb = robot * np.array([-1.0, 1.0]), _wrap(np.pi - theta), ball * np.array([-1.0, 1.0])
    args = lambda r, t, b: (
        jnp.asarray(r, jnp.float32),
        jnp.asarray(t, jnp.float32),
        jnp.asarray(b, jnp.float32),
    )
    a, b = _project(*args(robot, theta, ball)), _project(*args(mr, mt, mb))
    np.testing.assert_array_equal(np.asarray(a.visible), np.asarray(b.visible))
    sign = np.array([1.0, -1.0, 1.0, -1.0, -1.0])
    np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x) * sign, rtol=1e-4, atol=2e-2)
    obs_a = jax.vmap(lambda v: update_memory(None, v))(a)
    obs_b = jax.vmap(lambda v: update_memory(None, v))(b)
    # Sides flip, except for ties: a goal filling the whole view has x4 = 0 up to rounding.
    tie = np.abs(np.asarray(a.x)[:, [1, 3]]) < 1e-2
    side_a, side_b = np.asarray(obs_a.side), np.asarray(obs_b.side)
    np.testing.assert_array_equal(side_b[~tie], -side_a[~tie])
    return np.asarray(a.visible)


def test_mirror_symmetry_negates_x2_x4_x5_and_flips_lost_side():
    rng = np.random.default_rng(3)
    vis = _mirror_check(*_random_poses(rng, 2000))
    assert vis[:, 0].sum() > 100 and vis[:, 1].sum() > 100 and (~vis).sum() > 100
    _mirror_check(*_edge_poses(rng, 1000))


def test_lost_side_is_remembered():
    """Lost to the right: the side stays +1 while the ball is out of view, and follows it when seen."""
    robot, ball = jnp.array([0.0, -1.0]), jnp.array([0.0, 0.0])
    seen_right = project_scene(
        robot, jnp.float32(np.pi / 2 + 0.25), ball, P
    )  # ball right of centre
    assert bool(seen_right.visible[0]) and float(seen_right.x[1]) > 0
    obs = update_memory(None, seen_right)
    away = project_scene(robot, jnp.float32(np.pi / 2 + 1.2), ball, P)
    assert not bool(away.visible[0])
    assert int(update_memory(obs.side, away).side[0]) == 1
    # Coming back from the left edge the memory follows what is seen.
    seen_left = project_scene(robot, jnp.float32(np.pi / 2 - 0.25), ball, P)
    assert int(update_memory(jnp.array([1, 1]), seen_left).side[0]) == -1
