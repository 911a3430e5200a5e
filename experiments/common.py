"""What every experiment shares: the CLI contract and writing results."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from sensorseg_jax.cli import (  # noqa: F401  (re-exported)
    ArgumentParser,
    add_debug_flag,
    nonneg_int,
    out_dir,
    positive_float,
    positive_int,
    run_cli,
    seed_list,
    unit_fraction,
)
from sensorseg_jax.results import run_metadata, write_json_atomic


def base_parser(name: str, description: str) -> argparse.ArgumentParser:
    """--out, --seed, --smoke and --debug, the flags every experiment takes (see sensorseg_jax.cli)."""
    parser = ArgumentParser(
        prog=f"python -m experiments.{name}",
        description=description,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--out",
        type=out_dir,
        default=Path("results") / name,
        help="folder for results.json and the figures",
    )
    parser.add_argument(
        "--seed", type=nonneg_int, default=0, help="seed of every random draw in the run"
    )
    parser.add_argument(
        "--smoke",
        action="store_true",
        help="tiny budget that runs end to end in seconds (for tests)",
    )
    return add_debug_flag(parser)


def finish(out: Path, payload: dict, started: float) -> Path:
    """Add wall time and metadata, write results.json atomically, return its path."""
    payload = dict(payload)
    payload.setdefault("total_wall_seconds", time.perf_counter() - started)
    payload.update(run_metadata())
    return write_json_atomic(Path(out) / "results.json", payload)
