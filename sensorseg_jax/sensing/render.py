"""The robot's camera rendered by MuJoCo, and the paper's image processor on its pixels.

`CameraRenderer` draws one camera of a `mujoco.MjModel` / `MjData` offscreen (on a
CPU machine with OSMesa: Debian's `libosmesa6` and `MUJOCO_GL=osmesa`; EGL works
too). `pixel_features` does what the paper's pipeline processor did: colour
filtering (the ball is red, the goal blue), edge points, and the five features:

x1, x2  ball diameter and centre u: a least-squares circle through the ball's edge
        points, leaving out the image border, so a ball cut by the image edge still
        gives its full size and its (possibly off-image) centre, as the model does.
x3..x5  goal: the leftmost and rightmost blue columns are its ends (a post, or where
        the goal leaves the image); their u and blue heights give x3, x4, x5.

Image coordinates as in `sensing.camera`: origin at the image centre, u to the
right, v up, in pixels. This module takes MuJoCo models only; it knows nothing of
the scenes (the caller says which geom groups to hide, e.g. the robot's own body).
"""

from __future__ import annotations

import functools
import os

import mujoco
import numpy as np

from sensorseg_jax import _gl_env

MIN_BALL_PIXELS = 4  # fewer red pixels than this: the ball is not seen
MIN_GOAL_PIXELS = 2


def _backend() -> str:
    backend = _gl_env.requested or os.environ.get("MUJOCO_GL", "osmesa").strip().lower()
    return backend if backend in ("egl", "glfw") else "osmesa"


def _context_class(backend: str):
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        from mujoco.osmesa import GLContext
    return GLContext


@functools.lru_cache(maxsize=None)
def gl_unavailable(backend: str | None = None) -> str | None:
    """Why `backend` (default: MUJOCO_GL) has no offscreen GL because something is not
    installed, or None; raises RuntimeError when everything is installed but no context
    can be made (a broken driver or a bug: not a reason to skip the rendered camera).

    Probed once per backend. The backend's shared library is loaded with ctypes before
    PyOpenGL is imported: without libOSMesa, PyOpenGL's import fails half way (an
    AttributeError on `glGetError`) and leaves broken modules behind, so it is not tried
    (see `sensorseg_jax._gl_env`). A context module that cannot be imported (no PyOpenGL)
    is missing too. Then a 1 x 1 context is made and freed.
    """
    backend = _backend() if backend is None else backend
    reason = _gl_env.backend_error(backend)
    if reason is not None:
        return reason
    try:
        context_class = _context_class(backend)
    except ImportError as err:
        return f"MUJOCO_GL={backend}: its GL context module cannot be imported ({err})"
    try:
        context = context_class(1, 1)
        try:
            context.make_current()
        finally:
            context.free()
    except Exception as err:
        raise RuntimeError(
            f"MUJOCO_GL={backend}: the GL libraries load but no offscreen context can be made "
            f"({type(err).__name__}: {err})"
        ) from err
    return None


def _gl_context(width: int, height: int):
    """An offscreen GL context: MUJOCO_GL picks egl (or glfw); anything else gets OSMesa."""
    backend = _backend()
    reason = gl_unavailable(backend)
    if reason is not None:
        raise RuntimeError(f"offscreen rendering is unavailable: {reason}")
    return _context_class(backend)(width, height)


class CameraRenderer:
    """Offscreen RGB renders of one named camera; hidden_groups are geom groups not drawn."""

    def __init__(
        self, model: mujoco.MjModel, camera: str, width: int, height: int, hidden_groups=()
    ):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"{width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}"
            )
        cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam_id < 0:
            raise ValueError(f"no camera named {camera!r} in the model")
        self.model, self.width, self.height = model, width, height
        self._gl = _gl_context(width, height)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=100)
        self._option = mujoco.MjvOption()
        for g in hidden_groups:
            self._option.geomgroup[g] = 0
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = cam_id
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._context)
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.zeros((height, width, 3), np.uint8)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """uint8[height, width, 3], row 0 at the top. Call mj_forward (or step) first."""
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self.model,
            data,
            self._option,
            None,
            self._camera,
            mujoco.mjtCatBit.mjCAT_ALL,
            self._scene,
        )
        mujoco.mjr_render(self._rect, self._scene, self._context)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._context)
        return np.flipud(self._rgb).copy()

    def close(self) -> None:
        if self._gl is not None:
            self._context.free()
            self._gl.free()
            self._gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# --- the image processor ---------------------------------------------------------------
