"""The ceiling ladder: the rungs' schema on smoke budgets, resume, and the controllers."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import ceiling
from sensorseg_jax.learning import controllers as C
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.methods import fine_grid as FG
from sensorseg_jax.params import ParamError
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.sensing.obs import Obs

SCENE = make_scene("paper")
PARAMS = SCENE.default_params()
TRIALS = 300


QUICK = ("oracle", "repeat_forward")


def _run(out, rungs=None):
    argv = ["--smoke", "--trials", str(TRIALS), "--out", str(out), "--no-progress", "--seed", "2"]
    ceiling.main(argv + (["--rungs", ",".join(rungs)] if rungs else []))
    return json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    """The two cheapest rungs (the whole ladder is in the slow suite: it compiles ~11 programs)."""
    out = tmp_path_factory.mktemp("ceiling_quick")
    return out, _run(out, QUICK)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ceiling")
    return out, _run(out)


def _check_schema(out, res, names):
    assert [r["name"] for r in res["rungs"]] == list(names)
    for rung in res["rungs"]:
        for key in ("name", "success_rate", "success_ci95", "failures", "wall_seconds", "trials"):
            assert key in rung, (rung["name"], key)
        lo, hi = rung["success_ci95"]
        assert 0 <= lo <= rung["success_rate"] <= hi <= 1
        f = rung["failures"]
        assert f["goal"] + f["ball_out"] + f["robot_out"] + f["timeout"] == rung["trials"] == TRIALS
        assert f["timeout_loop"] + f["timeout_stuck"] + f["timeout_other"] == f["timeout"]
        assert f["goal"] == round(rung["success_rate"] * TRIALS)
    for key in (
        "config",
        "seed",
        "budgets",
        "wall_seconds",
        "total_wall_seconds",
        "versions",
        "commit",
    ):
        assert key in res
    assert res["seed"] == 2 and set(res["wall_seconds"]) == set(names)
    assert len({r["starts_digest"] for r in res["rungs"]}) == 1
    assert (out / "ceiling.png").stat().st_size > 1000 and (out / "ceiling.md").exists()


def test_results_schema_of_the_quick_rungs(quick_run):
    _check_schema(*quick_run, QUICK)


def test_the_oracle_beats_driving_forward_clearly(quick_run):
    _, res = quick_run
    rung = {r["name"]: r for r in res["rungs"]}
    oracle, forward = rung["oracle"], rung["repeat_forward"]
    assert oracle["success_ci95"][0] > forward["success_ci95"][1] + 0.3
    assert oracle["success_rate"] > 0.8


def test_a_rerun_reuses_finished_rungs(quick_run):
    out, _ = quick_run
    before = {p.name: p.read_text() for p in (out / "rungs").iterdir()}
    assert set(before) == {f"{n}.json" for n in QUICK}
    _run(out, QUICK)
    assert {p.name: p.read_text() for p in (out / "rungs").iterdir()} == before


@pytest.mark.slow
def test_results_schema_of_the_whole_ladder(smoke_run):
    out, res = smoke_run
    _check_schema(out, res, ceiling.RUNGS)
    assert res["budgets"]["fine_grid_q_search_ticks"] > 0


@pytest.mark.slow
def test_memory_is_worth_much_on_this_world(smoke_run):
    _, res = smoke_run
    rate = {r["name"]: r["success_rate"] for r in res["rungs"]}
    assert rate["observation_controller"] > rate["observation_memoryless"] + 0.3
    memoryless = next(r for r in res["rungs"] if r["name"] == "observation_memoryless")["failures"]
    assert memoryless["timeout_loop"] > memoryless["timeout"] / 2  # the known failure: loops


def test_goal_and_ball_read_back_from_the_features():
    starts = ev.make_starts(SCENE, PARAMS, 512, seed=7)

    @jax.jit
    def read(starts):
        pl, pr, exact = jax.vmap(lambda o: C.goal_from_obs(o, PARAMS))(starts.obs)
        ball = jax.vmap(lambda o: C.ball_from_obs(o, PARAMS))(starts.obs)
        return pl, pr, exact, ball, jax.vmap(lambda w: C.true_picture(w, PARAMS))(starts.world)

    pl, pr, exact, ball, (tb, tl, tr) = read(starts)
    exact = np.asarray(exact)
    assert exact.mean() > 0.95
    err = np.linalg.norm(np.asarray(pl - tl), axis=1) + np.linalg.norm(np.asarray(pr - tr), axis=1)
    assert np.max(err[exact]) < 0.01
    assert np.max(np.linalg.norm(np.asarray(ball - tb), axis=1)) < 1e-3


def test_dead_reckoning_follows_the_scene():
    # the controller's model of its own motion against the scene's kinematics, over a mix of commands
    prims = jnp.array([0, 0, 2, 2, 6, 6, 7, 1, 4, 3, 0, 5], jnp.int32)

    @jax.jit
    def follow(prims):
        state = SCENE.state_at((0.0, -0.5), 0.3, (1.2, -1.2), PARAMS)
        point = jnp.array([1.0, 0.5])  # a world point, in the robot frame
        c, s = jnp.cos(0.3), jnp.sin(0.3)
        world_point = state.world.robot_xy + jnp.array([[c, -s], [s, c]]) @ point

        def tick(carry, a):
            state, wheels, point = carry
            motion, wheels = C.predict_motion(wheels, a, PARAMS, SCENE.wheel_table)
            return (SCENE.step(state, a, PARAMS), wheels, C._move(point, motion)), None

        (state, _, point), _ = jax.lax.scan(tick, (state, jnp.zeros(2), point), prims)
        return point, C.to_robot_frame(state.world.robot_xy, state.world.theta, world_point)

    point, truth = follow(prims)
    np.testing.assert_allclose(np.asarray(point), np.asarray(truth), atol=1e-4)


def test_fine_grid_states():
    rng = np.random.default_rng(0)
    lows, highs = np.array([0, -270, 0, -256, -1.0]), np.array([270, 270, 480, 256, 1.0])
    x = rng.uniform(lows, highs, size=(40000, 5)).astype(np.float32)
    grid = FG.FineGrid.from_quantiles(x, np.ones((40000, 2), bool), levels=4)
    assert grid.num_states == 18 * 66 and grid.num_observed_states == 4**5
    assert np.all(np.diff(np.asarray(grid.cuts), axis=1) >= 0)
    vis, side = jnp.ones(2, bool), jnp.ones(2, jnp.int32)
    states = np.asarray(
        jax.vmap(lambda xx: FG.fine_state(grid, Obs(xx, vis, side)))(jnp.asarray(x))
    )
    assert len(np.unique(states)) == 4**5  # every observed cell is reached
    lost = [
        int(FG.fine_state(grid, Obs(jnp.zeros(5), jnp.array([False, v]), jnp.array([s, 1]))))
        for v in (True, False)
        for s in (-1, 1)
    ]
    assert len(set(lost)) == 4 and not set(lost) & set(states.tolist())
    assert max(lost) < grid.num_states


def test_fine_grid_lost_cells_follow_the_remembered_features():
    """With lost levels, a lost object's cell is its remembered features' own cell, cut at the
    quantiles of the lost rows only; in-view cells and the plain grid are unchanged.
    Mutation caught: the lost cuts taken over the in-view rows (`~visible` -> `visible`), which
    puts every remembered ball (x2 beyond the image edge) in one lost cell."""
    rng = np.random.default_rng(1)
    n = 20000
    x = rng.uniform([0, -256, 0, -256, -1.0], [270, 256, 480, 256, 1.0], (n, 5))
    visible = rng.random((n, 2)) < 0.5
    x[~visible[:, 0], 1] = rng.uniform(-1000, -300, (~visible[:, 0]).sum())  # past the edge
    plain = FG.FineGrid.from_quantiles(x, visible, levels=3)
    grid = FG.FineGrid.from_quantiles(x, visible, levels=3, lost_levels=3)
    np.testing.assert_array_equal(np.asarray(grid.cuts), np.asarray(plain.cuts))
    assert grid.num_states == (9 + 9) * (27 + 27) and plain.lost_levels == 0
    lost_x2 = np.asarray(grid.lost_cuts)[1]
    assert np.all(lost_x2 < -300) and lost_x2[0] < lost_x2[1]  # cuts among the remembered values
    states = np.asarray(
        jax.vmap(lambda xx, v: FG.fine_state(grid, Obs(xx, v, jnp.array([-1, -1]))))(
            jnp.asarray(x, jnp.float32), jnp.asarray(visible)
        )
    )
    ball = states // grid.goal_cells
    assert set(np.unique(ball[visible[:, 0]])) == set(range(9))
    assert set(np.unique(ball[~visible[:, 0]])) == set(range(9, 18))  # all 9 lost ball cells
    with pytest.raises(ParamError, match="lost_levels=1"):
        FG.FineGrid.from_quantiles(x, visible, levels=3, lost_levels=1)
