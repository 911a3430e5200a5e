"""Pictures of the paper scene: a top view of the field and the robot's camera view.

Arrays and params in, matplotlib out (Agg backend). The camera view is rebuilt
from the sensor vector x1..x5 alone, as the learner sees it: the ball disc from
x1, x2 and the goal posts from x3, x4, x5. This module sits beside the layers it
draws and imports none of the scenes; `save_state_png` may call the camera model
(`sensing`) to get x from a pose.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib import patches  # noqa: E402

BALL_COLOUR, GOAL_COLOUR, ROBOT_COLOUR = (
    "tab:red",
    "tab:blue",
    "0.25",
)  # red ball, blue goal (paper)


def _f(value) -> float:
    return float(np.asarray(value))


def _focal(params) -> float:
    cam = params.camera
    return 0.5 * _f(cam.image_width) / np.tan(np.deg2rad(0.5 * _f(cam.fov_deg)))


def _paths(trajectory):
    """(robot path or None, ball path or None) from a pair or a mapping with 'robot' / 'ball'."""
    if trajectory is None:
        return None, None
    if isinstance(trajectory, Mapping):
        robot, ball = trajectory.get("robot"), trajectory.get("ball")
    else:
        robot, ball = trajectory
    as_path = lambda p: None if p is None else np.asarray(p, float).reshape(-1, 2)
    return as_path(robot), as_path(ball)


def draw_top_view(ax, robot_xy, theta, ball_xy, params, trajectory=None, show_view=True):
    """Field, goal posts, robot rectangle with heading (and its 36 deg view), ball, trajectory.

    `trajectory`: (robot_xy[T, 2], ball_xy[T, 2]) or {"robot": ..., "ball": ...}; either may be None.
    Field centred at the origin, goal on the top line y = field_size / 2.
    """
    half = 0.5 * _f(params.field_size)
    hw = 0.5 * _f(params.goal_width)
    ax.add_patch(
        patches.Rectangle(
            (-half, -half), 2 * half, 2 * half, facecolor="#e8f3e8", edgecolor="k", lw=1.2, zorder=0
        )
    )
    ax.plot([-hw, hw], [half, half], color=GOAL_COLOUR, lw=4, solid_capstyle="butt", zorder=1)
    ax.plot([-hw, hw], [half, half], "o", color=GOAL_COLOUR, ms=6, zorder=2)

    robot_xy, theta, ball_xy = np.asarray(robot_xy, float), _f(theta), np.asarray(ball_xy, float)
    fwd, left = np.array([np.cos(theta), np.sin(theta)]), np.array([-np.sin(theta), np.cos(theta)])
    hl, hwid = 0.5 * _f(params.robot_length), 0.5 * _f(params.robot_width)
    corners = [
        robot_xy + sx * hl * fwd + sy * hwid * left
        for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))
    ]
    ax.add_patch(
        patches.Polygon(
            corners, closed=True, facecolor="0.75", edgecolor=ROBOT_COLOUR, lw=1.2, zorder=3
        )
    )
    ax.annotate(
        "",
        xy=robot_xy + 1.3 * hl * fwd,
        xytext=robot_xy,
        zorder=4,
        arrowprops=dict(arrowstyle="-|>", color=ROBOT_COLOUR, lw=1.5),
    )
    if show_view:
        reach = 2 * half
        for side in (-1.0, 1.0):
            a = theta + side * np.deg2rad(0.5 * _f(params.camera.fov_deg))
            ax.plot(
                *zip(robot_xy, robot_xy + reach * np.array([np.cos(a), np.sin(a)])),
                color="0.5",
                lw=0.7,
                ls=":",
                zorder=2,
            )

    robot_path, ball_path = _paths(trajectory)
    if robot_path is not None:
        ax.plot(
            robot_path[:, 0],
            robot_path[:, 1],
            "-",
            color=ROBOT_COLOUR,
            lw=1,
            alpha=0.7,
            zorder=2,
            label="robot path",
        )
    if ball_path is not None:
        ax.plot(
            ball_path[:, 0],
            ball_path[:, 1],
            "--",
            color=BALL_COLOUR,
            lw=1,
            alpha=0.8,
            zorder=2,
            label="ball path",
        )
    ax.add_patch(
        patches.Circle(tuple(ball_xy), 0.5 * _f(params.ball_diameter), color=BALL_COLOUR, zorder=5)
    )
    margin = 0.1 * half
    ax.set_xlim(-half - margin, half + margin)
    ax.set_ylim(-half - margin, half + margin)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if robot_path is not None or ball_path is not None:
        ax.legend(loc="lower right", fontsize=7)
    return ax


def goal_ends_from_features(x3, x4, x5, params):
    """Image u and pole height of the goal's left and right ends, rebuilt from x3, x4, x5.

    Heights: h_l = x3 (1 + x5 / 2), h_r = x3 (1 - x5 / 2). Each height gives the pole's
    depth (Z = f * goal_height / h); the posts are goal_width apart in the floor plane,
    which fixes their lateral gap, and x4 fixes where the pair sits. Exact when both
    posts are in view and unclipped; for a goal cut by the image edge it is the
    picture the features imply. Returns (u_l, u_r, h_l, h_r).
    """
    f, gh, width = _focal(params), _f(params.goal_height), _f(params.goal_width)
    h_l, h_r = x3 * (1 + 0.5 * x5), x3 * (1 - 0.5 * x5)
    z_l, z_r = f * gh / max(h_l, 1e-6), f * gh / max(h_r, 1e-6)
    gap = np.sqrt(max(width**2 - (z_r - z_l) ** 2, 0.0))
    lat_l = (2 * x4 / f - gap / z_r) / (1 / z_l + 1 / z_r)
    return f * lat_l / z_l, f * (lat_l + gap) / z_r, h_l, h_r


def draw_camera_view(ax, x, visible, params):
    """The 512 x 480 image (origin at the centre, v up) rebuilt from x1..x5.

    Ball: disc of diameter x1 centred at u = x2, at the row its size implies
    (v = x1 (r - camera height) / D). Goal: two poles standing on the floor, joined
    at top and bottom. Objects out of view are listed in the corner.
    """
    x, visible = np.asarray(x, float), np.asarray(visible, bool)
    cam = params.camera
    hw, hh = 0.5 * _f(cam.image_width), 0.5 * _f(cam.image_height)
    cam_h, gh = _f(cam.height), _f(params.goal_height)
    frame = patches.Rectangle(
        (-hw, -hh), 2 * hw, 2 * hh, facecolor="none", edgecolor="k", lw=1.2, zorder=5
    )
    ax.add_patch(patches.Rectangle((-hw, -hh), 2 * hw, hh, facecolor="#e8f3e8", zorder=0))  # floor
    ax.add_patch(
        patches.Rectangle((-hw, 0), 2 * hw, hh, facecolor="#f4f6fb", zorder=0)
    )  # above the horizon
    ax.add_patch(frame)
    if visible[1]:
        u_l, u_r, h_l, h_r = goal_ends_from_features(x[2], x[3], x[4], params)
        # A pole of image height h spans v from -h cam_h / gh (floor) to h (gh - cam_h) / gh.
        bottoms = [-h * cam_h / gh for h in (h_l, h_r)]
        tops = [h * (gh - cam_h) / gh for h in (h_l, h_r)]
        goal = patches.Polygon(
            [(u_l, bottoms[0]), (u_l, tops[0]), (u_r, tops[1]), (u_r, bottoms[1])],
            closed=True,
            facecolor=GOAL_COLOUR,
            alpha=0.3,
            edgecolor=GOAL_COLOUR,
            lw=1,
            zorder=1,
        )
        ax.add_patch(goal)
        goal.set_clip_path(frame)
        for u, b, t in ((u_l, bottoms[0], tops[0]), (u_r, bottoms[1], tops[1])):
            (pole,) = ax.plot([u, u], [b, t], color=GOAL_COLOUR, lw=4, zorder=2)
            pole.set_clip_path(frame)
    if visible[0]:
        r_ball = 0.5 * _f(params.ball_diameter)
        v = x[0] * (r_ball - cam_h) / _f(params.ball_diameter)
        disc = patches.Circle((x[1], v), 0.5 * x[0], color=BALL_COLOUR, zorder=3)
        ax.add_patch(disc)
        disc.set_clip_path(frame)
    lost = [name for name, seen in zip(("ball", "goal"), visible) if not seen]
    if lost:
        ax.text(-hw + 8, hh - 8, "not in view: " + ", ".join(lost), va="top", fontsize=8, zorder=6)
    ax.text(
        hw - 8,
        -hh + 8,
        "x = (" + ", ".join(f"{v:.3g}" for v in x) + ")",
        ha="right",
        va="bottom",
        fontsize=7,
        zorder=6,
    )
    ax.set_xlim(-hw - 10, hw + 10)
    ax.set_ylim(-hh - 10, hh + 10)
    ax.set_aspect("equal")
    ax.set_xlabel("u [px]")
    ax.set_ylabel("v [px]")
    return ax


def save_state_png(
    path,
    robot_xy,
    theta,
    ball_xy,
    params,
    x=None,
    visible=None,
    trajectory=None,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Two panels, top view and camera view, of one state; x / visible default to the camera model."""
    if x is None or visible is None:
        import jax.numpy as jnp

        from sensorseg_jax.sensing.camera import project_scene

        view = project_scene(
            jnp.asarray(robot_xy, jnp.float32),
            jnp.asarray(theta, jnp.float32),
            jnp.asarray(ball_xy, jnp.float32),
            params,
        )
        x, visible = np.asarray(view.x), np.asarray(view.visible)
    fig, (top, camera) = plt.subplots(
        1, 2, figsize=(10, 4.6), gridspec_kw=dict(width_ratios=[1, 1.05])
    )
    draw_top_view(top, robot_xy, theta, ball_xy, params, trajectory)
    top.set_title("top view")
    draw_camera_view(camera, x, visible, params)
    camera.set_title("camera view rebuilt from x1..x5")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


__all__ = ["draw_top_view", "draw_camera_view", "goal_ends_from_features", "save_state_png"]
