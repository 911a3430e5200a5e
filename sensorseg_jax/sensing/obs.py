"""The observation every scene hands to every method."""

from __future__ import annotations

import jax.numpy as jnp

from sensorseg_jax.pytree import pytree_dataclass

LEFT, RIGHT = -1, 1


@pytree_dataclass
class Obs:
    """What the robot sees at one tick.

    x:       f32[m] sensor vector; entries of an object that is not in view are 0.
    visible: bool[k] one flag per observed object (soccer: ball, goal).
    side:    i32[k] -1 / +1: the side (left / right of the image) where the object
             was last seen; the side it was lost to when it is not visible.
    """

    x: jnp.ndarray
    visible: jnp.ndarray
    side: jnp.ndarray

    @property
    def observed(self):
        """All objects in view: the vectors the state spaces are built from."""
        return jnp.all(self.visible, axis=-1)


def num_lost_codes(num_objects: int) -> int:
    """Each object is visible, lost left or lost right: 3**k codes, 0 = all visible."""
    return 3**num_objects


def lost_code(obs: Obs):
    """Index of the (visible | lost-left | lost-right) combination, 0 when all are visible."""
    digit = jnp.where(obs.visible, 0, jnp.where(obs.side < 0, 1, 2))
    weights = 3 ** jnp.arange(digit.shape[-1])
    return jnp.sum(digit * weights, axis=-1).astype(jnp.int32)
