"""Batched rollouts: determinism, tick counting, predicates, recorded trajectories."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.rollouts import (
    EXPIRED,
    FAILED,
    GOAL_SCORED,
    REACHED,
    batch_rollout,
    random_rollouts,
    record_rollout,
    repeat_primitive,
)
from sensorseg_jax.scenes import GOAL, ROBOT_OUT, RUNNING, make_scene

PAPER = make_scene("paper")
PP = PAPER.default_params()
GRID = make_scene("gridworld")
GP = GRID.default_params()


def ball_lost(obs, args):
    return ~obs.visible[0]


def ball_left_of(obs, limit):
    return obs.x[1] < limit


_random = jax.jit(lambda key: random_rollouts(PAPER, PP, key, 128, 40, ball_lost))


def test_same_key_gives_bit_identical_rollouts():
    a, b = _random(jax.random.PRNGKey(3)), _random(jax.random.PRNGKey(3))
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c = _random(jax.random.PRNGKey(4))
    assert not np.array_equal(np.asarray(a[0].start_obs.x), np.asarray(c[0].start_obs.x))


def test_random_rollouts_outcomes_and_ticks_are_consistent():
    result, prims, keep = _random(jax.random.PRNGKey(0))
    ticks, outcome = np.asarray(result.ticks), np.asarray(result.outcome)
    event = np.asarray(result.final.event)
    assert np.all(np.asarray(keep))
    assert np.all((ticks >= 1) & (ticks <= 40))
    assert np.all(np.asarray(prims) >= 0) and np.all(np.asarray(prims) < PAPER.num_primitives)
    assert len(np.unique(np.asarray(prims))) == PAPER.num_primitives
    reached = outcome == REACHED
    assert reached.sum() > 10 and (outcome == EXPIRED).sum() > 0  # both happen in 40 ticks
    np.testing.assert_array_equal(np.asarray(result.final.obs.visible[:, 0])[reached], False)
    np.testing.assert_array_equal(event[reached | (outcome == EXPIRED)], RUNNING)
    np.testing.assert_array_equal(ticks[outcome == EXPIRED], 40)
    np.testing.assert_array_equal(event[outcome == GOAL_SCORED], GOAL)
    assert np.all((event[outcome == FAILED] != RUNNING) & (event[outcome == FAILED] != GOAL))
    np.testing.assert_array_equal(
        np.asarray(result.final.t), ticks
    )  # fresh starts: t counts the ticks
    np.testing.assert_array_equal(np.asarray(result.start_obs.observed), True)


def test_ticks_match_a_plain_python_loop():
    """The while_loop stops exactly where stepping by hand first meets the predicate or an event."""
    result, prims, _ = _random(jax.random.PRNGKey(1))
    states = PAPER.reset_batch(jax.random.split(jax.random.PRNGKey(1))[0], PP, 128)
    step = jax.jit(PAPER.step)
    for i in range(10):
        s = jax.tree.map(lambda a: a[i], states)
        np.testing.assert_allclose(
            np.asarray(s.obs.x), np.asarray(result.start_obs.x[i]), rtol=1e-5, atol=1e-4
        )
        n = 0
        while n < 40:
            s = step(s, prims[i], PP)
            n += 1
            if int(s.event) != RUNNING or not bool(s.obs.visible[0]):
                break
        assert n == int(result.ticks[i]), i
        np.testing.assert_allclose(
            np.asarray(s.world.robot_xy), np.asarray(result.final.world.robot_xy[i]), atol=1e-5
        )


def test_skipped_starts_cost_no_ticks():
    keep_right = lambda obs, args: obs.x[1] < 0.0  # skip starts with the ball left of centre
    run = jax.jit(
        lambda key: random_rollouts(PAPER, PP, key, 128, 15, ball_lost, start_filter=keep_right)
    )
    result, _, keep = run(jax.random.PRNGKey(2))
    keep, ticks = np.asarray(keep), np.asarray(result.ticks)
    np.testing.assert_array_equal(keep, np.asarray(result.start_obs.x[:, 1]) >= 0.0)
    assert 20 < keep.sum() < 108
    np.testing.assert_array_equal(ticks[~keep], 0)
    assert np.all(ticks[keep] >= 1)
    # A skipped env is left at its start.
    np.testing.assert_array_equal(np.asarray(result.final.t)[~keep], 0)
    # The total robot time is the sum over kept envs only.
    assert int(ticks.sum()) == int(ticks[keep].sum())


def test_batch_rollout_on_the_grid_counts_exact_ticks():
    starts = jax.vmap(lambda xy: GRID.state_at(xy, GP))(
        jnp.array([[10.0, 10.0], [40.0, 50.0], [99.5, 3.0], [47.0, 10.0]])
    )
    right = jnp.full(4, GRID.primitive_names.index("right"))
    # Stop on reaching x = 48: 38 ticks from x = 10; from x = 40 the goal circle (x = 45) ends it
    # after 5; pushing against the wall it expires; from x = 47 it takes one tick.
    stop = lambda obs, limit: jnp.abs(obs.x[0] - limit) < 1e-3
    out = jax.jit(lambda s: batch_rollout(GRID, GP, s, right, 60, stop, 48.0))(starts)
    np.testing.assert_array_equal(np.asarray(out.ticks), [38, 5, 60, 1])
    np.testing.assert_array_equal(np.asarray(out.outcome), [REACHED, GOAL_SCORED, EXPIRED, REACHED])
    np.testing.assert_array_equal(np.asarray(out.success), [True, True, False, True])
    np.testing.assert_array_equal(
        np.asarray(out.final.world), [[48, 10], [45, 50], [100, 3], [48, 10]]
    )
    # The tick limit is per env.
    out = jax.jit(
        lambda s: jax.vmap(lambda st, n: repeat_primitive(GRID, GP, st, 3, n, stop, 48.0))(
            s, jnp.array([5, 0, 7, 2])
        )
    )(starts)
    np.testing.assert_array_equal(np.asarray(out.ticks), [5, 0, 7, 1])


def test_record_rollout_shapes_and_alive_mask():
    # Backing out of the field: ROBOT_OUT after a few ticks, then the state stays put.
    start = PAPER.state_at([0.0, -1.3], np.pi / 2, [0.5, 0.5], PP)
    back = PAPER.primitive_names.index("backward")
    final, obs, prims, alive = jax.jit(
        lambda s: record_rollout(PAPER, PP, s, lambda o, t, k: back, 30)
    )(start)
    assert obs.x.shape == (30, 5) and obs.visible.shape == (30, 2) and prims.shape == (30,)
    alive = np.asarray(alive)
    k = int(alive.sum())
    assert 3 < k < 30 and np.all(alive[:k]) and not np.any(alive[k:])
    assert int(final.event) == ROBOT_OUT and int(final.t) == k
    # Stepping k times by hand gives the same final state.
    s, step = start, jax.jit(PAPER.step)
    for _ in range(k):
        s = step(s, back, PP)
    np.testing.assert_allclose(
        np.asarray(s.world.robot_xy), np.asarray(final.world.robot_xy), atol=1e-6
    )
    # Random primitives from the key, vmapped over envs.
    starts = PAPER.reset_batch(jax.random.PRNGKey(0), PP, 16)
    pick = lambda o, t, key: jax.random.randint(key, (), 0, PAPER.num_primitives)
    keys = jax.random.split(jax.random.PRNGKey(1), 16)
    f, o, p, a = jax.jit(jax.vmap(lambda s, k: record_rollout(PAPER, PP, s, pick, 12, k)))(
        starts, keys
    )
    assert o.x.shape == (16, 12, 5) and p.shape == (16, 12) and a.shape == (16, 12)
    assert len(np.unique(np.asarray(p))) > 4
    np.testing.assert_array_equal(np.asarray(f.t), np.asarray(a).sum(1))
