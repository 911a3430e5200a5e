"""experiments.readings on smoke budgets: every reading's alternatives, with each row's success."""

from __future__ import annotations

import dataclasses
import json

import pytest

from experiments import readings as R
from experiments import table1 as T1
from sensorseg_jax.learning.policy import EpsilonPolicy
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.scenes import make_scene


@dataclasses.dataclass(frozen=True)
class Learned:
    """A stand-in for a learned policy: its name and the run-time readings it carries."""

    name: str
    switch_on: str = "lower_stage"
    lost_switch: bool = True

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)


def test_every_alternative_scores_its_own_policy_and_world(monkeypatch):
    """Each entry of the readings table is scored with its alternative (rule, lost switch, kept
    table, epsilon, time limit), not the default: a stub scorer reports what it was given."""
    scene = make_scene("paper")
    params = scene.default_params()
    rows = {
        "previous_work": {
            "policy": Learned("best table"),
            "last": Learned("last table"),
            "states": 243,
            "ticks": 1,
        },
        "proposed": {"policy": Learned("proposed"), "states": 17, "ticks": 2},
        "fixed_length": {"policy": Learned("fixed"), "states": 56, "ticks": 3},
    }

    def evaluate(scene_, params_, starts, policy):
        eps = float(policy.epsilon) if isinstance(policy, EpsilonPolicy) else 0.0
        base = policy.base if isinstance(policy, EpsilonPolicy) else policy
        return {
            "success_rate": 0.0,
            "failures": {},
            "taxonomy": {
                "policy": base.name,
                "switch_on": base.switch_on,
                "lost_switch": base.lost_switch,
                "epsilon": eps,
                "trial_ticks": int(params_.trial_ticks),
            },
        }

    monkeypatch.setattr(R, "build_rows", lambda cfg, seed, progress: (scene, params, rows))
    monkeypatch.setattr(R.ev, "make_starts", lambda *a: None)
    monkeypatch.setattr(R.ev, "evaluate", evaluate)
    entries = R.evaluate_world(T1.Table1Config.smoke(), 0, False, with_policy_readings=True)
    default = {
        "switch_on": "lower_stage",
        "lost_switch": True,
        "epsilon": 0.0,
        "trial_ticks": int(params.trial_ticks),
    }
    own = {"previous_work": "best table", "proposed": "proposed", "fixed_length": "fixed"}
    got = {
        (e["reading"], e["alternative"]): {m: r["taxonomy"] for m, r in e["rows"].items()}
        for e in entries
    }
    want = {("defaults", "defaults"): {m: {**default, "policy": own[m]} for m in own}}
    for rule in M.SWITCH_RULES[1:]:
        want["method 1's decision rule", rule] = {
            "proposed": {**default, "policy": "proposed", "switch_on": rule}
        }
    want["method 1's lost switch", "off"] = {
        "proposed": {**default, "policy": "proposed", "lost_switch": False}
    }
    want["what the baseline keeps", "last table"] = {
        "previous_work": {**default, "policy": "last table"}
    }
    want["loops", f"epsilon {R.EPSILON}"] = {
        m: {**default, "policy": own[m], "epsilon": R.EPSILON} for m in own
    }
    for limit in R.TRIAL_LIMITS:
        want["trial time limit", f"{limit} ticks (evaluation)"] = {
            m: {**default, "policy": own[m], "trial_ticks": limit} for m in own
        }
    assert M.SWITCH_RULES[0] == "lower_stage" and R.EPSILON == 0.1 and R.TRIAL_LIMITS == (250, 1000)
    assert got == want
    states = {
        (e["reading"], e["alternative"]): {m: r["num_states"] for m, r in e["rows"].items()}
        for e in entries
    }
    assert all(n == rows[m]["states"] for s in states.values() for m, n in s.items())
    # the world readings rebuild every row under their own params
    assert dict(R.WORLDS[0][2]) == {"ball_decay_period": 1.0} and dict(R.WORLDS[1][2]) == {
        "walls": True
    }


@pytest.mark.slow
def test_readings_smoke_writes_every_alternative_and_resumes(tmp_path):
    R.main(["--smoke", "--out", str(tmp_path), "--no-progress"])
    data = json.loads((tmp_path / "results.json").read_text())
    got = {(e["reading"], e["alternative"]) for e in data["readings"]}
    assert ("defaults", "defaults") in got
    assert {r for r, _ in got} >= {
        "ball friction's unit",
        "field boundary",
        "trial time limit",
        "method 1's decision rule",
        "method 1's lost switch",
        "what the baseline keeps",
        "loops",
    }
    defaults = next(e for e in data["readings"] if e["reading"] == "defaults")["rows"]
    assert set(defaults) == {"previous_work", "proposed", "fixed_length"}
    for row in defaults.values():
        assert 0 <= row["success_rate"] <= 1 and row["num_states"] >= 0 and row["search_ticks"] > 0
        trials = data["config"]["trials"]  # every trial ends in a goal or one of the failures
        assert sum(row["failures"].values()) + round(row["success_rate"] * trials) == trials
    # the policy readings reuse the default rows: same states and ticks, only success moves
    rule = next(e for e in data["readings"] if e["reading"] == "method 1's decision rule")
    assert rule["rows"]["proposed"]["num_states"] == defaults["proposed"]["num_states"]
    assert "| defaults | defaults |" in (tmp_path / "readings.md").read_text()
    assert (tmp_path / "readings.png").stat().st_size > 0
    before = (tmp_path / "results.json").read_text()
    R.main(["--smoke", "--out", str(tmp_path), "--no-progress"])  # every part reloads
    again = json.loads((tmp_path / "results.json").read_text())
    assert again["readings"] == json.loads(before)["readings"]


def test_sweep_agreement_matches_each_alternative_to_its_grid_point(tmp_path):
    """`readings --check-sweep`: each alternative is matched with the record of its point in a
    readings.toml sweep (the defaults with the bare record, walls with `world.walls`), a field
    that differs is named, and an evaluation-only trial limit is not compared (the sweep's
    `world.trial_ticks` retrains: another point). Catches a comparison that skips the failures,
    or one that pairs an alternative with the defaults' record."""
    row = {"success_rate": 0.3, "num_states": 17, "search_ticks": 10, "failures": {"timeout": 5}}
    (tmp_path / "records").mkdir()
    records = [
        ({"method": "proposed", "trials": 2000}, row),
        ({"method": "proposed", "trials": 2000, "world.walls": True}, {**row, "failures": {}}),
        ({"method": "proposed", "trials": 2000, "world.trial_ticks": 250}, row),
    ]
    for i, (params, metrics) in enumerate(records):
        rec = {"status": "ok", "params": params, "metrics": metrics}
        (tmp_path / "records" / f"{i}.json").write_text(json.dumps(rec))
    entries = [
        {"reading": "defaults", "alternative": "defaults", "rows": {"proposed": row}},
        {"reading": "field boundary", "alternative": "walls", "rows": {"proposed": row}},
        {
            "reading": "trial time limit",
            "alternative": "250 ticks (evaluation)",
            "rows": {"proposed": row},
        },
    ]
    lines, differ = R.sweep_agreement(entries, tmp_path)
    assert [(x["alternative"], x["differs"]) for x in lines] == [
        ("defaults", []),
        ("walls", ["failures"]),
    ]
    assert differ == 1
    assert "1 differ" in R.agreement_markdown(lines, differ, tmp_path)
