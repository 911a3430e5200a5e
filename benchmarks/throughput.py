"""Env-ticks per second of the paper scene with the camera model: jitted JAX vs vectorised NumPy and plain C.

    python -m benchmarks.throughput [--out results/throughput] [--smoke]

JAX: one jitted `lax.scan` of `ticks` batched steps over B envs from random observed
starts, a random primitive per env and tick (drawn before the timed call, the same
for both engines). Compile time is measured apart (ahead-of-time `lower().compile()`)
and excluded; the best of `repeats` timed calls is reported next to the median.
NumPy: `benchmarks.numpy_step` on the same starts and primitives, in the same run.
C: `benchmarks/c_step` (a plain C loop of the same tick, auto-vectorised, one thread),
built with the system C compiler at run time and skipped with a message without one;
`ratio_vs_c` is how many times the C loop's rate the JAX step's is below (1 = as fast).
JAX and C calls alternate, one of each per round, so both see the same drift of a shared
host; `ratio_vs_c_cpu_median_round` is the median over rounds of JAX / C CPU seconds.
Rates are env-ticks per wall second of the best call; `ticks_per_cpu_s` divides by
the CPU time of that call instead (all threads), steadier on a shared machine.
Terminal envs stay in the batch (frozen, still computed, as in every batched rollout);
`running_fraction_end` says how many were still running after the scan.
`world_params` (B = 4096): the step and each memory kind with the params closed over and
passed traced (as every evaluation, build and sweep now passes them), in alternating rounds:
CPU seconds per tick traced against closed over (`traced_vs_closed_cpu`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

if __name__ == "__main__" and "--one-core" in sys.argv:
    # Before anything below starts XLA (its intra-op pool is sized from this process's cores).
    from sensorseg_jax._xla import pin_to_one_core

    pin_to_one_core(0)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from benchmarks import c_step  # noqa: E402
from benchmarks.numpy_step import NumpyPaperStep, from_jax_state
from benchmarks.timing import time_interleaved
from experiments.common import finish
from sensorseg_jax.cli import (
    ArgumentParser,
    add_debug_flag,
    nonneg_int,
    out_dir,
    positive_int,
    run_cli,
)
from sensorseg_jax.scenes import RUNNING, make_scene

BATCHES = (1024, 4096, 16384)
LIMITS = (
    "CPU: XLA compiles the step into ~54 elementwise loop fusions and duplicates a shared producer into "
    "every fusion that consumes it. The world stores its heading's cos / sin so that they are computed "
    "once per tick (1.16x); the lost-side memory is a 0/1 integer blend, not a select on the transposed "
    "bool `visible` (1.13x); the out-of-field tests are per component (1.03x). Left: the camera (about a "
    "third of the step) and the transposes between the [k, B] layout XLA computes in and the [B, k] state "
    "it stores; storing the state batch-minor is 11 % slower now; restacking the camera's features changes "
    "x by FMA rounding. A gather or a loop-carried value is a fusion barrier: the same recomputation made "
    "the Q-learning tick 3x slower until restarts moved to the next tick (sensorseg_jax/learning/qlearning.py). "
    "The C reference is one auto-vectorised loop (one thread): the same arithmetic without the "
    "recomputation. NumPy pays one pass over memory per array op. Terminal envs are computed and "
    "frozen, like in every batched rollout. JAX and C are timed in alternating rounds; wall-clock "
    "ratios still swing with the machine's load, per-CPU-second ones less."
)


def jax_runner(scene, params, starts, prims, traced: bool = False):
    """The timed JAX call (compiled ahead of time, warmed up) and what to record beside its rate.

    traced: the params are an argument of the compiled call (`scene.prepare`d, as every
    evaluation, build and sweep passes them) instead of constants closed over."""

    def run(p, states, prims):
        final, _ = jax.lax.scan(lambda s, a: (scene.step_batch(s, a, p), None), states, prims)
        return final

    args = (scene.prepare(params), starts, prims) if traced else (starts, prims)
    fn = run if traced else (lambda states, prims: run(params, states, prims))
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t0
    final = jax.block_until_ready(compiled(*args))  # warm-up call
    return (
        lambda: jax.block_until_ready(compiled(*args)),
        dict(compile_s=compile_s, running_fraction_end=float(jnp.mean(final.event == RUNNING))),
    )


MEMORY_KINDS = ("last_seen", "efference", "odometry", "dead_reckoned")
WORLD_B = 4096  # the batch the traced-params and memory runs are timed at


def world_runs(scene, params, starts, prims, repeats, seed):
    """At one batch, the paper step and each memory kind, with the params closed over and passed
    traced: CPU-second rates in alternating rounds; `traced_vs_closed_cpu` per kind (the cost of
    tracing the params), `vs_paper_closed_cpu` against the memoryless closed-over step."""
    from sensorseg_jax.scenes.memory import memory_key, with_memory
    from sensorseg_jax.sensing.memory import MemoryConfig

    runners = {}
    for kind in ("lost_side", *MEMORY_KINDS):
        mem = with_memory(scene, MemoryConfig(kind=kind), params, memory_key(seed))
        mem_starts = starts if mem is scene else jax.vmap(mem._wrap)(starts)  # memory fresh
        for traced in (False, True):
            run = jax_runner(mem, params, mem_starts, prims, traced=traced)[0]
            runners[f"{kind}/{'traced' if traced else 'closed'}"] = run
    timed = time_interleaved(runners, repeats)
    per_cpu = {k: prims.size / t[2] for k, t in timed.items()}
    kinds = ("lost_side", *MEMORY_KINDS)
    return dict(
        num_envs=int(prims.shape[1]),
        ticks_per_cpu_s=per_cpu,
        traced_vs_closed_cpu={k: per_cpu[f"{k}/closed"] / per_cpu[f"{k}/traced"] for k in kinds},
        vs_paper_closed_cpu={k: per_cpu["lost_side/closed"] / v for k, v in per_cpu.items()},
    )


def numpy_runner(params, starts, prims):
    stepper = NumpyPaperStep(params, dtype=np.float32)
    state0 = from_jax_state(starts, np.float32)

    def run():
        s = state0
        for a in prims:
            s = stepper.step(s, a)
        return s

    return run, {}


def c_runner(params, starts, prims):
    """The plain C loop (benchmarks/c_step) on the same starts and primitives; None without a compiler."""
    if c_step.load() is None:
        return None
    stepper = c_step.CPaperStep(params)
    state0 = c_step.from_jax_state(starts)
    prims = np.ascontiguousarray(prims, np.int32)

    def run():
        stepper.run({k: v.copy() for k, v in state0.items()}, prims)

    run()  # warm-up
    return run, dict(cflags=c_step.cflags())


def rates(timing, prims_shape, extra):
    best, median, cpu, _ = timing
    ticks, num_envs = prims_shape
    return dict(
        ticks_per_s=ticks * num_envs / best,
        ticks_per_s_median=ticks * num_envs / median,
        ticks_per_cpu_s=ticks * num_envs / cpu,
        seconds_per_call=best,
        ticks_per_call=ticks,
        **extra,
    )


def bench_batch(scene, params, starts, prims, np_ticks, repeats):
    """JAX and C timed in alternation (steadier ratios on a shared host), then NumPy."""
    run_jax, jax_extra = jax_runner(scene, params, starts, prims)
    c = c_runner(params, starts, np.asarray(prims))
    timed = time_interleaved({"jax": run_jax, **({"c": c[0]} if c else {})}, repeats)
    run_np, _ = numpy_runner(params, starts, np.asarray(prims[:np_ticks]))
    np_timing = time_interleaved({"numpy": run_np}, max(1, repeats // 2))["numpy"]
    j, n = (
        rates(timed["jax"], prims.shape, jax_extra),
        rates(np_timing, (np_ticks, prims.shape[1]), {}),
    )
    entry = dict(
        num_envs=int(prims.shape[1]),
        jax=j,
        numpy=n,
        c=None,
        ratio_vs_numpy=j["ticks_per_s"] / n["ticks_per_s"],
        ratio_vs_numpy_cpu=j["ticks_per_cpu_s"] / n["ticks_per_cpu_s"],
    )
    if c is not None:  # ratio_vs_c: how many times slower than the plain C loop (lower is better)
        entry["c"] = rates(timed["c"], prims.shape, c[1])
        per_round = np.array(timed["jax"][3]) / np.array(timed["c"][3])
        entry.update(
            ratio_vs_c=entry["c"]["ticks_per_s"] / j["ticks_per_s"],
            ratio_vs_c_cpu=entry["c"]["ticks_per_cpu_s"] / j["ticks_per_cpu_s"],
            ratio_vs_c_cpu_rounds=per_round.tolist(),
            ratio_vs_c_cpu_median_round=float(np.median(per_round)),
        )
    return entry


def main(argv=None):
    parser = ArgumentParser(
        prog="python -m benchmarks.throughput",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("--out", type=out_dir, default=Path("results") / "throughput")
    parser.add_argument("--seed", type=nonneg_int, default=0)
    parser.add_argument(
        "--smoke", action="store_true", help="tiny batches and few ticks (for tests)"
    )
    parser.add_argument("--ticks", type=positive_int, default=100, help="ticks per timed JAX call")
    parser.add_argument(
        "--numpy-ticks", type=positive_int, default=20, help="ticks per timed NumPy call"
    )
    parser.add_argument("--repeats", type=positive_int, default=5)
    parser.add_argument(
        "--one-core",
        action="store_true",
        help="pin this process to one core first (one XLA thread: the sweep workers' layout)",
    )
    parser.add_argument(
        "--no-world",
        action="store_true",
        help="skip the traced-params and memory-kind runs (the paper step's params passed traced, "
        "and each memory kind, timed against the closed-over step)",
    )
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    core = None
    if (
        args.one_core
    ):  # as `python -m`, pinned above before XLA started; here for main(argv) callers
        from sensorseg_jax._xla import pin_to_one_core

        core = pin_to_one_core(0)
    batches = (128,) if args.smoke else BATCHES
    ticks, np_ticks, repeats = (
        (5, 3, 2) if args.smoke else (args.ticks, args.numpy_ticks, args.repeats)
    )

    started = time.perf_counter()
    scene = make_scene("paper")
    params = scene.default_params().validate()
    key = jax.random.PRNGKey(args.seed)
    per_b = {}
    for num_envs in batches:
        k_reset, k_prim = jax.random.split(jax.random.fold_in(key, num_envs))
        t0 = time.perf_counter()
        starts = jax.block_until_ready(
            jax.jit(lambda k: scene.reset_batch(k, params, num_envs))(k_reset)
        )
        reset_s = time.perf_counter() - t0
        prims = jax.random.randint(k_prim, (ticks, num_envs), 0, scene.num_primitives, jnp.int32)
        entry = dict(
            bench_batch(scene, params, starts, prims, np_ticks, repeats),
            reset_with_compile_s=reset_s,
        )
        j, n, c = entry["jax"], entry["numpy"], entry["c"]
        per_b[str(num_envs)] = entry
        c_text = (
            f"  C {c['ticks_per_s'] / 1e6:6.1f} M ticks/s: JAX {entry['ratio_vs_c']:.1f}x slower "
            f"({entry['ratio_vs_c_cpu']:.1f}x per CPU s)"
            if c
            else f"  C skipped ({c_step.why_not()})"
        )
        print(
            f"B={num_envs:6d}  jax {j['ticks_per_s'] / 1e6:7.2f} M ticks/s (compile {j['compile_s']:.1f} s)"
            f"  numpy {n['ticks_per_s'] / 1e6:6.2f} M ticks/s  ratio {entry['ratio_vs_numpy']:.1f}x"
            f"  (per CPU second: {j['ticks_per_cpu_s'] / 1e6:.2f} vs {n['ticks_per_cpu_s'] / 1e6:.2f} M)"
            + c_text,
            flush=True,
        )
    if c_step.load() is None:
        print(f"C reference skipped: {c_step.why_not()}", flush=True)
    world = None
    if not args.no_world:
        world_b = 128 if args.smoke else WORLD_B
        k_reset, k_prim = jax.random.split(jax.random.fold_in(key, world_b))
        starts = jax.jit(lambda k: scene.reset_batch(k, params, world_b))(k_reset)
        prims = jax.random.randint(k_prim, (ticks, world_b), 0, scene.num_primitives, jnp.int32)
        world = world_runs(scene, params, starts, prims, repeats, args.seed)
        print(
            f"B={world_b}: CPU seconds per tick, params traced against closed over: "
            + ", ".join(f"{k} {v:.2f}x" for k, v in world["traced_vs_closed_cpu"].items()),
            flush=True,
        )

    payload = dict(
        benchmark="throughput",
        scene="paper",
        camera_model=True,
        smoke=args.smoke,
        seed=args.seed,
        batches=list(batches),
        per_B=per_b,
        ratio_vs_numpy={b: e["ratio_vs_numpy"] for b, e in per_b.items()},
        jax_ticks_per_s={b: e["jax"]["ticks_per_s"] for b, e in per_b.items()},
        numpy_ticks_per_s={b: e["numpy"]["ticks_per_s"] for b, e in per_b.items()},
        ratio_vs_c={b: e.get("ratio_vs_c") for b, e in per_b.items()},
        ratio_vs_c_cpu={b: e.get("ratio_vs_c_cpu") for b, e in per_b.items()},
        ratio_vs_c_cpu_median_round={
            b: e.get("ratio_vs_c_cpu_median_round") for b, e in per_b.items()
        },
        c_ticks_per_s={b: e["c"]["ticks_per_s"] if e["c"] else None for b, e in per_b.items()},
        world_params=world,
        c_reference=(
            dict(source="benchmarks/c_step/step.c", cflags=c_step.cflags())
            if c_step.load()
            else dict(skipped=c_step.why_not())
        ),
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        one_core=args.one_core,
        pinned_core=core,
        threads=len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else None,
        substeps=params.substeps,
        limits=LIMITS,
        total_wall_seconds=time.perf_counter() - started,
    )
    path = finish(args.out, payload, started)
    print(f"wrote {path}")
    return payload


if __name__ == "__main__":
    run_cli(main)
