"""The wide-view test (issue 22): the widened camera keeps the features' scale, the starts stay
Table 1's, the experiment's schema on smoke budgets (slow), and its CLI errors."""

import argparse
import dataclasses
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from experiments import ceiling as CL
from experiments import table1 as T1
from experiments import wide_view as W
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.params import ParamError, SoccerParams, widened
from sensorseg_jax.scenes import make_scene
from sensorseg_jax.sensing.camera import project_scene

SCENE = make_scene("paper")
PARAMS = SCENE.default_params()
FACING_GOAL = np.pi / 2  # heading along +y, at the goal


def _wide(view):
    return PARAMS.replace(camera=widened(PARAMS.camera, view))


def _view(params, robot_xy, theta, ball_xy):
    v = project_scene(
        jnp.asarray(robot_xy, jnp.float32),
        jnp.float32(theta),
        jnp.asarray(ball_xy, jnp.float32),
        params,
    )
    return np.asarray(v.x), np.asarray(v.visible)


# --- (a) the camera ---------------------------------------------------------------------


@pytest.mark.parametrize("view", [60.0, 90.0, 150.0])
def test_widened_keeps_the_focal_length_and_widens_the_image(view):
    cam = widened(PARAMS.camera, view)
    assert cam.fov_deg == view and cam.image_height == PARAMS.camera.image_height
    assert cam.image_width == pytest.approx(
        512 * math.tan(math.radians(view / 2)) / math.tan(math.radians(18))
    )
    assert float(cam.focal_px) == pytest.approx(float(PARAMS.camera.focal_px), rel=1e-6)
    assert widened(PARAMS.camera, 36.0) is PARAMS.camera  # the camera's own angle: unchanged


@pytest.mark.parametrize("view", [90.0, 150.0])
def test_an_object_inside_both_views_has_the_same_features(view):
    """Ball ahead and the whole goal (both posts) inside the 36 deg image: x1..x5 equal."""
    pose = ((0.1, -0.5), FACING_GOAL + 0.06, (0.25, 0.4))
    x36, vis36 = _view(PARAMS, *pose)
    xw, visw = _view(_wide(view), *pose)
    assert vis36.all() and visw.all()
    assert np.all(x36 != 0)  # every feature is in play (x5 != 0: the goal is seen at an angle)
    np.testing.assert_allclose(xw, x36, rtol=1e-5, atol=1e-4)


def test_an_object_outside_the_36_deg_image_is_seen_only_in_the_wide_one():
    # The ball 60 deg to the right of the axis (outside 18 deg, inside 45 and 75), the goal ahead.
    pose = (
        (0.0, 0.0),
        FACING_GOAL,
        (0.6 * math.sin(math.radians(60)), 0.6 * math.cos(math.radians(60))),
    )
    x36, vis36 = _view(PARAMS, *pose)
    assert not vis36[0] and vis36[1] and x36[0] == x36[1] == 0
    for view in (150.0, 170.0):
        xw, visw = _view(_wide(view), *pose)
        assert (
            visw.all() and xw[0] > 0 and xw[1] > 0.5 * PARAMS.camera.image_width
        )  # right of the 36 deg image
        np.testing.assert_allclose(xw[2:], x36[2:], rtol=1e-5, atol=1e-4)  # the goal: the same


@pytest.mark.parametrize("bad", [0, 180, -5.0, 200.0, float("nan"), float("inf"), True, "90", None])
def test_widened_rejects_a_bad_angle(bad):
    with pytest.raises(ParamError, match="fov_deg="):
        widened(PARAMS.camera, bad)


@pytest.mark.parametrize("bad", [0, 180.0, -1, float("nan"), True, "wide"])
def test_world_readings_reject_a_bad_view_naming_the_field(bad):
    with pytest.raises(ParamError, match=r"view_deg="):
        T1.WorldReadings(view_deg=bad)


def test_view_none_and_the_scene_angle_leave_table1_as_it_is():
    assert T1.WorldReadings().apply(PARAMS) is PARAMS
    assert T1.WorldReadings(view_deg=36.0).apply(PARAMS) == PARAMS
    a = T1.WorldReadings().starts(SCENE, 64, 3)
    b = T1.WorldReadings(view_deg=36.0).starts(SCENE, 64, 3)
    assert (
        T1.starts_digest(a)
        == T1.starts_digest(b)
        == T1.starts_digest(ev.make_starts(SCENE, PARAMS, 64, 3))
    )


