"""Table 1 end to end on a smoke budget: schema, identical starts, resume."""

import dataclasses
import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import table1
from sensorseg_jax._xla import worker_count
from sensorseg_jax.learning.policy import EpsilonPolicy
from sensorseg_jax.methods import grid as G
from sensorseg_jax.results import fingerprint
from sensorseg_jax.sensing.camera import FEATURE_RANGES
from sensorseg_jax.sensing.obs import Obs


def grid_state_counts(memory_bins: bool = False):
    """Distinct hand-designed states over one observation in the middle of every cell of thirds
    (ball and goal seen), and with each object also lost to either side (`memory_bins`: with the
    memory grid's bins of what is remembered of a lost object)."""
    mids = [
        np.array([lo + (k + 0.5) * (hi - lo) / 3 for k in range(3)]) for lo, hi in FEATURE_RANGES
    ]
    x = np.stack(np.meshgrid(*mids, indexing="ij"), -1).reshape(-1, 5).astype(np.float32)
    th = G.GridThresholds.thirds()
    state = jax.vmap(
        lambda x, vis, side: G.grid_state(th, Obs(x=x, visible=vis, side=side), memory_bins)
    )
    seen = np.asarray(
        state(jnp.asarray(x), jnp.ones((len(x), 2), bool), jnp.ones((len(x), 2), jnp.int32))
    )
    every = set(seen.tolist())
    for vis in ([True, False], [False, True], [False, False]):
        for side in ([-1, -1], [-1, 1], [1, -1], [1, 1]):
            n = len(x)
            every |= set(
                np.asarray(
                    state(
                        jnp.asarray(x),
                        jnp.tile(jnp.array(vis), (n, 1)),
                        jnp.tile(jnp.array(side, jnp.int32), (n, 1)),
                    )
                ).tolist()
            )
    return len(set(seen.tolist())), len(every)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("table1")
    table1.main(["--smoke", "--out", str(out), "--no-progress", "--seed", "3"])
    return out, json.loads((out / "results.json").read_text())


def test_results_schema(smoke_run):
    out, res = smoke_run
    assert [r["method"] for r in res["rows"]] == list(table1.METHODS)
    assert list(table1.METHODS[:3]) == ["previous_work", "proposed", "fixed_length"]
    for row in res["rows"]:
        for key in (
            "num_states",
            "search_ticks",
            "success_rate",
            "success_ci95",
            "trials",
            "wall_seconds",
        ):
            assert key in row, (row["method"], key)
        lo, hi = row["success_ci95"]
        assert 0 <= lo <= row["success_rate"] <= hi <= 1
        assert row["search_ticks"] > 0
    # the baseline's states: the grid's own count of distinct states, not a number copied into the row
    observed, with_lost = grid_state_counts()
    assert res["rows"][0]["num_states"] == observed == 243
    assert res["rows"][0]["num_states_with_lost"] == with_lost == G.NUM_STATES
    proposed = res["rows"][1]
    assert proposed["num_states"] == sum(proposed["construction"]["states_per_stage"]) > 0
    # A searched row keeps the states of the row it searches (same construction, same key) and
    # counts the construction and the search (caught: the plus row built with its own key).
    rows = {r["method"]: r for r in res["rows"]}
    for plus, base in table1.SEARCHED.items():
        assert rows[plus]["num_states"] == rows[base]["num_states"]
        assert rows[plus]["construction_ticks"] == rows[base]["search_ticks"]
        assert (
            rows[plus]["search_ticks"]
            == rows[base]["search_ticks"] + rows[plus]["action_search"]["search_ticks"]
        )
        assert rows[plus]["construction"]["states"] == rows[base]["construction"]["states"]
    assert set(res["paper"]) == {"previous_work", "proposed", "fixed_length"}
    assert res["paper"]["proposed"]["success_rate"] == pytest.approx(0.833)
    for key in ("config", "seed", "total_wall_seconds", "versions", "device"):
        assert key in res
    assert res["seed"] == 3 and {"jax", "mujoco", "brax"} <= set(res["versions"])
    assert (out / "table1.md").exists() and (out / "table1.png").stat().st_size > 1000


