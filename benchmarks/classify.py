"""Method 1's classify over a batch of trials, with argmin's reduction against two plain ones.

    python -m benchmarks.classify [--trials 2560] [--repeats 20]

`methods.ellipsoids.classify` gives each sensor vector its owning slot in every tick of a
batched method 1 rollout. Two layouts, timed in interleaved rounds on the same vectors
(`benchmarks.timing.time_interleaved`), at 16, 32 and 72 slots (72: the lost-view states under
odometry memory), in one process on one core with one XLA thread (as Table 1's rows):
  argmin        `jnp.argmin` over the slots (the code before a31f720: the baseline)
  first_argmin  `sensorseg_jax.reduce.first_argmin`, a min and a min of indices (the package's)
Both must give the same slots (`same_slots`); the JSON holds CPU seconds per call and the
speedup of each against the baseline. `nearest_datum`: the same two reductions as method 2's
learner meets them, one argmin over its 6144 data slots per tick (unbatched), 100 ticks a call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.timing import time_interleaved
from sensorseg_jax.cli import ArgumentParser, add_debug_flag, out_dir, positive_int, run_cli
from sensorseg_jax.results import run_metadata, write_json_atomic

SLOTS = (16, 32, 72)
DIM = 5  # the paper's sensor vector


def classify_with_argmin(ells, x):
    """The baseline: classify as it was, with argmin's value-and-index reduction."""
    from sensorseg_jax.methods import ellipsoids as E

    delta = E.mahalanobis(ells, x)
    inside = delta <= ells.boundary
    score = jnp.where(inside, ells.rank.astype(delta.dtype) * 1e6 + delta, jnp.inf)
    any_inside = jnp.any(inside)
    slot = jnp.where(any_inside, jnp.argmin(score), jnp.argmin(delta)).astype(jnp.int32)
    return slot, any_inside


def random_ellipsoids(key, slots: int):
    from sensorseg_jax.methods import ellipsoids as E

    k_mean, k_rank = jax.random.split(key)
    mean = jax.random.uniform(k_mean, (slots, DIM))
    cov = jnp.broadcast_to(jnp.eye(DIM) * 0.01, (slots, DIM, DIM))
    return E.Ellipsoids(
        mean=mean,
        cov=cov,
        whiten=jnp.broadcast_to(jnp.eye(DIM) * 10.0, (slots, DIM, DIM)),
        active=jnp.arange(slots) < slots - 2,  # a compact zone has idle slots at its end
        rank=jax.random.randint(k_rank, (slots,), 0, 6),
    )


def nearest_datum(repeats: int, slots: int = 6144, ticks: int = 100) -> dict:
    """argmin against first_argmin over method 2's data slots, one call per tick."""
    from sensorseg_jax.reduce import first_argmin

    d2 = jax.random.uniform(jax.random.PRNGKey(2), (slots,))

    def ticks_of(index):  # each tick's distances depend on the last index: nothing is hoisted
        step = lambda t, i: index(d2 + i.astype(d2.dtype) * 1e-9)  # noqa: E731
        return jax.jit(lambda: jax.lax.fori_loop(0, ticks, step, jnp.int32(0)))

    layouts = {"argmin": ticks_of(jnp.argmin), "first_argmin": ticks_of(first_argmin)}
    same = int(layouts["argmin"]()) == int(layouts["first_argmin"]())
    times = time_interleaved(
        {name: lambda fn=fn: jax.block_until_ready(fn()) for name, fn in layouts.items()}, repeats
    )
    cpu = {name: t[2] / ticks for name, t in times.items()}
    print(
        f"nearest datum of {slots}: argmin {cpu['argmin'] * 1e6:.1f} us, first_argmin "
        f"{cpu['first_argmin'] * 1e6:.1f} us per tick ({cpu['argmin'] / cpu['first_argmin']:.1f}x)"
    )
    return {
        "data_slots": slots,
        "cpu_seconds_per_tick": cpu,
        "speedup_cpu_vs_argmin": {n: cpu["argmin"] / v for n, v in cpu.items()},
        "same_index": same,
    }


def main(argv=None):
    parser = ArgumentParser(
        prog="python -m benchmarks.classify", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--trials", type=positive_int, default=2560, help="vectors per call")
    parser.add_argument("--repeats", type=positive_int, default=20, help="interleaved rounds")
    parser.add_argument(
        "--out", type=out_dir, default="results/throughput", help="folder for classify.json"
    )
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    from sensorseg_jax._xla import one_xla_thread_here
    from sensorseg_jax.methods import ellipsoids as E

    pinned = one_xla_thread_here()  # one core, one XLA thread: the layout Table 1's rows run in

    x = jax.random.uniform(jax.random.PRNGKey(1), (args.trials, DIM))
    per_slots = {}
    for slots in SLOTS:
        ells = random_ellipsoids(jax.random.PRNGKey(slots), slots)
        layouts = {
            name: jax.jit(jax.vmap(fn, in_axes=(None, 0)))
            for name, fn in (("argmin", classify_with_argmin), ("first_argmin", E.classify))
        }
        slots_of = {name: np.asarray(fn(ells, x)[0]) for name, fn in layouts.items()}
        times = time_interleaved(
            {
                name: lambda fn=fn: jax.block_until_ready(fn(ells, x))
                for name, fn in layouts.items()
            },
            args.repeats,
        )
        cpu = {name: t[2] for name, t in times.items()}
        per_slots[str(slots)] = {
            "cpu_seconds_per_call": cpu,
            "speedup_cpu_vs_argmin": {n: cpu["argmin"] / v for n, v in cpu.items()},
            "same_slots": bool(np.array_equal(slots_of["argmin"], slots_of["first_argmin"])),
        }
        print(
            f"{slots:3d} slots: argmin {cpu['argmin'] * 1e3:.3f} ms, first_argmin "
            f"{cpu['first_argmin'] * 1e3:.3f} ms per call "
            f"({per_slots[str(slots)]['speedup_cpu_vs_argmin']['first_argmin']:.1f}x), same "
            f"slots: {per_slots[str(slots)]['same_slots']}"
        )
    per_slots["nearest_datum"] = nearest_datum(args.repeats)
    payload = {
        "benchmark": "classify",
        "trials": args.trials,
        "dim": DIM,
        "repeats": args.repeats,
        "one_xla_thread": pinned,
        "slots": per_slots,
        **run_metadata(),
    }
    print(f"wrote {write_json_atomic(args.out / 'classify.json', payload)}")


if __name__ == "__main__":
    run_cli(main)
