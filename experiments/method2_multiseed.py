"""Method 2 probes over several seeds at once (vmapped learners), for readings that single runs cannot settle.

    python -m experiments.method2_multiseed [method2_common flags] [--seeds 4] [--eval-trials 300] [--set split.var_threshold=0.001] --tag NAME

One line per call, and OUT/results.json: per seed and mean, the paper's measure
(`curves.headline`: success_last20 mean over trials 1001-1110, or over the last 110 trials of a
shorter run: trials 491-600 of the default 600), the raw learning success rate over those same
trials (10 % random actions), greedy success over --eval-trials starts, states, how those
learning trials ended. Learner b's key is PRNGKey(100 + seed + b) (--seed 0: 100, 101, ...); the
greedy starts are those of seed + 1. Used for the multi-seed numbers of docs/results.md ("Method 2's
readings, measured"; results/method2_readings/multiseed.txt, whose "learn tail" column is the raw
success rate).
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import base_parser, finish, positive_int, run_cli
from experiments.method2_common import add_common_args, evaluate_policy, setup, smoke_overrides
from sensorseg_jax.learning import curves

NAME = "method2_multiseed"
CHUNK = 50  # trials per jitted call of the vmapped learners


def main(argv=None) -> dict:
    parser = add_common_args(
        base_parser(NAME, __doc__.splitlines()[0]), trials=600, eval_trials=300
    )
    parser.set_defaults(chunk=CHUNK)
    parser.add_argument("--seeds", type=positive_int, default=4, help="learners, vmapped")
    parser.add_argument(
        "--set",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="Method2Config overrides: name=value, split.name=value (e.g. "
        "split.var_threshold=0.001 q_init=zero replan=false)",
    )
    parser.add_argument("--tag", default="", help="name of the probe in the printed line")
    args = smoke_overrides(parser.parse_args(argv), seeds=2)
    started = time.perf_counter()
    scene, params, cfg, trainer = setup(args, overrides=args.set)
    B = args.seeds
    keys = jax.vmap(jax.random.PRNGKey)(jnp.arange(100 + args.seed, 100 + args.seed + B))
    run = jax.jit(jax.vmap(trainer.run, in_axes=(0, 0, None)))
    learners = jax.vmap(lambda _: trainer.init())(jnp.arange(B))
    t0 = time.perf_counter()
    succ, events = [], []
    for a in range(0, args.trials, args.chunk):
        learners, met = run(learners, keys, jnp.arange(a, min(a + args.chunk, args.trials)))
        succ.append(np.asarray(met.success))
        events.append(np.asarray(met.event))
    succ, events = np.concatenate(succ, 1), np.concatenate(events, 1)
    train_wall = time.perf_counter() - t0
    lo, hi = curves.headline_trials(args.trials)
    seeds = []
    for b in range(B):
        learner = jax.tree.map(lambda x: x[b], learners)
        ev = evaluate_policy(scene, params, learner, cfg, args.eval_trials, args.seed + 1)
        seeds.append(
            {
                "key": 100 + args.seed + b,
                "headline": curves.headline(succ[b]),
                "learning_success_rate": float(succ[b, lo:hi].mean()),
                "learning_ends": curves.learning_ends(events[b, lo:hi]),
                "success_rate": ev["success_rate"],
                "timeout_share": ev["failures"]["timeout"] / args.eval_trials,
                "num_states": int(learner.num_regions),
            }
        )
    l20 = np.array([s["headline"]["success_last20_mean"] for s in seeds])
    raw = np.array([s["learning_success_rate"] for s in seeds])
    greedy = np.array([s["success_rate"] for s in seeds])
    ends = curves.learning_ends(events[:, lo:hi])
    summary = {
        "trials": [lo + 1, hi],
        "success_last20_mean": float(l20.mean()),
        "learning_success_rate": float(raw.mean()),
        "learning_success_rate_all_trials": float(succ.mean()),
        "success_rate": float(greedy.mean()),
        "timeout_share": float(np.mean([s["timeout_share"] for s in seeds])),
        "learning_ends": ends,
    }
    payload = {
        "tag": args.tag,
        "set": args.set,
        "summary": summary,
        "seeds": seeds,
        "eval_trials": args.eval_trials,
        "scene": args.scene,
        "fov_deg": args.fov,
        "seed": args.seed,
        "smoke": args.smoke,
        "memory": args.memory,
        "config": cfg,
        "params": params,
        "train_wall_seconds": train_wall,
    }
    path = finish(args.out, payload, started)
    window = f"trials {lo + 1}-{hi}"
    print(
        f"{args.tag or ' '.join(argv or [])} | success_last20 mean over {window} {l20.mean():.3f} "
        f"{np.round(l20, 3)} | success rate over {window} {raw.mean():.3f} {np.round(raw, 3)} "
        f"| all {succ.mean():.3f} | greedy {greedy.mean():.3f} {np.round(greedy, 3)} "
        f"| timeout {summary['timeout_share']:.2f} | states {[s['num_states'] for s in seeds]} "
        f"| ends over {window} goal/ball/robot/to {list(ends.values())} | {train_wall:.0f}s train "
        f"{time.perf_counter() - t0:.0f}s -> {path}",
        flush=True,
    )
    return payload


if __name__ == "__main__":
    run_cli(main)
