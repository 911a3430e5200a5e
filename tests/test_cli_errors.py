"""Bad input to any CLI: exit code 2, one clear line naming the flag or key, no traceback, and
nothing written to --out (tracker issue 16).

The CLIs run in a separate interpreter. Importing a CLI module (jax, mujoco, ...) costs seconds,
so one interpreter imports every CLI once and then runs each CLI's `__main__` (the real
`run_cli(main)` line, via runpy) once per bad argument list, capturing stderr per case. One test
also goes through `python -m` itself, for the real exit code and stderr, and `--debug`.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

DRIVER = r"""
import contextlib, importlib, io, json, runpy, sys, traceback, warnings
cases = json.loads(sys.stdin.read())
warnings.filterwarnings("ignore", "'.*' found in sys.modules", RuntimeWarning)   # runpy, module pre-imported
with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
    for module in sorted({m for m, _ in cases}):
        importlib.import_module(module)   # import-time warnings (jax, absl) stay out of the cases
results = []
for module, argv in cases:
    err = io.StringIO()
    sys.argv = [module] + argv
    code = 0
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            runpy.run_module(module, run_name="__main__", alter_sys=True)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:
            traceback.print_exc()
            code = -1
    results.append({"module": module, "argv": argv, "code": code, "stderr": err.getvalue()})