def colour_masks(rgb: np.ndarray):
    """(red, blue) boolean masks: the colour filter of the paper's image processor."""
    r, g, b = (rgb[..., i].astype(np.int16) for i in range(3))
    red = (r > 128) & (g < 80) & (b < 80)
    blue = (b > 128) & (r < 80) & (g < 80)
    return red, blue


def _edge_points(mask: np.ndarray):
    """(u, v) of the edges between mask and non-mask pixels, inside the image.

    Pixel (row i, col j) spans u in [j, j+1) - W/2 and v in (H/2 - i - 1, H/2 - i];
    an edge sits on the border between two pixels, which keeps the fit unbiased.
    """
    h, w = mask.shape
    rows, cols = np.nonzero(mask[:, :-1] != mask[:, 1:])  # between col j and j+1
    u_h = cols + 1.0 - 0.5 * w
    v_h = 0.5 * h - rows - 0.5
    rows2, cols2 = np.nonzero(mask[:-1, :] != mask[1:, :])  # between row i and i+1
    u_v = cols2 + 0.5 - 0.5 * w
    v_v = 0.5 * h - rows2 - 1.0
    return np.concatenate([u_h, u_v]), np.concatenate([v_h, v_v])


def fit_circle(u: np.ndarray, v: np.ndarray):
    """Least-squares circle (Kasa): centre (uc, vc) and radius; None if degenerate."""
    if u.size < 5:
        return None
    a = np.stack([u, v, np.ones_like(u)], axis=1)
    rhs = -(u * u + v * v)
    sol, *_ = np.linalg.lstsq(a, rhs, rcond=None)
    uc, vc = -0.5 * sol[0], -0.5 * sol[1]
    r2 = uc * uc + vc * vc - sol[2]
    if not np.isfinite(r2) or r2 <= 0:
        return None
    return uc, vc, float(np.sqrt(r2))


def ball_from_mask(red: np.ndarray):
    """(visible, x1, x2) of the red blob."""
    if red.sum() < MIN_BALL_PIXELS:
        return False, 0.0, 0.0
    u, v = _edge_points(red)
    circle = fit_circle(u, v)
    if circle is None:  # too small to fit: centroid and the equal-area diameter
        rows, cols = np.nonzero(red)
        return (
            True,
            float(2 * np.sqrt(red.sum() / np.pi)),
            float(cols.mean() + 0.5 - 0.5 * red.shape[1]),
        )
    uc, _, radius = circle
    return True, 2.0 * radius, float(uc)


def goal_from_mask(blue: np.ndarray):
    """(visible, x3, x4, x5) from the blue region's leftmost and rightmost columns."""
    h, w = blue.shape
    counts = blue.sum(axis=0)
    cols = np.nonzero(counts)[0]
    if blue.sum() < MIN_GOAL_PIXELS or cols.size == 0:
        return False, 0.0, 0.0, 0.0

    def height(col):  # vertical extent of blue in the column (robust to a gap, e.g. the ball)
        rows = np.nonzero(blue[:, col])[0]
        return float(rows.max() - rows.min() + 1)

    left, right = cols[0], cols[-1]
    u_left, u_right = left - 0.5 * w, right + 1.0 - 0.5 * w
    h_left, h_right = height(left), height(right)
    x3 = 0.5 * (h_left + h_right)
    return True, x3, 0.5 * (u_left + u_right), (h_left - h_right) / x3


def pixel_features(rgb: np.ndarray):
    """x f32[5] (zeros for what is not seen) and visible bool[2] (ball, goal) from an image."""
    red, blue = colour_masks(rgb)
    ball_vis, x1, x2 = ball_from_mask(red)
    goal_vis, x3, x4, x5 = goal_from_mask(blue)
    x = np.array([x1, x2, x3, x4, x5], np.float32)
    return x, np.array([ball_vis, goal_vis])


__all__ = [
    "CameraRenderer",
    "gl_unavailable",
    "colour_masks",
    "fit_circle",
    "ball_from_mask",
    "goal_from_mask",
    "pixel_features",
    "MIN_BALL_PIXELS",
]
