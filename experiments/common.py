"""What every experiment shares: the CLI contract and writing results."""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from sensorseg_jax.results import run_metadata, write_json_atomic


def base_parser(name: str, description: str) -> argparse.ArgumentParser:
    """--out, --seed and --smoke, the flags every experiment takes."""
    parser = argparse.ArgumentParser(prog=f"python -m experiments.{name}", description=description,
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--out", type=Path, default=Path("results") / name,
                        help="folder for results.json and the figures")
    parser.add_argument("--seed", type=int, default=0, help="seed of every random draw in the run")
    parser.add_argument("--smoke", action="store_true",
                        help="tiny budget that runs end to end in seconds (for tests)")
    return parser


def finish(out: Path, payload: dict, started: float) -> Path:
    """Add wall time and metadata, write results.json atomically, return its path."""
    payload = dict(payload)
    payload.setdefault("total_wall_seconds", time.perf_counter() - started)
    payload.update(run_metadata())
    return write_json_atomic(Path(out) / "results.json", payload)
