"""Scenes: one interface (`base.Scene`), several engines. `make_scene(name)` picks one."""

from __future__ import annotations

from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes.base import (
    BALL_OUT,
    EVENT_NAMES,
    GOAL,
    ROBOT_OUT,
    RUNNING,
    TIMEOUT,
    Scene,
    SceneState,
)
from sensorseg_jax.scenes.gridworld import GridWorld
from sensorseg_jax.scenes.paper import PaperScene

_FACTORIES = {
    "gridworld": GridWorld,
    "paper": PaperScene,
}


# Engines with heavier dependencies, imported only when asked for by name.
_LAZY = {
    "mjx": "sensorseg_jax.scenes.mjx_scene",
    "mujoco_c": "sensorseg_jax.scenes.mujoco_c",
}


def register_scene(name: str, factory) -> None:
    """Add an engine (the MJX and C MuJoCo modules register themselves here on import)."""
    _FACTORIES[name] = factory


def scene_names() -> tuple[str, ...]:
    return tuple(sorted(set(_FACTORIES) | set(_LAZY)))


def make_scene(name: str, **kwargs) -> Scene:
    if name not in _FACTORIES and name in _LAZY:
        import importlib

        importlib.import_module(_LAZY[name])
    if name not in _FACTORIES:
        raise ParamError(f"unknown scene {name!r}; known scenes: {', '.join(scene_names())}")
    return _FACTORIES[name](**kwargs)


def scene_with_fov(name: str, fov: float, **kwargs):
    """(scene, params) with the camera's visual angle set to `fov` degrees. The MJX and C MuJoCo
    scenes bake the camera into their MJCF, so those are rebuilt for it."""
    scene = make_scene(name, **kwargs)
    params = scene.default_params()
    params = params.replace(camera=params.camera.replace(fov_deg=float(fov)))
    if name != "paper":
        kwargs.pop("standin", None)
        scene = make_scene(name, params=params, **kwargs)
        params = scene.default_params()
    return scene, params.validate()


__all__ = [
    "Scene",
    "SceneState",
    "GridWorld",
    "PaperScene",
    "make_scene",
    "register_scene",
    "scene_with_fov",
    "scene_names",
    "RUNNING",
    "GOAL",
    "BALL_OUT",
    "ROBOT_OUT",
    "TIMEOUT",
    "EVENT_NAMES",
]
