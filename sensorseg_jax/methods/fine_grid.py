"""A fine hand-designed grid over x1..x5 for tabular Q-learning (the ceiling ladder's `fine_grid_q`).

The previous work's grid (`methods.grid`) cuts each feature in 3 levels; this one in
`levels` (default 6), at cut points given per feature, e.g. quantiles of observed
values (`FineGrid.from_quantiles`). Ball cell = x1 level x x2 level, plus lost-left and
lost-right; goal cell = x3 x x4 x x5 levels, plus lost-left and lost-right; state =
ball cell * goal cells + goal cell. Levels 6: 38 x 218 = 8284 states, 6^5 = 7776 of
them with ball and goal observed. The policy holds each primitive until the state
changes, as the previous work's does (`learning.policy.hold_until_state_changes`).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from sensorseg_jax.learning.policy import Hold, Policy, fresh_hold, hold_until_state_changes
from sensorseg_jax.params import ParamError
from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.sensing.obs import Obs


@pytree_dataclass
class FineGrid:
    """levels - 1 increasing cut points per feature x1..x5: f32[5, levels - 1]."""

    cuts: jnp.ndarray

    @property
    def levels(self) -> int:
        return int(self.cuts.shape[1]) + 1

    @property
    def ball_cells(self) -> int:
        return self.levels**2 + 2

    @property
    def goal_cells(self) -> int:
        return self.levels**3 + 2

    @property
    def num_states(self) -> int:
        return self.ball_cells * self.goal_cells

    @property
    def num_observed_states(self) -> int:
        return self.levels**5

    @staticmethod
    def from_quantiles(x, visible, levels: int = 6) -> "FineGrid":
        """Cuts at the 1/levels, ..., (levels-1)/levels quantiles of each feature's values
        where its object is in view (x: [N, 5], visible: bool[N, 2])."""
        if levels < 2:
            raise ParamError(f"levels={levels} must be >= 2")
        x, visible = np.asarray(x, np.float64), np.asarray(visible, bool)
        qs = np.arange(1, levels) / levels
        cuts = []
        for i in range(5):
            seen = x[visible[:, 0 if i < 2 else 1], i]
            if seen.size == 0:
                raise ParamError(f"no observed values of feature x{i + 1} to take quantiles of")
            c = np.quantile(seen, qs)
            cuts.append(np.maximum.accumulate(c))
        return FineGrid(cuts=jnp.asarray(np.array(cuts), jnp.float32))

    @staticmethod
    def even(ranges, levels: int = 6) -> "FineGrid":
        """Cuts splitting each (low, high) range evenly."""
        return FineGrid(
            cuts=jnp.asarray(
                [np.linspace(lo, hi, levels + 1)[1:-1] for lo, hi in ranges], jnp.float32
            )
        )


def fine_state(grid: FineGrid, obs: Obs):
    """The fine-grid state index of one observation."""
    n = grid.levels
    lv = [jnp.sum(obs.x[i] >= grid.cuts[i]).astype(jnp.int32) for i in range(5)]
    ball = jnp.where(
        obs.visible[0], lv[1] * n + lv[0], jnp.where(obs.side[0] < 0, n * n, n * n + 1)
    )
    goal = jnp.where(
        obs.visible[1], (lv[3] * n + lv[2]) * n + lv[4], jnp.where(obs.side[1] < 0, n**3, n**3 + 1)
    )
    return (ball * grid.goal_cells + goal).astype(jnp.int32)


@pytree_dataclass
class FineGridQPolicy(Policy):
    """Greedy on Q over the fine grid, each primitive held until the state changes."""

    grid: FineGrid
    q: jnp.ndarray  # f32[num_states, A]

    def init(self, obs):
        return fresh_hold()

    def act(self, carry: Hold, obs: Obs, key):
        s = fine_state(self.grid, obs)
        return hold_until_state_changes(carry, s, lambda st: jnp.argmax(self.q[st]))


__all__ = ["FineGrid", "fine_state", "FineGridQPolicy"]
