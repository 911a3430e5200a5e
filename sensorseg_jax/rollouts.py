"""Batched rollouts: each env repeats its own primitive until an event predicate holds.

`repeat_primitive` runs one env with `lax.while_loop`; `batch_rollout` vmaps it over
B envs (thousands) and jits the lot. The predicate is `stop_fn(obs, stop_args)`, for
instance "the sensor vector is inside the target zone" or "the state changed"; a
goal, a failure, a time-out or the tick limit also end a rollout. Ticks are counted
per env: the sum is the robot time the batch used (the paper's search time).
`record_rollout` runs a fixed number of ticks with `lax.scan` and returns every
tick's observation, for methods that learn from trajectories.
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import jax.numpy as jnp

from sensorseg_jax.pytree import pytree_dataclass
from sensorseg_jax.scenes.base import GOAL, RUNNING, Scene, SceneState
from sensorseg_jax.sensing.obs import Obs

# Outcomes of one rollout.
REACHED, GOAL_SCORED, FAILED, EXPIRED = 0, 1, 2, 3
OUTCOME_NAMES = ("reached", "goal", "failed", "expired")

StopFn = Callable[[Obs, Any], jnp.ndarray]


def never_stop(obs: Obs, args: Any) -> jnp.ndarray:
    return jnp.bool_(False)


@pytree_dataclass
class RolloutResult:
    start_obs: Obs  # the observation the primitive was chosen on
    final: SceneState  # state when the rollout ended
    ticks: jnp.ndarray  # i32 ticks simulated by this env
    outcome: jnp.ndarray  # i32 REACHED / GOAL_SCORED / FAILED / EXPIRED

    @property
    def success(self):
        """The target was reached: the zone predicate held or a goal was scored."""
        return (self.outcome == REACHED) | (self.outcome == GOAL_SCORED)


def _outcome(state: SceneState, stopped, ticks, max_ticks):
    return jnp.where(
        stopped,
        REACHED,
        jnp.where(
            state.event == GOAL, GOAL_SCORED, jnp.where(state.event != RUNNING, FAILED, EXPIRED)
        ),
    ).astype(jnp.int32)


def repeat_primitive(
    scene: Scene,
    params,
    state: SceneState,
    primitive,
    max_ticks,
    stop_fn: StopFn = never_stop,
    stop_args: Any = None,
) -> RolloutResult:
    """One env: step `primitive` until stop_fn, an event, or `max_ticks` (at least one tick)."""

    def cond(carry):
        s, n, stopped = carry
        return (~stopped) & (s.event == RUNNING) & (n < max_ticks)

    def body(carry):
        s, n, _ = carry
        s = scene.step(s, primitive, params)
        stopped = stop_fn(s.obs, stop_args) & (s.event == RUNNING)
        return s, n + 1, stopped

    final, ticks, stopped = jax.lax.while_loop(cond, body, (state, jnp.int32(0), jnp.bool_(False)))
    return RolloutResult(
        start_obs=state.obs,
        final=final,
        ticks=ticks,
        outcome=_outcome(final, stopped, ticks, max_ticks),
    )


def batch_rollout(
    scene: Scene,
    params,
    states: SceneState,
    primitives,
    max_ticks,
    stop_fn: StopFn = never_stop,
    stop_args: Any = None,
) -> RolloutResult:
    """`repeat_primitive` over a leading env axis of `states` and `primitives`."""
    return jax.vmap(
        lambda s, a: repeat_primitive(scene, params, s, a, max_ticks, stop_fn, stop_args)
    )(states, primitives)


def random_rollouts(
    scene: Scene,
    params,
    key,
    num_envs: int,
    max_ticks,
    stop_fn: StopFn = never_stop,
    stop_args: Any = None,
    observed: bool = True,
    start_filter: StopFn | None = None,
    starts: SceneState | None = None,
):
    """Random starts, a uniformly random primitive each, repeated until the predicate.

    Starts are fresh resets, or the given `starts` (then `num_envs` must match);
    terminal starts and those `start_filter(obs, stop_args)` marks (e.g. vectors
    already in a state) are skipped and simulate no ticks.
    Returns (RolloutResult, primitives, keep mask).
    """
    k_reset, k_act = jax.random.split(key)
    states = scene.reset_batch(k_reset, params, num_envs, observed) if starts is None else starts
    primitives = jax.random.randint(k_act, (num_envs,), 0, scene.num_primitives)
    keep = states.event == RUNNING
    if start_filter is not None:
        keep = keep & ~jax.vmap(lambda o: start_filter(o, stop_args))(states.obs)
    limit = jnp.where(keep, max_ticks, 0)
    result = jax.vmap(lambda s, a, n: repeat_primitive(scene, params, s, a, n, stop_fn, stop_args))(
        states, primitives, limit
    )
    return result, primitives, keep


def walked_starts(scene: Scene, params, key, num_envs: int, max_ticks: int):
    """Fresh resets, each walked by one random primitive for a uniformly random 0..max_ticks
    ticks: the vectors a robot meets on its way, lost views (with their memory) among them.
    Returns (states, ticks simulated)."""
    k_reset, k_len, k_act = jax.random.split(key, 3)
    states = scene.reset_batch(k_reset, params, num_envs)
    length = jax.random.randint(k_len, (num_envs,), 0, max_ticks + 1)
    prims = jax.random.randint(k_act, (num_envs,), 0, scene.num_primitives)

    def body(carry, i):
        s, ticks = carry
        go = (i < length) & (s.event == RUNNING)
        nxt = scene.step_batch(s, prims, params)
        s = jax.tree.map(
            lambda a, b: jnp.where(go.reshape(go.shape + (1,) * (a.ndim - 1)), b, a), s, nxt
        )
        return (s, ticks + jnp.sum(go)), None

    (states, ticks), _ = jax.lax.scan(body, (states, jnp.int32(0)), jnp.arange(max_ticks))
    return states, ticks


def record_runs(
    scene: Scene, params, key, num_envs: int, num_ticks: int, keep: Callable = lambda s: s
):
    """`num_envs` runs, each of one random primitive repeated `num_ticks` ticks from a fresh start.

    Returns (keep(start state), keep(state) after each tick stacked to [num_ticks,
    num_envs], the primitive of each run i32[num_envs]). Terminal states stay put.
    """
    k_reset, k_act = jax.random.split(key)
    states = scene.reset_batch(k_reset, params, num_envs)
    prims = jax.random.randint(k_act, (num_envs,), 0, scene.num_primitives)

    def body(s, _):
        s = scene.step_batch(s, prims, params)
        return s, keep(s)

    _, visited = jax.lax.scan(body, states, None, length=num_ticks)
    return keep(states), visited, prims


def explore(scene: Scene, params, key, num_envs: int, num_ticks: int):
    """Every state visited by `num_envs` random-primitive runs of `num_ticks` ticks.

    Each env repeats one random primitive from a fresh start. Returns the visited
    states (after each tick) flattened to [num_envs * num_ticks] (terminal ones
    included; callers skip them) and the ticks simulated.
    """
    start, visited, _ = record_runs(scene, params, key, num_envs, num_ticks)
    ticks = jnp.sum(start.event == RUNNING) + jnp.sum(visited.event[:-1] == RUNNING)
    flat = num_ticks * num_envs  # explicit: leaves may have zero-size axes (MJX contact buffers)
    return jax.tree.map(lambda x: x.reshape((flat,) + x.shape[2:]), visited), ticks


def record_rollout(scene: Scene, params, state: SceneState, primitive_fn, num_ticks: int, key=None):
    """One env for exactly `num_ticks` ticks (terminal states stay put), keeping each tick.

    `primitive_fn(obs, t, key)` picks the primitive every tick (a constant for a
    repeated primitive). Returns (final state, per-tick obs stacked on axis 0,
    per-tick primitive, per-tick `alive` mask: the tick was simulated).
    """
    key = jax.random.PRNGKey(0) if key is None else key

    def body(carry, k):
        s = carry
        a = primitive_fn(s.obs, s.t, k)
        alive = s.event == RUNNING
        s = scene.step(s, a, params)
        return s, (s.obs, a, alive)

    final, (obs, prims, alive) = jax.lax.scan(body, state, jax.random.split(key, num_ticks))
    return final, obs, prims, alive