print("RESULTS " + json.dumps(results))
"""


def _env():
    return {
        **os.environ,
        "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        "JAX_PLATFORMS": "cpu",
        "TF_CPP_MIN_LOG_LEVEL": "3",
    }


def _run_cases(cases: list[tuple[str, list[str]]], cwd: Path) -> list[dict]:
    run = subprocess.run(
        [sys.executable, "-c", DRIVER],
        input=json.dumps(cases),
        cwd=cwd,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=900,
    )
    lines = [line for line in run.stdout.splitlines() if line.startswith("RESULTS ")]
    assert run.returncode == 0 and lines, run.stdout[-2000:] + run.stderr[-4000:]
    return json.loads(lines[-1][len("RESULTS ") :])


def _check(module: str, result: dict, expect: str) -> None:
    err = result["stderr"]
    assert result["code"] == 2, (module, result)
    assert "Traceback" not in err, (module, result)
    last = (err.strip().splitlines() or [""])[-1]
    assert last.startswith(f"python -m {module}: error: "), (module, result)
    assert expect in last, (module, expect, result)


# (module, [(extra argv, expected text of the error line)]): every CLI gets a bad --seed and an
# unwritable --out; then its own count, range and choice flags.
COUNT_CASES = {
    "experiments.ceiling": [
        (["--trials", "0"], "argument --trials: 0 must be an int >= 1"),
        (["--scene", "mjx"], "argument --scene: invalid choice: 'mjx'"),
        (["--levels", "1"], "argument --levels: 1 must be an int >= 2"),
        (["--q-budget", "-3"], "argument --q-budget: -3 must be an int >= 1"),
        (["--rungs", "oracle,nosuch"], "argument --rungs: 'oracle,nosuch': rungs are"),
        (["--param", "no_such=1"], "--param no_such: SoccerParams has no field 'no_such'"),
        (["--param", "ball_decay=2"], "ball_decay=2 must be in [0, 1]"),
    ],
    "experiments.table1": [
        (["--trials", "-5"], "argument --trials: -5 must be an int >= 1"),
        (["--trials", "0"], "argument --trials: 0 must be an int >= 1"),
        (["--scene", "nosuch"], "argument --scene: invalid choice: 'nosuch' (choose from"),
        (["--scene", ""], "argument --scene: invalid choice: ''"),
        (["--trials", "abc"], "argument --trials: invalid int value: 'abc'"),
        (["--memory", "nosuch"], "argument --memory: invalid choice: 'nosuch' (choose from"),
        (["--paper-only", "--memory-only"], "--paper-only and --memory-only exclude each other"),
    ],
    "experiments.fig13_incremental": [
        (["--keep", "nosuch"], "argument --keep: invalid choice: 'nosuch'"),
        (["--scene", "nosuch"], "invalid choice: 'nosuch'"),
        (["--eval-trials", "0"], "argument --eval-trials: 0 must be an int >= 1"),
        # a ParamError from the config, after parsing: run_cli's one line
        (["--gamma", "2", "--smoke"], "gamma=2.0 must be in [0.0, 1.0]"),
    ],
    "experiments.fig15_env_change": [
        (["--window", "0"], "argument --window: 0 must be an int >= 1"),
        (["--scene", "nosuch"], "invalid choice: 'nosuch'"),
    ],
    "experiments.fig3_gridworld": [
        (["--coverage", "1.5"], "argument --coverage: 1.5 must be in (0, 1]"),
        (["--size", "-1"], "argument --size: -1.0 must be > 0"),
    ],
    "experiments.method1_soccer": [
        (["--scene", "nosuch"], "invalid choice: 'nosuch'"),
        (["--trials", "0"], "argument --trials: 0 must be an int >= 1"),
    ],
    "experiments.method2_readings": [
        (["--trials", "0"], "argument --trials: 0 must be an int >= 1"),
        (["--only", "nosuch"], "argument --only: invalid choice: 'nosuch'"),
    ],
    "experiments.ppo_anchor": [
        (["--scene", "nosuch"], "invalid choice: 'nosuch'"),
        (["--fov", "0"], "argument --fov: 0.0 must be > 0"),
        (["--timesteps", "0"], "argument --timesteps: 0 must be an int >= 1"),
    ],
    "experiments.real_robot_standin": [
        (["--scene", "paper"], "argument --scene: invalid choice: 'paper'"),
        (["--vectors", "-3"], "argument --vectors: -3 must be an int >= 1"),
    ],
    "experiments.readings": [(["--trials", "0"], "argument --trials: 0 must be an int >= 1")],
    "experiments.wide_view": [
        (["--views", "36,180"], "argument --views: 180 must be a view angle in (0, 180) degrees"),
        (["--views", "abc"], "argument --views: 'abc' is not a number of degrees"),
        (["--rows", "nosuch"], "argument --rows: 'nosuch': rows are previous_work"),
        (["--trials", "0"], "argument --trials: 0 must be an int >= 1"),
    ],
    "experiments.method1_diagnosis": [
        (["--views", "0"], "argument --views: 0 must be a view angle in (0, 180) degrees"),
        (["--trials", "0"], "argument --trials: 0 must be an int >= 1"),
    ],
    "experiments.method2_multiseed": [
        (["--seeds", "0"], "argument --seeds: 0 must be an int >= 1"),
        # a ParamError from the overrides, before any scene is built: run_cli's one line
        (["--set", "nosuch=1"], "--set nosuch: Method2Config has no field 'nosuch'"),
        (
            ["--set", "split.var_threshold=low"],
            "--set split.var_threshold='low': expected a number",
        ),
    ],
    "experiments.method2_reference": [
        (["--long-budget", "0"], "argument --long-budget: 0 must be an int >= 1"),
        (["--seeds", "0,0"], "argument --seeds:"),
    ],
    "benchmarks.throughput": [(["--repeats", "0"], "argument --repeats: 0 must be an int >= 1")],
    "benchmarks.xla_flags_ab": [(["--batch", "0"], "argument --batch: 0 must be an int >= 1")],
    "benchmarks.mjx_throughput": [(["--ticks", "0"], "argument --ticks: 0 must be an int >= 1")],
    "benchmarks.table1_timing": [(["--smoke", "--nosuch"], "unrecognized arguments: --nosuch")],
    "benchmarks.action_search": [(["--states", "0"], "argument --states: 0 must be an int >= 1")],
    "benchmarks.classify": [(["--trials", "0"], "argument --trials: 0 must be an int >= 1")],
}
NO_SEED = {
    "benchmarks.action_search",
    "benchmarks.classify",
    "benchmarks.xla_flags_ab",
    "benchmarks.table1_timing",
}  # no --seed flag: nothing random to seed


def _grid(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


GOOD_BLOCK = '[[sweep]]\nmethod = "proposed"\n"proposed.coverage_threshold" = [0.5, 0.9]\n'


def _grid_cases(d: Path):
    g = lambda name, text: _grid(d, name, text)  # noqa: E731
    return [
        ([str(d / "missing.toml")], "missing.toml: cannot be read (No such file or directory)"),
        ([g("bad.toml", "seeds = [0, 1\n")], "malformed TOML"),
        ([g("bad.json", '{"seeds": [0, 1}')], "malformed JSON"),
        ([g("grid.yaml", "seeds: 1\n")], "use .toml or .json"),
        # [base] is checked under --smoke too (it used to be read only by the full run)
        (
            [g("base_key.toml", "[base]\nno_such_field = 3\n" + GOOD_BLOCK), "--smoke"],
            "grid [base]: no_such_field: Table1SweepConfig has no field 'no_such_field'; fields: [",
        ),
        (
            [g("smoke_key.toml", "[smoke]\nno_such_field = 3\n" + GOOD_BLOCK)],
            "grid [smoke]: no_such_field: Table1SweepConfig has no field",
        ),
        (
            [g("base_type.toml", '[base]\ntrials = "many"\n')],
            "grid [base]: trials='many': expected int, got str",
        ),
        (
            [
                g(
                    "block_key.toml",
                    GOOD_BLOCK + '[[sweep]]\nmethod = "method2"\n"method2.nope" = [1, 2]\n',
                ),
                "--smoke",
            ],
            "grid [[sweep]] block 1 (with [smoke]): method2.nope: Method2Config has no field 'nope'",
        ),
        (
            [g("axis_type.toml", '[[sweep]]\n"proposed.coverage_threshold" = [0.5, "high"]\n')],
            "proposed.coverage_threshold='high': expected float, got str",
        ),
        (
            [g("range.toml", '[[sweep]]\nmethod = ["proposed", "nosuch"]\n')],
            "method='nosuch' must be one of",
        ),
        (
            [g("sub_table.toml", "[base]\nproposed = 3\n")],
            "proposed=3: expected a table of Method1Config fields",
        ),
        ([g("table.toml", "base = 3\n")], "grid: [base] must be a table of overrides"),
        ([g("top.toml", "bogus = 1\n")], "unknown top-level keys ['bogus']"),
        ([g("seeds.json", '{"seeds": [0, 0]}')], "has duplicates"),
        ([g("ok.toml", GOOD_BLOCK), "--seeds", "0,x"], "argument --seeds: invalid int value: 'x'"),
        (
            [g("ok2.toml", GOOD_BLOCK), "--batch-size", "0"],
            "argument --batch-size: 0 must be an int >= 1",
        ),
    ]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Every case of every CLI, run in one interpreter: {module: [(case, expected, result, out)]}."""
    d = tmp_path_factory.mktemp("cli")
    blocker = (
        d / "a_file"
    )  # a regular file: `--out BLOCKER/sub` can never be created (even as root)
    blocker.write_text("not a folder\n")
    plan = []
    for module, specific in COUNT_CASES.items():
        common = (
            [(["--seed", "-1"], "argument --seed: -1 must be an int >= 0")]
            if module not in NO_SEED
            else []
        )
        common += [
            (
                ["--out", str(blocker / "sub")],
                f"argument --out: {blocker / 'sub'} is under {blocker}",
            ),
            (["--out", str(blocker)], "is a file, not a folder"),
        ]
        for argv, expect in common + specific:
            out = d / f"out{len(plan)}"
            plan.append(
                (module, argv if "--out" in argv else argv + ["--out", str(out)], expect, out)
            )
    grids = d / "grids"
    grids.mkdir()
    for argv, expect in _grid_cases(grids):
        out = d / f"out{len(plan)}"
        plan.append(
            (
                "experiments.sweep",
                ["--grid"] + argv + ["--out", str(out), "--no-progress"],
                expect,
                out,
            )
        )
    ok_grid = _grid(grids, "fine.toml", GOOD_BLOCK)
    plan.append(
        (
            "experiments.sweep",
            ["--grid", ok_grid, "--smoke", "--out", str(blocker / "sub")],
            f"argument --out: {blocker / 'sub'} is under {blocker}",
            d / "never",
        )
    )
    results = _run_cases([(m, a) for m, a, _, _ in plan], cwd=d)
    by_module: dict = {}
    for (module, _argv, expect, out), result in zip(plan, results):
        by_module.setdefault(module, []).append((expect, result, out))
    assert blocker.read_text() == "not a folder\n"
    return by_module


