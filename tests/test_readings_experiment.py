"""experiments.readings on smoke budgets: every reading's alternatives, with each row's success."""
from __future__ import annotations

import json

import pytest

from experiments import readings as R


@pytest.mark.slow
def test_readings_smoke_writes_every_alternative_and_resumes(tmp_path):
    R.main(["--smoke", "--out", str(tmp_path), "--no-progress"])
    data = json.loads((tmp_path / "results.json").read_text())
    got = {(e["reading"], e["alternative"]) for e in data["readings"]}
    assert ("defaults", "defaults") in got
    assert {r for r, _ in got} >= {"ball friction's unit", "field boundary", "trial time limit",
                                   "method 1's decision rule", "method 1's lost switch",
                                   "what the baseline keeps", "loops"}
    defaults = next(e for e in data["readings"] if e["reading"] == "defaults")["rows"]
    assert set(defaults) == {"previous_work", "proposed", "fixed_length"}
    for row in defaults.values():
        assert 0 <= row["success_rate"] <= 1 and row["num_states"] >= 0 and row["search_ticks"] > 0
        assert sum(row["failures"].values()) <= data["config"]["trials"]
    # the policy readings reuse the default rows: same states and ticks, only success moves
    rule = next(e for e in data["readings"] if e["reading"] == "method 1's decision rule")
    assert rule["rows"]["proposed"]["num_states"] == defaults["proposed"]["num_states"]
    assert "| defaults | defaults |" in (tmp_path / "readings.md").read_text()
    assert (tmp_path / "readings.png").stat().st_size > 0
    before = (tmp_path / "results.json").read_text()
    R.main(["--smoke", "--out", str(tmp_path), "--no-progress"])    # every part reloads
    again = json.loads((tmp_path / "results.json").read_text())
    assert again["readings"] == json.loads(before)["readings"]
