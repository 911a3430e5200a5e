"""Sweep grids: a file of config overrides x seeds -> a list of points.

Format (TOML, read with the standard library's `tomllib`; the same structure in
JSON is accepted too, by file extension):

    name = "sweep_example"        # optional: default output folder results/<name>
    experiment = "table1"         # optional: checked against --experiment
    seeds = [0, 1, 2, 3, 4]       # a list, or an int n meaning 0 .. n-1
    batch_size = 25               # optional: most points per vmapped batch (memory)

    [base]                        # overrides for every point (the real run's budget)
    trials = 1000

    [smoke]                       # with --smoke: used instead of [base], on top of the
    scene = "paper"               # experiment's own smoke config (seeds: the first two)

    [[sweep]]                     # a block: scalars are fixed, lists are axes
    method = "proposed"
    "proposed.coverage_threshold" = [0.8, 0.9, 0.95]

    [[sweep]]                     # blocks are concatenated, axes within a block multiplied
    method = "method2"
    "method2.eps" = [0.1, 0.2, 0.3]

Keys are dotted paths into the experiment's config dataclass (a quoted key keeps
its dots; an unquoted dotted key makes nested tables, which are flattened back to
the same dotted path). A list value is always an axis; to set a list-valued field,
wrap it in another list (one axis value). No [[sweep]] block = one point per seed.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import tomllib
from pathlib import Path
from typing import Any

from sensorseg_jax.params import ParamError


@dataclasses.dataclass(frozen=True)
class Point:
    """One (config, seed) of a sweep: the overrides that make its config."""

    overrides: dict[str, Any]
    seed: int
    block: int = 0  # which [[sweep]] block it came from
    swept: tuple[str, ...] = ()  # that block's axes (the keys that vary)


@dataclasses.dataclass(frozen=True)
class Grid:
    points: list[Point]
    seeds: list[int]
    blocks: list[dict[str, Any]]  # each block's axes (lists) and fixed values, flattened
    base: dict[str, Any]
    name: str | None = None
    experiment: str | None = None
    batch_size: int | None = None


def flatten(tree: dict, prefix: str = "") -> dict[str, Any]:
    """Nested tables -> dotted keys ({"a": {"b": 1}} -> {"a.b": 1})."""
    out = {}
    for k, v in tree.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _seeds(value) -> list[int]:
    if isinstance(value, bool) or not isinstance(value, (int, list)):
        raise ParamError(f"seeds={value!r} must be a list of ints or an int count")
    seeds = list(range(value)) if isinstance(value, int) else list(value)
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in seeds):
        raise ParamError(f"seeds={value!r} must be a non-empty list of ints (or a count >= 1)")
    if len(set(seeds)) != len(seeds):
        raise ParamError(f"seeds={value!r} has duplicates")
    return seeds


KNOWN_KEYS = ("name", "experiment", "seeds", "batch_size", "base", "smoke", "sweep")


def _check_structure(spec) -> None:
    """The shape of a grid: known top-level keys, tables where tables belong (values are checked later)."""
    if not isinstance(spec, dict):
        raise ParamError(
            f"grid: expected a table (a JSON object) at the top, got {type(spec).__name__}"
        )
    unknown = set(spec) - set(KNOWN_KEYS)
    if unknown:
        raise ParamError(
            f"grid: unknown top-level keys {sorted(unknown)}; expected some of {list(KNOWN_KEYS)}"
        )
    for key in ("name", "experiment"):
        if key in spec and not isinstance(spec[key], str):
            raise ParamError(f"grid: {key}={spec[key]!r} must be a string")
    for key in ("base", "smoke"):
        if key in spec and not isinstance(spec[key], dict):
            raise ParamError(f"grid: [{key}] must be a table of overrides, got {spec[key]!r}")
    sweep = spec.get("sweep", [])
    if not isinstance(sweep, list) or not all(isinstance(b, dict) for b in sweep):
        raise ParamError(f"grid: sweep must be a list of tables ([[sweep]] blocks), got {sweep!r}")


def parse_grid(spec: dict, seeds_override: list[int] | None = None, smoke: bool = False) -> Grid:
    _check_structure(spec)
    seeds = _seeds(seeds_override if seeds_override is not None else spec.get("seeds", [0]))
    if smoke and seeds_override is None:
        seeds = seeds[:2]
    base = flatten(spec.get("smoke" if smoke else "base", {}))
    blocks = [flatten(b) for b in spec.get("sweep", [{}])] or [{}]
    batch_size = spec.get("batch_size")
    if batch_size is not None and (not isinstance(batch_size, int) or batch_size < 1):
        raise ParamError(f"grid: batch_size={batch_size!r} must be an int >= 1")
    points = []
    for b, block in enumerate(blocks):
        axes = {k: v for k, v in block.items() if isinstance(v, list)}
        fixed = {k: v for k, v in block.items() if not isinstance(v, list)}
        for name, values in axes.items():
            if not values:
                raise ParamError(f"grid: sweep block {b}: axis {name!r} has no values")
        for combo in itertools.product(*axes.values()):
            overrides = {**base, **fixed, **dict(zip(axes, combo))}
            for seed in seeds:
                points.append(Point(overrides=overrides, seed=seed, block=b, swept=tuple(axes)))
    return Grid(
        points=points,
        seeds=seeds,
        blocks=blocks,
        base=base,
        name=spec.get("name"),
        experiment=spec.get("experiment"),
        batch_size=batch_size,
    )


def read_grid_file(path: str | Path) -> dict:
    """The grid file's contents; a missing, unreadable or malformed file is a ParamError naming it."""
    path = Path(path)
    if path.suffix not in (".toml", ".json"):
        raise ParamError(f"grid file {path}: use .toml or .json")
    try:
        text = path.read_text()
    except OSError as err:
        raise ParamError(f"grid file {path}: cannot be read ({err.strerror or err})") from err
    try:
        return tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
        raise ParamError(f"grid file {path}: malformed {path.suffix[1:].upper()}: {err}") from err