@pytest.mark.parametrize("module", sorted(COUNT_CASES) + ["experiments.sweep"])
def test_every_cli_rejects_bad_input_with_one_line_and_exit_2(module, runs):
    assert runs[module]
    for expect, result, out in runs[module]:
        _check(module, result, expect)
        assert len(result["stderr"].strip().splitlines()) == 1, result  # one line, no usage dump
        assert not out.exists(), f"{out} was created by a failing run: {result['argv']}"


def test_python_m_end_to_end_exit_2_and_debug_traceback(tmp_path):
    """Through `python -m` itself: the one line and exit 2; with --debug the full traceback."""
    out = tmp_path / "out"
    grid = _grid(tmp_path, "g.toml", "[base]\nno_such_field = 3\n")
    base = [sys.executable, "-m", "experiments.sweep", "--grid", grid, "--smoke", "--out", str(out)]
    run = subprocess.run(
        base, cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
    assert (
        lines[0].startswith("python -m experiments.sweep: error: ") and "no_such_field" in lines[0]
    ), lines
    assert "--debug shows the traceback" in lines[0]
    run = subprocess.run(
        base + ["--debug"], cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 1 and "Traceback" in run.stderr and "ParamError" in run.stderr, (
        run.stderr
    )
    assert not out.exists()


def test_every_cli_module_goes_through_run_cli_and_is_covered_here():
    """A new `python -m` entry point must use run_cli (and get its bad-input cases above)."""
    clis = {}
    for folder in ("experiments", "benchmarks"):
        for path in sorted((ROOT / folder).glob("*.py")):
            text = path.read_text()
            if 'if __name__ == "__main__":' in text:
                clis[f"{folder}.{path.stem}"] = text.split('if __name__ == "__main__":', 1)[1]
    assert "experiments.table1" in clis and "experiments.sweep" in clis
    missing = [m for m, tail in clis.items() if "run_cli(" not in tail]
    assert not missing, f"these CLIs do not call run_cli in their __main__ block: {missing}"
    uncovered = sorted(set(clis) - set(COUNT_CASES) - {"experiments.sweep"})
    assert not uncovered, f"no bad-input cases in tests/test_cli_errors.py for {uncovered}"
