"""The NumPy step of the benchmark and the JAX paper scene agree: two implementations, one model."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks.numpy_step import NumpyPaperStep, from_jax_state
from sensorseg_jax.scenes.paper import PaperScene

SCENE = PaperScene()


@partial(jax.jit, static_argnums=2)
def _starts(key, params, n):
    """Random observed starts, half of them with the ball right in front (contacts, kicks)."""
    s = SCENE.reset_batch(key, params, n)
    w = s.world
    offset = jax.random.uniform(jax.random.fold_in(key, 2), (n,), minval=-0.12, maxval=0.12)
    heading = jnp.stack([jnp.cos(w.theta), jnp.sin(w.theta)], -1)
    left = jnp.stack([-heading[:, 1], heading[:, 0]], -1)
    ahead = w.robot_xy + 0.3 * heading + offset[:, None] * left
    near = (jnp.arange(n) % 2 == 0)[:, None]
    moving = jax.random.normal(jax.random.fold_in(key, 1), (n, 2))
    return s.replace(
        world=w.replace(
            ball_xy=jnp.where(near, ahead, w.ball_xy),
            ball_vel=jnp.where(near, 0.0, moving),
            wheels=jax.random.uniform(key, (n, 2), minval=-1.1, maxval=1.1),
        )
    )


@pytest.mark.parametrize("delay", [1, 0])
def test_numpy_step_matches_the_jax_step(delay):
    params = SCENE.default_params().replace(image_delay_ticks=delay)
    n, ticks = 256, 12
    state = _starts(jax.random.PRNGKey(delay), params, n)
    ref = NumpyPaperStep(params, dtype=np.float64)
    np_state = from_jax_state(state, np.float64)
    prims = np.asarray(
        jax.random.randint(jax.random.PRNGKey(9), (ticks, n), 0, SCENE.num_primitives)
    )
    step = jax.jit(SCENE.step_batch)
    contacts = 0
    tie = np.zeros(
        (n, 2), bool
    )  # an object once seen dead centre: its remembered side is a coin toss
    for k in range(ticks):
        prev_vel = np_state["ball_vel"]
        state = step(state, jnp.asarray(prims[k]), params)
        np_state = ref.step(np_state, prims[k])
        contacts += int(
            np.sum(np.linalg.norm(np_state["ball_vel"] - prev_vel * 0.8, axis=1) > 1e-3)
        )
        got = from_jax_state(state, np.float64)
        np.testing.assert_array_equal(got["event"], np_state["event"], err_msg=f"tick {k}")
        np.testing.assert_array_equal(got["t"], np_state["t"])
        for key in ("robot_xy", "wheels", "ball_xy", "ball_vel"):
            np.testing.assert_allclose(
                got[key], np_state[key], atol=2e-4, err_msg=f"{key} tick {k}"
            )
        dth = (got["theta"] - np_state["theta"] + np.pi) % (2 * np.pi) - np.pi
        np.testing.assert_allclose(dth, 0.0, atol=2e-5)
        # Features: visibility flags may differ only for a ball grazing an image edge.
        same = got["visible"] == np_state["visible"]
        assert same.mean() > 0.99, f"tick {k}"
        both = np.repeat(same.all(1, keepdims=True), 5, 1)
        np.testing.assert_allclose(got["x"][both], np_state["x"][both], rtol=1e-3, atol=5e-2)
        tie |= got["visible"] & (np.abs(got["x"][:, [1, 3]]) < 1e-2)
        ok = same & ~tie
        np.testing.assert_array_equal(got["side"][ok], np_state["side"][ok])
    assert contacts > 50  # the comparison covered many kicks and pushes
    assert np.any(np_state["event"] != 0)  # and some terminal, frozen envs


def test_numpy_step_float32_is_close_too():
    params = SCENE.default_params()
    state = _starts(jax.random.PRNGKey(5), params, 256)
    ref = NumpyPaperStep(params)
    np_state = ref.step(from_jax_state(state), np.zeros(256, int))
    assert np_state["robot_xy"].dtype == np.float32 and np_state["x"].dtype == np.float32
    got = from_jax_state(jax.jit(SCENE.step_batch)(state, jnp.zeros(256, int), params))
    np.testing.assert_allclose(got["robot_xy"], np_state["robot_xy"], atol=1e-5)


def test_throughput_smoke_writes_results(tmp_path):
    from benchmarks.throughput import main

    payload = main(["--smoke", "--no-world", "--out", str(tmp_path)])
    import json

    saved = json.loads((tmp_path / "results.json").read_text())
    assert set(saved["ratio_vs_numpy"]) == {"128"} == set(saved["per_B"])
    for entry in saved["per_B"].values():
        assert entry["jax"]["ticks_per_s"] > 0 and entry["numpy"]["ticks_per_s"] > 0
        assert entry["jax"]["compile_s"] > 0
        if entry["c"] is not None:
            assert (
                entry["c"]["ticks_per_s"] > 0
                and entry["ratio_vs_c"] > 0
                and entry["ratio_vs_c_cpu"] > 0
            )
            # JAX and C alternate, one call each per round (smoke: 2 rounds).
            rounds = entry["ratio_vs_c_cpu_rounds"]
            assert len(rounds) == 2 and entry["ratio_vs_c_cpu_median_round"] == np.median(rounds)
    assert set(saved["ratio_vs_c"]) == {"128"} and "c_reference" in saved
    assert "versions" in saved and "device" in saved and payload["smoke"] is True
    assert saved["world_params"] is None  # --no-world


@pytest.mark.slow
def test_throughput_times_traced_params_and_each_memory_kind(tmp_path):
    """The world runs: the step with traced params and under each memory kind, timed against
    the closed-over step in the same rounds. Catches: a kind left out of the comparison."""
    from benchmarks.throughput import MEMORY_KINDS, main

    world = main(["--smoke", "--out", str(tmp_path)])["world_params"]
    assert set(world["traced_vs_closed_cpu"]) == {"lost_side", *MEMORY_KINDS}
    assert world["vs_paper_closed_cpu"]["lost_side/closed"] == 1.0
    assert all(v > 0 for v in world["ticks_per_cpu_s"].values())
