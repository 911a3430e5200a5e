"""Rendered pixels vs the projective model: MuJoCo draws the robot's camera (OSMesa), the
colour-filter image processor computes x1..x5, and they must agree with `project_scene`.

Tolerances (pixels of the 512 x 480 image; measured worst cases over 300 poses in brackets):
- ball fully in view:                  |dx1| <= 5, |dx2| <= 3.5          [3.6, 2.3]
- ball cut by the image edge, at least half of its diameter in view:
                                       |dx1| <= 7, |dx2| <= 5            [5.0, 3.2]
- at least a tenth in view:            |dx1|, |dx2| <= 10 px             [7.5, 6.9]
- thinner slivers: seen, on the same side; the model and the pixels may disagree on
  visibility only where the model's disc edge is within 2 px + 3 % of the diameter of
  the image border (a true sphere's silhouette is a little wider than f D / depth).
- goal (its ends often cut by the image edges): |dx3| <= 4, |dx4| <= 5, |dx5| <= 0.03
  [3.3, 3.9, 0.02]; visibility may differ only for a sliver under 2 px wide.
The residuals are the pinhole geometry of a real sphere (its silhouette off the optical
axis is an ellipse slightly larger than the model's disc) and pixel quantisation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from sensorseg_jax.scenes.mjcf import (
    CAMERA_NAME,
    COLLISION_GROUP,
    ROBOT_GROUP,
    MjxSceneParams,
    ModelIndex,
    build_model,
)
from sensorseg_jax.sensing.camera import project_scene, to_camera

N_POSES = 300
PARAMS = MjxSceneParams()


@pytest.fixture(scope="module")
def rig():
    from sensorseg_jax.sensing.render import CameraRenderer, gl_unavailable

    reason = gl_unavailable()
    if reason is not None:
        pytest.skip(f"no offscreen GL (install libosmesa6): {reason}")
    model = build_model(PARAMS)
    renderer = CameraRenderer(model, CAMERA_NAME, 512, 480, (ROBOT_GROUP, COLLISION_GROUP))
    yield model, mujoco.MjData(model), ModelIndex.of(model), renderer
    renderer.close()


def _render(rig, robot_xy, theta, ball_xy):
    from sensorseg_jax.sensing.render import pixel_features

    model, data, idx, renderer = rig
    data.qpos[:] = 0.0
    data.qpos[idx.ball_qpos + 3] = 1.0  # identity quaternion of the ball joint
    data.qpos[idx.robot_qpos : idx.robot_qpos + 2] = robot_xy
    data.qpos[idx.robot_qpos + 3] = theta
    data.qpos[idx.ball_qpos : idx.ball_qpos + 2] = ball_xy
    mujoco.mj_forward(model, data)
    return pixel_features(renderer.render(data))


def _poses(seed):
    """Robot anywhere; ball at bearings out to beyond the image edge (partial views)."""
    rng = np.random.default_rng(seed)
    half = 0.5 * float(PARAMS.field_size)
    out = []
    while len(out) < N_POSES:
        robot = rng.uniform(-half + 0.3, half - 0.3, 2)
        theta = rng.uniform(-np.pi, np.pi)
        bearing = rng.uniform(-1, 1) * np.deg2rad(24.0)  # the half-angle is 18 deg
        dist = rng.uniform(0.28, 2.5)
        ball = robot + dist * np.array([np.cos(theta + bearing), np.sin(theta + bearing)])
        if np.all(np.abs(ball) < half - 0.05):  # on the field: never behind the goal board
            out.append((robot, theta, ball))
    return out


def _model_views(poses):
    rxy, th, bxy = (jnp.asarray(np.array(a), jnp.float32) for a in zip(*poses))
    view = jax.vmap(lambda a, b, c: project_scene(a, b, c, PARAMS))(rxy, th, bxy)
    lateral, depth = jax.vmap(to_camera)(rxy, th, bxy)
    return np.asarray(view.x), np.asarray(view.visible), np.asarray(lateral), np.asarray(depth)


def test_ball_pixels_match_the_projective_model(rig):
    poses = _poses(0)
    pix = [_render(rig, *p) for p in poses]
    x_pix = np.array([x for x, _ in pix])
    vis_pix = np.array([v[0] for _, v in pix])
    x_mod, vis_mod, lateral, depth = _model_views(poses)
    cam = PARAMS.camera
    f = float(cam.focal_px)
    radius = 0.5 * float(PARAMS.ball_diameter)
    # The model's disc, whether or not it counts as seen.
    u, v, r = f * lateral / depth, f * (radius - float(cam.height)) / depth, f * radius / depth
    in_w = np.clip(256 - (np.abs(u) - r), 0, 2 * r)
    in_h = np.clip(240 - (np.abs(v) - r), 0, 2 * r)
    frac = np.minimum(in_w, in_h) / (2 * r)  # share of the diameter inside the image

    disagree = vis_pix != vis_mod[:, 0]
    margin = 2.0 + 0.03 * 2 * r
    edge_gap = np.minimum(256 - (np.abs(u) - r), 240 - (np.abs(v) - r))
    assert np.all(np.abs(edge_gap[disagree]) <= margin[disagree]), (
        f"visibility differs away from the image edge: gaps {edge_gap[disagree]}"
    )

    both = vis_pix & vis_mod[:, 0]
    d1, d2 = np.abs(x_pix[:, 0] - x_mod[:, 0]), np.abs(x_pix[:, 1] - x_mod[:, 1])
    full = both & (frac >= 1.0)
    half_in = both & (frac >= 0.5) & (frac < 1.0)
    tenth_in = both & (frac >= 0.1) & (frac < 0.5)
    sliver = both & (frac < 0.1)
    # The sample must exercise the image edges, not just easy central views.
    assert full.sum() >= 100 and half_in.sum() >= 20 and tenth_in.sum() >= 15, (
        full.sum(),
        half_in.sum(),
        tenth_in.sum(),
    )
    assert d1[full].max() <= 5.0 and d2[full].max() <= 3.5, (d1[full].max(), d2[full].max())
    assert d1[half_in].max() <= 7.0 and d2[half_in].max() <= 5.0, (
        d1[half_in].max(),
        d2[half_in].max(),
    )
    assert d1[tenth_in].max() <= 10.0 and d2[tenth_in].max() <= 10.0, (
        d1[tenth_in].max(),
        d2[tenth_in].max(),
    )
    assert np.all(np.sign(x_pix[sliver, 1]) == np.sign(x_mod[sliver, 1]))


def test_goal_pixels_match_the_projective_model(rig):
    rng = np.random.default_rng(1)
    half = 0.5 * float(PARAMS.field_size)
    poses = []
    for robot, _, _ in _poses(2):
        # Look at a random point of the goal line, so the goal is often cut by an image edge.
        target = np.array([rng.uniform(-1.2, 1.2), half])
        theta = float(np.arctan2(*(target - robot)[::-1]))
        behind = robot - 10.0 * np.array([np.cos(theta), np.sin(theta)])  # ball out of view
        poses.append((robot, theta, behind))
    pix = [_render(rig, *p) for p in poses]
    x_pix = np.array([x for x, _ in pix])
    ball_pix = np.array([v[0] for _, v in pix])
    vis_pix = np.array([v[1] for _, v in pix])
    x_mod, vis_mod, _, _ = _model_views(poses)
    assert not ball_pix.any()  # the ball was put behind the camera
    # Visibility may differ only for a goal sliver under 2 px wide at the image edge.
    disagree = vis_pix != vis_mod[:, 1]
    assert np.all(np.abs(x_mod[disagree, 3]) > 255.0), x_mod[disagree]
    seen = vis_mod[:, 1] & vis_pix
    f = float(PARAMS.camera.focal_px)
    post_out = []
    for sign in (-1.0, 1.0):
        post = jnp.array([sign * 0.5 * float(PARAMS.goal_width), half], jnp.float32)
        lat, dep = (
            np.asarray(a)
            for a in jax.vmap(lambda r, t: to_camera(r, t, post))(
                jnp.asarray(np.array([p[0] for p in poses]), jnp.float32),
                jnp.asarray(np.array([p[1] for p in poses]), jnp.float32),
            )
        )
        post_out.append((dep <= 0) | (np.abs(f * lat / np.maximum(dep, 1e-6)) > 256))
    clipped = seen & (post_out[0] | post_out[1])
    assert clipped.sum() >= 50, clipped.sum()  # many views with a post out of the image
    err = np.abs(x_pix[seen] - x_mod[seen])
    assert err[:, 2].max() <= 4.0 and err[:, 3].max() <= 5.0 and err[:, 4].max() <= 0.03, err.max(0)


def test_pixel_features_are_zero_without_colours():
    from sensorseg_jax.sensing.render import pixel_features

    x, visible = pixel_features(np.full((480, 512, 3), (40, 120, 40), np.uint8))
    assert not visible.any() and np.all(x == 0)


def test_a_failing_context_with_the_libraries_installed_raises_instead_of_skipping(monkeypatch):
    """Only a missing install is a reason to skip the camera tests: a context that cannot be made
    although every library loads is raised (the rig fixture then fails instead of skipping)."""
    from sensorseg_jax.sensing import render

    class Broken:
        def __init__(self, width, height):
            raise RuntimeError("no framebuffer configuration")

    def no_module(backend):
        raise ImportError("No module named 'OpenGL'")

    monkeypatch.setattr(render._gl_env, "backend_error", lambda backend: None)
    monkeypatch.setattr(render, "_context_class", lambda backend: Broken)
    render.gl_unavailable.cache_clear()
    try:
        with pytest.raises(
            RuntimeError, match="no offscreen context can be made.*no framebuffer configuration"
        ):
            render.gl_unavailable("egl")
        monkeypatch.setattr(render, "_context_class", no_module)  # no PyOpenGL: a missing install
        assert "cannot be imported" in render.gl_unavailable("egl")
    finally:
        render.gl_unavailable.cache_clear()


# Run in a fresh interpreter whose ctypes cannot load libOSMesa (whether or not it is installed):
# the probe must say so without importing PyOpenGL, and the camera tests must skip, not error.
_NO_OSMESA = """
import ctypes, os, sys
_cdll = ctypes.CDLL
class _NoOSMesa(_cdll):
    def __init__(self, name, *args, **kwargs):
        if name and "OSMesa" in str(name):
            raise OSError(f"{name}: cannot open shared object file (hidden by the test)")
        super().__init__(name, *args, **kwargs)