def check_grid(
    spec: dict, resolve, seeds_override: list[int] | None = None, smoke: bool = False
) -> None:
    """Validate a whole grid before anything runs: `[base]`, `[smoke]` and every `[[sweep]]` point.

    `resolve(overrides, smoke)` builds (and validates) the experiment's config from
    overrides, raising ParamError on an unknown key, a wrong type or a value out of
    range. Both budgets are checked whichever one runs (`smoke`: the one that runs, checked
    first): `[base]` and the blocks on the full config, `[smoke]` and the blocks on the
    smoke config. The error names the table.
    """
    _check_structure(spec)
    order = (True, False) if smoke else (False, True)
    for mode in order:
        table = "smoke" if mode else "base"
        try:
            resolve(flatten(spec.get(table, {})), mode)
        except ParamError as err:
            raise ParamError(f"grid [{table}]: {err}") from err
    for smoke in order:
        grid = parse_grid(spec, seeds_override, smoke)
        seen = set()
        for p in grid.points:
            key = (p.block, repr(sorted(p.overrides.items())))
            if key in seen:
                continue
            seen.add(key)
            try:
                resolve(p.overrides, smoke)
            except ParamError as err:
                table = "[smoke]" if smoke else "[base]"
                where = f"[[sweep]] block {p.block} (with {table})" if spec.get("sweep") else table
                raise ParamError(f"grid {where}: {err}") from err


def load_grid(
    path: str | Path, seeds_override: list[int] | None = None, smoke: bool = False, resolve=None
) -> Grid:
    """Read a grid file (.toml or .json) and expand it into points; with `resolve`, `check_grid` it first."""
    spec = read_grid_file(path)
    try:
        if resolve is not None:
            check_grid(spec, resolve, seeds_override, smoke)
        return parse_grid(spec, seeds_override, smoke)
    except ParamError as err:
        raise ParamError(f"{path}: {err}") from err


def _coerce(path: str, old, new):
    """Keep each field's type: an int given for a float field is a float; nothing else is guessed."""
    if old is None:  # an optional override (None: the default applies)
        return new
    if isinstance(old, bool) or isinstance(new, bool):
        if not (isinstance(old, bool) and isinstance(new, bool)):
            raise ParamError(f"{path}={new!r}: expected {type(old).__name__}")
        return new
    if dataclasses.is_dataclass(old) and not dataclasses.is_dataclass(new):
        raise ParamError(
            f"{path}={new!r}: expected a table of {type(old).__name__} fields, "
            f"e.g. {path}.{dataclasses.fields(old)[0].name}"
        )
    if isinstance(old, float) and isinstance(new, int):
        return float(new)
    if isinstance(old, (int, float, str)) and not isinstance(new, type(old)):
        raise ParamError(f"{path}={new!r}: expected {type(old).__name__}, got {type(new).__name__}")
    if isinstance(old, tuple) and isinstance(new, list):
        return tuple(new)
    return new


def apply_overrides(config, overrides: dict[str, Any]):
    """Set dotted-path fields of a (nested, frozen) dataclass; unknown names raise ParamError."""
    for path, value in overrides.items():
        config = _set(config, path.split("."), value, path)
    return config


def _set(obj, parts, value, path):
    if not dataclasses.is_dataclass(obj):
        raise ParamError(f"{path}: {type(obj).__name__} has no fields to set")
    names = [f.name for f in dataclasses.fields(obj)]
    head = parts[0]
    if head not in names:
        raise ParamError(f"{path}: {type(obj).__name__} has no field {head!r}; fields: {names}")
    old = getattr(obj, head)
    new = _set(old, parts[1:], value, path) if len(parts) > 1 else _coerce(path, old, value)
    return dataclasses.replace(obj, **{head: new})
