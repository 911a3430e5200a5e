"""The evaluation harness shared by every method (Table 1: 5000 trials).

Starts are drawn once from a seed (`make_starts`), so every method is measured on
the same trials. All trials run at once: a `while_loop` over ticks, `vmap` over
trials, until every trial has ended (goal, ball out, robot out, time-out).

Failure taxonomy (`evaluate`, `summarize(final, recent)`): besides the event counts,
each time-out is sorted by the primitives its trial chose in its last W = 64 ticks
(`RECENT_WINDOW`; a trial shorter than W uses all its ticks), which the harness keeps
in a ring buffer of int8 per trial (`run_trials(..., record=True)`). Engine-agnostic:
only the primitives are looked at, never the world. With `distinct` the number of
different primitives in the window and `switches` the number of ticks whose
primitive differs from the tick before (both within the window):

    timeout_stuck  distinct == 1: one primitive held through the whole window
    timeout_loop   2 <= distinct <= LOOP_MAX_DISTINCT (3) and switches >= LOOP_MIN_SWITCHES (4):
                   the policy keeps switching among two or three primitives (e.g. spin_left /
                   spin_right between two goal cells with the ball lost)
    timeout_other  every other time-out (many primitives, or few switches: slow wandering)

These three partition `timeout`. `failures` keeps exactly the event counts (ball_out,
robot_out, timeout: with `successes` they sum to `trials`); `taxonomy` holds them again
next to `goal` and the three time-out kinds (and `None` for those three when the run
kept no record, e.g. `summarize(final)` alone).

Policies see `obs` by default; a policy with the class attribute `sees_state = True`
(an oracle) gets the whole `SceneState` in `init` and `act` instead.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.params import check_batch_size
from sensorseg_jax.scenes.base import (
    BALL_OUT,
    EVENT_NAMES,
    GOAL,
    ROBOT_OUT,
    RUNNING,
    TIMEOUT,
    Scene,
    SceneState,
)


def make_starts(scene: Scene, params, num_trials: int, seed: int) -> SceneState:
    """The evaluation starts: `num_trials` paper-style starts from `seed`."""
    num_trials = check_batch_size("num_trials", num_trials)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 0x5EED)
    return _jitted(_make_starts_fn, scene, params, num_trials)(scene.prepare(params), key)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


RECENT_WINDOW = 64  # ticks of primitives kept per trial for the taxonomy
LOOP_MAX_DISTINCT = 3  # a loop switches among at most this many primitives ...
LOOP_MIN_SWITCHES = 4  # ... at least this many times within the window


def policy_input(policy, state: SceneState):
    """What `policy` sees: the observation, or the whole state for a `sees_state` policy."""
    return state if getattr(policy, "sees_state", False) else state.obs


def _make_starts_fn(scene: Scene, num_trials: int):
    return lambda params, k: scene.reset_batch(k, params, num_trials)


def shrink_sizes(n: int, shifts) -> tuple:
    """The batch sizes a `shrink` gathers `n` trials into: n >> k for each k, 8 at least."""
    return tuple(n >> k for k in shifts if n >> k >= 8)


def _run_trials_fn(scene: Scene, record: bool, default_shrink: tuple = ()):
    def run(params, starts, policy, key, policy_axes=None, key_block=None, shrink=default_shrink):
        """`policy_axes` (a prefix tree of the policy: 0 or None per leaf) runs a policy per
        trial, its 0 leaves stacked over the trials (`policies_side_by_side`); `key_block`: the
        trials are copies of `key_block` starts, each copy drawing that block's keys. `shrink`
        (decreasing sizes): once no more trials than the next size still run, the running ones
        are gathered into a batch of that size, so that the ticks after a trial's end cost
        nothing (the same trials, the same keys, and with `record` the same record)."""
        act = jax.vmap(lambda pol, c, obs, k: pol.act(c, obs, k), in_axes=(policy_axes, 0, 0, 0))
        init = jax.vmap(lambda pol, obs: pol.init(obs), in_axes=(policy_axes, 0))
        carry0 = init(policy, policy_input(policy, starts))
        n = starts.t.shape[0]
        recent0 = jnp.zeros((n, RECENT_WINDOW) if record else (n, 0), jnp.int8)

        def trial_keys(sub, origin):  # origin: each batch slot's trial (None: slot i is trial i)
            if key_block is None:
                keys = jax.random.split(sub, n)
                return keys if origin is None else keys[origin]
            trial = jnp.arange(n) if origin is None else origin
            return jax.random.split(sub, key_block)[trial % key_block]

        def cond(c):
            s = c[0]
            return jnp.any(s.event == RUNNING)

        def body_of(pol, origin):
            def body(c):
                s, pc, k, i, recent = c
                k, sub = jax.random.split(k)
                prims, pc = act(pol, pc, policy_input(policy, s), trial_keys(sub, origin))
                if record:  # running trials write their primitive at slot t % W
                    slot = jnp.where(s.event == RUNNING, s.t % RECENT_WINDOW, RECENT_WINDOW)
                    rows = jnp.arange(s.t.shape[0])  # the batch's slots (fewer once shrunk)
                    recent = recent.at[rows, slot].set(prims.astype(jnp.int8), mode="drop")
                s = jax.vmap(lambda st, a: scene.step(st, a, params))(s, prims)
                return s, pc, k, i + 1, recent

            return body

        c = (starts, carry0, key, jnp.int32(0), recent0)
        if not shrink:
            final, _, _, _, recent = jax.lax.while_loop(cond, body_of(policy, None), c)
            return (final, recent) if record else final

        def put_back(final, slots, origin):  # each slot's state and record to its trial's place
            return jax.tree.map(lambda f, x: f.at[origin].set(x), final, slots)

        final, origin, pol = (starts, recent0), jnp.arange(n), policy
        for size in shrink:
            c = jax.lax.while_loop(
                lambda c: jnp.sum(c[0].event == RUNNING) > size, body_of(pol, origin), c
            )
            final = put_back(final, (c[0], c[4]), origin)
            keep = jnp.argsort(c[0].event != RUNNING, stable=True)[:size]
            take = lambda a: a[keep]  # noqa: E731
            c = (jax.tree.map(take, c[0]), jax.tree.map(take, c[1]), c[2], c[3], c[4][keep])
            origin, pol = origin[keep], _take_trials(pol, policy_axes, keep)
        c = jax.lax.while_loop(cond, body_of(pol, origin), c)
        final, recent = put_back(final, (c[0], c[4]), origin)
        return (final, recent) if record else final

    return run


def _take_trials(policy, policy_axes, index):
    """The per-trial leaves of a policy batch (axis 0 in `policy_axes`) at `index`."""
    if policy_axes is None:
        return policy
    leaves, treedef = jax.tree.flatten(policy)
    axes = treedef.flatten_up_to(policy_axes)
    return jax.tree.unflatten(
        treedef, [a if ax is None else a[index] for a, ax in zip(leaves, axes)]
    )


def policies_side_by_side(policies, copies: int):
    """A list of policies of one structure as one policy per trial, each member's over `copies`
    trials in turn: the leaves they share (the same array object in every member, e.g. the
    states' ellipsoids) stay unbatched, the leaves that differ are stacked and repeated.
    Returns (the policy batch, its `policy_axes`), for `_run_trials_fn`'s run."""
    leaves = [jax.tree.flatten(p)[0] for p in policies]
    treedef = jax.tree.structure(policies[0])
    shared = [all(m[i] is first for m in leaves) for i, first in enumerate(leaves[0])]
    stacked = [
        first if same else jnp.repeat(jnp.stack([m[i] for m in leaves]), copies, 0)
        for i, (first, same) in enumerate(zip(leaves[0], shared))
    ]
    axes = [None if same else 0 for same in shared]
    return jax.tree.unflatten(treedef, stacked), jax.tree.unflatten(treedef, axes)


_JITTED: dict = {}


def _jitted(make, scene: Scene, params, *static):
    """One jitted `make(scene, *static)(params, ...)` per (scene, params structure, ...): the
    params are a traced argument (`scene.prepare`d), so a repeated evaluation (Q-learning's
    validations, every row's trials) and every other value of the world's params reuse one
    compilation instead of tracing and lowering it again."""
    key = (make, id(scene), jax.tree.structure(params), static)
    if key not in _JITTED or _JITTED[key][0] is not scene:
        if len(_JITTED) >= 64:
            _JITTED.clear()
        _JITTED[key] = (scene, jax.jit(make(scene, *static)))
    return _JITTED[key][1]


def run_trials(
    scene: Scene,
    params,
    starts: SceneState,
    policy,
    seed: int = 0,
    record: bool = False,
    shrink: bool = False,
):
    """Run `policy` from each start until every trial has ended. Jitted; returns final states.

    record=True also returns the last `RECENT_WINDOW` primitives of each trial, int8[n, W],
    slot t % W holding the primitive chosen at tick t (for `summarize`). The record is a
    side output only: the final states are the same either way. shrink=True gathers the
    trials still running into an eighth of the batch once no more run (the same trials and
    record; a second loop body to compile, fewer ticks to run when a few trials run long).
    """
    sizes = shrink_sizes(starts.t.shape[0], (3,) if shrink else ())
    return _jitted(_run_trials_fn, scene, params, bool(record), sizes)(
        scene.prepare(params), starts, policy, jax.random.PRNGKey(seed)
    )


def window_stats(recent, ticks):
    """(distinct, switches) of each trial's last min(t, W) primitives, in time order."""
    recent = np.asarray(recent)
    ticks = np.asarray(ticks)
    n, w = recent.shape
    length = np.minimum(ticks, w)  # primitives recorded in the window
    age = np.arange(w)[None, :]  # 0 = oldest slot of the window
    slot = (ticks[:, None] - length[:, None] + age) % w
    seq = np.take_along_axis(recent, slot, axis=1).astype(np.int16)
    valid = age < length[:, None]
    seq = np.where(valid, seq, -1)
    switches = np.sum((seq[:, 1:] != seq[:, :-1]) & valid[:, 1:], axis=1)
    distinct = (
        np.array([np.unique(row[row >= 0]).size for row in seq], np.int64)
        if n
        else np.zeros(0, np.int64)
    )
    return distinct, switches


def timeout_kinds(recent, ticks, timed_out):
    """Masks (stuck, loop, other) over the trials; all False where not `timed_out`."""
    distinct, switches = window_stats(recent, ticks)
    timed_out = np.asarray(timed_out, bool)
    stuck = timed_out & (distinct == 1)
    loop = (
        timed_out
        & (distinct >= 2)
        & (distinct <= LOOP_MAX_DISTINCT)
        & (switches >= LOOP_MIN_SWITCHES)
    )
    return stuck, loop, timed_out & ~stuck & ~loop


def summarize(final: SceneState, recent=None) -> dict:
    """Success rate with its 95% interval, mean ticks to goal, failure counts and taxonomy.

    `recent`: the record of `run_trials(..., record=True)`; without it the three time-out
    kinds of the taxonomy are None.
    """
    events = np.asarray(final.event)
    ticks = np.asarray(final.t)
    n = int(events.size)
    goals = events == GOAL
    k = int(goals.sum())
    taxonomy = {
        "goal": k,
        **{EVENT_NAMES[e]: int((events == e).sum()) for e in (BALL_OUT, ROBOT_OUT, TIMEOUT)},
    }
    if recent is None:
        taxonomy.update(timeout_stuck=None, timeout_loop=None, timeout_other=None)
    else:
        stuck, loop, other = timeout_kinds(recent, ticks, events == TIMEOUT)
        taxonomy.update(
            timeout_stuck=int(stuck.sum()),
            timeout_loop=int(loop.sum()),
            timeout_other=int(other.sum()),
        )
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n,
        "success_ci95": list(wilson_interval(k, n)),
        "mean_ticks_to_goal": float(ticks[goals].mean()) if k else None,
        "failures": {
            EVENT_NAMES[e]: int((events == e).sum()) for e in (BALL_OUT, ROBOT_OUT, TIMEOUT)
        },
        "taxonomy": taxonomy,
        "eval_ticks": int(ticks.sum()),
    }


def evaluate(
    scene: Scene, params, starts: SceneState, policy, seed: int = 0, shrink: bool = False
) -> dict:
    return summarize(*run_trials(scene, params, starts, policy, seed, record=True, shrink=shrink))


def trace_trial(scene: Scene, params, start: SceneState, policy, num_ticks: int, seed: int = 0):
    """One trial tick by tick (for pictures): the states [num_ticks + 1] and primitives [num_ticks]."""

    def body(carry, key):
        s, pc = carry
        prim, pc = policy.act(pc, policy_input(policy, s), key)
        s = scene.step(s, prim, params)
        return (s, pc), (s, prim)

    def run(start, policy, key):
        _, (states, prims) = jax.lax.scan(
            body,
            (start, policy.init(policy_input(policy, start))),
            jax.random.split(key, num_ticks),
        )
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), start, states), prims

    return jax.jit(run)(start, policy, jax.random.PRNGKey(seed))
