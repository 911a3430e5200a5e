"""Method 2's open readings, settled by measurement: the camera, the reward, the action set, the cap.

    python -m experiments.method2_readings [--trials 600] [--eval-trials 1000] [--only NAME ...]

Each variant is fig13's learner with one or two readings changed from a base (the
flags of `experiments.method2_common.add_common_args`); per variant: the paper's measure
(`headline`: successes in the last 20 trials while learning, mean over trials 1001-1110, or
over the last 110 trials of a shorter run: `sensorseg_jax.learning.curves.headline`), the
greedy success over --eval-trials starts with the failure counts, the states, and the time-out
diagnosis (`fig13_incremental.timeout_diagnosis`). Variants already in OUT/results.json
with the same settings are kept (--fresh recomputes).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import jax
import numpy as np

from experiments.common import base_parser, finish, nonneg_int, positive_int, run_cli
from experiments.fig13_incremental import timeout_diagnosis
from experiments.method2_common import (
    add_common_args,
    evaluate_policy,
    setup,
    smoke_overrides,
    train_with_progress,
)
from sensorseg_jax.learning import curves
from sensorseg_jax.methods import method2 as m2

NAME = "method2_readings"

# name -> flags of method2_common.add_common_args (on top of its defaults)
VARIANTS = {
    "fov36": ["--fov", "36"],
    "base": [],
    "reward_failure": ["--reward-on", "failure", "--failure-value", "once"],
    "reward_failure_timeout": ["--reward-on", "failure_timeout", "--failure-value", "once"],
    "reward_action_once": ["--failure-value", "once"],
    "gamma0.9": ["--gamma", "0.9"],
    "primitives": ["--action-set", "primitives"],
    "targets": ["--action-set", "targets"],
    "outcome_trial": ["--outcome-label", "trial"],
    "cap30": ["--max-action-ticks", "30"],
    "primitives_gamma0.9": ["--action-set", "primitives", "--gamma", "0.9"],
    "primitives_outcome_trial": ["--action-set", "primitives", "--outcome-label", "trial"],
    "outcome_value": ["--outcome-label", "value"],
    "primitives_outcome_value": ["--action-set", "primitives", "--outcome-label", "value"],
    "primitives_cap30": ["--action-set", "primitives", "--max-action-ticks", "30"],
    "primitives_cap500": ["--action-set", "primitives", "--max-action-ticks", "500"],
    "cap500": ["--max-action-ticks", "500"],
    "tie_first": ["--tie-break", "first"],
    "primitives_tie_first": ["--action-set", "primitives", "--tie-break", "first"],
}


def world(params, changes: dict):
    """Scene params with the probe's --world NAME=VALUE overrides (the Table 1 world readings)."""
    typed = {
        k: (v.lower() == "true" if isinstance(getattr(params, k), (bool, np.bool_)) else float(v))
        for k, v in changes.items()
    }
    return params.replace(**typed).validate()


def upgraded(row: dict) -> dict:
    """A variant saved before `headline`, with the headline's keys instead of its
    `success_last20_tail_mean` over the last `tail_trials` (110) trials: for runs of 129 to 1110
    trials the same number as `curves.headline`."""
    if "success_last20_tail_mean" not in row:
        return row
    row = dict(row)
    mean = row.pop("success_last20_tail_mean")
    tail = row.pop("tail_trials", min(110, row["trials"]))
    row["headline"] = {
        "success_last20_mean": mean,
        "trials": [row["trials"] - tail + 1, row["trials"]],
    }
    return row


