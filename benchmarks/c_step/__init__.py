"""The paper scene's tick as a plain C loop (`step.c`), built with the system C compiler, loaded by ctypes.

    lib = load()                      # None (and `why_not()` says why) without a compiler
    step = CPaperStep(params)         # params: SoccerParams (open field or walls)
    state = from_jax_state(jax_states)   # dict of contiguous arrays, one per field
    step.run(state, prims)            # prims: int32 [ticks, B]; advances `state` in place

The reference of `benchmarks.throughput` (`ratio_vs_c`): the same model and arithmetic as
the JAX step (tests/test_c_step.py checks them against each other), one auto-vectorised
loop over envs, structure of arrays, float32. Built once per source / compiler / flags
into `$SENSORSEG_C_CACHE` (default ~/.cache/sensorseg_jax/c_step, a temp dir if that is
not writable) with `$CC` (default `cc`) and `CFLAGS` below.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("step.c")
# -fno-math-errno / -fno-trapping-math: sqrtf without errno and if-converted divisions, so the
# loop vectorises; neither changes a result (no -ffast-math: no reassociation, IEEE semantics).
CFLAGS = ("-O3", "-march=native", "-fno-math-errno", "-fno-trapping-math", "-shared", "-fPIC")
MAX_PRIMS = 16
FLOAT_FIELDS = (
    "rx",
    "ry",
    "theta",
    "wl",
    "wr",
    "bx",
    "by",
    "bvx",
    "bvy",
    "x1",
    "x2",
    "x3",
    "x4",
    "x5",
)
INT_FIELDS = ("vis_ball", "vis_goal", "side_ball", "side_goal", "event", "t")

_lib = None
_why_not = None


class _Params(ctypes.Structure):
    _fields_ = (
        [("cmd_l", ctypes.c_float * MAX_PRIMS), ("cmd_r", ctypes.c_float * MAX_PRIMS)]
        + [
            (name, ctypes.c_float)
            for name in (
                "dt",
                "lag",
                "decay",
                "inv_wheel_base",
                "half_len",
                "half_wid",
                "radius",
                "restitution",
                "half_field",
                "half_goal_w",
                "goal_h",
                "focal",
                "half_img_w",
                "half_img_h",
                "cam_h",
                "near",
            )
        ]
        + [(name, ctypes.c_int32) for name in ("substeps", "image_delay", "trial_ticks", "walls")]
    )


class _State(ctypes.Structure):
    _fields_ = [(f, ctypes.POINTER(ctypes.c_float)) for f in FLOAT_FIELDS] + [
        (f, ctypes.POINTER(ctypes.c_int32)) for f in INT_FIELDS
    ]


def compiler() -> str | None:
    return shutil.which(os.environ.get("CC", "cc"))


def _cache_dir() -> Path:
    root = Path(
        os.environ.get("SENSORSEG_C_CACHE", Path.home() / ".cache" / "sensorseg_jax" / "c_step")
    )
    try:
        root.mkdir(parents=True, exist_ok=True)
        probe = root / ".probe"
        probe.touch()
        probe.unlink()
        return root
    except OSError:
        return Path(tempfile.mkdtemp(prefix="sensorseg_c_step_"))


def build() -> Path:
    """Compile step.c (once per source, compiler and flags); returns the shared library's path."""
    cc = compiler()
    if cc is None:
        raise RuntimeError(f"no C compiler ({os.environ.get('CC', 'cc')!r} not on PATH)")
    version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout
    tag = hashlib.sha256(
        (SOURCE.read_text() + cc + version + " ".join(CFLAGS)).encode()
    ).hexdigest()[:16]
    lib = _cache_dir() / f"step_{tag}.so"
    if not lib.exists():
        tmp = lib.with_suffix(f".{os.getpid()}.tmp")
        proc = subprocess.run(
            [cc, *CFLAGS, "-o", str(tmp), str(SOURCE), "-lm"], capture_output=True, text=True
        )
        if proc.returncode != 0:
            raise RuntimeError(f"{cc} failed on {SOURCE}:\n{proc.stderr}")
        os.replace(tmp, lib)
    return lib


def load():
    """The loaded library, or None when it cannot be built (`why_not()` says why)."""
    global _lib, _why_not
    if _lib is None and _why_not is None:
        try:
            _lib = ctypes.CDLL(str(build()))
            _lib.run_ticks.argtypes = [
                ctypes.c_int64,
                ctypes.c_int64,
                ctypes.POINTER(_Params),
                ctypes.POINTER(ctypes.c_int32),
                ctypes.POINTER(_State),
            ]
            _lib.run_ticks.restype = None
        except (RuntimeError, OSError) as err:
            _why_not = str(err)
    return _lib


def why_not() -> str | None:
    load()
    return _why_not


def cflags() -> str:
    return f"{compiler()} {' '.join(CFLAGS)}"