def test_wide_starts_are_table1_poses_seen_through_the_wide_camera():
    n, seed = 256, 1
    table1 = T1.WorldReadings().starts(SCENE, n, seed)
    wide = T1.WorldReadings(view_deg=150.0).starts(SCENE, n, seed)
    assert T1.starts_digest(wide.world) == T1.starts_digest(table1.world)  # the same poses
    params = _wide(150.0)
    for i in range(0, n, 37):  # each first view is the wide camera's view of that pose
        w = SCENE.state_at(
            table1.world.robot_xy[i], table1.world.theta[i], table1.world.ball_xy[i], params
        )
        np.testing.assert_allclose(
            np.asarray(wide.obs.x[i]), np.asarray(w.obs.x), rtol=1e-6, atol=1e-4
        )
        np.testing.assert_array_equal(np.asarray(wide.obs.side[i]), np.asarray(w.obs.side))
    assert np.asarray(wide.obs.visible).all()  # a superset of the 36 deg view: both still in view
    # Why the poses are drawn at 36 deg: the reset itself depends on the camera (ball and goal in view).
    redrawn = ev.make_starts(SCENE, params, n, seed)
    assert T1.starts_digest(redrawn.world) != T1.starts_digest(table1.world)


def test_views_type_and_rows_type():
    assert W.views_type("36, 90,150") == (36.0, 90.0, 150.0)
    for bad in ("", "abc", "0", "180", "90,90", "nan", "-3"):
        with pytest.raises(argparse.ArgumentTypeError):
            W.views_type(bad)
    assert W.rows_type(",".join(T1.METHODS)) == tuple(T1.METHODS)
    with pytest.raises(argparse.ArgumentTypeError, match="nosuch"):
        W.rows_type("proposed,nosuch")
    assert W.rungs_type("none") == ()
    assert not set(W.FINE_GRID_RUNGS) & set(W.DEFAULT_RUNGS) and set(W.DEFAULT_RUNGS) < set(
        CL.RUNGS
    )


def test_a_row_cell_is_keyed_without_the_other_rows_sections():
    cfg = W.WideViewConfig.make(100, True).at(90.0)
    spec = W.row_spec(cfg, "proposed", 0)
    assert "proposed" in spec["cfg"] and not set(T1.METHODS) - {"proposed"} & set(spec["cfg"])
    changed = dataclasses.replace(cfg, previous_work=cfg.previous_work.replace(budget_ticks=7))
    assert W.row_spec(changed, "proposed", 0) == spec
    assert W.row_spec(changed, "previous_work", 0) != W.row_spec(cfg, "previous_work", 0)


def test_markdown_and_figure_from_cells(tmp_path):
    views = (36.0, 90.0)
    cells = {}
    for v in views:
        cells[W.view_label(v)] = {
            name: {
                "kind": kind,
                "name": name,
                "view_deg": v,
                "success_rate": 0.25,
                "success_ci95": [0.2, 0.3],
                "num_states": 17 if kind == "row" else None,
                "search_ticks": 10_800_000 if kind == "row" else 0,
                "failures": {
                    "goal": 25,
                    "ball_out": 10,
                    "robot_out": 40,
                    "timeout": 25,
                    "timeout_loop": 20,
                    "timeout_stuck": 3,
                    "timeout_other": 2,
                },
                "wall_seconds": 1.0,
            }
            for name, kind in (("proposed", "row"), ("oracle", "rung"))
        }
    text = W.markdown(cells, views, ["proposed", "oracle"], "meta")
    assert "| proposed | 25.0 (10 / 40 / 25) | 25.0 (10 / 40 / 25) |" in text
    assert "| oracle | 90° | 25.0 [20.0, 30.0] | — | 0 |" in text
    W.figure(cells, views, ["proposed", "oracle"], tmp_path / "f.png", "t")
    assert (tmp_path / "f.png").stat().st_size > 1000


# --- (b) a smoke run -----------------------------------------------------------------------

