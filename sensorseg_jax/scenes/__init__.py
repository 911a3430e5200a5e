"""Scenes: one interface (`base.Scene`), several engines. `make_scene(name)` picks one."""
from __future__ import annotations

from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes.base import (BALL_OUT, EVENT_NAMES, GOAL, ROBOT_OUT, RUNNING, TIMEOUT,
                                       Scene, SceneState)
from sensorseg_jax.scenes.gridworld import GridWorld
from sensorseg_jax.scenes.paper import PaperScene

_FACTORIES = {
    "gridworld": GridWorld,
    "paper": PaperScene,
}


def register_scene(name: str, factory) -> None:
    """Add an engine (the MJX and C MuJoCo scenes register themselves here)."""
    _FACTORIES[name] = factory


def scene_names() -> tuple[str, ...]:
    _load_optional()
    return tuple(sorted(_FACTORIES))


def make_scene(name: str, **kwargs) -> Scene:
    _load_optional()
    if name not in _FACTORIES:
        raise ParamError(f"unknown scene {name!r}; known scenes: {', '.join(sorted(_FACTORIES))}")
    return _FACTORIES[name](**kwargs)


def _load_optional() -> None:
    """Import engines with heavier dependencies only when a scene is asked for."""
    import importlib

    for module in ("sensorseg_jax.scenes.mjx_scene", "sensorseg_jax.scenes.mujoco_c"):
        try:
            importlib.import_module(module)
        except ModuleNotFoundError as err:
            if err.name != module:
                raise


__all__ = ["Scene", "SceneState", "GridWorld", "PaperScene", "make_scene", "register_scene",
           "scene_names", "RUNNING", "GOAL", "BALL_OUT", "ROBOT_OUT", "TIMEOUT", "EVENT_NAMES"]
