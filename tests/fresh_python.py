"""Run a Python script in a fresh interpreter from the project's root (shared by test files)."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def last_json_line(script: str, *args: str, env: dict | None = None, timeout: int = 300):
    """`python -c script *args` in a fresh process (cwd: the project's root, so `tests` and
    `experiments` import); it must exit 0, and its last stdout line is returned as JSON."""
    res = subprocess.run(
        [sys.executable, "-c", script, *args],
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])