SMOKE_TRIALS = 40


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("wide_view")
    argv = [
        "--smoke",
        "--views",
        "36,120",
        "--trials",
        str(SMOKE_TRIALS),
        "--out",
        str(out),
        "--no-progress",
        "--fine-grid",
    ]
    W.main(argv)
    return out, argv, json.loads((out / "results.json").read_text())


@pytest.mark.slow
def test_smoke_run_has_every_row_and_rung_and_the_counts_add_up(smoke_run):
    out, _, res = smoke_run
    rungs = [r for r in CL.RUNGS if r != "fine_grid_q_odometry"]  # --fine-grid: all but that one
    names = list(T1.METHODS) + rungs
    assert res["views"] == [36.0, 120.0] and res["rows"] == list(T1.METHODS)
    assert res["rungs"] == rungs
    for key in ("config", "seed", "cells", "starts", "versions", "commit", "total_wall_seconds"):
        assert key in res
    digests = res["starts"]["per_view"]
    assert digests["36"]["pose_digest"] == digests["120"]["pose_digest"]
    assert (
        digests["36"]["starts_digest"] != digests["120"]["starts_digest"]
    )  # the same poses, other views
    for view in ("36", "120"):
        assert list(res["cells"][view]) == names
        for name, cell in res["cells"][view].items():
            f = cell["failures"]
            assert (
                f["goal"] + f["ball_out"] + f["robot_out"] + f["timeout"]
                == cell["trials"]
                == SMOKE_TRIALS
            ), name
            assert f["timeout_loop"] + f["timeout_stuck"] + f["timeout_other"] == f["timeout"], name
            assert f["goal"] == cell["successes"]
            lo, hi = cell["success_ci95"]
            assert 0 <= lo <= cell["success_rate"] <= hi <= 1
            assert "search_ticks" in cell and "num_states" in cell
        assert res["cells"][view]["proposed"]["num_states"] is not None
    # the oracle sees the true poses: the view changes nothing for it
    assert res["cells"]["36"]["oracle"]["failures"] == res["cells"]["120"]["oracle"]["failures"]
    assert (out / "wide_view.png").stat().st_size > 1000
    md = (out / "wide_view.md").read_text()
    assert all(f"| {n} |" in md for n in names)


@pytest.mark.slow
def test_a_rerun_reuses_every_cell(smoke_run):
    out, argv, _ = smoke_run
    before = {p: p.read_text() for p in (out / "cells").rglob("*.json")}
    assert len(before) == 2 * (len(T1.METHODS) + len(W.DEFAULT_RUNGS) + 1)  # + fine_grid_q
    W.main(argv)
    assert {p: p.read_text() for p in (out / "cells").rglob("*.json")} == before


# --- (c) the CLI ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "argv, expect",
    [
        (["--views", "36,200"], "argument --views: 200 must be a view angle in (0, 180) degrees"),
        (["--views", "0"], "argument --views: 0 must be a view angle in (0, 180) degrees"),
        (["--views", "36,wide"], "argument --views: 'wide' is not a number of degrees"),
        (["--views", "90,90"], "argument --views: '90,90' has duplicate views"),
        (
            ["--rows", "proposed,nosuch"],
            "argument --rows: 'proposed,nosuch': rows are previous_work, proposed",
        ),
        (["--rungs", "oracle,nosuch"], "argument --rungs: 'oracle,nosuch': rungs are oracle"),
        (["--trials", "0"], "argument --trials: 0 must be an int >= 1"),
        (["--seed", "x"], "argument --seed: invalid int value: 'x'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, expect, tmp_path, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        W.main(argv + ["--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("python -m experiments.wide_view: error: "), err
    assert expect in err[0], err
    assert not out.exists()


def test_help_explains_every_flag(capsys):
    with pytest.raises(SystemExit) as exc:
        W.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in (
        "--views",
        "--seed",
        "--trials",
        "--smoke",
        "--out",
        "--fresh",
        "--rows",
        "--rungs",
        "--fine-grid",
        "--no-progress",
        "--debug",
    ):
        assert flag in text, flag


def test_the_default_soccer_params_are_what_the_test_assumes():
    assert SoccerParams().camera.fov_deg == 36.0 and SoccerParams().camera.image_width == 512.0
