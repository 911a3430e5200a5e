"""One XLA thread per worker: no import starts JAX, and a pinned process sums as a worker does.

A spawned worker (`sensorseg_jax._xla.one_core_pool`) imports the parent's main module, e.g.
`experiments.table1` under `python -m`, before it pins itself to one core. XLA sizes its
thread pool when its backend starts, so a module that made an array at import gave every
Table 1 worker both cores' threads on one core: 1.5x the CPU seconds per Q-learning chunk,
and, since XLA sums a large axis in per-thread parts, other low bits than one thread gives.
"""

from __future__ import annotations

import os
import pkgutil
import sys

import numpy as np
import pytest

import sensorseg_jax
from sensorseg_jax import _xla
from tests.fresh_python import ROOT, last_json_line


def _all_modules() -> list[str]:
    names = [
        m.name
        for m in pkgutil.walk_packages(sensorseg_jax.__path__, "sensorseg_jax.")
        if m.name != "sensorseg_jax._gl_env"
    ]
    for folder in ("experiments", "benchmarks"):
        names += [f"{folder}.{p.stem}" for p in sorted((ROOT / folder).glob("*.py"))]
    return names


def test_no_module_starts_jax_at_import():
    """Mutation caught: `gridworld.MOVES = jnp.array(...)` (an array made at import, as before)."""
    code = (
        "import importlib, json, sys\n"
        "from sensorseg_jax._xla import jax_started\n"
        "started = []\n"
        "for name in sys.argv[1:]:\n"
        "    importlib.import_module(name)\n"
        "    if jax_started():\n"
        "        started.append(name)\n"
        "        break\n"
        "print(json.dumps(started))\n"
    )
    started = last_json_line(code, *_all_modules())
    assert started == [], f"importing {started} started JAX's backend (an array made at import?)"


def _column_sums(_=None):
    """The sums of a covariance fit to 65536 points (a stage of method 1's): XLA splits them by
    thread, so their bits show the thread count (they differ between 1 and 2 threads)."""
    import jax
    import jax.numpy as jnp

    x = np.random.default_rng(0).normal(size=(65536, 5)).astype(np.float32) * 50 + 10
    sums = jax.jit(lambda a: jnp.concatenate([jnp.sum(a, axis=0), (a.T @ a).ravel()]))(x)
    return np.asarray(sums)


# A process pinned to one core throughout (no compile hook): one XLA thread's sums.
_PINNED_SUMS = (
    "from sensorseg_jax._xla import pin_to_one_core\n"
    "assert pin_to_one_core() is not None\n"
    "from tests.test_xla_threads import _column_sums\n"
    "print(_column_sums().view('uint32').tolist())\n"
)


def test_worker_and_pinned_process_sum_alike():
    """A `one_core_pool` worker and a process pinned before JAX starts give the same bits
    (`one_xla_thread_here`'s process against the same: the compile test below). Mutation
    caught: the pinning dropped from `_init_one_core_worker` (the worker then runs every core's
    threads) on a machine of two or more cores."""
    pinned = np.array(last_json_line(_PINNED_SUMS), np.uint32)
    with _xla.one_core_pool(1) as pool:
        in_worker = pool.submit(_column_sums).result()
    np.testing.assert_array_equal(in_worker.view(np.uint32), pinned)


def test_one_xla_thread_here_does_nothing_once_jax_started():
    _column_sums()  # JAX runs in this process now
    assert _xla.jax_started()
    assert _xla.one_xla_thread_here() is False


@pytest.mark.skipif(sys.platform != "linux", reason="the pool forks on Linux only")
def test_forked_worker_sums_as_a_pinned_process():
    """From a process whose JAX has not started, the pool forks (no re-import: Table 1's rows
    start 1.7 s sooner) and its worker still runs one XLA thread. Mutation caught: the pinning
    dropped from `_init_one_core_worker` (the forked worker then sums with every core's
    threads) on a machine of two or more cores."""
    code = (
        "from sensorseg_jax import _xla\n"
        "assert _xla._start_method() == 'fork', _xla._start_method()\n"
        "from tests.test_xla_threads import _column_sums\n"
        "with _xla.one_core_pool(1) as pool:\n"
        "    print(pool.submit(_column_sums).result().view('uint32').tolist())\n"
    )
    np.testing.assert_array_equal(last_json_line(code), last_json_line(_PINNED_SUMS))


@pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs two cores",
)
def test_compiles_use_every_core_and_computations_one(tmp_path):
    """A pinned process's threads may use every core while XLA compiles, are back on one core
    after, and its sums stay those of a process pinned throughout (one compute thread).
    Mutations caught: `compile_on_every_core` not called by `_pin_for_one_xla_thread` (one core
    during the compile), and its re-pin dropped (every core after)."""
    code = (
        "import json, os\n"
        "import jax.monitoring\n"
        "from sensorseg_jax import _xla\n"
        "assert _xla.one_xla_thread_here()\n"
        "during = []\n"
        "jax.monitoring.register_event_listener(lambda e, **_: during.append(\n"
        "    len(os.sched_getaffinity(0))) if e == _xla._COMPILE_STARTS else None)\n"
        "from tests.test_xla_threads import _column_sums\n"
        "sums = _column_sums().view('uint32').tolist()\n"
        "after = sorted({len(os.sched_getaffinity(int(t))) for t in os.listdir('/proc/self/task')})\n"
        "print(json.dumps([max(during), after, sums]))\n"
    )
    cache = {"JAX_COMPILATION_CACHE_DIR": str(tmp_path)}  # the hook rides the cache's events
    during, after, sums = last_json_line(code, env=cache)
    assert during == len(os.sched_getaffinity(0)), "the compile ran on one core"
    assert after == [1], f"threads left on {after} cores after the compile"
    np.testing.assert_array_equal(sums, last_json_line(_PINNED_SUMS))


def test_pool_spawns_once_jax_or_a_thread_runs():
    """A fork would copy a started XLA runtime, or another thread's held locks, half-made.
    Mutation caught: either condition dropped from `_start_method`."""
    _column_sums()  # JAX runs in this process now
    assert _xla._start_method() == "spawn"
    code = (
        "import json, threading, time\n"
        "from sensorseg_jax import _xla\n"
        "threading.Thread(target=time.sleep, args=(2,), daemon=True).start()\n"
        "print(json.dumps(_xla._start_method()))\n"
    )
    assert last_json_line(code) == "spawn"
