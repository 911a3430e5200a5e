"""XLA / JAX defaults for CPU work, in one place; imported first by `sensorseg_jax/__init__.py`.

XLA_FLAGS
    When the user has not set XLA_FLAGS, and only on a CPU with AVX-512, the package sets
    `--xla_cpu_prefer_vector_width=512` (LLVM's default there is 256-bit vectors): the
    jitted paper step runs 1.6-1.7x more env-ticks per CPU second (B = 4096, 2-core AVX-512
    CPU; `python -m benchmarks.xla_flags_ab`, results/throughput/flags_ab.json), bit for bit
    the same results (and the same Table 1). XLA reads the
    variable once, when its CPU backend starts, so this must happen before the first
    computation: importing `sensorseg_jax` before using jax is enough. Any XLA_FLAGS the
    user sets (even empty) are left alone; SENSORSEG_XLA_DEFAULTS=0 turns this off.

Persistent compilation cache
    `enable_compilation_cache()` points JAX's persistent cache at
    $SENSORSEG_JAX_CACHE (default ~/.cache/sensorseg_jax/jax) for every compile that takes
    >= 0.5 s; a rerun of an experiment then loads its executables instead of compiling
    them (Table 1: results.json `timing`). The experiments call it; SENSORSEG_JAX_CACHE=off
    disables it, and a cache dir the user configured for JAX (JAX_COMPILATION_CACHE_DIR or
    jax.config) wins.

One core, one XLA thread
    `pin_to_one_core(core)` restricts this process to one core before JAX starts, so XLA
    sizes its intra-op pool to one thread: on the loaded 2-core machine that ran the step
    1.6-1.75x more env-ticks per CPU second than the default pool (flags_ab.json).
    `one_core_pool(n)` starts n such worker processes, one per core: `experiments.sweep`'s
    local backend runs its batches on them, `experiments.table1` its rows. They are forked
    where that is safe (`_start_method`: Linux, JAX not started, one thread), which spares each
    the 1.7 s of imports; otherwise spawned. A spawned worker imports the parent's main module
    before it is pinned, so no module of the package makes an
    array at import (tests/test_xla_threads.py): one that did started XLA first, with a pool
    of both cores' threads on the one core (1.5x slower). The thread count also sets the bits:
    XLA sums a large axis in per-thread parts (ellipsoid covariances of 65536 points differ in
    their last bits between 1 and 2 threads), so a job's bits are those of a one-thread run
    wherever it runs (`one_xla_thread_here` gives the same in a process of its own). While XLA
    compiles, such a process's threads may use every core (`compile_on_every_core`): its
    computations stay one thread, its compiles use the idle cores.
"""

from __future__ import annotations

import os
from pathlib import Path

CPU_FLAGS = ("--xla_cpu_prefer_vector_width=512",)
_applied: tuple[str, ...] = ()


def _has_avx512() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return "avx512f" in line.split()
    except OSError:
        pass
    return False


def apply_default_flags() -> tuple[str, ...]:
    """Set XLA_FLAGS to CPU_FLAGS when unset (see the module docstring); returns what was set."""
    global _applied
    if (
        "XLA_FLAGS" in os.environ
        or os.environ.get("SENSORSEG_XLA_DEFAULTS", "1") == "0"
        or not _has_avx512()
    ):
        return ()
    os.environ["XLA_FLAGS"] = " ".join(CPU_FLAGS)
    _applied = CPU_FLAGS
    return _applied


def applied_flags() -> tuple[str, ...]:
    """The flags this package set (empty when the user's XLA_FLAGS, or none, are in force)."""
    return _applied


def cache_dir() -> Path | None:
    value = os.environ.get("SENSORSEG_JAX_CACHE", "")
    if value.lower() in ("off", "0", "none", "false"):
        return None
    return Path(value) if value else Path.home() / ".cache" / "sensorseg_jax" / "jax"


def enable_compilation_cache(min_compile_seconds: float = 0.5) -> Path | None:
    """Turn on JAX's persistent compilation cache (see the module docstring); returns its dir."""
    import jax

    if os.environ.get("JAX_COMPILATION_CACHE_DIR") or jax.config.jax_compilation_cache_dir:
        return Path(jax.config.jax_compilation_cache_dir or os.environ["JAX_COMPILATION_CACHE_DIR"])
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_seconds))
    return path


def pin_to_one_core(core: int | None = None) -> int | None:
    """Restrict this process to one core (before JAX starts: XLA then runs one intra-op thread).

    `core` indexes the cores this process may use (wrapping around); None: the first.
    Returns the core's id, or None where affinity cannot be set (not Linux).
    """
    if not hasattr(os, "sched_setaffinity"):
        return None
    cores = sorted(os.sched_getaffinity(0))
    chosen = cores[(core or 0) % len(cores)]
    os.sched_setaffinity(0, {chosen})
    return chosen


def available_cores() -> int:
    return (
        len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    )


def worker_count(workers: int, num_jobs: int) -> int:
    """Processes for `num_jobs` independent jobs: `workers`, or with 0 one per available core;
    never more than the jobs, at least one."""
    if workers < 0:
        raise ValueError(f"workers={workers} must be >= 0")
    return max(1, min(workers or available_cores(), num_jobs))


def _exit_with_parent(parent: int, every: float = 1.0):
    """End this worker once its parent has died (it is then re-parented). A killed sweep or
    Table 1 (SIGKILL, which runs no clean-up) otherwise leaves its spawned workers blocked on a
    queue nobody writes, holding their memory."""
    import threading
    import time

    def watch():
        while os.getppid() == parent:
            time.sleep(every)
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


