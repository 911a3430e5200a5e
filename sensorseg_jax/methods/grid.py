"""The previous work's hand-designed state space (Asada et al. 1995a) and its Q policy.

Ball: position {left, centre, right} x size {small, medium, large} = 9 cells, plus
lost-left and lost-right = 11. Goal: position x size x orientation = 27 cells, plus
lost-left and lost-right = 29. State = ball cell * 29 + goal cell: 319 states,
243 = 3^5 of them with ball and goal observed. Thresholds at thirds of each
feature's nominal range (`sensing.camera.FEATURE_RANGES`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from sensorseg_jax.learning.policy import Hold, Policy, fresh_hold, hold_until_state_changes
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.sensing.camera import FEATURE_RANGES
from sensorseg_jax.sensing.obs import Obs

BALL_CELLS, GOAL_CELLS = 11, 29
NUM_STATES = BALL_CELLS * GOAL_CELLS
NUM_OBSERVED_STATES = 3**5
# With memory in the sensor vector (issue 23), a designer's coarse bins of it: a lost object's
# cell is its lost side x the third of its remembered size (x1 for the ball, x3 for the goal:
# how near it was, or is estimated to be). 15 ball cells x 33 goal cells.
MEMORY_BALL_CELLS, MEMORY_GOAL_CELLS = 15, 33
NUM_MEMORY_STATES = MEMORY_BALL_CELLS * MEMORY_GOAL_CELLS


def _thirds(lo, hi):
    return (lo + (hi - lo) / 3.0, lo + 2.0 * (hi - lo) / 3.0)


@pytree_dataclass
class GridThresholds:
    """Two cut points per feature x1..x5 (a sweepable pytree)."""

    cuts: jnp.ndarray = None  # f32[5, 2]

    @staticmethod
    def thirds() -> "GridThresholds":
        return GridThresholds(
            cuts=jnp.array([_thirds(lo, hi) for lo, hi in FEATURE_RANGES], jnp.float32)
        )


def _level(value, cuts):
    return (value >= cuts[0]).astype(jnp.int32) + (value >= cuts[1]).astype(jnp.int32)


def grid_state(th: GridThresholds, obs: Obs, memory_bins: bool = False):
    """The hand-designed state index of one observation (`memory_bins`: with the memory bins)."""
    lv = [_level(obs.x[i], th.cuts[i]) for i in range(5)]
    ball_lost = jnp.where(obs.side[0] < 0, 9, 10)
    goal_lost = jnp.where(obs.side[1] < 0, 27, 28)
    goal_cells = GOAL_CELLS
    if memory_bins:
        ball_lost = jnp.where(obs.side[0] < 0, 9, 12) + lv[0]
        goal_lost = jnp.where(obs.side[1] < 0, 27, 30) + lv[2]
        goal_cells = MEMORY_GOAL_CELLS
    ball = jnp.where(obs.visible[0], lv[1] * 3 + lv[0], ball_lost)
    goal = jnp.where(obs.visible[1], (lv[3] * 3 + lv[2]) * 3 + lv[4], goal_lost)
    return (ball * goal_cells + goal).astype(jnp.int32)


def observed_states() -> np.ndarray:
    """Indices of the 243 states with ball and goal observed."""
    return np.array([b * GOAL_CELLS + g for b in range(9) for g in range(27)])


@pytree_dataclass
class GridQPolicy(Policy):
    """Greedy on Q over the hand-designed states, each action held until the state changes."""

    thresholds: GridThresholds
    q: jnp.ndarray  # f32[NUM_STATES, A] (NUM_MEMORY_STATES with memory_bins)
    memory_bins: bool = static(False)

    def init(self, obs):
        return fresh_hold()

    def act(self, carry: Hold, obs: Obs, key):
        s = grid_state(self.thresholds, obs, self.memory_bins)
        return hold_until_state_changes(carry, s, lambda st: jnp.argmax(self.q[st]))


def easiness(obs: Obs):
    """How easy a start is for learning from easy missions: a big (near) ball and goal, both seen.

    Hand-designed, like the grid itself: the sum of x1 and x3 over their ranges.
    """
    (b_lo, b_hi), (g_lo, g_hi) = FEATURE_RANGES[0], FEATURE_RANGES[2]
    score = (obs.x[0] - b_lo) / (b_hi - b_lo) + (obs.x[2] - g_lo) / (g_hi - g_lo)
    return jnp.where(obs.observed, score, -1.0)