ctypes.CDLL = _NoOSMesa
"""


def test_without_osmesa_the_probe_fails_cleanly_and_the_camera_tests_skip(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])  # this checkout's package, wherever the cwd
    env = {
        **os.environ,
        "MUJOCO_GL": "osmesa",
        "PYOPENGL_PLATFORM": "osmesa",
        "PYTHONPATH": root + os.pathsep + os.environ.get("PYTHONPATH", ""),
    }
    probe = (
        _NO_OSMESA
        + """
from sensorseg_jax.sensing import render
reason = render.gl_unavailable()
assert reason is not None and "libOSMesa" in reason and "libosmesa6" in reason, reason
assert not any(m == "OpenGL" or m.startswith("OpenGL.") for m in sys.modules), "PyOpenGL was imported"
try:
    render._gl_context(8, 8)
except RuntimeError as err:
    print("RuntimeError:", err)
else:
    raise AssertionError("a context without OSMesa")
"""
    )
    run = subprocess.run(
        [sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120
    )
    assert run.returncode == 0, run.stderr
    assert "RuntimeError: offscreen rendering is unavailable" in run.stdout

    suite = (
        _NO_OSMESA
        + f"""
import pytest
sys.exit(pytest.main(["-q", "-rs", "-p", "no:cacheprovider", {__file__!r},
                      "-k", "not without_osmesa"]))
"""
    )
    run = subprocess.run(
        [sys.executable, "-c", suite],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "2 skipped" in run.stdout and "error" not in run.stdout.lower(), run.stdout
    assert "no offscreen GL (install libosmesa6)" in run.stdout, run.stdout
