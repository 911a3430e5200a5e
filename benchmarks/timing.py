"""Timing shared by the benchmarks: wall and CPU seconds of repeated calls."""

from __future__ import annotations

import time

import numpy as np


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - t0, time.process_time() - c0


def _summary(times, cpu):
    best = int(np.argmin(times))
    return times[best], float(np.median(times)), cpu[best]


def time_calls(fn, repeats: int):
    """Best and median wall seconds, and the CPU seconds (all threads) of the best call."""
    wall, cpu = zip(*[_timed(fn) for _ in range(repeats)])
    return _summary(wall, cpu)


def time_interleaved(fns: dict, repeats: int):
    """`time_calls` for several functions called in turn, one call of each per round.

    The machine's speed drifts between seconds on a shared host; calls that alternate see the
    same drift, so ratios between them are steadier than between two separate blocks of calls.
    Returns {name: (best, median, cpu_of_best, cpu_per_round)}.
    """
    rounds = [{name: _timed(fn) for name, fn in fns.items()} for _ in range(repeats)]
    out = {}
    for name in fns:
        wall, cpu = zip(*[r[name] for r in rounds])
        out[name] = (*_summary(wall, cpu), list(cpu))
    return out
