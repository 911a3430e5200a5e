"""Simulation I: the toy world (100 x 100, goal circle r = 5 at the centre, 4 unit moves).

The input vector is the absolute position (x, y) as reals. The world has walls:
a move that would leave it stops at the edge.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.params import GridParams
from sensorseg_jax.scenes.base import (
    GOAL,
    RUNNING,
    Scene,
    SceneState,
    freeze_if_done,
    timeout_event,
)
from sensorseg_jax.sensing.obs import Obs

# up, down, left, right. A numpy table: an array made at import would start JAX's backend
# before a worker is pinned to its core (sensorseg_jax._xla, one_core_pool).
MOVES = np.array([[0.0, 1.0], [0.0, -1.0], [-1.0, 0.0], [1.0, 0.0]], np.float32)


def _obs(pos):
    return Obs(
        x=pos.astype(jnp.float32), visible=jnp.ones((1,), bool), side=jnp.ones((1,), jnp.int32)
    )


class GridWorld(Scene):
    name = "gridworld"
    primitive_names = ("up", "down", "left", "right")
    feature_names = ("x", "y")
    feature_ranges = ((0.0, 100.0), (0.0, 100.0))
    num_objects = 1

    def default_params(self) -> GridParams:
        return GridParams()

    def at_goal(self, pos, params):
        centre = 0.5 * params.size
        return jnp.sum((pos - centre) ** 2, axis=-1) <= params.goal_radius**2

    def reset(self, key, params: GridParams, observed: bool = True) -> SceneState:
        """Uniform start outside the goal circle."""

        def draw(carry):
            k, _ = carry
            k, sub = jax.random.split(k)
            return k, jax.random.uniform(sub, (2,)) * params.size

        _, pos = jax.lax.while_loop(
            lambda c: self.at_goal(c[1], params), draw, draw((key, jnp.zeros(2)))
        )
        return SceneState(world=pos, obs=_obs(pos), event=jnp.int32(RUNNING), t=jnp.int32(0))

    def state_at(self, pos, params: GridParams) -> SceneState:
        """A state at a chosen position (for tests and figures)."""
        pos = jnp.asarray(pos, jnp.float32)
        event = jnp.where(self.at_goal(pos, params), GOAL, RUNNING).astype(jnp.int32)
        return SceneState(world=pos, obs=_obs(pos), event=event, t=jnp.int32(0))

    def step(self, state: SceneState, primitive, params: GridParams) -> SceneState:
        pos = jnp.clip(state.world + params.step * jnp.asarray(MOVES)[primitive], 0.0, params.size)
        t = state.t + 1
        event = jnp.where(self.at_goal(pos, params), GOAL, RUNNING)
        new = SceneState(
            world=pos, obs=_obs(pos), event=timeout_event(event, t, params.trial_ticks), t=t
        )
        return freeze_if_done(state, new)
