"""Where an experiment's wall time goes: JAX compilation vs running, per named phase.

    with PhaseTimer() as timer:            # e.g. one Table 1 row
        with phase("construction"): ...
        with phase("evaluation"): ...
    timer.summary()   # {"wall_s", "cpu_s", "compile_s", "run_s", "trace_s", "lower_s", "backend_compile_s",
                      #  "cache_hits", "compiles", "phases": {name: {"wall_s", "cpu_s", "compile_s", "run_s"}, ...}}

Compile seconds come from JAX's own monitoring events (tracing to a jaxpr, lowering to
MLIR, XLA compilation or the persistent cache's retrieval), recorded by listeners
registered on first use: nothing in the timed code changes. `compile_s` is the union of
those events' time spans (a jit traced inside another's trace counts once); the
per-event sums may overlap. `run_s` is wall minus compile; `cpu_s` is this process's CPU
time (all threads), steadier than wall on a shared machine. `phase` outside an active timer does nothing. Timers nest (an inner phase
counts in every enclosing timer's phase of that name).
"""

from __future__ import annotations

import contextlib
import threading
import time

_EVENTS = {
    "/jax/core/compile/jaxpr_trace_duration": "trace_s",
    "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
    "/jax/core/compile/backend_compile_duration": "backend_compile_s",
}
_CACHE_HIT = "/jax/compilation_cache/cache_retrieval_time_sec"
_BACKEND_COMPILE = "/jax/core/compile/backend_compile_duration"
# compiles: XLA compilations run (a persistent-cache hit loads instead, counted in cache_hits)
_totals = {"trace_s": 0.0, "lower_s": 0.0, "backend_compile_s": 0.0, "cache_hits": 0, "compiles": 0}
_lock = threading.Lock()
_installed = False
_active: list["PhaseTimer"] = []
_spans: list[tuple[float, float]] = []  # (start, end) in time.time() of every compile event


def _listener(event, duration, **_):
    key = _EVENTS.get(event)
    with _lock:
        if key is not None:
            _totals[key] += float(duration)
            _totals["compiles"] += event == _BACKEND_COMPILE
        elif event == _CACHE_HIT:
            _totals["cache_hits"] += 1


def _span_listener(event, start, end, **_):
    if event in _EVENTS:
        with _lock:
            _spans.append((float(start), float(end)))


def _install():
    global _installed
    if not _installed:
        import jax.monitoring

        jax.monitoring.register_event_duration_secs_listener(_listener)
        jax.monitoring.register_event_time_span_listener(_span_listener)
        _installed = True


def compile_seconds_between(t0: float, t1: float) -> float:
    """Seconds of [t0, t1] (time.time()) during which JAX was tracing, lowering or compiling."""
    _install()
    with _lock:
        spans = sorted((max(a, t0), min(b, t1)) for a, b in _spans if b > t0 and a < t1)
    total, end = 0.0, t0
    for a, b in spans:
        if b > end:
            total += b - max(a, end)
            end = b
    return total


def compile_totals() -> dict:
    """Process-wide seconds spent tracing, lowering and compiling so far (and cache hits)."""
    _install()
    with _lock:
        return dict(_totals)


class PhaseTimer:
    def __init__(self):
        self.phases: dict[str, dict] = {}

    def __enter__(self):
        self._t0, self._c0, self._e0 = time.perf_counter(), compile_totals(), time.time()
        self._p0 = time.process_time()
        _active.append(self)
        return self

    def __exit__(self, *exc):
        self._wall = time.perf_counter() - self._t0
        self._cpu = time.process_time() - self._p0
        self._c1, self._e1 = compile_totals(), time.time()
        _active.remove(self)
        return False

    def _add(self, name, wall, cpu, compile_s):
        p = self.phases.setdefault(name, {"wall_s": 0.0, "cpu_s": 0.0, "compile_s": 0.0})
        p["wall_s"] += wall
        p["cpu_s"] += cpu
        p["compile_s"] += compile_s

    def summary(self) -> dict:
        c1 = getattr(self, "_c1", None) or compile_totals()
        wall = getattr(self, "_wall", None) or time.perf_counter() - self._t0
        comp = compile_seconds_between(self._e0, getattr(self, "_e1", None) or time.time())
        d = {k: c1[k] - self._c0[k] for k in _totals}
        phases = {
            name: {**p, "run_s": p["wall_s"] - p["compile_s"]} for name, p in self.phases.items()
        }
        cpu = getattr(self, "_cpu", None) or time.process_time() - self._p0
        return {
            "wall_s": wall,
            "cpu_s": cpu,
            "compile_s": comp,
            "run_s": wall - comp,
            **d,
            "phases": phases,
        }


@contextlib.contextmanager
def phase(name: str):
    """Attribute the enclosed wall and compile seconds to `name` in every active PhaseTimer."""
    if not _active:
        yield
        return
    _install()
    t0, e0, p0 = time.perf_counter(), time.time(), time.process_time()
    try:
        yield
    finally:
        wall, cpu = time.perf_counter() - t0, time.process_time() - p0
        comp = compile_seconds_between(e0, time.time())
        for timer in list(_active):
            timer._add(name, wall, cpu, comp)


__all__ = ["PhaseTimer", "phase", "compile_totals", "compile_seconds_between"]
