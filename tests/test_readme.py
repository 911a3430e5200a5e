"""The README's ```python blocks run as written, so they cannot rot.

The blocks are taken from README.md verbatim, joined in order (the second uses the first's
names) and run as one script in a fresh interpreter, in a temporary folder, with
SENSORSEG_SMOKE=1 in its environment. The blocks read that variable themselves (their
`SMOKE = ...` line): nothing in them is substituted, so the code a reader sees is the code
that runs, on a tiny budget instead of Table 1's. Much of the time is XLA compiling
method 1; the script uses the experiments' persistent compilation cache
(`sensorseg_jax._xla.cache_dir()`, ~/.cache/sensorseg_jax/jax), so a second run loads what the
first compiled. Cold, that is about three minutes of CPU, so the run is marked slow
(`python -m pytest -q -m slow`, which CI runs); the default suite checks the blocks' shape.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from sensorseg_jax._xla import cache_dir

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_readme_is_short_and_has_its_python_blocks():
    text = README.read_text()
    assert len(text.splitlines()) <= 210, "the README is meant to be read in five minutes"
    blocks = python_blocks(text)
    assert len(blocks) >= 2
    assert "SENSORSEG_SMOKE" in blocks[0], "the first block must read the smoke switch itself"
    assert "vmap" in blocks[1]


@pytest.mark.slow  # measured: ~190 CPU s with an empty compilation cache, ~70 with a partly warm one
def test_readme_python_blocks_run(tmp_path):
    script = tmp_path / "readme_blocks.py"
    script.write_text("\n\n".join(python_blocks(README.read_text())))
    env = {
        **os.environ,
        "SENSORSEG_SMOKE": "1",
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    cache = cache_dir()
    if cache is not None and "JAX_COMPILATION_CACHE_DIR" not in env:
        env.update(
            JAX_COMPILATION_CACHE_DIR=str(cache), JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS="0.5"
        )
    proc = subprocess.run(
        [sys.executable, str(script)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    lines = proc.stdout.strip().splitlines()
    assert re.fullmatch(r"\d+\.\d% success, \d+ states", lines[0]), proc.stdout
    assert lines[-1].startswith("[") and len(lines[-1].strip("[]").split()) == 3, proc.stdout
    assert (tmp_path / "method1_states.png").stat().st_size > 0
