"""Table 1's wall time, cold and warm, in the default process layout and one process alone.

    python -m benchmarks.table1_timing [--out results/throughput] [--smoke]

Runs `python -m experiments.table1 --fresh` three times in subprocesses, one after another:
  cold         the defaults (one row process per core) with an empty compilation cache
  warm         the defaults again, with the cache the cold run filled
  warm_serial  `--workers 1`: the rows one after another in one process (the baseline)
Each run's wall seconds, its CPU seconds (all its processes), compile seconds and the rows'
numbers go to `OUT/table1_timing.json`; `same_numbers` says whether every run gave the same
states, search ticks, successes and failures per row (speed must change none of them), and
`same_as_committed_table1` whether they are those of results/table1/results.json.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sensorseg_jax.cli import ArgumentParser, add_debug_flag, out_dir, run_cli
from sensorseg_jax.results import run_metadata, write_json_atomic

RUNS = (("cold", []), ("warm", []), ("warm_serial", ["--workers", "1"]))
SAME = ("num_states", "search_ticks", "success_rate", "failures")


def _children_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_table1(out: Path, cache: Path, extra: list[str], smoke: bool) -> dict:
    """One `experiments.table1 --fresh` in a subprocess; its timing and rows."""
    env = {**os.environ, "SENSORSEG_JAX_CACHE": str(cache)}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    cmd = [
        sys.executable,
        "-m",
        "experiments.table1",
        "--fresh",
        "--no-progress",
        "--out",
        str(out),
        *extra,
    ]
    cmd += ["--smoke"] if smoke else []
    cpu0, t0 = _children_cpu(), time.perf_counter()
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
    res = json.loads((out / "results.json").read_text())
    return {
        "args": extra,
        "process_wall_seconds": wall,
        "process_cpu_seconds": cpu,
        "total_wall_seconds": res["total_wall_seconds"],
        "compile_seconds": res["compile_seconds"],
        "workers": res.get("workers"),
        "commit": res["commit"],
        "rows": {
            r["method"]: {
                **{k: r[k] for k in SAME},
                "wall_seconds": r["wall_seconds"],
                "timing": r["timing"],
            }
            for r in res["rows"]
        },
    }


def main(argv=None):
    parser = ArgumentParser(
        prog="python -m benchmarks.table1_timing", description=__doc__.splitlines()[0]
    )
    parser.add_argument(
        "--out",
        type=out_dir,
        default=Path("results") / "throughput",
        help="folder for table1_timing.json",
    )
    parser.add_argument("--smoke", action="store_true", help="Table 1's smoke budget (for tests)")
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    runs = {}
    with tempfile.TemporaryDirectory(prefix="table1_timing_") as tmp:
        cache = Path(tmp) / "cache"
        for name, extra in RUNS:
            runs[name] = run_table1(Path(tmp) / name, cache, extra, args.smoke)
            r = runs[name]
            print(
                f"{name:12s} {r['process_wall_seconds']:7.1f} s wall  {r['process_cpu_seconds']:7.1f} CPU s  "
                f"{r['compile_seconds']:6.1f} s compiling  ({r['workers']} row process(es))"
            )
    rows = [{m: {k: row[k] for k in SAME} for m, row in r["rows"].items()} for r in runs.values()]
    committed = Path("results") / "table1" / "results.json"
    same_as_committed = None
    if not args.smoke and committed.exists():
        saved = json.loads(committed.read_text())
        same_as_committed = rows[0] == {r["method"]: {k: r[k] for k in SAME} for r in saved["rows"]}
    payload = {
        "benchmark": "table1_timing",
        "smoke": args.smoke,
        "runs": runs,
        "same_numbers": all(r == rows[0] for r in rows),
        "same_as_committed_table1": same_as_committed,
        "speedup_warm_vs_serial": runs["warm_serial"]["process_wall_seconds"]
        / runs["warm"]["process_wall_seconds"],
        **run_metadata(),
    }
    path = write_json_atomic(args.out / "table1_timing.json", payload)
    print(
        f"same numbers in every run: {payload['same_numbers']}; warm, {runs['warm']['workers']} row processes: "
        f"{payload['speedup_warm_vs_serial']:.2f}x faster than one process alone\nwrote {path}"
    )


if __name__ == "__main__":
    run_cli(main)