_COMPILE_STARTS = "/jax/compilation_cache/compile_requests_use_cache"  # before the cache read
_COMPILE_ENDS = "/jax/core/compile/backend_compile_duration"  # after the compile (or the load)


def _set_thread_affinity(cores):
    try:
        threads = os.listdir("/proc/self/task")
    except OSError:  # no /proc: this thread alone
        threads = ["0"]
    for tid in threads:
        try:
            os.sched_setaffinity(int(tid), cores)
        except OSError:  # a thread that ended meanwhile
            pass


def compile_on_every_core(own_core: int, every: set):
    """While XLA compiles, let this pinned process's threads use `every` core; back on
    `own_core` once the compile ends. XLA sized its compute pool when its backend started on the
    one core, so the computations stay one thread (the same bits); its compiler runs codegen on
    a pool of its own, which then uses the idle cores: a cold `--paper-only` took 57.7 / 61.0 s
    against 62.4 / 66.8 s, warm the same (interleaved; docs/results.md). Hooked on JAX's compile
    events, which fire where the persistent cache is on (`enable_compilation_cache`)."""
    import jax.monitoring

    def starts(event, **_):
        if event == _COMPILE_STARTS:
            _set_thread_affinity(every)

    def ends(event, duration, **_):
        if event == _COMPILE_ENDS:
            _set_thread_affinity({own_core})

    jax.monitoring.register_event_listener(starts)
    jax.monitoring.register_event_duration_secs_listener(ends)


def _pin_for_one_xla_thread(core: int | None) -> int | None:
    """`pin_to_one_core`, with the compiles on every core this process had."""
    if not hasattr(os, "sched_getaffinity"):
        return None
    every = os.sched_getaffinity(0)
    chosen = pin_to_one_core(core)
    compile_on_every_core(chosen, every)
    return chosen


def _init_one_core_worker(counter, jax_cache):
    """In a fresh worker process, before JAX starts: its own core (one XLA thread), the parent's
    cache, and an exit when the parent dies."""
    _exit_with_parent(os.getppid())
    with counter.get_lock():
        index = counter.value
        counter.value += 1
    _pin_for_one_xla_thread(index)
    _warn_if_jax_started()
    if jax_cache:
        import jax

        jax.config.update("jax_compilation_cache_dir", jax_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def jax_started() -> bool:
    """Whether JAX's backend has started in this process (its XLA thread pool is then sized)."""
    try:
        from jax._src.xla_bridge import backends_are_initialized
    except ImportError:  # a JAX without it: assume started, so nothing is pinned late
        return True
    return backends_are_initialized()


def one_xla_thread_here() -> bool:
    """Pin this process to one core if JAX has not started yet, so its XLA runs one thread, as
    in a `one_core_pool` worker: XLA's threaded sums split their order by thread count, so a
    job gives the same bits here as in a worker (and compiles on every core, as a worker does).
    Returns whether it pinned."""
    if jax_started():
        return False
    return _pin_for_one_xla_thread(None) is not None


def _warn_if_jax_started():
    """XLA sizes its thread pool to the cores it sees when its backend starts: a backend started
    before the pinning (an array made at import by the main module, which a spawned worker
    imports first) runs its threads on the one core (1.5x the CPU seconds per Q-learning chunk,
    measured) and sums in another order (other low bits than a one-thread run)."""
    if jax_started():
        import warnings

        warnings.warn(
            "JAX's backend started before this worker was pinned to one core (an array made "
            "when a module was imported?): its XLA threads now share that core",
            RuntimeWarning,
            stacklevel=2,
        )


def _start_method() -> str:
    """How `one_core_pool` starts its workers. fork where it is safe: on Linux, in a process
    with one thread whose JAX backend has not started (so no XLA thread pool is copied
    half-made). A forked worker has the parent's imports already: no 1.7 s of importing jax,
    matplotlib and the package again, as a spawned one does. It pins itself before its own XLA
    starts all the same. Elsewhere (macOS, a notebook that ran JAX, a progress bar's monitor
    thread) spawn."""
    import multiprocessing as mp
    import sys
    import threading

    if (
        sys.platform == "linux"
        and "fork" in mp.get_all_start_methods()
        and threading.active_count() == 1
        and not jax_started()
    ):
        return "fork"
    return "spawn"


def one_core_pool(num_workers: int):
    """A process pool of `num_workers` fresh processes, each on its own core with one XLA
    thread and this process's compilation cache: the CPU layout that measured best for
    independent jobs (module docstring). Use as a context manager, like any executor. The
    workers start at the first `submit` (forked where `_start_method` allows: submit before
    starting threads such as a progress bar's)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    import jax

    ctx = mp.get_context(_start_method())
    counter = ctx.Value("i", 0)
    return ProcessPoolExecutor(
        num_workers,
        mp_context=ctx,
        initializer=_init_one_core_worker,
        initargs=(counter, jax.config.jax_compilation_cache_dir),
    )


__all__ = [
    "CPU_FLAGS",
    "apply_default_flags",
    "applied_flags",
    "enable_compilation_cache",
    "jax_started",
    "one_xla_thread_here",
    "cache_dir",
    "pin_to_one_core",
    "compile_on_every_core",
    "available_cores",
    "worker_count",
    "one_core_pool",
]
