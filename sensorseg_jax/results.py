"""Writing results: atomic JSON (nothing half-written survives a kill) and run metadata."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import platform
import subprocess
import tempfile
from pathlib import Path
from typing import Any, Callable

import numpy as np


def to_jsonable(obj: Any) -> Any:
    """Dataclasses, numpy and JAX arrays -> plain JSON types."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            f.name: to_jsonable(getattr(obj, f.name))
            for f in dataclasses.fields(obj)
            if not f.metadata.get("derived", False)
        }
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if hasattr(obj, "__array__") and not isinstance(obj, (str, bytes)):
        arr = np.asarray(obj)
        return arr.item() if arr.ndim == 0 else arr.tolist()
    if isinstance(obj, (np.generic,)):
        return obj.item()
    return obj


def write_json_atomic(path: str | os.PathLike, payload: Any) -> Path:
    """Write JSON to a temp file in the same folder, fsync, then rename over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(to_jsonable(payload), f, indent=2, sort_keys=False)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def run_metadata() -> dict:
    """Library versions, device and commit, for every results.json."""
    # versions from the installed metadata: importing brax takes 0.7 s (and warns about warp)
    from importlib.metadata import PackageNotFoundError, version

    import jax

    def installed(dist: str) -> str | None:
        try:
            return version(dist)
        except PackageNotFoundError:  # pragma: no cover - both are dependencies
            return None

    try:
        commit = (
            subprocess.run(
                ["git", "rev-parse", "--short", "HEAD"],
                capture_output=True,
                text=True,
                cwd=Path(__file__).parent,
                timeout=5,
            ).stdout.strip()
            or None
        )
    except Exception:
        commit = None
    dev = jax.devices()[0]
    return {
        "versions": {
            "jax": jax.__version__,
            "mujoco": installed("mujoco"),
            "brax": installed("brax"),
            "numpy": np.__version__,
            "python": platform.python_version(),
        },
        "device": {
            "platform": dev.platform,
            "kind": getattr(dev, "device_kind", str(dev)),
            "count": jax.device_count(),
            "cpu_count": os.cpu_count(),
            "machine": platform.machine(),
            "processor": platform.processor() or None,
        },
        "commit": commit,
    }


def fingerprint(spec: Any) -> str:
    """A short digest of everything that determines a result (configs, seeds, names)."""
    blob = json.dumps(to_jsonable(spec), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_or_run(
    path: str | os.PathLike, spec: Any, compute: Callable[[], dict], fresh: bool = False
) -> dict:
    """Resume: the result saved at `path` if it was made from the same `spec`, else
    `compute()`, saved at once (atomically) with the spec's fingerprint."""
    path, fp = Path(path), fingerprint(spec)
    if not fresh and path.exists():
        saved = json.loads(path.read_text())
        if saved.get("fingerprint") == fp:
            return saved
    result = {**compute(), "fingerprint": fp}
    write_json_atomic(path, result)
    return json.loads(json.dumps(to_jsonable(result)))
