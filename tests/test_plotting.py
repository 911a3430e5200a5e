"""The scene pictures: a two-panel PNG, the camera view rebuilt from x1..x5, the layering."""

from __future__ import annotations

import subprocess
import sys

import jax.numpy as jnp
import matplotlib.image as mpimg
import matplotlib.pyplot as plt
import numpy as np

from sensorseg_jax.params import SoccerParams
from sensorseg_jax.plotting.scene_views import (
    draw_camera_view,
    draw_top_view,
    goal_ends_from_features,
    save_state_png,
)
from sensorseg_jax.sensing.camera import project_scene

P = SoccerParams()
F = 256.0 / np.tan(np.deg2rad(18.0))


def _red_pixels(path):
    img = mpimg.imread(path)[..., :3]
    return int(np.sum((img[..., 0] > 0.7) & (img[..., 1] < 0.4) & (img[..., 2] < 0.4)))


def test_two_panel_png_of_a_state(tmp_path):
    robot, theta = np.array([-0.3, -0.6]), np.pi / 2 - 0.1
    traj = (
        np.stack([np.linspace(-0.6, -0.3, 10), np.linspace(-1.0, -0.6, 10)], 1),
        np.stack([np.zeros(10), np.linspace(0.0, 0.2, 10)], 1),
    )
    seen = save_state_png(
        tmp_path / "seen.png", robot, theta, [0.0, 0.2], P, trajectory=traj, title="t = 9"
    )
    hidden = save_state_png(tmp_path / "hidden.png", robot, theta, [1.2, -1.2], P)
    for path in (seen, hidden):
        assert path.exists() and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # The ball is drawn in both panels when seen, only in the top view (tiny) when not.
    assert _red_pixels(seen) > 3 * _red_pixels(hidden) > 0


def test_top_view_draws_robot_ball_goal_and_trajectory():
    fig, ax = plt.subplots()
    draw_top_view(
        ax, [0.0, 0.0], 0.3, [0.5, 0.5], P, trajectory={"robot": [[0, 0], [0.1, 0.1]], "ball": None}
    )
    assert len(ax.patches) == 3  # field, robot, ball
    lines_with = len(ax.lines)
    plt.close(fig)
    fig, ax = plt.subplots()
    draw_top_view(ax, [0.0, 0.0], 0.3, [0.5, 0.5], P)
    assert len(ax.lines) == lines_with - 1
    robot = ax.patches[1].get_xy()
    # The robot rectangle is 0.45 x 0.31 m, centred on the robot, long side along the heading.
    side_a, side_b = np.linalg.norm(robot[1] - robot[0]), np.linalg.norm(robot[2] - robot[1])
    np.testing.assert_allclose(sorted([side_a, side_b]), [0.31, 0.45], atol=1e-9)
    np.testing.assert_allclose(robot[:4].mean(0), [0.0, 0.0], atol=1e-9)
    plt.close(fig)


def test_goal_ends_rebuilt_from_features_match_the_posts():
    """With both posts in view and unclipped, x3..x5 determine the posts' image positions exactly."""
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(300):
        robot = np.array([rng.uniform(-1.3, 1.3), rng.uniform(-1.3, 0.3)])
        aim = np.arctan2(1.5 - robot[1], rng.uniform(-0.2, 0.2) - robot[0])
        theta = aim + rng.uniform(-0.2, 0.2)
        view = project_scene(jnp.asarray(robot, jnp.float32), jnp.float32(theta), jnp.zeros(2), P)
        posts = np.array([[-0.45, 1.5], [0.45, 1.5]]) - robot
        lat = posts[:, 0] * np.sin(theta) - posts[:, 1] * np.cos(theta)
        dep = posts[:, 0] * np.cos(theta) + posts[:, 1] * np.sin(theta)
        u = F * lat / dep
        h = F * P.goal_height / dep
        if (
            not bool(view.visible[1])
            or np.any(np.abs(u) > 255)
            or np.any(h * (P.goal_height - 0.1) / 0.23 > 239)
        ):
            continue
        x = np.asarray(view.x, float)
        u_l, u_r, h_l, h_r = goal_ends_from_features(x[2], x[3], x[4], P)
        np.testing.assert_allclose([u_l, u_r], u, rtol=1e-3, atol=0.05)
        np.testing.assert_allclose([h_l, h_r], h, rtol=1e-4)
        checked += 1
    assert checked > 100


def test_camera_view_places_the_ball_disc_from_x1_x2():
    fig, ax = plt.subplots()
    view = project_scene(jnp.array([0.0, -1.0]), jnp.float32(np.pi / 2), jnp.array([0.2, -0.2]), P)
    draw_camera_view(ax, np.asarray(view.x), np.asarray(view.visible), P)
    disc = [p for p in ax.patches if hasattr(p, "get_radius")][0]
    x1, x2 = float(view.x[0]), float(view.x[1])
    assert disc.get_radius() == np.float64(0.5 * x1)
    # The ball centre is below the horizon, at f (r - camera height) / depth.
    depth = 0.8
    np.testing.assert_allclose(disc.center, [x2, F * (0.045 - 0.1) / depth], rtol=1e-4)
    plt.close(fig)


def test_plotting_does_not_import_scenes():
    code = (
        "import sys, sensorseg_jax.plotting.scene_views as m; "
        "bad = [k for k in sys.modules if k.startswith(('sensorseg_jax.scenes', 'sensorseg_jax.rollouts'))]; "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_readings_figure_draws_every_alternative(tmp_path):
    from sensorseg_jax.plotting.states import readings_figure

    row = {"success_rate": 0.3, "success_ci95": [0.28, 0.32]}
    entries = [
        {
            "reading": "defaults",
            "alternative": "defaults",
            "rows": {"previous_work": row, "proposed": row, "fixed_length": row},
        },
        {"reading": "loops", "alternative": "epsilon 0.1", "rows": {"proposed": row}},
    ]
    path = tmp_path / "readings.png"
    readings_figure(entries, path)
    img = mpimg.imread(path)
    assert img.shape[0] > 100 and img.std() > 0.01
