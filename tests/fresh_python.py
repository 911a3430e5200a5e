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


# A script's first lines that count the XLA programs it compiles, by name, in `names`
# (a Counter: clear it before the part to count).
COUNT_COMPILES = """
import collections, json, logging, re, jax
jax.config.update("jax_log_compiles", True)
names = collections.Counter()
class Names(logging.Handler):
    def emit(self, record):
        m = re.search(r"Finished XLA compilation of jit\\((\\S+)\\)", record.getMessage())
        names.update([m.group(1)] if m else [])
logging.getLogger("jax").addHandler(Names())
logging.getLogger("jax").setLevel(logging.DEBUG)
"""
