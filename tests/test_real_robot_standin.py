"""The real-robot stand-in experiment end to end on a smoke budget (C MuJoCo engine: quick on CPU)."""

import json

import pytest

from experiments import real_robot_standin as rrs


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("standin")
    payload = rrs.main(["--smoke", "--scene", "mujoco_c", "--out", str(out), "--seed", "2"])
    return out, payload


def test_results_hold_both_methods_with_their_paper_values_and_figures(smoke_run):
    out, _ = smoke_run
    res = json.loads((out / "results.json").read_text())
    m2, m1 = res["method2"], res["method1"]
    assert res["standin"] and res["scene"] == "mujoco_c" and res["seed"] == 2
    assert res["params"]["physics"]["image_scale"] == 0.25 and res["params"]["physics"]["quantize"]
    # The method 2 section's 65 deg camera, with the stand-in's physics kept when the scene is rebuilt for it.
    assert res["fov_deg"] == 65.0 and res["params"]["camera"]["fov_deg"] == 65.0
    assert all(0.0 <= v <= 1.0 for v in m2["success_last20"]) and "headline" in m2
    assert m2["trials"] == len(m2["success_last20"]) == len(m2["num_states"]) == 4
    assert m2["final_num_states"] == m2["num_states"][-1] >= 1 and m2["num_data"] >= 1
    assert m2["paper"] == {"trials": 72, "num_states": 18, "num_data": 151}
    assert m1["paper"]["num_states"] == 10
    log = m1["log"]
    assert 2000 <= log["sampled_vectors"] < 2000 + m1["config"]["action_ticks"] + 1
    assert m1["search_ticks"] == log["ticks"]
    assert m1["num_states"] == sum(m1["states_per_stage"])
    for part in (m1, m2):
        assert 0.0 <= part["success_rate"] <= 1.0 and part["eval"]["trials"] == 50
    for fig in res["figures"]:
        assert (out / fig).stat().st_size > 1000


class _Recomputed(Exception):
    pass


def test_a_rerun_reuses_both_parts_and_a_new_seed_does_not(smoke_run, monkeypatch):
    out, _ = smoke_run
    before = {p.name: p.read_text() for p in (out / "parts").iterdir()}

    def recompute(*args, **kwargs):
        raise _Recomputed

    monkeypatch.setattr(rrs, "run_method2", recompute)  # any part computed again raises
    monkeypatch.setattr(rrs, "run_method1", recompute)
    rrs.main(["--smoke", "--scene", "mujoco_c", "--out", str(out), "--seed", "2"])
    assert before == {p.name: p.read_text() for p in (out / "parts").iterdir()}
    with pytest.raises(_Recomputed):
        rrs.main(["--smoke", "--scene", "mujoco_c", "--out", str(out), "--seed", "3"])
    assert before == {p.name: p.read_text() for p in (out / "parts").iterdir()}


def test_only_the_engines_with_a_standin_are_accepted():
    with pytest.raises(SystemExit):
        rrs.parse(["--scene", "paper"])


@pytest.mark.slow
def test_the_default_mjx_engine_runs_end_to_end(tmp_path):
    payload = rrs.main(["--smoke", "--out", str(tmp_path)])
    assert payload["scene"] == "mjx" and payload["method1"]["log"]["sampled_vectors"] >= 2000
    assert payload["method2"]["trials"] == 4 and (tmp_path / "fig8.png").exists()
