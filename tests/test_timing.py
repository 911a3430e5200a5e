"""sensorseg_jax.timing (compile vs run seconds per phase) and sensorseg_jax._xla (flag defaults)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

from sensorseg_jax.timing import PhaseTimer, phase

ROOT = Path(__file__).resolve().parents[1]


def test_phase_timer_splits_compile_from_run():
    inner = jax.jit(lambda x: jnp.cos(x) + 1)
    f = jax.jit(lambda x: jnp.sin(inner(x)) * 3)  # a jit traced inside another: counted once
    with PhaseTimer() as timer:
        with phase("first"):
            f(jnp.ones(7)).block_until_ready()
        with phase("again"):
            f(jnp.ones(7)).block_until_ready()  # cached: no compile
    s = timer.summary()
    assert s["compile_s"] > 0 and s["phases"]["first"]["compile_s"] > 0
    assert s["phases"]["again"]["compile_s"] == 0
    assert (
        s["compile_s"] <= s["wall_s"] + 1e-6
        and abs(s["run_s"] + s["compile_s"] - s["wall_s"]) < 1e-6
    )
    assert s["cpu_s"] > 0
    with phase("outside"):  # no active timer: nothing recorded, nothing raised
        pass


def test_compile_counter_counts_each_program_once():
    """`compiles` counts XLA compilations: the same program again is none, a new shape is one
    more (the counter a sweep's one-compile-per-batch claim is checked with). Catches: counting
    every traced-and-lowered event, or counting cached calls."""
    f = jax.jit(lambda x: jnp.tanh(x) * 2 + 1)
    a, b, c = (jax.block_until_ready(jnp.full(n, v)) for n, v in ((5, 1.0), (5, 0.0), (9, 1.0)))
    with PhaseTimer() as timer:  # the inputs are made outside: eager ops compile too
        f(a).block_until_ready()
        f(b).block_until_ready()  # same shape: cached
        f(c).block_until_ready()  # new shape: one more
    assert timer.summary()["compiles"] == 2


def _flags_in_child(env):
    code = "import os, sensorseg_jax; print(repr(os.environ.get('XLA_FLAGS'))); import jax; jax.numpy.ones(2).sum()"
    env = {
        k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "SENSORSEG_XLA_DEFAULTS")
    } | env
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=ROOT, check=True
    )
    return out.stdout.strip().splitlines()[-1]


def test_xla_defaults_only_when_unset():
    from sensorseg_jax import _xla

    got = _flags_in_child({})
    if _xla._has_avx512():
        assert got == repr(
            " ".join(_xla.CPU_FLAGS)
        )  # accepted by this jaxlib (an unknown flag aborts)
    assert _flags_in_child({"XLA_FLAGS": ""}) == "''"
    assert (
        _flags_in_child({"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"})
        == "'--xla_cpu_enable_fast_math=false'"
    )
    assert _flags_in_child({"SENSORSEG_XLA_DEFAULTS": "0"}) == "None"