def test_the_memory_table_beside_the_paper_table(smoke_run):
    """The default run writes the memory table too: the MEMORY_METHODS rows under the default
    memory, the memory's own experience in every row's search ticks, its states counted the
    paper's way with the lost-view states beside them. Catches: the memory rows run without
    memory (lost_side), the fit's ticks left out, the fit's seconds left out of the row's
    timing (its phase), the table missing from table1.md."""
    out, res = smoke_run
    mem = res["memory"]
    assert mem["kind"] == table1.DEFAULT_MEMORY
    assert [r["method"] for r in mem["rows"]] == list(table1.MEMORY_METHODS)
    fits = {r["memory_fit_ticks"] for r in mem["rows"]}
    assert len(fits) == 1 and fits.pop() > 0  # one fit, the same for every row, counted in each
    assert all(r["timing"]["phases"]["memory_fit"]["wall_s"] > 0 for r in mem["rows"])
    assert all("memory_fit" not in r["timing"]["phases"] for r in res["rows"])
    rows = {r["method"]: r for r in mem["rows"]}
    assert all(r["memory"] == table1.DEFAULT_MEMORY for r in mem["rows"])
    assert rows["previous_work"]["num_states_with_lost"] == G.NUM_MEMORY_STATES
    assert rows["proposed"]["construction"]["num_lost_view_states"] >= 0
    assert all(r["construction"]["num_lost_view_states"] == 0 for r in res["rows"][1:])
    assert f"Under memory `{table1.DEFAULT_MEMORY}`" in (out / "table1.md").read_text()
    assert (out / "table1_memory.png").stat().st_size > 1000


def test_the_memory_grid_counts_its_bins():
    """The memory grid: the same 243 in-view states, each lost object's cell split by the third
    of its remembered size (15 ball x 33 goal cells). Catches: bins colliding or left unused."""
    assert grid_state_counts(memory_bins=True) == (243, G.NUM_MEMORY_STATES) == (243, 495)


def test_lost_side_runs_the_paper_table_alone(tmp_path, monkeypatch):
    """--memory lost_side: the paper's rows only (no second table). Catches: the memory rows
    run under lost_side (a second copy of the paper's rows)."""
    calls = []

    def compute(cfg, seed, method, progress=False, memory="lost_side"):
        calls.append((method, memory))
        return {"method": method}

    monkeypatch.setattr(table1, "_row_compute", compute)
    cfg = table1.Table1Config.smoke()
    rows, memory_rows = table1.run_rows(cfg, 0, tmp_path, progress=False, workers=1)
    assert memory_rows == [] and calls == [(m, "lost_side") for m in table1.METHODS]
    calls.clear()
    rows, memory_rows = table1.run_rows(
        cfg, 0, tmp_path, progress=False, workers=1, memory="efference"
    )
    assert calls == [(m, "efference") for m in table1.MEMORY_METHODS]  # paper rows reused
    assert [r["method"] for r in memory_rows] == list(table1.MEMORY_METHODS)


def test_every_row_is_evaluated_on_the_same_starts(smoke_run):
    _, res = smoke_run
    trials = {r["trials"] for r in res["rows"]}
    digests = {r["starts_digest"] for r in res["rows"]}
    assert len(trials) == 1 and len(digests) == 1


def test_a_rerun_reuses_finished_rows(smoke_run, tmp_path):
    out, res = smoke_run
    before = {str(p): p.read_text() for p in (out / "rows").rglob("*.json")}
    assert len(before) == len(table1.METHODS) + len(table1.MEMORY_METHODS)  # both tables' rows
    table1.main(["--smoke", "--out", str(out), "--no-progress", "--seed", "3"])
    after = {str(p): p.read_text() for p in (out / "rows").rglob("*.json")}
    assert before == after
    saved = json.loads((out / "rows" / "proposed.json").read_text())
    spec = {"method": "proposed", "cfg": table1.Table1Config.smoke(), "seed": 3}
    assert saved["fingerprint"] == fingerprint(spec)


