"""Timing shared by the benchmarks: wall and CPU seconds of repeated calls."""
from __future__ import annotations

import time

import numpy as np


def time_calls(fn, repeats: int):
    """Best and median wall seconds, and the CPU seconds (all threads) of the best call."""
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    best = int(np.argmin(times))
    return times[best], float(np.median(times)), cpu[best]
