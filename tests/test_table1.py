"""Table 1 end to end on a smoke budget: schema, identical starts, resume."""
import json

import pytest

from experiments import table1
from sensorseg_jax._xla import worker_count
from sensorseg_jax.results import fingerprint


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1")
    table1.main(["--smoke", "--out", str(out), "--no-progress", "--seed", "3"])
    return out, json.loads((out / "results.json").read_text())


def test_results_schema(smoke_run):
    out, res = smoke_run
    assert [r["method"] for r in res["rows"]] == ["previous_work", "proposed", "fixed_length"]
    for row in res["rows"]:
        for key in ("num_states", "search_ticks", "success_rate", "success_ci95", "trials", "wall_seconds"):
            assert key in row, (row["method"], key)
        lo, hi = row["success_ci95"]
        assert 0 <= lo <= row["success_rate"] <= hi <= 1
        assert row["search_ticks"] > 0
    assert res["rows"][0]["num_states"] == 243
    assert set(res["paper"]) == {"previous_work", "proposed", "fixed_length"}
    assert res["paper"]["proposed"]["success_rate"] == pytest.approx(0.833)
    for key in ("config", "seed", "total_wall_seconds", "versions", "device"):
        assert key in res
    assert res["seed"] == 3 and {"jax", "mujoco", "brax"} <= set(res["versions"])
    assert (out / "table1.md").exists() and (out / "table1.png").stat().st_size > 1000


def test_every_row_is_evaluated_on_the_same_starts(smoke_run):
    _, res = smoke_run
    trials = {r["trials"] for r in res["rows"]}
    digests = {r["starts_digest"] for r in res["rows"]}
    assert len(trials) == 1 and len(digests) == 1


def test_a_rerun_reuses_finished_rows(smoke_run, tmp_path):
    out, res = smoke_run
    before = {p.name: p.read_text() for p in (out / "rows").iterdir()}
    table1.main(["--smoke", "--out", str(out), "--no-progress", "--seed", "3"])
    after = {p.name: p.read_text() for p in (out / "rows").iterdir()}
    assert before == after
    # another seed is another run: nothing reused
    spec = {"method": "proposed", "cfg": table1.Table1Config.smoke(), "seed": 3}
    assert fingerprint(spec) != fingerprint({**spec, "seed": 4})
    saved = json.loads((out / "rows" / "proposed.json").read_text())
    assert saved["fingerprint"] == fingerprint(spec)


@pytest.mark.slow
def test_rows_in_worker_processes_match_rows_in_this_process(smoke_run, tmp_path):
    """--workers only moves rows between processes (one XLA thread each): same numbers."""
    _, res = smoke_run
    table1.main(["--smoke", "--out", str(tmp_path), "--no-progress", "--seed", "3", "--workers", "1"])
    alone = json.loads((tmp_path / "results.json").read_text())
    assert res["workers"] > 1 or worker_count(0, 3) == 1
    for a, b in zip(res["rows"], alone["rows"]):
        for key in ("num_states", "search_ticks", "success_rate", "failures"):
            assert a[key] == b[key], (a["method"], key)
