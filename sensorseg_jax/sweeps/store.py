"""The results store: one JSON record per (config, seed), written atomically.

Layout: `OUT/records/<key>.json`, `key` = a hash of (experiment, resolved config,
seed). A record is written in one rename (`write_json_atomic`), so a killed sweep
leaves each record whole or absent, and one key is one file: nothing duplicated.
Whatever changes from run to run (wall time, host, commit) lives under the record's
`meta`; the rest of a record is a pure function of its config and seed.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from pathlib import Path
from typing import Any

from sensorseg_jax.results import to_jsonable, write_json_atomic

OK, FAILED = "ok", "failed"


def record_key(experiment: str, config: Any, seed: int) -> str:
    blob = json.dumps(
        to_jsonable({"experiment": experiment, "config": config, "seed": seed}), sort_keys=True
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:20]


class ResultStore:
    def __init__(self, out: str | Path):
        self.out = Path(out)
        self.dir = self.out / "records"

    def path(self, key: str) -> Path:
        return self.dir / f"{key}.json"

    def get(self, key: str) -> dict | None:
        path = self.path(key)
        if not path.exists():
            return None
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:  # not written by us (our writes are atomic): redo it
            warnings.warn(f"unreadable record {path}; it will be recomputed", stacklevel=2)
            return None

    def put(self, record: dict) -> Path:
        return write_json_atomic(self.path(record["key"]), record)

    def records(self) -> list[dict]:
        """Every record, in file-name order (temp files of a killed write start with '.')."""
        if not self.dir.exists():
            return []
        out = []
        for p in sorted(self.dir.glob("[!.]*.json")):
            try:
                out.append(json.loads(p.read_text()))
            except json.JSONDecodeError:
                warnings.warn(f"skipping unreadable record {p}", stacklevel=2)
        return out


def flat_row(record: dict) -> dict:
    """One table row: key, status, seed, the point's overrides, its metrics (nested keys dotted)."""
    row = {
        "key": record["key"],
        "experiment": record.get("experiment"),
        "status": record["status"],
        "seed": record["seed"],
        "block": record.get("block"),
    }
    row.update(record.get("params", {}))

    def put(prefix, value):
        if isinstance(value, dict):
            for k, v in value.items():
                put(f"{prefix}.{k}" if prefix else k, v)
        else:
            name = prefix if prefix not in row else f"metric.{prefix}"
            row[name] = value

    put("", record.get("metrics") or {})
    row["error"] = record.get("error")
    row["wall_seconds"] = (record.get("meta") or {}).get("wall_seconds")
    return row


def load_table(out: str | Path, keys=None):
    """All records under `out` as a pandas DataFrame, one row per (config, seed).

    `keys`: keep only these record keys (e.g. the points of the current grid).
    """
    try:
        import pandas as pd
    except ImportError as e:  # pragma: no cover - pandas is in the [dev] extra
        raise ImportError("load_table needs pandas: pip install pandas (or -e '.[dev]')") from e
    records = ResultStore(out).records()
    if keys is not None:
        keys = set(keys)
        records = [r for r in records if r["key"] in keys]
    return pd.DataFrame([flat_row(r) for r in records])