def run_variant(
    flags, trials: int, eval_trials: int, diag_trials: int, seed: int, changes: dict
) -> dict:
    parser = add_common_args(base_parser("fig13_incremental", ""), trials=trials)
    args = parser.parse_args(flags + ["--trials", str(trials), "--seed", str(seed)])
    scene, params, cfg, trainer = setup(args, world=lambda p: world(p, changes))
    t0 = time.perf_counter()
    learner, metrics, _ = train_with_progress(
        trainer,
        jax.random.PRNGKey(seed),
        trials,
        args.chunk,
        " ".join(flags) or "base",
    )
    train_wall = time.perf_counter() - t0
    ev = evaluate_policy(scene, params, learner, cfg, eval_trials, seed + 1)
    ev_x = evaluate_policy(scene, params, learner, cfg, eval_trials // 2, seed + 1, cfg.explore)
    policy = m2.Method2Policy.from_learner(learner, scene, cfg)
    diag = timeout_diagnosis(scene, params, policy, diag_trials, seed + 1)
    # the best 20-trial count / 20 (not last20_rate: a goal in trial 1 would read as 100 %)
    l20_max = float((curves.last20(metrics.success) / 20.0).max())
    return {
        "flags": flags,
        "trials": trials,
        "seed": seed,
        "world": changes,
        "headline": curves.headline(metrics.success),
        "success_last20_max": l20_max,
        "learning_success": float(metrics.success.mean()),
        "learning_ends_last": curves.learning_ends(metrics.event[-110:]),
        "success_rate": ev["success_rate"],
        "eval": ev,
        "timeout_diagnosis": diag,
        "success_rate_with_exploration": ev_x and ev_x["success_rate"],
        "eval_with_exploration": ev_x,
        "final_num_states": int(metrics.num_states[-1]),
        "num_data": int(metrics.num_data[-1]),
        "train_wall_seconds": train_wall,
        "wall_seconds": time.perf_counter() - t0,
    }


def main(argv=None) -> dict:
    parser = base_parser(NAME, __doc__.splitlines()[0])
    parser.add_argument(
        "--trials", type=positive_int, default=600, help="learning trials per variant"
    )
    parser.add_argument(
        "--eval-trials",
        type=positive_int,
        default=1000,
        help="greedy evaluation trials per variant",
    )
    parser.add_argument(
        "--diag-trials",
        type=nonneg_int,
        default=300,
        help="traced greedy trials for the time-out diagnosis",
    )
    parser.add_argument(
        "--only", nargs="*", default=None, choices=list(VARIANTS), help="variants to run"
    )
    parser.add_argument(
        "--fresh", action="store_true", help="recompute variants already in results.json"
    )
    parser.add_argument(
        "--world",
        nargs="*",
        default=[],
        metavar="NAME=VALUE",
        help="scene param overrides for every variant (e.g. ball_decay_period=1.0 walls=true); "
        "variants are stored under NAME@overrides",
    )
    args = smoke_overrides(parser.parse_args(argv), trials=20, eval_trials=50)
    changes = dict(kv.split("=", 1) for kv in args.world)
    suffix = ("@" + ",".join(args.world)) if args.world else ""
    started = time.perf_counter()
    out = Path(args.out)
    path = out / "results.json"
    done = json.loads(path.read_text()).get("variants", {}) if path.exists() else {}
    done = {name: upgraded(r) for name, r in done.items()}
    names = args.only or list(VARIANTS)
    for base_name in names:
        flags, name = VARIANTS[base_name], base_name + suffix
        if args.seed:
            name += f"#seed{args.seed}"
        prev = done.get(name)
        if (
            not args.fresh
            and prev
            and prev["flags"] == flags
            and prev["trials"] == args.trials
            and prev["seed"] == args.seed
            and prev["eval"]["trials"] == args.eval_trials
        ):
            continue
        done[name] = run_variant(
            flags, args.trials, args.eval_trials, args.diag_trials, args.seed, changes
        )
        r = done[name]
        print(
            f"{name}: last20 mean over trials {r['headline']['trials']} "
            f"{r['headline']['success_last20_mean']:.3f}, greedy {r['success_rate']:.3f} "
            f"(with 10 % random actions {r.get('success_rate_with_exploration')}) "
            f"learning ends {r.get('learning_ends_last')} "
            f"{r['eval']['failures']}, states {r['final_num_states']}, diag "
            f"{r['timeout_diagnosis'] and r['timeout_diagnosis']['period_counts']}",
            flush=True,
        )
        finish(out, {"variants": done, "smoke": args.smoke}, started)
    for name, r in done.items():
        print(
            f"{name:40s} last20 {r['headline']['success_last20_mean']:.3f} greedy {r['success_rate']:.3f} "
            f"states {r['final_num_states']:3d}"
        )
    return {"variants": done}


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    run_cli(main)
