"""A fine hand-designed grid over x1..x5 for tabular Q-learning (the ceiling ladder's `fine_grid_q`).

The previous work's grid (`methods.grid`) cuts each feature in 3 levels; this one in
`levels` (default 6), at cut points given per feature, e.g. quantiles of observed
values (`FineGrid.from_quantiles`). Ball cell = x1 level x x2 level, plus lost-left and
lost-right; goal cell = x3 x x4 x x5 levels, plus lost-left and lost-right; state =
ball cell * goal cells + goal cell. Levels 6: 38 x 218 = 8284 states, 6^5 = 7776 of
them with ball and goal observed. The policy holds each primitive until the state
changes, as the previous work's does (`learning.policy.hold_until_state_changes`).

With `lost_cuts` (the ladder's `fine_grid_q_odometry`), a lost object's cell is not its lost
side but its remembered features (`sensing.memory`), cut at their own quantiles: L^2 lost ball
cells and L^3 lost goal cells for L lost levels, in place of the two lost codes each.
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
    """levels - 1 increasing cut points per feature x1..x5: f32[5, levels - 1]; and, for a
    memory's lost views, lost_levels - 1 per feature (None: the lost side only)."""

    cuts: jnp.ndarray
    lost_cuts: jnp.ndarray | None = None

    @property
    def levels(self) -> int:
        return int(self.cuts.shape[1]) + 1

    @property
    def lost_levels(self) -> int:
        return 0 if self.lost_cuts is None else int(self.lost_cuts.shape[1]) + 1

    def _lost_cells(self, power: int) -> int:
        return 2 if self.lost_cuts is None else self.lost_levels**power

    @property
    def ball_cells(self) -> int:
        return self.levels**2 + self._lost_cells(2)

    @property
    def goal_cells(self) -> int:
        return self.levels**3 + self._lost_cells(3)

    @property
    def num_states(self) -> int:
        return self.ball_cells * self.goal_cells

    @property
    def num_observed_states(self) -> int:
        return self.levels**5

    @staticmethod
    def from_quantiles(x, visible, levels: int = 6, lost_levels: int = 0) -> "FineGrid":
        """Cuts at the 1/levels, ..., (levels-1)/levels quantiles of each feature's values
        where its object is in view (x: [N, 5], visible: bool[N, 2]); with `lost_levels` >= 2,
        lost cuts at the quantiles of its values where it is out of view (its memory)."""
        if levels < 2 or lost_levels == 1 or lost_levels < 0:
            raise ParamError(
                f"levels={levels} must be >= 2 and lost_levels={lost_levels} 0 or >= 2"
            )
        x, visible = np.asarray(x, np.float64), np.asarray(visible, bool)
        cuts = jnp.asarray(_quantile_cuts(x, visible, levels, "observed"), jnp.float32)
        if not lost_levels:
            return FineGrid(cuts=cuts)
        lost = _quantile_cuts(x, ~visible, lost_levels, "remembered")
        return FineGrid(cuts=cuts, lost_cuts=jnp.asarray(lost, jnp.float32))

    @staticmethod
    def even(ranges, levels: int = 6) -> "FineGrid":
        """Cuts splitting each (low, high) range evenly."""
        return FineGrid(
            cuts=jnp.asarray(
                [np.linspace(lo, hi, levels + 1)[1:-1] for lo, hi in ranges], jnp.float32
            )
        )


def _quantile_cuts(x, where, levels: int, what: str) -> np.ndarray:
    """f64[5, levels - 1]: each feature's quantile cuts over the rows where its object's
    `where` (bool[N, 2]) holds."""
    qs = np.arange(1, levels) / levels
    cuts = []
    for i in range(5):
        values = x[where[:, 0 if i < 2 else 1], i]
        if values.size == 0:
            raise ParamError(f"no {what} values of feature x{i + 1} to take quantiles of")
        cuts.append(np.maximum.accumulate(np.quantile(values, qs)))
    return np.array(cuts)


def _levels(x, cuts):
    return [jnp.sum(x[i] >= cuts[i]).astype(jnp.int32) for i in range(5)]


def fine_state(grid: FineGrid, obs: Obs):
    """The fine-grid state index of one observation."""
    n = grid.levels
    lv = _levels(obs.x, grid.cuts)
    if grid.lost_cuts is None:
        ball_lost = jnp.where(obs.side[0] < 0, n * n, n * n + 1)
        goal_lost = jnp.where(obs.side[1] < 0, n**3, n**3 + 1)
    else:  # the remembered features' own cells
        m, lost = grid.lost_levels, _levels(obs.x, grid.lost_cuts)
        ball_lost = n * n + lost[1] * m + lost[0]
        goal_lost = n**3 + (lost[3] * m + lost[2]) * m + lost[4]
    ball = jnp.where(obs.visible[0], lv[1] * n + lv[0], ball_lost)
    goal = jnp.where(obs.visible[1], (lv[3] * n + lv[2]) * n + lv[4], goal_lost)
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
