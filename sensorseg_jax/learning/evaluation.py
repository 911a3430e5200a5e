"""The evaluation harness shared by every method (Table 1: 5000 trials).

Starts are drawn once from a seed (`make_starts`), so every method is measured on
the same trials. All trials run at once: a `while_loop` over ticks, `vmap` over
trials, until every trial has ended (goal, ball out, robot out, time-out).
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.params import check_batch_size
from sensorseg_jax.scenes.base import BALL_OUT, EVENT_NAMES, GOAL, ROBOT_OUT, RUNNING, TIMEOUT, Scene, SceneState


def make_starts(scene: Scene, params, num_trials: int, seed: int) -> SceneState:
    """The evaluation starts: `num_trials` paper-style starts from `seed`."""
    num_trials = check_batch_size("num_trials", num_trials)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 0x5EED)
    return jax.jit(lambda k: scene.reset_batch(k, params, num_trials))(key)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def run_trials(scene: Scene, params, starts: SceneState, policy, seed: int = 0):
    """Run `policy` from each start until every trial has ended. Jitted; returns final states."""
    def run(starts, policy, key):
        carry0 = jax.vmap(policy.init)(starts.obs)
        n = starts.t.shape[0]

        def cond(c):
            s, _, _, _ = c
            return jnp.any(s.event == RUNNING)

        def body(c):
            s, pc, k, i = c
            k, sub = jax.random.split(k)
            keys = jax.random.split(sub, n)
            prims, pc = jax.vmap(policy.act)(pc, s.obs, keys)
            s = jax.vmap(lambda st, a: scene.step(st, a, params))(s, prims)
            return s, pc, k, i + 1

        final, _, _, _ = jax.lax.while_loop(cond, body, (starts, carry0, key, jnp.int32(0)))
        return final

    return jax.jit(run)(starts, policy, jax.random.PRNGKey(seed))


def summarize(final: SceneState) -> dict:
    """Success rate with its 95% interval, mean ticks to goal, and failure counts."""
    events = np.asarray(final.event)
    ticks = np.asarray(final.t)
    n = int(events.size)
    goals = events == GOAL
    k = int(goals.sum())
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n,
        "success_ci95": list(wilson_interval(k, n)),
        "mean_ticks_to_goal": float(ticks[goals].mean()) if k else None,
        "failures": {EVENT_NAMES[e]: int((events == e).sum()) for e in (BALL_OUT, ROBOT_OUT, TIMEOUT)},
        "eval_ticks": int(ticks.sum()),
    }


def evaluate(scene: Scene, params, starts: SceneState, policy, seed: int = 0) -> dict:
    return summarize(run_trials(scene, params, starts, policy, seed))


def trace_trial(scene: Scene, params, start: SceneState, policy, num_ticks: int, seed: int = 0):
    """One trial tick by tick (for pictures): the states [num_ticks + 1] and primitives [num_ticks]."""
    def body(carry, key):
        s, pc = carry
        prim, pc = policy.act(pc, s.obs, key)
        s = scene.step(s, prim, params)
        return (s, pc), (s, prim)

    def run(start, policy, key):
        _, (states, prims) = jax.lax.scan(body, (start, policy.init(start.obs)), jax.random.split(key, num_ticks))
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), start, states), prims

    return jax.jit(run)(start, policy, jax.random.PRNGKey(seed))
