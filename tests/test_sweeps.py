"""Sweeps: grids, the fault-tolerant store (a real SIGKILL mid-sweep, then a resume),
failed configs, vmapped batches sharded over two host devices, and a real local Ray runtime."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import pytest

from sensorseg_jax.params import ParamError
from sensorseg_jax.pytree import pytree_dataclass, static
from sensorseg_jax.sweeps import (
    FAILED,
    OK,
    Experiment,
    ResultStore,
    apply_overrides,
    load_table,
    parse_grid,
    plan,
    run_sweep,
)
from sensorseg_jax.sweeps.batching import stack, structure
from tests.fresh_python import last_json_line

ROOT = Path(__file__).resolve().parents[1]


# --- a small jittable experiment: configs are pytrees, run_batch is one vmap ---------------


@pytree_dataclass
class ToyConfig:
    scale: float = 1.0
    offset: float = 0.0
    n: int = static(8)

    def validate(self):
        if self.scale == 0:
            raise ParamError(f"scale={self.scale} must be non-zero")
        return self


class Toy(Experiment):
    """metric = offset + scale * mean of n normals drawn from the seed; a negative scale raises
    at run time (inside a batch), a zero scale fails validation (before any batch)."""

    name = "toy"
    summary_metrics = {"value": "value"}

    def __init__(self):
        self.calls = []

    def base_config(self):
        return ToyConfig()

    def batch_key(self, config):
        return structure(config)

    def run_batch(self, configs, seeds):
        self.calls.append(len(configs))
        if any(c.scale < 0 for c in configs):
            raise ValueError("negative scale")
        cfg = stack(configs)
        keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
        n = configs[0].n
        vals = jax.vmap(lambda c, k: c.offset + c.scale * jnp.mean(jax.random.normal(k, (n,))))(
            cfg, keys
        )
        return [{"value": float(v), "n": n} for v in vals]


class PidToy(Toy):
    """Toy whose metrics also name the process that ran the batch (`worker_pid`)."""

    def run_batch(self, configs, seeds):
        return [{**m, "worker_pid": os.getpid()} for m in super().run_batch(configs, seeds)]


def worker_pids(out):
    return {r["metrics"]["worker_pid"] for r in ResultStore(out).records() if r["metrics"]}


def without_pid(out):
    return {
        k: {
            **r,
            "metrics": r["metrics"]
            and {m: v for m, v in r["metrics"].items() if m != "worker_pid"},
        }
        for k, r in by_key(out).items()
    }


def toy_grid(scales, seeds=(0, 1), **extra):
    return parse_grid({"seeds": list(seeds), "sweep": [{"scale": list(scales), **extra}]})


def strip(record):
    return {k: v for k, v in record.items() if k != "meta"}


def by_key(out):
    return {r["key"]: strip(r) for r in ResultStore(out).records()}


# --- grids and overrides ----------------------------------------------------------------------


def test_grid_expands_blocks_axes_and_seeds():
    g = parse_grid(
        {
            "seeds": 3,
            "base": {"trials": 100},
            "sweep": [{"method": "a", "x": [1, 2]}, {"method": "b", "y": {"z": [0.1, 0.2, 0.3]}}],
        }
    )
    assert g.seeds == [0, 1, 2] and len(g.points) == (2 + 3) * 3
    first = g.points[0]
    assert first.overrides == {"trials": 100, "method": "a", "x": 1} and first.swept == ("x",)
    assert {p.overrides["y.z"] for p in g.points if p.block == 1} == {
        0.1,
        0.2,
        0.3,
    }  # nested -> dotted
    assert parse_grid(
        {"seeds": [0, 1, 2, 3], "base": {"a": 1}, "smoke": {"b": 2}}, smoke=True
    ).points[0].overrides == {"b": 2}
    assert len(parse_grid({"seeds": [0, 1, 2, 3]}, smoke=True).points) == 2
    with pytest.raises(ParamError, match="unknown top-level"):
        parse_grid({"seed": [0]})
    with pytest.raises(ParamError, match="duplicates"):
        parse_grid({"seeds": [1, 1]})


def test_example_grid_file_parses_and_resolves():
    from experiments.sweep import Table1Sweep
    from sensorseg_jax.sweeps import load_grid

    grid = load_grid(ROOT / "experiments" / "grids" / "table1_example.toml")
    assert len(grid.seeds) >= 5
    exp = Table1Sweep()
    methods = {exp.resolve(p.overrides).method for p in grid.points}
    assert methods == {"proposed", "method2"}
    swept = {s for p in grid.points for s in p.swept}
    assert swept == {"proposed.coverage_threshold", "method2.eps"}


def test_apply_overrides_checks_names_and_types():
    from sensorseg_jax.methods.method1 import Method1Config

    cfg = apply_overrides(Method1Config(), {"coverage_threshold": 1, "max_stages": 3})
    assert (
        cfg.coverage_threshold == 1.0
        and isinstance(cfg.coverage_threshold, float)
        and cfg.max_stages == 3
    )
    with pytest.raises(ParamError, match="no field 'coverage'"):
        apply_overrides(Method1Config(), {"coverage": 0.5})
    with pytest.raises(ParamError, match="expected int"):
        apply_overrides(Method1Config(), {"max_stages": 2.5})


# --- runner and store ----------------------------------------------------------------------------


def test_failed_configs_are_recorded_and_the_sweep_goes_on(tmp_path):
    exp = Toy()
    grid = toy_grid([1.0, -1.0, 0.0, 2.0])  # -1 raises inside its batch, 0 fails validation
    counts = run_sweep(exp, grid.points, tmp_path, progress=False)
    assert counts["ok"] == 4 and counts["failed"] == 4 and counts["skipped"] == 0
    df = load_table(tmp_path)
    assert len(df) == 8 and df["key"].is_unique
    failed = df[df.status == FAILED]
    assert set(failed.scale) == {-1.0, 0.0}
    assert failed[failed.scale == -1.0].error.str.contains("negative scale").all()
    assert failed[failed.scale == 0.0].error.str.contains("ParamError: scale=0").all()
    ok = df[df.status == OK]
    assert set(ok.scale) == {1.0, 2.0} and ok.value.notna().all()
    # batch-mates of the bad config were rerun one at a time, and still recorded
    recs = [r for r in ResultStore(tmp_path).records() if r["status"] == OK]
    assert all(r["batch"]["isolated"] for r in recs)
    assert exp.calls[0] == 6 and exp.calls[1:] == [1] * 6
    # scale 2 is twice scale 1 for the same seed: the vmapped batch kept members apart
    v = {(r.scale, r.seed): r.value for r in ok.itertuples()}
    assert v[(2.0, 0)] == pytest.approx(2 * v[(1.0, 0)]) and v[(1.0, 0)] != v[(1.0, 1)]


def test_resume_skips_finished_and_retry_failed_reruns(tmp_path):
    grid = toy_grid([1.0, 3.0, -1.0], seeds=(0, 1, 2))
    first = run_sweep(Toy(), grid.points, tmp_path, progress=False, batch_size=2)
    before = by_key(tmp_path)
    exp = Toy()
    again = run_sweep(exp, grid.points, tmp_path, progress=False, batch_size=2)
    assert again["skipped"] == 9 and again["ok"] == again["failed"] == 0 and exp.calls == []
    assert by_key(tmp_path) == before
    retry = run_sweep(Toy(), grid.points, tmp_path, progress=False, batch_size=2, retry_failed=True)
    assert retry["skipped"] == 6 and retry["failed"] == 3 == first["failed"]
    # the batches are the grid's, whatever has finished
    b1, _ = plan(Toy(), grid.points, 2)
    assert [len(b.tasks) for b in b1] == [2, 2, 2, 2, 1]


def test_a_run_batch_may_fail_single_members(tmp_path):
    class PartlyBad(Toy):
        def run_batch(self, configs, seeds):
            out = super().run_batch(configs, seeds)
            return [
                RuntimeError("capacity full") if c.scale > 2 else m for c, m in zip(configs, out)
            ]

    exp = PartlyBad()
    run_sweep(exp, toy_grid([1.0, 3.0]).points, tmp_path, progress=False)
    df = load_table(tmp_path)
    assert exp.calls == [4]  # no rerun: the batch itself did not raise
    assert (
        set(df[df.status == FAILED].scale) == {3.0}
        and df[df.status == FAILED].error.str.contains("capacity").all()
    )


# --- a real SIGKILL in the middle of a real Table 1 sweep, then a resume -------------------------

KILL_GRID = """
name = "kill_test"
experiment = "table1"
seeds = [0, 1]
batch_size = 2
[smoke]
scene = "gridworld"
trials = 64
"proposed.rollouts_per_stage" = 4096
"proposed.coverage_samples" = 512
"proposed.lost_rollouts" = 256
[[sweep]]
method = "proposed"
"proposed.coverage_threshold" = [0.3, 0.6, 0.9]
"""
# (An invalid point, e.g. coverage_threshold = 1.5, is now refused before anything runs:
# tests/test_cli_errors.py.)


def _sweep_cmd(grid, out, cache):
    return [
        sys.executable,
        "-m",
        "experiments.sweep",
        "--grid",
        str(grid),
        "--smoke",
        "--out",
        str(out),
        "--no-progress",
        "--jax-cache",
        str(cache),
    ]


def _ok_records(out):
    return (
        [
            p
            for p in (out / "records").glob("[!.]*.json")
            if json.loads(p.read_text())["status"] == OK
        ]
        if (out / "records").exists()
        else []
    )


def _children(pid: int) -> list[int] | None:
    """The child pids of `pid`, or None where /proc does not list them."""
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else None


def _running(pid: int) -> bool:
    """The process exists and is not a zombie (an orphan's reaper may be slow to reap it)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return False
    state = next(line for line in status.splitlines() if line.startswith("State:"))
    return state.split()[1] not in ("Z", "X")


@pytest.mark.slow
def test_killed_sweep_resumes_to_the_uninterrupted_records(tmp_path):
    """A SIGKILL part-way loses nothing recorded, and the resumed sweep ends with exactly the
    uninterrupted records; the killed sweep's worker processes end with it. Mutation caught by
    the last: the workers without `_xla._exit_with_parent` (they stayed, blocked, for good)."""
    grid = tmp_path / "kill.toml"
    grid.write_text(KILL_GRID)
    cache = tmp_path / "xla_cache"
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    subprocess.run(
        _sweep_cmd(grid, ref, cache),
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        timeout=300,
    )
    expected = by_key(ref)
    assert len(expected) == 6  # 3 thresholds x 2 seeds
    assert all(r["status"] == OK for r in expected.values())

    proc = subprocess.Popen(
        _sweep_cmd(grid, cut, cache),
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 240
    while not _ok_records(cut) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    workers = _children(proc.pid)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    if workers is None:
        workers = []  # no /proc listing here: nothing to check
    elif len(os.sched_getaffinity(0)) > 1:
        assert workers, "a sweep on several cores runs its points in worker processes"
    deadline = time.monotonic() + 20
    while any(map(_running, workers)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(map(_running, workers)), "the killed sweep's workers outlived it"
    done = len(_ok_records(cut))
    assert 0 < done < 6, f"the kill did not land part-way ({done} of 6 records)"
    assert not (cut / "results.json").exists()

    resumed = subprocess.run(
        _sweep_cmd(grid, cut, cache),
        cwd=ROOT,
        env=env,
        check=True,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert f"{6 - done} run, 0 failed, {done} already recorded" in resumed.stdout, resumed.stdout[
        -500:
    ]
    files = sorted(p.name for p in (cut / "records").glob("[!.]*.json"))
    assert len(files) == len(set(files)) == 6
    got = by_key(cut)
    assert set(got) == set(expected)
    for key in expected:
        assert got[key] == expected[key], key
    assert json.loads((cut / "results.json").read_text())["records"] == 6


# --- jax.sharding over two host devices (own process: the device count is fixed at start) --------

SHARD_SCRIPT = textwrap.dedent("""
    import json, jax, jax.numpy as jnp, numpy as np
    from sensorseg_jax.scenes import make_scene
    from sensorseg_jax.rollouts import random_rollouts
    from sensorseg_jax.sweeps.batching import batched, shard_batch, stack

    scene = make_scene("gridworld")
    base = scene.default_params()
    params = stack([base.replace(goal_radius=r) for r in (3.0, 6.0, 12.0)])   # 3 members: padded to 4
    keys = jnp.stack([jax.random.PRNGKey(s) for s in (0, 1, 2)])

    def run(p, k):
        res, _, keep = random_rollouts(scene, p, k, 512, 60)
        return jnp.sum(res.success & keep), jnp.sum(res.ticks)

    both = batched(run)(params, keys)
    one = batched(run, devices=jax.devices()[:1])(params, keys)
    placed = shard_batch((params, keys))
    out = batched(run).jitted(*placed)
    print(json.dumps({"devices": jax.device_count(),
                      "input_devices": len(placed[1].sharding.device_set),
                      "output_devices": len(out[0].sharding.device_set), "padded": int(placed[1].shape[0]),
                      "both": [np.asarray(x).tolist() for x in both], "one": [np.asarray(x).tolist() for x in one]}))
""")


def on_host_devices(script: str, devices: int, timeout: int = 240):
    """Run `script` in a fresh process with `devices` forced host devices; its last line, as JSON."""
    env = {"XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}", "JAX_PLATFORMS": "cpu"}
    return last_json_line(script, env=env, timeout=timeout)


def test_batches_shard_over_two_host_devices():
    out = on_host_devices(SHARD_SCRIPT, 2)
    assert out["devices"] == 2 and out["input_devices"] == 2 and out["output_devices"] == 2
    assert out["padded"] == 4
    assert out["both"] == out["one"]
    goals = out["both"][0]
    assert goals[0] < goals[1] < goals[2]  # a larger goal is reached more often: members differ


# --- a real local Ray runtime -------------------------------------------------------------------


def test_ray_backend_matches_local(tmp_path):
    ray = pytest.importorskip("ray", reason="ray not installed (pip install -e '.[cluster]')")
    grid = toy_grid([1.0, -2.0, 0.5], seeds=(0, 1, 2))
    run_sweep(PidToy(), grid.points, tmp_path / "local", progress=False, batch_size=2)
    # Workers import this module (Toy, ToyConfig) by name, as they would any experiment's.
    ray.init(
        num_cpus=1,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={
            "env_vars": {
                "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
            }
        },
    )
    try:
        counts = run_sweep(
            PidToy(), grid.points, tmp_path / "ray", backend="ray", progress=False, batch_size=2
        )
        pids = {r["meta"]["pid"] for r in ResultStore(tmp_path / "ray").records()}
    finally:
        ray.shutdown()
    assert counts["ok"] == 6 and counts["failed"] == 3 and counts["lost"] == 0
    assert without_pid(tmp_path / "ray") == without_pid(tmp_path / "local")
    assert pids == {os.getpid()}  # records are written by the driver, one per key
    ran = worker_pids(tmp_path / "ray")  # ... and the batches ran in Ray's worker processes
    assert ran and os.getpid() not in ran, ran


# --- local worker processes (one core, one XLA thread each) -------------------------------------


def test_local_workers_match_in_process(tmp_path, monkeypatch):
    from sensorseg_jax._xla import worker_count

    grid = toy_grid([1.0, -2.0, 0.5], seeds=(0, 1, 2))
    run_sweep(PidToy(), grid.points, tmp_path / "one", progress=False, batch_size=2)
    # Spawned workers import this module (Toy, ToyConfig) by name.
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    counts = run_sweep(
        PidToy(), grid.points, tmp_path / "two", progress=False, batch_size=2, workers=2
    )
    assert counts["ok"] == 6 and counts["failed"] == 3 and counts["lost"] == 0
    assert without_pid(tmp_path / "two") == without_pid(tmp_path / "one")
    assert worker_pids(tmp_path / "one") == {os.getpid()}
    assert {r["meta"]["pid"] for r in ResultStore(tmp_path / "two").records()} == {os.getpid()}
    ran = worker_pids(tmp_path / "two")  # the batches ran in the pool's processes, not this one
    assert ran and os.getpid() not in ran, ran
    assert worker_count(1, 5) == 1 and worker_count(4, 2) == 2 and worker_count(0, 100) >= 1


def test_a_world_sweep_compiles_once_per_batch_structure():
    """Method 1 rows over world points (the time limit, a traced leaf of the world's params):
    a second batch with other world values and other seeds runs on the first batch's compiled
    programs, with no compile (the compile counter), and each member is its own point. Catches
    the batch key or the batched build keying on the world's values, the old closure (one
    compile per world point)."""
    from experiments import sweep as S
    from experiments import table1 as T1
    from sensorseg_jax.timing import PhaseTimer

    base = S.Table1SweepConfig.smoke()
    base = dataclasses.replace(
        base,
        scene="gridworld",
        trials=64,
        proposed=base.proposed.replace(
            rollouts_per_stage=4096, coverage_samples=512, lost_rollouts=256
        ),
    )
    point = lambda ticks: dataclasses.replace(base, world=T1.WorldReadings(trial_ticks=ticks))  # noqa: E731
    exp = S.Table1Sweep(smoke=True)
    first = [point(300), point(900)]
    assert exp.batch_key(first[0]) == exp.batch_key(first[1])
    exp.run_batch(first, [0, 1])
    with PhaseTimer() as timer:
        rows = exp.run_batch([point(20), point(600)], [2, 3])
    assert timer.summary()["compiles"] == 0
    # 20 ticks is too short to reach the goal from most starts: the members are their own points.
    assert rows[0]["success_rate"] < rows[1]["success_rate"]


def test_summary_plot_takes_a_categorical_axis(tmp_path):
    """A block swept over names or switches (readings.toml sweeps `method`): the plot places
    them as categories, sorted by name, and numbers stay numbers. Catches the axis cast to
    float (the readings sweep died on 'fixed_length' after all its points had run)."""
    from sensorseg_jax.sweeps.plot import aggregate, summary_plot

    records = [
        {
            "key": f"{m}-{s}",
            "status": OK,
            "block": 0,
            "swept": ["method"],
            "seed": s,
            "params": {"method": m},
            "metrics": {"success_rate": v + s / 10},
        }
        for m, v in (("proposed", 0.3), ("fixed_length", 0.0), ("previous_work", 0.4))
        for s in (0, 1)
    ]
    rows = [{"status": OK, "method": r["params"]["method"], **r["metrics"]} for r in records]
    ((xs, mean, _, n, _),) = aggregate(rows, "method", "success_rate").values()
    assert xs == ["fixed_length", "previous_work", "proposed"]
    assert list(n) == [2, 2, 2] and abs(mean[2] - 0.35) < 1e-9
    numbers = [{"status": OK, "t": t, "m": t / 100} for t in (1000, 250, 500)]
    assert list(aggregate(numbers, "t", "m")[()][0]) == [250, 500, 1000]
    path = summary_plot(records, {"success_rate": "success"}, tmp_path / "summary.png")
    assert path.stat().st_size > 1000


METHOD1_SHARD_SCRIPT = textwrap.dedent(
    """
    import dataclasses, json, jax
    import sensorseg_jax
    from experiments import sweep as S
    from experiments import table1 as T1
    base = S.Table1SweepConfig.smoke()
    small = base.proposed.replace(rollouts_per_stage=4096, coverage_samples=512, lost_rollouts=256)
    point = lambda t: dataclasses.replace(base, scene="gridworld", trials=64, proposed=small,
                                          world=T1.WorldReadings(trial_ticks=t))
    rows = S.Table1Sweep(smoke=True).run_batch([point(20), point(300), point(900)], [0, 1, 2])
    print(json.dumps([len(jax.local_devices())]
                     + [[r["success_rate"], r["num_states"], r["search_ticks"]] for r in rows]))
    """
)


@pytest.mark.slow
def test_method1_batches_split_over_two_host_devices_as_on_one():
    """The sweep's method 1 batch of three world points, padded and split over two host devices,
    gives each point what one device gives. Catches the padding member's row returned as a
    point's, or the batch left unpadded (three members do not split over two devices)."""
    outs = [on_host_devices(METHOD1_SHARD_SCRIPT, devices, timeout=600) for devices in (1, 2)]
    assert outs[0][0] == 1 and outs[1][0] == 2
    assert outs[1][1:] == outs[0][1:] and len(outs[0]) == 4
    assert outs[0][1] != outs[0][2]  # the members are their own points


def test_a_memory_point_is_its_own_record_and_runs_alone():
    """`memory` in a Table 1 sweep: absent from the record key without memory (earlier records
    keep their keys), part of it with memory, never batched (a memory row runs alone, as
    experiments.table1 runs it), and an unknown kind is refused by name. Catches the field
    added to every key (all earlier records recomputed), or a memory point batched with the
    memoryless ones (it would run without its memory)."""
    from experiments import sweep as S

    exp = S.Table1Sweep(smoke=True)
    base = S.Table1SweepConfig.smoke()
    assert "memory" not in exp.identity(base)
    with_memory = dataclasses.replace(base, memory="last_seen")
    assert exp.identity(with_memory)["memory"] == "last_seen"
    assert exp.batch_key(with_memory) is None and exp.batch_key(base) is not None
    with pytest.raises(ParamError, match="memory='nosuch'"):
        dataclasses.replace(base, memory="nosuch").validate()