class CPaperStep:
    """The params of one scene as the C struct; `run(state, prims)` advances a state dict in place."""

    def __init__(self, params):
        from benchmarks.numpy_step import PWS8, PWS9

        lib = load()
        if lib is None:
            raise RuntimeError(f"the C reference step is unavailable: {why_not()}")
        self.lib = lib
        g = lambda x: float(np.asarray(x))  # noqa: E731
        table = {"pws8": PWS8, "pws9": PWS9}[params.primitive_set] * g(params.max_speed)
        p = _Params()
        for k, (l, r) in enumerate(table):
            p.cmd_l[k], p.cmd_r[k] = l, r
        substeps = int(params.substeps)
        dt = g(params.tick) / substeps
        p.dt = dt
        p.lag = np.exp(np.float32(-dt / g(params.motor_lag)))  # as the JAX step: float32 exp
        p.decay = g(params.ball_decay) ** (dt / g(params.ball_decay_period))
        p.inv_wheel_base = 1.0 / (2.0 * g(params.max_speed) / g(params.max_turn_rate))
        p.half_len, p.half_wid = 0.5 * g(params.robot_length), 0.5 * g(params.robot_width)
        p.radius, p.restitution = 0.5 * g(params.ball_diameter), g(params.ball_restitution)
        p.half_field, p.half_goal_w, p.goal_h = (
            0.5 * g(params.field_size),
            0.5 * g(params.goal_width),
            g(params.goal_height),
        )
        cam = params.camera
        p.half_img_w, p.half_img_h = 0.5 * g(cam.image_width), 0.5 * g(cam.image_height)
        p.focal = g(cam.focal_px)
        p.cam_h, p.near = g(cam.height), g(cam.near)
        p.substeps, p.image_delay, p.trial_ticks = (
            substeps,
            int(g(params.image_delay_ticks)),
            int(g(params.trial_ticks)),
        )
        p.walls = int(bool(params.walls))
        self.params = p

    def run(self, state: dict, prims) -> dict:
        prims = np.ascontiguousarray(prims, np.int32)
        if prims.ndim == 1:
            prims = prims[None]
        n = state["rx"].shape[0]
        assert prims.shape[1] == n, (prims.shape, n)
        st = _State(
            **{f: state[f].ctypes.data_as(ctypes.POINTER(ctypes.c_float)) for f in FLOAT_FIELDS},
            **{f: state[f].ctypes.data_as(ctypes.POINTER(ctypes.c_int32)) for f in INT_FIELDS},
        )
        self.lib.run_ticks(
            n,
            prims.shape[0],
            ctypes.byref(self.params),
            prims.ctypes.data_as(ctypes.POINTER(ctypes.c_int32)),
            ctypes.byref(st),
        )
        return state


def from_jax_state(state) -> dict:
    """A batched `SceneState` of the paper scene -> one contiguous array per field (float32 / int32)."""
    w, o = state.world, state.obs
    # Copies: np.asarray of a JAX array may be a view of its buffer, which the C step would overwrite.
    f = lambda a: np.array(a, np.float32, order="C", copy=True)  # noqa: E731
    i = lambda a: np.array(a, np.int32, order="C", copy=True)  # noqa: E731
    x = np.asarray(o.x)
    return dict(
        rx=f(w.robot_xy[:, 0]),
        ry=f(w.robot_xy[:, 1]),
        theta=f(w.theta),
        wl=f(w.wheels[:, 0]),
        wr=f(w.wheels[:, 1]),
        bx=f(w.ball_xy[:, 0]),
        by=f(w.ball_xy[:, 1]),
        bvx=f(w.ball_vel[:, 0]),
        bvy=f(w.ball_vel[:, 1]),
        **{f"x{k + 1}": f(x[:, k]) for k in range(5)},
        vis_ball=i(o.visible[:, 0]),
        vis_goal=i(o.visible[:, 1]),
        side_ball=i(o.side[:, 0]),
        side_goal=i(o.side[:, 1]),
        event=i(state.event),
        t=i(state.t),
    )


def as_numpy_state(state: dict) -> dict:
    """The C state dict in the layout of `benchmarks.numpy_step` (for comparisons)."""
    s = state
    return dict(
        robot_xy=np.stack([s["rx"], s["ry"]], 1),
        theta=s["theta"].copy(),
        wheels=np.stack([s["wl"], s["wr"]], 1),
        ball_xy=np.stack([s["bx"], s["by"]], 1),
        ball_vel=np.stack([s["bvx"], s["bvy"]], 1),
        x=np.stack([s[f"x{k}"] for k in range(1, 6)], 1),
        visible=np.stack([s["vis_ball"], s["vis_goal"]], 1).astype(bool),
        side=np.stack([s["side_ball"], s["side_goal"]], 1),
        event=s["event"].copy(),
        t=s["t"].copy(),
    )


__all__ = ["CPaperStep", "load", "why_not", "build", "cflags", "from_jax_state", "as_numpy_state"]
