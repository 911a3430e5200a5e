"""Pictures (matplotlib, Agg): arrays and params in, figures out; no scene imports.

`scene_views`: top view of the field and the camera view rebuilt from x1..x5.
`states`: constructed state spaces and Table 1.
"""

from sensorseg_jax.plotting.scene_views import (
    draw_camera_view,
    draw_top_view,
    goal_ends_from_features,
    save_state_png,
)

__all__ = ["draw_top_view", "draw_camera_view", "goal_ends_from_features", "save_state_png"]
