"""The public face (`sensorseg_jax/__init__.py`): documented, light to import, and a thin face.

A thin face: each name is the layer's own object or a call straight into it, `import
sensorseg_jax` loads none of the layers it names, and the layers never import experiments.
"""

import re
import subprocess
import sys
from pathlib import Path

import sensorseg_jax as ssj

ROOT = Path(__file__).resolve().parents[1]


def test_every_face_name_exists_and_is_documented():
    for name in ssj.__all__:
        obj = getattr(ssj, name)
        if callable(obj):
            assert obj.__doc__ and len(obj.__doc__) > 60, (
                f"{name} needs a docstring with shapes and units"
            )
    assert set(ssj.__all__) <= set(dir(ssj))


def test_face_names_are_the_layers_objects():
    from sensorseg_jax.methods import method1
    from sensorseg_jax.scenes import base

    assert ssj.Method1Config is method1.Method1Config
    assert ssj.GOAL == base.GOAL and ssj.EVENT_NAMES == base.EVENT_NAMES
    assert type(ssj.make_scene("paper")).__name__ == "PaperScene"


def test_import_loads_no_layer_it_names():
    code = (
        "import sys, sensorseg_jax; "
        "print(sorted(m for m in sys.modules if m.startswith(('sensorseg_jax.methods', "
        "'sensorseg_jax.learning', 'sensorseg_jax.plotting', 'sensorseg_jax.sweeps', 'experiments'))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_the_package_never_imports_experiments():
    pattern = re.compile(r"^\s*(from|import)\s+(experiments|benchmarks)\b", re.M)
    offenders = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "sensorseg_jax").rglob("*.py")
        if pattern.search(p.read_text())
    ]
    assert not offenders, offenders