def test_another_seed_or_config_is_another_run(tmp_path, monkeypatch):
    """Saved seed-3 rows are reused for seed 3 only: another seed, or another config, recomputes
    every row (a stub stands in for the computation)."""
    calls = []

    def compute(cfg, seed, method, progress=False):
        calls.append((seed, method))
        return {"method": method, "seed_used": seed}

    monkeypatch.setattr(table1, "_row_compute", compute)
    cfg = table1.Table1Config.smoke()
    table1.run_rows(cfg, 3, tmp_path, progress=False, workers=1)
    assert calls == [(3, m) for m in table1.METHODS]
    calls.clear()
    rows, _ = table1.run_rows(cfg, 3, tmp_path, progress=False, workers=1)
    assert calls == [] and [r["seed_used"] for r in rows] == [3] * len(table1.METHODS)
    rows, _ = table1.run_rows(cfg, 4, tmp_path, progress=False, workers=1)
    assert calls == [(4, m) for m in table1.METHODS] and all(r["seed_used"] == 4 for r in rows)
    calls.clear()
    table1.run_rows(
        dataclasses.replace(cfg, eval_epsilon=0.1), 4, tmp_path, progress=False, workers=1
    )
    assert calls == [(4, m) for m in table1.METHODS]


@pytest.fixture
def stubbed_rows(monkeypatch):
    """table1's row code with stubs for learning, building and scoring: the policies scored."""
    seen = []

    def evaluate(scene, params, starts, policy, shrink=False):
        seen.append(policy)
        return {"success_rate": 0.0}

    built = SimpleNamespace(policy=SimpleNamespace(compact=lambda: "method 1 policy"))
    monkeypatch.setattr(table1.ev, "evaluate", evaluate)
    monkeypatch.setattr(table1.ev, "make_starts", lambda scene, params, n, seed: jnp.zeros((n, 1)))
    monkeypatch.setattr(table1.M, "build", lambda *a, **k: built)
    monkeypatch.setattr(table1.M, "summary", lambda *a, **k: {"num_states": 1, "search_ticks": 1})
    monkeypatch.setattr(
        table1.QL,
        "train",
        lambda scene, params, cls, n, policy_of, *a, **k: (jnp.zeros((n, 8)), {"search_ticks": 1}),
    )
    return seen


def test_eval_epsilon_reaches_every_rows_evaluation(stubbed_rows):
    """Table1Config.eval_epsilon is the policy every row is scored with."""
    for eps in (0.0, 0.25):
        cfg = dataclasses.replace(table1.Table1Config.smoke(trials=4), eval_epsilon=eps)
        for method in ("previous_work", "proposed", "fixed_length"):  # the paper's rows
            stubbed_rows.clear()
            table1._row_compute(cfg, 0, method)
            (policy,) = stubbed_rows
            if eps:
                assert isinstance(policy, EpsilonPolicy) and float(policy.epsilon) == eps, method
            else:
                assert not isinstance(policy, EpsilonPolicy), method


def test_the_baseline_row_counts_the_grids_states(stubbed_rows):
    row = table1._row_compute(table1.Table1Config.smoke(trials=4), 0, "previous_work")
    assert (row["num_states"], row["num_states_with_lost"]) == grid_state_counts() == (243, 319)


@pytest.mark.slow
def test_rows_in_worker_processes_match_rows_in_this_process(smoke_run, tmp_path):
    """--workers only moves rows between processes (one XLA thread each): same numbers."""
    _, res = smoke_run
    table1.main(
        ["--smoke", "--out", str(tmp_path), "--no-progress", "--seed", "3", "--workers", "1"]
    )
    alone = json.loads((tmp_path / "results.json").read_text())
    assert res["workers"] > 1 or worker_count(0, 3) == 1
    for a, b in zip(res["rows"], alone["rows"]):
        for key in ("num_states", "search_ticks", "success_rate", "failures"):
            assert a[key] == b[key], (a["method"], key)
