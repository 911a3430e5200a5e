"""Method 1: action-based state space construction with concentration ellipsoids.

The paper's "Algorithm for the first method", for any scene:
  1. the target zone Z_T is the goal;
  2. from random starts, a random primitive is repeated until Z_T is reached or
     the fixed interval (`action_ticks`) expires (thousands of envs at once);
  3. the start vectors of successes are stored with their primitive, skipping
     starts already inside an earlier state;
  4. one concentration ellipsoid per primitive -> the states S_k^a of stage k;
  5. Z_T <- Z_T + the new states (overlaps: smallest Mahalanobis distance wins);
  6. stop when a sample of observed vectors is almost covered, or a stage adds nothing.
Search time = every tick simulated while building, summed over all envs.

One stage is one pure function (`make_stage`): the Python driver `build` loops over
stages with a progress bar; `build_batch` runs the same loop with each stage vmapped over a
batch of points (the sweeps); `make_build` scans the same function for `vmap` over seeds.
Beyond the paper (off by default): a precision boundary per state, an action that ends
after its state's longest built run, a Q-learned map over the states (`learn_actions`);
`methods.action_search` chooses each state's primitive by trial (Table 1's proposed_plus).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.learning import qlearning as QL
from sensorseg_jax.learning.policy import Policy, fresh_hold, hold_until_state_changes
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.params import ParamError, check_batch_size
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.rollouts import REACHED, explore, random_rollouts, record_runs, walked_starts
from sensorseg_jax.scenes.base import GOAL, RUNNING, Scene, jit_over_params
from sensorseg_jax.sensing.obs import Obs, lost_code, num_lost_codes


@pytree_dataclass
class Method1Config:
    action_ticks: int = 100  # the fixed interval; 1 = the paper's fixed-length reference
    coverage_threshold: float = 0.95  # stop when this share of observed vectors is in a state
    ridge: float = 1e-3  # covariance guard, in units of each feature's range
    rollouts_per_stage: int = static(65536)
    max_stages: int = static(12)
    coverage_samples: int = static(16384)
    min_points: int = static(20)  # fewer successes for a primitive -> no state
    lost_rollouts: int = static(32768)  # rollouts that pick the action of each lost code
    # Data: rollouts from fresh random resets (explore_envs = 0, the paper's sampling),
    # or, for one-tick actions only, one-tick transitions from every state visited by
    # explore_envs random-primitive runs of explore_ticks ticks (the first stage needs
    # starts one tick from the goal, and random resets essentially never are).
    explore_envs: int = static(0)
    explore_ticks: int = static(100)
    # How the built policy ends an action (`Method1Policy`; open reading, docs/readings.md).
    switch_on: str = static("lower_stage")
    lost_switch: bool = static(True)
    # Variants beyond the paper (issue 22; the paper's rows keep these defaults):
    # `boundary="precision"` shrinks each new ellipsoid from the concentration boundary
    # m + 2 to the largest Mahalanobis radius inside which its primitive kept its promise
    # for at least `min_precision` of the stage's starts (`precision_radius`);
    # `overrun=True` ends a held action once it has run as long as the longest run
    # among the successes that built its state (`Method1Policy`).
    boundary: str = static("concentration")
    min_precision: float = 0.5
    overrun: bool = static(False)
    # Memory rows (issue 23): each stage's rollouts (and the coverage sample) start where a
    # random primitive held 0..start_walk_ticks ticks from a fresh reset took the robot
    # (`rollouts.walked_starts`), so lost views with their memory get states of their own;
    # the walks count as search ticks. 0 = fresh resets (the paper's sampling).
    start_walk_ticks: int = static(0)
    # Lost views (issue 23). "code" (the paper's): one primitive per lost code. "states": with
    # memory in the sensor vector, lost-view states built by method 1's own rule: starts where
    # a random primitive held 1..lost_walk_ticks ticks from a fresh reset took the robot (so an
    # object it saw is now out of view, its memory in x), a random primitive repeated until
    # the target zone (the in-view states); one concentration ellipsoid per (lost code,
    # primitive) over the successful starts' vectors. A lost vector outside all of its code's
    # ellipsoids takes the code's primitive, chosen from the same runs.
    lost_views: str = static("code")
    lost_walk_ticks: int = static(60)

    def validate(self) -> "Method1Config":
        for name in (
            "rollouts_per_stage",
            "max_stages",
            "coverage_samples",
            "min_points",
            "lost_rollouts",
            "explore_ticks",
        ):
            check_batch_size(name, getattr(self, name))
        if self.start_walk_ticks < 0 or (self.start_walk_ticks and self.explore_envs):
            raise ParamError(
                f"start_walk_ticks={self.start_walk_ticks} must be >= 0, and 0 with explore_envs"
            )
        if self.switch_on not in SWITCH_RULES:
            raise ParamError(f"switch_on={self.switch_on!r} must be one of {SWITCH_RULES}")
        if self.lost_views not in LOST_VIEW_RULES:
            raise ParamError(f"lost_views={self.lost_views!r} must be one of {LOST_VIEW_RULES}")
        if self.lost_views == "states":
            check_batch_size("lost_walk_ticks", self.lost_walk_ticks)
        if self.boundary not in BOUNDARY_RULES:
            raise ParamError(f"boundary={self.boundary!r} must be one of {BOUNDARY_RULES}")
        if isinstance(self.min_precision, float) and not 0 < self.min_precision <= 1:
            raise ParamError(f"min_precision={self.min_precision} must be in (0, 1]")
        if self.explore_envs < 0:
            raise ParamError(f"explore_envs={self.explore_envs} must be >= 0")
        if self.explore_envs and self.action_ticks != 1:
            raise ParamError(
                f"explore_envs={self.explore_envs} needs action_ticks=1 (one-tick transitions), "
                f"got action_ticks={self.action_ticks}"
            )
        if isinstance(self.action_ticks, (int, np.integer)) and self.action_ticks < 1:
            raise ParamError(f"action_ticks={self.action_ticks} must be >= 1")
        if isinstance(self.coverage_threshold, float) and not 0 < self.coverage_threshold <= 1:
            raise ParamError(f"coverage_threshold={self.coverage_threshold} must be in (0, 1]")
        return self


@pytree_dataclass
class BuildState:
    """Everything the construction carries from stage to stage."""

    ells: E.Ellipsoids  # K = max_stages * num_primitives slots; stage k fills k*A .. k*A+A-1
    transitions: jnp.ndarray  # i32[K, K + 1]: successes from slot i ending in slot j (K = goal)
    stage_ticks: jnp.ndarray  # i32[max_stages] ticks simulated per stage
    stage_points: jnp.ndarray  # i32[max_stages, A] stored start vectors per primitive
    coverage: jnp.ndarray  # f32[max_stages] coverage after each stage
    slot_ticks: jnp.ndarray  # i32[K] longest run among the successes that built each slot
    num_stages: jnp.ndarray  # i32 stages that added at least one state
    finished: jnp.ndarray  # bool


NO_STAGE = 1 << 20


@pytree_dataclass
class HeldAction:
    stage: jnp.ndarray  # i32 stage of the state the held action belongs to (NO_STAGE: none)
    slot: jnp.ndarray  # i32 that state's slot
    primitive: jnp.ndarray  # i32
    ticks: jnp.ndarray  # i32 ticks it has been held
    code: jnp.ndarray  # i32 lost code seen on the previous tick
    limit: jnp.ndarray  # i32 ticks after which it ends (the interval, or its state's longest run)


SWITCH_RULES = ("lower_stage", "lower_or_leave", "stage_change", "state_change")
BOUNDARY_RULES = ("concentration", "precision")
LOST_VIEW_RULES = ("code", "states")


@pytree_dataclass
class Method1Policy(Policy):
    """The policy the state space implies: classify x, repeat its state's primitive.

    Deciding: an observed x takes the action of the state that owns it (lowest stage, then
    smallest Mahalanobis distance; outside every ellipsoid, the nearest one's); with an
    object out of view, the action of its lost code. When a held action ends is the open
    reading "method 1's decision rule" (docs/readings.md), `switch_on`:
    - "lower_stage" (the paper's): when x enters a state of a lower stage than the one
      the action was chosen in;
    - "lower_or_leave": that, or x leaves the chosen state's ellipsoid;
    - "stage_change": that, or x falls into a state of a higher stage;
    - "state_change": whenever the owning state changes.
    `lost_switch` also ends it when the lost code changes. An action chosen outside every
    state ends in the first state entered, and every action after `action_ticks` (one tick:
    the fixed-length reference decides every tick); with `overrun` (beyond the paper), after
    its state's longest built run (`slot_ticks`, `lost_ticks`) instead.
    """

    ells: E.Ellipsoids
    actions: jnp.ndarray  # i32[K] primitive of each slot
    lost_actions: jnp.ndarray  # i32[3**k] primitive of each lost code
    action_ticks: jnp.ndarray  # i32 the construction interval
    slot_ticks: jnp.ndarray = None  # i32[K] longest run among the successes that built each slot
    lost_ticks: jnp.ndarray = None  # i32[3**k] longest successful run of each lost code's primitive
    # lost_views="states": ellipsoids over lost vectors, `rank` = their lost code; their primitives
    lost_ells: E.Ellipsoids = None
    lost_slot_actions: jnp.ndarray = None  # i32[L]
    switch_on: str = static("lower_stage")
    lost_switch: bool = static(True)
    overrun: bool = static(False)

    def init(self, obs: Obs):
        return HeldAction(
            stage=jnp.int32(NO_STAGE),
            slot=jnp.int32(-1),
            primitive=jnp.int32(0),
            ticks=jnp.int32(self.action_ticks),
            code=lost_code(obs),
            limit=jnp.int32(self.action_ticks),
        )

    def compact(self) -> "Method1Policy":
        """The same policy over its active slots only (padded to a power of two), in their
        order: the same decisions, fewer ellipsoids to test per tick. Slot numbers change,
        so keep the full policy where slots are matched to the build (host-side: needs the
        number of active slots)."""
        return self.compact_to(E.compact_size(self.ells))

    def compact_to(self, size: int) -> "Method1Policy":
        """`compact` to a given size (>= the active slots): vmappable, for a batch's shared size."""
        if size >= self.ells.active.shape[-1]:
            return self
        order = E.compact_order(self.ells, size)
        return self.replace(
            ells=jax.tree.map(lambda a: E.take(a, order), self.ells),
            actions=E.take(self.actions, order),
            slot_ticks=None if self.slot_ticks is None else E.take(self.slot_ticks, order),
        )

    def act(self, carry: HeldAction, obs: Obs, key):
        slot, inside = E.classify(self.ells, obs.x)
        stage = self.ells.rank[slot]
        code = lost_code(obs)
        if self.switch_on == "lower_stage":
            arrived = obs.observed & inside & (stage < carry.stage)
        elif self.switch_on == "lower_or_leave":
            delta = E.mahalanobis(self.ells, obs.x)
            left = (carry.stage != NO_STAGE) & (
                delta[jnp.maximum(carry.slot, 0)] > self.ells.boundary
            )
            arrived = obs.observed & ((inside & (stage < carry.stage)) | left)
        elif self.switch_on == "stage_change":
            arrived = obs.observed & inside & (stage != carry.stage)
        else:
            arrived = obs.observed & ((slot != carry.slot) | (carry.stage == NO_STAGE))
        if self.lost_switch:
            arrived = arrived | (~obs.observed & (code != carry.code))
        decide = arrived | (carry.ticks >= (carry.limit if self.overrun else self.action_ticks))
        chosen = jnp.where(obs.observed, self.actions[slot], self.lost_action(obs, code))
        primitive = jnp.where(decide, chosen, carry.primitive).astype(jnp.int32)
        limit = (
            jnp.maximum(jnp.where(obs.observed, self.slot_ticks[slot], self.lost_ticks[code]), 1)
            if self.overrun
            else jnp.asarray(self.action_ticks, jnp.int32)
        )
        # A decision outside every state (nearest state's action, or a lost code's) promises no
        # stage: the first state entered then ends it.
        held = HeldAction(
            stage=jnp.where(decide, jnp.where(obs.observed & inside, stage, NO_STAGE), carry.stage),
            slot=jnp.where(decide, slot, carry.slot),
            primitive=primitive,
            ticks=jnp.where(decide, 1, carry.ticks + 1),
            code=code,
            limit=jnp.where(decide, limit, carry.limit).astype(jnp.int32),
        )
        return primitive, held

    def _lost_slot(self, obs: Obs, code):
        """(lost-view slot, inside) of a lost vector among its own code's lost-view states."""
        mine = self.lost_ells.replace(active=self.lost_ells.active & (self.lost_ells.rank == code))
        return E.classify(mine, obs.x)

    def lost_action(self, obs: Obs, code):
        """The primitive of a lost vector: its lost-view state's (lost_views="states"), else
        its lost code's."""
        if self.lost_ells is None:
            return self.lost_actions[code]
        lslot, inside = self._lost_slot(obs, code)
        return jnp.where(inside, self.lost_slot_actions[lslot], self.lost_actions[code])

    @property
    def num_states(self) -> int:
        """Slots, lost codes, and lost-view states: the range of `state_of`."""
        lost_view = 0 if self.lost_ells is None else self.lost_ells.active.shape[0]
        return self.ells.active.shape[0] + self.lost_actions.shape[0] + lost_view

    def state_of(self, obs: Obs):
        """State index: a slot for observed vectors; K + lost code otherwise, or, inside a
        lost-view state, K + codes + its slot."""
        slot, _ = E.classify(self.ells, obs.x)
        code = lost_code(obs)
        K, codes = self.ells.active.shape[0], self.lost_actions.shape[0]
        lost = K + code
        if self.lost_ells is not None:
            lslot, inside = self._lost_slot(obs, code)
            lost = jnp.where(inside, K + codes + lslot, lost)
        return jnp.where(obs.observed, slot, lost)

    def decision_states(self) -> list[int]:
        """The states a decision can be taken in (host-side): the active slots, then K + each
        lost code (code 0, everything in view, is not a lost view), then the lost-view states."""
        K, codes = self.ells.active.shape[0], self.lost_actions.shape[0]
        lost_view = (
            []
            if self.lost_ells is None
            else [K + codes + int(j) for j in np.flatnonzero(np.asarray(self.lost_ells.active))]
        )
        return (
            [int(j) for j in np.flatnonzero(np.asarray(self.ells.active))]
            + list(range(K + 1, K + codes))
            + lost_view
        )

    def action_of(self, state) -> int:
        """The primitive chosen in `state` (a `state_of` index; host-side)."""
        K, codes = self.ells.active.shape[0], self.lost_actions.shape[0]
        if state < K:
            return int(self.actions[state])
        if state < K + codes:
            return int(self.lost_actions[state - K])
        return int(self.lost_slot_actions[state - K - codes])

    def with_action(self, state, primitive) -> "Method1Policy":
        """The same policy with `state`'s primitive set to `primitive` (jittable, both traced)."""
        K, codes = self.ells.active.shape[0], self.lost_actions.shape[0]
        set_at = lambda a, base: jnp.where(  # noqa: E731
            jnp.arange(a.shape[0]) == state - base, primitive, a
        ).astype(jnp.int32)
        changed = self.replace(
            actions=set_at(self.actions, 0), lost_actions=set_at(self.lost_actions, K)
        )
        if self.lost_ells is None:
            return changed
        return changed.replace(lost_slot_actions=set_at(self.lost_slot_actions, K + codes))


def in_zone(obs: Obs, ells: E.Ellipsoids):
    """The target zone Z_T (besides the goal): an observed vector inside some state."""
    return obs.observed & E.inside_any(ells, obs.x)


def _slot_layout(config: Method1Config, num_primitives: int):
    slots = config.max_stages * num_primitives
    return (
        slots,
        np.repeat(np.arange(1, config.max_stages + 1), num_primitives),
        np.tile(np.arange(num_primitives), config.max_stages),
    )


def init_build(scene: Scene, config: Method1Config) -> BuildState:
    slots, slot_stage, _ = _slot_layout(config, scene.num_primitives)
    zeros = lambda shape, dtype=np.int32: jax.device_put(np.zeros(shape, dtype))  # noqa: E731
    return BuildState(  # numpy made, then moved: no small XLA program per array (E.empty)
        ells=E.empty(slots, scene.obs_dim).replace(
            rank=jax.device_put(slot_stage.astype(np.int32))
        ),
        transitions=zeros((slots, slots + 1)),
        stage_ticks=zeros(config.max_stages),
        stage_points=zeros((config.max_stages, scene.num_primitives)),
        coverage=zeros(config.max_stages, np.float32),
        slot_ticks=zeros(slots),
        num_stages=jax.device_put(np.int32(0)),
        finished=jax.device_put(np.bool_(False)),
    )


def coverage_sample(scene: Scene, params, config: Method1Config, key):
    """Observed vectors of random starts (walked ones with `start_walk_ticks`, the running and
    observed among them): the sample coverage is measured on."""
    if not config.start_walk_ticks:
        return scene.reset_batch(key, params, config.coverage_samples).obs.x
    walk = lambda k: walked_starts(
        scene, params, k, config.coverage_samples, config.start_walk_ticks
    )  # noqa: E731
    states, _ = jax.jit(walk)(key)
    ok = np.asarray((states.event == RUNNING) & states.obs.observed)
    return jnp.asarray(np.asarray(states.obs.x)[ok])


def precision_radius(delta, tried, success, boundary, min_precision, min_points):
    """The largest Mahalanobis radius r <= `boundary` such that, of the tried starts with
    delta <= r, at least `min_precision` succeeded and at least `min_points` did; 0 if none.

    delta f32[N] (inf for starts of other primitives), tried / success bool[N]."""
    d = jnp.where(tried, delta, jnp.inf)
    order = jnp.argsort(d)
    d, hit = d[order], success[order] & tried[order]
    wins = jnp.cumsum(hit.astype(jnp.float32))
    runs = jnp.arange(1, d.shape[0] + 1, dtype=jnp.float32)
    good = (d <= boundary) & (wins >= min_points) & (wins >= min_precision * runs)
    return jnp.max(jnp.where(good, d, 0.0))


def _shrink(mean, cov, whiten, ok, x, prims, tried, success, config: Method1Config):
    """`boundary="precision"`: scale each fitted ellipsoid to its `precision_radius` (the
    ellipsoid keeps its centre and shape; Delta <= m + 2 then tests the smaller radius)."""
    m = x.shape[-1]
    bound = m + 2.0

    def one(a, mu, w):
        delta = jnp.sum(((x - mu) @ w.T) ** 2, axis=-1)  # Delta = |W (x - mu)|^2, as E.mahalanobis
        return precision_radius(
            delta, tried & (prims == a), success, bound, config.min_precision, config.min_points
        )

    r = jax.vmap(one)(jnp.arange(mean.shape[0]), mean, whiten)
    factor = jnp.where(r > 0, r / bound, 1.0)
    return (
        mean,
        cov * factor[:, None, None],
        whiten / jnp.sqrt(factor)[:, None, None],
        ok & (r > 0),
    )


def _add_stage(
    bs: BuildState,
    config: Method1Config,
    scale,
    x,
    prims,
    success,
    dest,
    ticks,
    cover_x,
    run_ticks=None,
    tried=None,
):
    """Fit one ellipsoid per primitive to the successful start vectors; update everything.

    `dest`: the slot each success arrived in (the slot count stands for the goal).
    `run_ticks`: i32[N] ticks each run took (for the slots' longest runs); `tried`: bool[N]
    the starts that were run (the precision boundary's denominator).
    """
    A = bs.stage_points.shape[1]
    k = jnp.minimum(bs.num_stages, config.max_stages - 1)

    def fit_action(a):
        return E.fit(x, success & (prims == a), scale, config.ridge, config.min_points)

    mean, cov, whiten, ok = jax.vmap(fit_action)(jnp.arange(A))
    if config.boundary == "precision":
        mean, cov, whiten, ok = _shrink(mean, cov, whiten, ok, x, prims, tried, success, config)
    base = k * A
    new = E.Ellipsoids(
        mean=jax.lax.dynamic_update_slice(bs.ells.mean, mean, (base, 0)),
        cov=jax.lax.dynamic_update_slice(bs.ells.cov, cov, (base, 0, 0)),
        whiten=jax.lax.dynamic_update_slice(bs.ells.whiten, whiten, (base, 0, 0)),
        active=jax.lax.dynamic_update_slice(bs.ells.active, ok, (base,)),
        rank=bs.ells.rank,
    )
    run_ticks = jnp.ones_like(prims) if run_ticks is None else run_ticks
    longest = jax.vmap(lambda a: jnp.max(jnp.where(success & (prims == a), run_ticks, 0)))(
        jnp.arange(A)
    )
    slot_ticks = jax.lax.dynamic_update_slice(bs.slot_ticks, longest.astype(jnp.int32), (base,))
    added = jnp.any(ok)
    # Transition graph: where the successes of each new state arrived.
    counted = success & ok[prims]
    trans = bs.transitions.at[base + prims, dest].add(counted.astype(jnp.int32))
    ells = jax.tree.map(lambda a, b: jnp.where(added, a, b), new, bs.ells)
    cover = jnp.mean(E.inside_any_batch(ells, cover_x))
    points = jax.vmap(lambda a: jnp.sum(success & (prims == a)))(jnp.arange(A)).astype(jnp.int32)
    record = ~bs.finished
    return BuildState(
        ells=ells,
        transitions=jnp.where(added, trans, bs.transitions),
        stage_ticks=bs.stage_ticks.at[k].set(jnp.where(record, ticks, bs.stage_ticks[k])),
        stage_points=bs.stage_points.at[k].set(jnp.where(record, points, bs.stage_points[k])),
        coverage=bs.coverage.at[k].set(jnp.where(record & added, cover, bs.coverage[k])),
        slot_ticks=jnp.where(added, slot_ticks, bs.slot_ticks),
        num_stages=bs.num_stages + (record & added).astype(jnp.int32),
        finished=bs.finished
        | ~added
        | (cover >= config.coverage_threshold)
        | (bs.num_stages + 1 >= config.max_stages),
    )


def _added_states(
    before: BuildState, after: BuildState, config: Method1Config, num_primitives: int
):
    """(first slot, ellipsoids) of the stage `_add_stage` just filled; inactive if it added none."""
    base = jnp.minimum(before.num_stages, config.max_stages - 1) * num_primitives
    new = jax.tree.map(lambda a: jax.lax.dynamic_slice_in_dim(a, base, num_primitives), after.ells)
    return base, new.replace(active=new.active & (after.num_stages > before.num_stages))


def make_stage(scene: Scene, params, config: Method1Config):
    """One stage of construction from fresh random starts: (BuildState, key, cover_x) -> BuildState."""
    scale = jnp.asarray(scene.feature_scale)

    def stage(bs: BuildState, key, cover_x, order=None) -> BuildState:
        """`order`: the slots to check every tick (`compact_order`; default all)."""
        order = jnp.arange(bs.ells.active.shape[0], dtype=jnp.int32) if order is None else order
        zone = jax.tree.map(lambda a: a[order], bs.ells)
        limit = jnp.where(bs.finished, 0, config.action_ticks)
        starts, walk_ticks = None, 0
        if config.start_walk_ticks:
            key, k_walk = jax.random.split(key)
            starts, walk_ticks = walked_starts(
                scene, params, k_walk, config.rollouts_per_stage, config.start_walk_ticks
            )
            walk_ticks = jnp.where(bs.finished, 0, walk_ticks)
        res, prims, keep = random_rollouts(
            scene,
            params,
            key,
            config.rollouts_per_stage,
            limit,
            stop_fn=in_zone,
            stop_args=zone,
            start_filter=in_zone,
            starts=starts,
        )
        success = res.success & keep & res.start_obs.observed & ~bs.finished
        end_local, _ = E.classify_batch(zone, res.final.obs.x)
        dest = jnp.where(res.outcome == REACHED, order[end_local], bs.ells.active.shape[0])
        tried = keep & res.start_obs.observed & ~bs.finished
        return _add_stage(
            bs,
            config,
            scale,
            res.start_obs.x,
            prims,
            success,
            dest,
            jnp.sum(res.ticks) + walk_ticks,
            cover_x,
            run_ticks=res.ticks,
            tried=tried,
        )

    return stage


@pytree_dataclass
class Transitions:
    """One-tick transitions (x, a, x') from the states an exploration run visited."""

    x: jnp.ndarray  # f32[N, m] start vector
    prim: jnp.ndarray  # i32[N] the primitive taken for one tick
    x_next: jnp.ndarray  # f32[N, m]
    valid: jnp.ndarray  # bool[N] start running with ball and goal observed
    next_observed: jnp.ndarray
    goal: jnp.ndarray  # bool[N] the tick scored
    start_in: jnp.ndarray  # bool[N] start already inside a state
    next_slot: jnp.ndarray  # i32[N] slot owning x' (-1: none yet)


def collect_transitions(scene: Scene, params, config: Method1Config, key):
    """Explore (random primitives, each repeated), then one random primitive for one tick from
    every visited state. Returns (Transitions, ticks simulated)."""
    k_explore, k_prim = jax.random.split(key)
    pool, explore_ticks = explore(
        scene, params, k_explore, config.explore_envs, config.explore_ticks
    )
    n = pool.t.shape[0]
    prims = jax.random.randint(k_prim, (n,), 0, scene.num_primitives)
    nxt = scene.step_batch(pool, prims, params)
    valid = (pool.event == RUNNING) & pool.obs.observed
    data = Transitions(
        x=pool.obs.x,
        prim=prims,
        x_next=nxt.obs.x,
        valid=valid,
        next_observed=nxt.obs.observed,
        goal=nxt.event == GOAL,
        start_in=jnp.zeros(n, bool),
        next_slot=jnp.full(n, -1, jnp.int32),
    )
    return data, explore_ticks + jnp.sum(pool.event == RUNNING)


def make_transition_stage(scene: Scene, params, config: Method1Config):
    """One stage with one-tick actions, from a fixed set of `Transitions`.

    S_k^a = start vectors from which one tick of `a` reached Z_{k-1} (or the goal).
    Membership of starts and successors is kept incrementally: each stage tests
    only its own new ellipsoids, and the first stage to contain x' owns it.
    """
    scale = jnp.asarray(scene.feature_scale)
    A = scene.num_primitives

    def stage(bs: BuildState, data: Transitions, cover_x):
        slots = bs.ells.active.shape[0]
        success = data.valid & ~data.start_in & (data.goal | (data.next_slot >= 0)) & ~bs.finished
        dest = jnp.where(data.goal, slots, data.next_slot)
        out = _add_stage(
            bs,
            config,
            scale,
            data.x,
            data.prim,
            success,
            dest,
            jnp.int32(0),
            cover_x,
            tried=data.valid & ~data.start_in & ~bs.finished,
        )
        base, new = _added_states(bs, out, config, A)
        local, inside = E.classify_batch(new, data.x_next)
        fresh = (data.next_slot < 0) & inside & data.next_observed
        data = data.replace(
            start_in=data.start_in | E.inside_any_batch(new, data.x),
            next_slot=jnp.where(fresh, base + local, data.next_slot),
        )
        return out, data

    return stage


@pytree_dataclass
class MotionLog:
    """Logged robot motion, the paper's real-robot data (about 20,000 sampled vectors).

    Runs of one random primitive repeated from a random start, [R runs, T + 1 ticks],
    the start first. The state space is then constructed offline from the log
    (`build_from_log`): from tick t of a run, "repeating its primitive reached Z_T"
    means a later tick of the same run first arrived in Z_T (or scored), at most
    `action_ticks` later, before the run ended.
    """

    x: jnp.ndarray  # f32[R, T1, m]
    observed: jnp.ndarray  # bool[R, T1] ball and goal in view
    running: jnp.ndarray  # bool[R, T1] no event yet: a vector the robot really sampled
    scored: jnp.ndarray  # bool[R, T1] the run scored on this tick
    code: jnp.ndarray  # i32[R, T1] lost code
    prim: jnp.ndarray  # i32[R] the run's primitive

    @property
    def num_vectors(self):
        """Vectors the robot sampled: every tick before an event, starts included."""
        return jnp.sum(self.running)

    @property
    def ticks(self):
        """Ticks simulated (robot time): one per running tick that was stepped."""
        return jnp.sum(self.running[:, :-1])


def record_motion(scene: Scene, params, key, num_runs: int, num_ticks: int) -> MotionLog:
    """Log `num_runs` random-primitive runs of `num_ticks` ticks (jittable)."""

    def keep(s):
        return (s.obs.x, s.obs.observed, s.event, jax.vmap(lost_code)(s.obs))

    start, visited, prim = record_runs(scene, params, key, num_runs, num_ticks, keep)
    x, observed, event, code = (jnp.concatenate([a[None], b]) for a, b in zip(start, visited))
    running = event == RUNNING
    scored = (event == GOAL) & jnp.concatenate([jnp.zeros_like(running[:1]), running[:-1]])
    return MotionLog(
        *(jnp.swapaxes(a, 0, 1) for a in (x, observed, running, scored, code)), prim=prim
    )


def record_vectors(
    scene: Scene, params, key, num_vectors: int, num_ticks: int, chunk: int = 256
) -> MotionLog:
    """Log runs (`chunk` at a time) until about `num_vectors` vectors: the fewest whole runs
    that sample at least that many."""
    check_batch_size("num_vectors", num_vectors)
    record = jax.jit(lambda k: record_motion(scene, params, k, chunk, num_ticks))
    logs, total = [], 0
    while total < num_vectors:
        logs.append(record(jax.random.fold_in(key, len(logs))))
        total += int(logs[-1].num_vectors)
    log = jax.tree.map(lambda *a: jnp.concatenate(a), *logs)
    runs = int(np.searchsorted(np.cumsum(np.asarray(log.running).sum(1)), num_vectors)) + 1
    return jax.tree.map(lambda a: a[:runs], log)


FAR = 1 << 20  # "never arrives": more ticks than any run


def first_arrival(log: MotionLog, owner):
    """Per tick t: (ticks until the run first arrives in a state or scores, the slot arrived
    in, or -1 for the goal). `owner`: i32[R, T1] slot of each vector, -1: in no state."""
    hit = log.scored | (log.running & log.observed & (owner >= 0))
    carry_on = log.running & ~hit
    dest_here = jnp.where(log.scored, -1, owner)

    def back(carry, u):
        dist, dest = carry
        h, c, d = u
        dist = jnp.where(h, 1, jnp.where(c, jnp.minimum(dist + 1, FAR), FAR))
        dest = jnp.where(h, d, dest)
        return (dist, dest), (dist, dest)

    R = owner.shape[0]
    cols = jax.tree.map(lambda a: a[:, 1:].T, (hit, carry_on, dest_here))
    _, (dist, dest) = jax.lax.scan(back, (jnp.full(R, FAR), jnp.full(R, -1)), cols, reverse=True)
    pad = lambda a, v: jnp.concatenate([a.T, jnp.full((R, 1), v, a.dtype)], axis=1)  # noqa: E731
    return pad(dist, FAR), pad(dest, -1)


def make_log_stage(scene: Scene, config: Method1Config):
    """One stage from a `MotionLog`: (BuildState, log, owner, cover_x) -> (BuildState, owner)."""
    scale = jnp.asarray(scene.feature_scale)
    A = scene.num_primitives

    def stage(bs: BuildState, log: MotionLog, owner, cover_x):
        slots = bs.ells.active.shape[0]
        dist, dest = first_arrival(log, owner)
        start = log.running & log.observed & (owner < 0)
        success = start & (dist <= config.action_ticks) & ~bs.finished
        prims = jnp.broadcast_to(log.prim[:, None], owner.shape)
        flat = lambda a: a.reshape((-1,) + a.shape[2:])  # noqa: E731
        out = _add_stage(
            bs,
            config,
            scale,
            flat(log.x),
            flat(prims),
            flat(success),
            flat(jnp.where(dest < 0, slots, dest)),
            jnp.int32(0),
            cover_x,
            run_ticks=flat(jnp.minimum(dist, config.action_ticks)),
            tried=flat(start & ~bs.finished),
        )
        base, new = _added_states(bs, out, config, A)
        local, inside = E.classify_batch(new, flat(log.x))
        fresh = (owner < 0) & (inside & flat(log.observed & log.running)).reshape(owner.shape)
        return out, jnp.where(fresh, base + local.reshape(owner.shape), owner)

    return stage


def log_lost_actions(scene: Scene, config: Method1Config, log: MotionLog, owner):
    """`make_lost_actions` from the log: from each lost-view tick, did its run reach a state?"""
    dist, _ = first_arrival(log, owner)
    tried = log.running & ~log.observed
    prims = jnp.broadcast_to(log.prim[:, None], owner.shape)
    actions, wins, tries, longest = lost_choice(
        log.code.ravel(),
        prims.ravel(),
        tried.ravel(),
        (dist <= config.action_ticks).ravel(),
        num_lost_codes(scene.num_objects),
        scene.num_primitives,
        jnp.minimum(dist, config.action_ticks).ravel(),
    )
    return actions, wins, tries, jnp.int32(0), longest


def build_from_log(
    scene: Scene, config: Method1Config, log: MotionLog, progress: bool = True
) -> Method1Result:
    """Construct the state space offline from logged motion (the paper's real-robot method 1).

    Coverage is measured on the log's own observed vectors; search time is the log's ticks.
    """
    config.validate()
    from tqdm.auto import tqdm

    cover_x = np.asarray(log.x)[np.asarray(log.running & log.observed)]
    if cover_x.shape[0] == 0:
        raise ParamError("the motion log has no vector with ball and goal in view")
    bs = init_build(scene, config)
    owner = jnp.full(log.running.shape, -1, jnp.int32)
    stage = jax.jit(make_log_stage(scene, config))
    bar = tqdm(
        total=config.max_stages,
        desc="method 1 from the log",
        unit="stage",
        disable=not progress,
        leave=False,
    )
    for _ in range(config.max_stages):
        bs, owner = stage(bs, log, owner, cover_x)
        bar.update(1)
        bar.set_postfix(states=int(bs.ells.active.sum()))
        if bool(bs.finished):
            break
    bar.close()
    lost_out = jax.jit(lambda o: log_lost_actions(scene, config, log, o))(owner)
    return _finish(scene, config, bs, lost_out, explore_ticks=int(log.ticks))


def make_lost_actions(scene: Scene, params, config: Method1Config):
    """For each lost code, the primitive that most often reaches a state in one action.

    Starts anywhere (ball and/or goal possibly out of view); only starts with a
    non-zero lost code are run. Returns (lost_actions, success counts, tries, ticks,
    longest runs, lost-view states or None). With lost_views="states" the starts are walked
    ones and the lost-view states are fitted too (`Method1Config.lost_views`).
    """
    codes = num_lost_codes(scene.num_objects)
    A = scene.num_primitives
    scale = jnp.asarray(scene.feature_scale)
    slot_code = jnp.repeat(jnp.arange(codes), A)
    slot_prim = jnp.tile(jnp.arange(A), codes)

    def lost(ells: E.Ellipsoids, key):
        def is_observed(obs, _):
            return obs.observed

        starts, walk_ticks = None, 0
        if config.lost_views == "states":
            key, k_walk = jax.random.split(key)
            starts, walk_ticks = walked_starts(
                scene, params, k_walk, config.lost_rollouts, config.lost_walk_ticks
            )
        res, prims, keep = random_rollouts(
            scene,
            params,
            key,
            config.lost_rollouts,
            config.action_ticks,
            stop_fn=in_zone,
            stop_args=ells,
            observed=False,
            start_filter=is_observed,
            starts=starts,
        )
        code = jax.vmap(lost_code)(res.start_obs)
        actions, wins, tries, longest = lost_choice(
            code, prims, keep, res.success, codes, A, res.ticks
        )
        lost_ells = None
        if config.lost_views == "states":
            won = keep & res.success

            def fit_slot(c, a):
                return E.fit(
                    res.start_obs.x,
                    won & (code == c) & (prims == a),
                    scale,
                    config.ridge,
                    config.min_points,
                )

            mean, cov, whiten, ok = jax.vmap(fit_slot)(slot_code, slot_prim)
            lost_ells = E.Ellipsoids(
                mean=mean, cov=cov, whiten=whiten, active=ok & (slot_code > 0), rank=slot_code
            )
        return actions, wins, tries, jnp.sum(res.ticks) + walk_ticks, longest, lost_ells

    return lost


def lost_choice(code, prims, tried, success, num_codes: int, num_primitives: int, run_ticks=None):
    """Per lost code, the primitive with the best success rate (the best overall where a code
    never succeeded). Returns (actions i32[codes], wins, tries i32[codes, A], longest i32[codes]:
    the longest successful run of the chosen primitive, 0 where none; `run_ticks` i32[N])."""
    A = num_primitives
    idx = code * A + prims
    tries = jax.ops.segment_sum(tried.astype(jnp.int32), idx, num_codes * A).reshape(num_codes, A)
    wins = jax.ops.segment_sum((tried & success).astype(jnp.int32), idx, num_codes * A).reshape(
        num_codes, A
    )
    rate = wins / jnp.maximum(tries, 1)
    overall = jnp.argmax(jnp.sum(wins, 0) / jnp.maximum(jnp.sum(tries, 0), 1))
    actions = jnp.where(jnp.sum(wins, 1) > 0, jnp.argmax(rate, 1), overall).astype(jnp.int32)
    ticks = jnp.ones_like(code) if run_ticks is None else run_ticks
    longest = jax.ops.segment_max(jnp.where(tried & success, ticks, 0), idx, num_codes * A).reshape(
        num_codes, A
    )
    longest = jnp.maximum(longest, 0)[jnp.arange(num_codes), actions].astype(jnp.int32)
    return actions, wins, tries, longest


@pytree_dataclass
class Method1Result:
    build: BuildState
    policy: Method1Policy
    lost_wins: jnp.ndarray
    lost_tries: jnp.ndarray
    lost_ticks: jnp.ndarray
    explore_ticks: jnp.ndarray  # ticks of the exploration run that gave the starts (0: resets)


def _finish(scene, config, bs: BuildState, lost_out, explore_ticks=0) -> Method1Result:
    _, _, slot_action = _slot_layout(config, scene.num_primitives)
    lost_actions, wins, tries, lticks, longest = lost_out[:5]
    lost_ells = lost_out[5] if len(lost_out) > 5 else None
    policy = Method1Policy(
        ells=bs.ells,
        actions=jax.device_put(slot_action.astype(np.int32)),
        lost_actions=lost_actions,
        action_ticks=jnp.asarray(config.action_ticks, jnp.int32),
        slot_ticks=bs.slot_ticks,
        lost_ticks=longest,
        lost_ells=lost_ells,
        lost_slot_actions=None
        if lost_ells is None
        else jax.device_put(
            np.tile(
                np.arange(scene.num_primitives, dtype=np.int32), num_lost_codes(scene.num_objects)
            )
        ),
        switch_on=config.switch_on,
        lost_switch=config.lost_switch,
        overrun=config.overrun,
    )
    return Method1Result(
        build=bs,
        policy=policy,
        lost_wins=wins,
        lost_tries=tries,
        lost_ticks=lticks,
        explore_ticks=jnp.asarray(explore_ticks, jnp.int32),
    )


def build(scene: Scene, params, config: Method1Config, key, progress: bool = True) -> Method1Result:
    """Construct the state space stage by stage (a jitted stage per step, with a progress bar)."""
    config.validate()
    from tqdm.auto import tqdm

    # the keys as numpy rows: iterating a jax array compiles an `unstack` program
    k_cover, k_stages, k_lost, k_explore = np.asarray(jax.random.split(key, 4))
    cover_x = (
        coverage_sample(scene, params, config, k_cover)
        if config.start_walk_ticks
        else jit_over_params(
            scene, params, lambda p, k: coverage_sample(scene, p, config, k), "coverage_sample"
        )(k_cover)
    )
    bs = init_build(scene, config)
    data, explore_ticks = None, 0
    if config.explore_envs:
        data, explore_ticks = jit_over_params(
            scene, params, lambda p, k: collect_transitions(scene, p, config, k), "explore"
        )(k_explore)
        stage = jit_over_params(
            scene, params, lambda p, *a: make_transition_stage(scene, p, config)(*a), "stage"
        )
    else:
        stage = jit_over_params(
            scene, params, lambda p, *a: make_stage(scene, p, config)(*a), "stage"
        )
    bar = tqdm(
        total=config.max_stages,
        desc=f"method 1 ({config.action_ticks}-tick actions)",
        unit="stage",
        disable=not progress,
        leave=False,
    )
    for k in np.asarray(jax.random.split(k_stages, config.max_stages)):
        if data is not None:
            bs, data = stage(bs, data, cover_x)
        else:
            bs = stage(bs, k, cover_x, E.compact_order(bs.ells, E.compact_size(bs.ells)))
        bar.update(1)
        bar.set_postfix(
            states=int(np.asarray(bs.ells.active).sum()),
            coverage=f"{float(np.asarray(bs.coverage)[max(int(bs.num_stages) - 1, 0)]):.3f}",
        )
        if bool(bs.finished):
            break
    bar.close()
    lost_out = jit_over_params(
        scene, params, lambda p, *a: make_lost_actions(scene, p, config)(*a), "lost_actions"
    )(E.compact(bs.ells, E.compact_size(bs.ells)), k_lost)
    return _finish(scene, config, bs, lost_out, explore_ticks)


@pytree_dataclass
class Method1QPolicy(Policy):
    """Method 1's states with a learned map: greedy on Q over `states.state_of` (the slots and
    the lost codes), each primitive held until that state changes, as the baseline's learner
    holds its own (`learning.qlearning`). The paper's "state transition graph" is what Q
    learns here; the construction only gives the states."""

    states: Method1Policy
    q: jnp.ndarray  # f32[K + 3**k, A]

    def init(self, obs: Obs):
        return fresh_hold()

    def act(self, carry, obs: Obs, key):
        return hold_until_state_changes(
            carry, self.states.state_of(obs), lambda s: jnp.argmax(self.q[s])
        )


def learn_actions(
    scene: Scene,
    params,
    states: Method1Policy,
    config: QL.QConfig,
    key,
    validate,
    progress: bool = True,
):
    """Q-learn the map from method 1's states to primitives (Table 1's tabular learner).

    `states`: a built (compact) policy whose `state_of` gives the states; `validate(policy)`
    scores a greedy policy on held-out starts. Returns (Method1QPolicy, the learner's log)."""
    q, log = QL.train(
        scene,
        params,
        states.state_of,
        states.num_states,  # slots, lost codes and any lost-view states
        lambda q: Method1QPolicy(states=states, q=q),
        config,
        key,
        validate,
        progress,
    )
    return Method1QPolicy(states=states, q=q), log


_BATCH_PROGRAMS: dict = {}  # (scene, config structure) -> build_batch's jitted programs


def _batch_programs(scene: Scene, config: Method1Config):
    """`build_batch`'s jitted, vmapped programs (coverage sample, stage, lost actions), kept per
    scene and config structure: a sweep's next batch runs on the compiled ones."""
    key = (scene, jax.tree.structure(config))
    if key not in _BATCH_PROGRAMS:
        if len(_BATCH_PROGRAMS) >= 16:  # a long sweep over many scenes keeps no stale ones
            _BATCH_PROGRAMS.clear()

        def lost(p, c, ells, k, size):
            fn = lambda p, c, e, k: make_lost_actions(scene, p, c)(E.compact(e, size), k)  # noqa: E731
            return jax.vmap(fn)(p, c, ells, k)

        _BATCH_PROGRAMS[key] = (
            jax.jit(jax.vmap(lambda p, c, k: coverage_sample(scene, p, c, k))),
            jax.jit(jax.vmap(lambda p, c, *a: make_stage(scene, p, c)(*a))),
            jax.jit(lost, static_argnames="size"),
        )
    return _BATCH_PROGRAMS[key]


def build_batch(scene: Scene, params, config: Method1Config, keys) -> Method1Result:
    """`build` for a batch of points that differ only in leaves: `params` (prepared, then
    stacked), `config` and `keys` stacked on a leading axis. Returns the stacked results.

    The same host loop of stages as `build`, each stage one vmapped call over the whole batch
    at the largest member's compact size, until every member has finished. Each program
    compiles once per batch structure; a member that finishes early only idles (a finished
    stage is a no-op). Each member gets the states `build` gives it alone: the same slots,
    stages, transitions and ticks, the same means and covariances to rounding (the vmapped
    fit's whitening can differ in the last bit; tests/test_method1.py)."""
    if config.explore_envs or config.start_walk_ticks:
        raise ParamError(
            "build_batch supports reset starts only (explore_envs=0, start_walk_ticks=0); "
            "use build() per point"
        )
    cover, stage, lost = _batch_programs(scene, config)
    split = jax.vmap(lambda k: jax.random.split(k, 4))(keys)
    k_cover, k_stages, k_lost = split[:, 0], split[:, 1], split[:, 2]
    cover_x = cover(params, config, k_cover)
    bs = jax.vmap(lambda c: init_build(scene, c))(config)
    stage_keys = jax.vmap(lambda k: jax.random.split(k, config.max_stages))(k_stages)
    for i in range(config.max_stages):
        size = E.compact_size(bs.ells)
        order = jax.vmap(lambda e: E.compact_order(e, size))(bs.ells)
        bs = stage(params, config, bs, stage_keys[:, i], cover_x, order)
        if bool(jnp.all(bs.finished)):
            break
    lost_out = lost(params, config, bs.ells, k_lost, size=E.compact_size(bs.ells))
    return jax.vmap(lambda c, b, lost: _finish(scene, c, b, lost))(config, bs, lost_out)


def make_build(scene: Scene, params, config: Method1Config):
    """A jittable `build(key) -> Method1Result` (stages scanned), for `vmap` over seeds."""
    if config.explore_envs:
        raise ParamError("make_build supports reset starts only (explore_envs=0); use build()")
    stage = make_stage(scene, params, config)
    lost = make_lost_actions(scene, params, config)

    def build_fn(key):
        k_cover, k_stages, k_lost, _ = jax.random.split(key, 4)
        cover_x = coverage_sample(scene, params, config, k_cover)
        bs, _ = jax.lax.scan(
            lambda b, k: (stage(b, k, cover_x), None),
            init_build(scene, config),
            jax.random.split(k_stages, config.max_stages),
        )
        return _finish(scene, config, bs, lost(bs.ells, k_lost))

    return build_fn


def summary(scene: Scene, config: Method1Config, result: Method1Result) -> dict[str, Any]:
    """Plain-Python summary for results.json."""
    bs = result.build
    _, slot_stage, slot_action = _slot_layout(config, scene.num_primitives)
    active = np.asarray(bs.ells.active)
    n_stages = int(bs.num_stages)
    trans = np.asarray(bs.transitions)
    slots = active.size
    means, covs = np.asarray(bs.ells.mean), np.asarray(bs.ells.cov)
    states = []
    for j in np.flatnonzero(active):
        row = trans[j]
        to_stage = {}
        for dest, count in enumerate(row):
            if count:
                key = "goal" if dest == slots else f"stage_{slot_stage[dest]}"
                to_stage[key] = to_stage.get(key, 0) + int(count)
        states.append(
            {
                "slot": int(j),
                "stage": int(slot_stage[j]),
                "action": scene.primitive_names[slot_action[j]],
                "mean": means[j].tolist(),
                "cov": covs[j].tolist(),
                "leads_to": to_stage,
            }
        )
    per_stage = [
        int(active[s * scene.num_primitives : (s + 1) * scene.num_primitives].sum())
        for s in range(n_stages)
    ]
    build_ticks = int(np.asarray(bs.stage_ticks, np.int64).sum())
    lost_ticks = int(result.lost_ticks)
    explore_ticks = int(result.explore_ticks)
    return {
        "num_states": int(active.sum()),
        "states_per_stage": per_stage,
        "coverage_per_stage": [float(c) for c in np.asarray(bs.coverage)[:n_stages]],
        "coverage": float(np.asarray(bs.coverage)[n_stages - 1]) if n_stages else 0.0,
        "search_ticks": build_ticks + lost_ticks + explore_ticks,
        "explore_ticks": explore_ticks,
        "build_ticks_per_stage": [int(t) for t in np.asarray(bs.stage_ticks)[: max(n_stages, 1)]],
        "lost_search_ticks": lost_ticks,
        "stored_vectors_per_stage": np.asarray(bs.stage_points)[:n_stages].tolist(),
        "lost_actions": [scene.primitive_names[a] for a in np.asarray(result.policy.lost_actions)],
        "slot_run_ticks": np.asarray(bs.slot_ticks).tolist(),
        "lost_run_ticks": np.asarray(result.policy.lost_ticks).tolist(),
        "num_lost_view_states": 0
        if result.policy.lost_ells is None
        else int(np.asarray(result.policy.lost_ells.active).sum()),
        "states": states,
    }
