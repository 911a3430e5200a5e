"""The command-line contract shared by every `experiments.*` and `benchmarks.*` module.

Bad input gives one line on stderr that names the flag or key and what is allowed, and
exit code 2 (argparse's own convention); a traceback only with `--debug`:

- argparse (`ArgumentParser`: its error is one line, not the usage) checks what it can
  while parsing: the argument types below (counts >= 1,
  seeds >= 0, an `--out` folder that can be written) and `choices` (e.g. `--scene`
  from the scene registry), so a bad flag stops before any computation starts;
- `run_cli(main)` turns a `ParamError` raised later (a config value out of range, a bad
  grid file) into that one line.

Used as `if __name__ == "__main__": run_cli(main)`; `main(argv)` itself still raises,
so tests and notebooks calling `main([...])` see the exception.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from sensorseg_jax.params import ParamError

EXIT_USAGE = 2  # what argparse exits with on a bad flag
DEBUG_HELP = "show the full traceback of an error instead of one line"


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser, but a bad flag prints one line (not the whole usage) and exits 2."""

    def error(self, message):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {one_line(message)} (--help lists the flags)\n")


def add_debug_flag(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--debug", action="store_true", help=DEBUG_HELP)
    return parser


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None


def positive_int(text: str) -> int:
    """argparse type: an int >= 1 (counts: trials, ticks, capacities, repeats)."""
    value = _int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be an int >= 1")
    return value


def nonneg_int(text: str) -> int:
    """argparse type: an int >= 0 (seeds, optional tick counts where 0 means off)."""
    value = _int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be an int >= 0")
    return value


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid float value: {text!r}") from None
    if value != value or value in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite float > 0."""
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be > 0")
    return value


def unit_fraction(text: str) -> float:
    """argparse type: a float in (0, 1] (coverage thresholds)."""
    value = _float(text)
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"{value} must be in (0, 1]")
    return value


def seed_list(text: str) -> list[int]:
    """argparse type: comma-separated distinct ints >= 0, e.g. "0,1,2"."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"{text!r}: give comma-separated seeds, e.g. 0,1,2")
    seeds = [nonneg_int(p) for p in parts]
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r} has duplicate seeds")
    return seeds


def out_dir(text: str) -> Path:
    """argparse type: a folder that exists and can be written, or can be created.

    Checked before anything is computed, so an unwritable --out fails at once and
    leaves nothing half-written. Nothing is created here.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path is not a folder")
    path = Path(text)
    probe = path
    while not probe.exists():  # nearest existing ancestor (a path that does not exist yet)
        if probe.parent == probe:
            break
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        what = "is" if probe == path else f"is under {probe}, which is"
        raise argparse.ArgumentTypeError(f"{text} {what} a file, not a folder")
    if not os.access(probe, os.W_OK | os.X_OK):
        what = "is not writable" if probe == path else f"cannot be created: {probe} is not writable"
        raise argparse.ArgumentTypeError(f"{text} {what}")
    return path


def _prog(main) -> str:
    module = getattr(main, "__module__", None)
    if module in (None, "__main__"):
        spec = getattr(sys.modules.get("__main__"), "__spec__", None)
        module = getattr(spec, "name", None)
    return f"python -m {module}" if module else Path(sys.argv[0]).name


def one_line(err: BaseException) -> str:
    return " ".join(str(err).split()) or type(err).__name__


def run_cli(main, argv=None) -> None:
    """Call `main(argv)`; a ParamError becomes `PROG: error: MESSAGE` on stderr and exit 2.

    With `--debug` among the arguments the exception propagates (full traceback).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        main(argv)
    except ParamError as err:
        if "--debug" in argv:
            raise
        print(
            f"{_prog(main)}: error: {one_line(err)} (--debug shows the traceback)", file=sys.stderr
        )
        sys.exit(EXIT_USAGE)


__all__ = [
    "ArgumentParser",
    "run_cli",
    "add_debug_flag",
    "positive_int",
    "nonneg_int",
    "positive_float",
    "unit_fraction",
    "seed_list",
    "out_dir",
    "one_line",
    "EXIT_USAGE",
    "DEBUG_HELP",
]
