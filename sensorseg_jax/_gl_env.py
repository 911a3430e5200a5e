"""Keep `import mujoco` working when MUJOCO_GL names an offscreen backend that cannot load.

MuJoCo's Python package builds its GL context class when it is imported, if MUJOCO_GL
is set: for `osmesa` or `egl` that imports PyOpenGL, and without the backend's shared
library (no libOSMesa, no libEGL) PyOpenGL's import fails half way with
`AttributeError: 'NoneType' object has no attribute 'glGetError'`. That error escapes
`import mujoco`, so every MuJoCo-based module of this package would fail with it,
not just the rendered camera. `guard()` (run by `import sensorseg_jax`) loads the
backend's library with ctypes first, the way PyOpenGL would; if it cannot, and mujoco
is not imported yet, it sets MUJOCO_GL=disable (MuJoCo then builds no GL context) and
keeps the reason, which `sensing.render.gl_unavailable` reports. Nothing here imports
PyOpenGL or mujoco.
"""

from __future__ import annotations

import os
import sys

# The shared libraries each backend's PyOpenGL platform loads (names as in its ctypesloader).
BACKEND_LIBS = {"osmesa": ("OSMesa",), "egl": ("EGL", "GL")}
INSTALL_HINT = {
    "osmesa": "apt-get install libosmesa6",
    "egl": "a GPU driver with EGL, or apt-get install libegl1",
}

requested = None  # the MUJOCO_GL value guard() replaced, and why
disabled_reason = None


def library_error(name: str) -> str | None:
    """None if lib<name> loads as PyOpenGL loads it (lib<name>.so, then .so.9 ... .so.0), else why not."""
    import ctypes

    first = None
    for filename in [f"lib{name}.so"] + [f"lib{name}.so.{i}" for i in range(9, -1, -1)]:
        try:
            ctypes.CDLL(filename, ctypes.RTLD_GLOBAL)
            return None
        except OSError as exc:
            first = first or exc
    return f"lib{name}.so cannot be loaded ({first})"


def backend_error(backend: str) -> str | None:
    """None if every library of `backend` loads, else a line naming the library and the fix."""
    for name in BACKEND_LIBS.get(backend, ()):
        err = library_error(name)
        if err is not None:
            return f"MUJOCO_GL={backend}: {err}; install it ({INSTALL_HINT[backend]})"
    return None


def guard() -> None:
    global requested, disabled_reason
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if backend not in BACKEND_LIBS or "mujoco" in sys.modules:
        return
    reason = backend_error(backend)
    if reason is not None:
        requested, disabled_reason = backend, reason
        os.environ["MUJOCO_GL"] = "disable"
