"""A/B of XLA CPU flags and process layouts on the paper step, one subprocess per arm and round.

    python -m benchmarks.xla_flags_ab [--batch 4096] [--rounds 3] [--out results/throughput]

XLA reads XLA_FLAGS once per process, so every arm runs in its own child process (arms
interleaved, `--rounds` times). Each child times the jitted `lax.scan` of the batched
step (as `benchmarks.throughput` does) and the C reference (`benchmarks/c_step`) on the
same starts, interleaved, and reports both per wall and per CPU second: `ratio_vs_c`
(C rate / JAX rate, lower is better) is measured inside the child, against a baseline
that shares its machine load. Arms: the JAX default flags (XLA_FLAGS=""), the package
default (`sensorseg_jax._xla.CPU_FLAGS`), and each of those pinned to one core (one XLA
intra-op thread, `sensorseg_jax._xla.pin_to_one_core`). A child also checks that the
arm's final states are bit-identical to those of the arm without flags (digest).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from sensorseg_jax.cli import ArgumentParser, add_debug_flag, out_dir, positive_int, run_cli


def child(batch: int, ticks: int, repeats: int, pin: bool) -> dict:
    if pin:
        from sensorseg_jax._xla import pin_to_one_core

        pin_to_one_core(0)
    import jax
    import jax.numpy as jnp

    from benchmarks import c_step
    from sensorseg_jax.scenes import make_scene

    scene = make_scene("paper")
    params = scene.default_params().validate()
    starts = jax.block_until_ready(
        jax.jit(lambda k: scene.reset_batch(k, params, batch))(jax.random.PRNGKey(0))
    )
    prims = jax.random.randint(
        jax.random.PRNGKey(1), (ticks, batch), 0, scene.num_primitives, jnp.int32
    )

    def run(s, p):
        return jax.lax.scan(lambda s, a: (scene.step_batch(s, a, params), None), s, p)[0]

    t0 = time.perf_counter()
    compiled = jax.jit(run).lower(starts, prims).compile()
    compile_s = time.perf_counter() - t0
    final = jax.block_until_ready(compiled(starts, prims))
    digest = hashlib.sha256(
        b"".join(np.asarray(x).tobytes() for x in jax.tree.leaves(final))
    ).hexdigest()[:16]
    c = c_step.CPaperStep(params) if c_step.load() is not None else None
    s0, pn = (c_step.from_jax_state(starts), np.asarray(prims, np.int32)) if c else (None, None)
    arms = {"jax": lambda: jax.block_until_ready(compiled(starts, prims))}
    if c:
        arms["c"] = lambda: c.run({k: v.copy() for k, v in s0.items()}, pn)
    times = {k: [] for k in arms}
    for fn in arms.values():
        fn()
    for _ in range(repeats):
        for k, fn in arms.items():
            w, p = time.perf_counter(), time.process_time()
            fn()
            times[k].append((time.perf_counter() - w, time.process_time() - p))
    n = batch * ticks
    out = dict(
        xla_flags=os.environ.get("XLA_FLAGS", ""),
        pinned=pin,
        compile_s=compile_s,
        digest=digest,
        threads=len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else None,
    )
    for k, v in times.items():
        v = np.array(v)
        out[k] = dict(ticks_per_s=n / np.median(v[:, 0]), ticks_per_cpu_s=n / np.median(v[:, 1]))
    if c:
        j, cc = np.array(times["jax"]), np.array(times["c"])
        out["ratio_vs_c"] = float(np.median(j[:, 0] / cc[:, 0]))
        out["ratio_vs_c_cpu"] = float(np.median(j[:, 1] / cc[:, 1]))
    return out


def main(argv=None):
    parser = ArgumentParser(
        prog="python -m benchmarks.xla_flags_ab", description=__doc__.splitlines()[0]
    )
    parser.add_argument("--batch", type=positive_int, default=4096)
    parser.add_argument("--ticks", type=positive_int, default=100)
    parser.add_argument("--repeats", type=positive_int, default=7)
    parser.add_argument("--rounds", type=positive_int, default=3)
    parser.add_argument("--out", type=out_dir, default=None, help="write flags_ab.json here")
    parser.add_argument(
        "--extra", action="append", default=[], help="another XLA_FLAGS arm (repeatable)"
    )
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--pin", action="store_true", help=argparse.SUPPRESS)
    add_debug_flag(parser)
    args = parser.parse_args(argv)
    if args.child:
        print(json.dumps(child(args.batch, args.ticks, args.repeats, args.pin)))
        return None
    from sensorseg_jax._xla import CPU_FLAGS

    default = " ".join(CPU_FLAGS)
    arms = {
        "no_flags": ("", False),
        "package_flags": (default, False),
        "no_flags_one_core": ("", True),
        "package_flags_one_core": (default, True),
    }
    arms.update({f"extra{i}": (f, False) for i, f in enumerate(args.extra)})
    results = {k: [] for k in arms}
    root = Path(__file__).resolve().parents[1]
    for r in range(args.rounds):
        for name, (flags, pin) in arms.items():
            env = dict(
                os.environ,
                XLA_FLAGS=flags,
                PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
            )
            cmd = [
                sys.executable,
                "-m",
                "benchmarks.xla_flags_ab",
                "--child",
                "--batch",
                str(args.batch),
                "--ticks",
                str(args.ticks),
                "--repeats",
                str(args.repeats),
            ] + (["--pin"] if pin else [])
            proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=root)
            if proc.returncode != 0:
                raise RuntimeError(f"arm {name} failed:\n{proc.stderr[-2000:]}")
            res = json.loads(proc.stdout.strip().splitlines()[-1])
            results[name].append(res)
            print(
                f"round {r} {name:24s} jax {res['jax']['ticks_per_cpu_s'] / 1e6:6.2f} M/cpu-s "
                f"{res['jax']['ticks_per_s'] / 1e6:6.2f} M/s  ratio_vs_c cpu {res.get('ratio_vs_c_cpu', float('nan')):.2f} "
                f"wall {res.get('ratio_vs_c', float('nan')):.2f}  threads {res['threads']}  digest {res['digest']}",
                flush=True,
            )
    summary = {}
    for name, rs in results.items():
        summary[name] = dict(
            xla_flags=arms[name][0],
            one_core=arms[name][1],
            jax_ticks_per_cpu_s=float(np.median([x["jax"]["ticks_per_cpu_s"] for x in rs])),
            jax_ticks_per_s=float(np.median([x["jax"]["ticks_per_s"] for x in rs])),
            ratio_vs_c_cpu=float(np.median([x["ratio_vs_c_cpu"] for x in rs]))
            if "ratio_vs_c_cpu" in rs[0]
            else None,
            ratio_vs_c=float(np.median([x["ratio_vs_c"] for x in rs]))
            if "ratio_vs_c" in rs[0]
            else None,
            same_results_as_no_flags=all(
                x["digest"] == results["no_flags"][0]["digest"] for x in rs
            ),
        )
    for name, s in summary.items():
        print(
            f"{name:24s} median: jax {s['jax_ticks_per_cpu_s'] / 1e6:6.2f} M/cpu-s, ratio_vs_c per CPU s "
            f"{s['ratio_vs_c_cpu']:.2f}, wall {s['ratio_vs_c']:.2f}, bit-identical {s['same_results_as_no_flags']}"
        )
    payload = dict(
        batch=args.batch,
        ticks=args.ticks,
        repeats=args.repeats,
        rounds=args.rounds,
        arms=summary,
        runs=results,
    )
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "flags_ab.json").write_text(json.dumps(payload, indent=2))
    return payload


if __name__ == "__main__":
    run_cli(main)
