"""The C reference step of `benchmarks.throughput` and the JAX paper scene agree tick by tick."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import c_step
from benchmarks.c_step import CPaperStep, as_numpy_state, from_jax_state
from benchmarks.numpy_step import from_jax_state as numpy_layout
from sensorseg_jax.scenes.paper import PaperScene
from tests.test_numpy_step import _starts

SCENE = PaperScene()
# Only a missing compiler skips: a step.c that does not compile (or load) fails the tests below.
pytestmark = pytest.mark.skipif(
    c_step.compiler() is None, reason="no C compiler ($CC, default cc, not on PATH)"
)


def test_step_c_compiles_and_loads():
    c_step.build()  # raises with the compiler's message when step.c does not compile
    assert c_step.load() is not None, c_step.why_not()


def _compare(got, ref, tie, k):
    np.testing.assert_array_equal(got["event"], ref["event"], err_msg=f"tick {k}")
    np.testing.assert_array_equal(got["t"], ref["t"])
    for key in ("robot_xy", "wheels", "ball_xy", "ball_vel"):
        np.testing.assert_allclose(got[key], ref[key], atol=2e-5, err_msg=f"{key} tick {k}")
    dth = (got["theta"] - ref["theta"] + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(dth, 0.0, atol=2e-6)
    same = got["visible"] == ref["visible"]
    assert same.mean() > 0.999, f"tick {k}"
    both = np.repeat(same.all(1, keepdims=True), 5, 1)
    np.testing.assert_allclose(
        got["x"][both], ref["x"][both], rtol=1e-4, atol=1e-3, err_msg=f"x tick {k}"
    )
    tie |= got["visible"] & (np.abs(got["x"][:, [1, 3]]) < 1e-2)
    ok = same & ~tie
    np.testing.assert_array_equal(got["side"][ok], ref["side"][ok])


@pytest.mark.parametrize(
    "delay,walls,decay_period", [(1, False, 0.033), (0, False, 0.033), (1, True, 1.0)]
)
def test_c_step_matches_the_jax_step(delay, walls, decay_period):
    """Each tick from the same state (the JAX one), then the C state runs on for 12 ticks alone."""
    params = (
        SCENE.default_params()
        .replace(image_delay_ticks=delay, walls=walls, ball_decay_period=decay_period)
        .validate()
    )
    n, ticks = 512, 12
    state = _starts(jax.random.PRNGKey(delay), params, n)
    if walls:  # push some envs against the walls and the goal line
        w = state.world
        state = state.replace(world=w.replace(ball_xy=w.ball_xy * 1.3, robot_xy=w.robot_xy * 1.2))
    ref = CPaperStep(params)
    free = from_jax_state(state)
    prims = np.asarray(
        jax.random.randint(jax.random.PRNGKey(9), (ticks, n), 0, SCENE.num_primitives), np.int32
    )
    step = jax.jit(SCENE.step_batch)
    tie = np.zeros((n, 2), bool)
    contacts = 0
    for k in range(ticks):
        synced = from_jax_state(state)  # the same tick from the same state
        state = step(state, jnp.asarray(prims[k]), params)
        ref.run(synced, prims[k])
        got = numpy_layout(state, np.float32)
        _compare(got, as_numpy_state(synced), tie, k)
        before = free["bvx"].copy()
        ref.run(free, prims[k])  # the C state on its own
        contacts += int(np.sum(np.abs(free["bvx"] - before * 0.8) > 1e-3))
        free_np = as_numpy_state(free)
        np.testing.assert_allclose(got["robot_xy"], free_np["robot_xy"], atol=2e-4)
        np.testing.assert_allclose(got["ball_xy"], free_np["ball_xy"], atol=2e-4)
    assert contacts > 50
    assert np.any(free["event"] != 0) or walls


def test_c_step_walls_keep_the_ball_in():
    params = SCENE.default_params().replace(walls=True).validate()
    state = _starts(jax.random.PRNGKey(3), params, 256)
    s = from_jax_state(state)
    s["bvx"][:] = 3.0
    CPaperStep(params).run(s, np.zeros((40, 256), np.int32))
    assert np.all(np.abs(s["bx"]) <= 1.5)
