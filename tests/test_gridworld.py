"""Simulation I: unit moves, walls, the goal circle, resets, time-out."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from sensorseg_jax.params import GridParams
from sensorseg_jax.scenes import GOAL, RUNNING, TIMEOUT, make_scene

SCENE = make_scene("gridworld")
P = SCENE.default_params()
STEP = jax.jit(SCENE.step)
UP, DOWN, LEFT, RIGHT = (SCENE.primitive_names.index(n) for n in ("up", "down", "left", "right"))


def _pos(state):
    return np.asarray(state.world, float)


def test_interface_facts():
    assert SCENE.num_primitives == 4 and SCENE.obs_dim == 2 and SCENE.num_objects == 1
    assert (P.size, P.goal_radius, P.step) == (100.0, 5.0, 1.0)


def test_each_primitive_moves_one_step_and_obs_is_the_position():
    s = SCENE.state_at([20.0, 30.0], P)
    expected = {UP: [20, 31], DOWN: [20, 29], LEFT: [19, 30], RIGHT: [21, 30]}
    for prim, xy in expected.items():
        s1 = STEP(s, prim, P)
        np.testing.assert_array_equal(_pos(s1), xy)
        np.testing.assert_array_equal(np.asarray(s1.obs.x), xy)
        assert bool(s1.obs.observed) and int(s1.event) == RUNNING and int(s1.t) == 1
    # The step is a param.
    p = P.replace(step=2.5)
    np.testing.assert_array_equal(_pos(STEP(s, RIGHT, p)), [22.5, 30])


def test_walls_stop_moves_at_the_edge():
    for xy, prim in (
        ([0.0, 40.0], LEFT),
        ([100.0, 40.0], RIGHT),
        ([40.0, 0.0], DOWN),
        ([40.0, 100.0], UP),
    ):
        s1 = STEP(SCENE.state_at(xy, P), prim, P)
        np.testing.assert_array_equal(_pos(s1), xy)
    np.testing.assert_array_equal(_pos(STEP(SCENE.state_at([0.4, 40.0], P), LEFT, P)), [0.0, 40.0])


def test_goal_circle_at_the_centre():
    assert int(SCENE.state_at([50.0, 50.0], P).event) == GOAL
    assert int(SCENE.state_at([53.0, 54.0], P).event) == GOAL  # radius exactly 5
    assert int(SCENE.state_at([53.0, 54.1], P).event) == RUNNING
    assert int(SCENE.state_at([45.5, 50.0], P).event) == GOAL
    # Walking right along y = 50 from x = 40 enters the circle at x = 45, after 5 ticks.
    s, events = SCENE.state_at([40.0, 50.0], P), []
    for _ in range(7):
        s = STEP(s, RIGHT, P)
        events.append(int(s.event))
    assert events[:4] == [RUNNING] * 4 and events[4] == GOAL
    np.testing.assert_array_equal(_pos(s), [45.0, 50.0])  # then absorbing
    # A smaller world moves the goal with its centre.
    p = GridParams(size=40.0)
    assert int(SCENE.state_at([20.0, 20.0], p).event) == GOAL
    assert int(SCENE.state_at([50.0, 50.0], p).event) == RUNNING


def test_timeout_and_absorbing():
    p = P.replace(trial_ticks=3)
    s = SCENE.state_at([10.0, 10.0], p)
    for _ in range(3):
        s = STEP(s, UP, p)
    assert int(s.event) == TIMEOUT and int(s.t) == 3
    s2 = STEP(s, UP, p)
    np.testing.assert_array_equal(_pos(s2), _pos(s))
    assert int(s2.t) == 3


def test_resets_are_uniform_outside_the_goal():
    s = jax.jit(lambda k: SCENE.reset_batch(k, P, 4000))(jax.random.PRNGKey(0))
    xy = _pos(s)
    assert xy.min() >= 0.0 and xy.max() <= 100.0
    assert np.all(np.hypot(xy[:, 0] - 50, xy[:, 1] - 50) > 5.0)
    np.testing.assert_array_equal(np.asarray(s.obs.x), xy)
    assert np.all(np.asarray(s.event) == RUNNING)
    # Roughly uniform: each quadrant holds about a quarter.
    quadrant = (xy[:, 0] > 50).astype(int) * 2 + (xy[:, 1] > 50)
    counts = np.bincount(quadrant, minlength=4)
    assert np.all(np.abs(counts - 1000) < 150), counts


def test_vmap_over_grid_params():
    steps = jnp.array([0.5, 1.0, 3.0])
    params = jax.vmap(lambda st: P.replace(step=st))(steps)
    s = SCENE.state_at([10.0, 10.0], P)
    out = jax.vmap(SCENE.step, in_axes=(None, None, 0))(s, UP, params)
    np.testing.assert_allclose(np.asarray(out.world)[:, 1], 10.0 + np.asarray(steps))
