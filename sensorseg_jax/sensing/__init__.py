"""Sensing: what the robot observes (the observation pytree, the camera model, and the
memory kinds of `sensing.memory`, applied to any engine by `scenes.memory.with_memory`)."""

from sensorseg_jax.sensing.camera import (
    FEATURE_NAMES,
    FEATURE_RANGES,
    CameraView,
    project_scene,
    update_memory,
)
from sensorseg_jax.sensing.obs import Obs, lost_code, num_lost_codes

__all__ = [
    "Obs",
    "lost_code",
    "num_lost_codes",
    "FEATURE_NAMES",
    "FEATURE_RANGES",
    "CameraView",
    "project_scene",
    "update_memory",
]
