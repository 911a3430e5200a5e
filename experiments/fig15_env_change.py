"""Fig. 15: method 2 when the ball diameter suddenly doubles at trial 500.

The scene params switch to `ball_diameter * 2` from trial `--change-trial` on; the
learner is not told. Recovery (see `recovery`): trailing-window success rates after the
change against the rate of the window before it; the trials from the change until the
rate is back, counted from the lowest point after the change.
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from experiments.common import base_parser, finish, positive_int, run_cli
from experiments.method2_common import (
    add_common_args,
    evaluate_policy,
    per_trial_payload,
    plot_learning,
    setup,
    smoke_overrides,
    train_with_progress,
)
from sensorseg_jax.learning.curves import last20_rate
from sensorseg_jax.methods import method2 as m2

NAME = "fig15_env_change"


def recovery(success, change_trial: int, window: int, share: float = 0.8) -> dict:
    """How the success rate moved after the change, in trailing windows of `window` trials.

    pre: the rate of the `window` trials before the change. After the change, r(k) is the
    rate of trials (k - window, k] after it; `dropped` when min r < pre - 2 standard errors
    (binomial, of the pre rate); recovery is the first k at or after the minimum with
    r(k) >= pre (strict), >= pre - 2 standard errors (within noise), or >= `share` * pre
    (the issue's 80 % floor, `recovered_80_*`); None if never. `*_at_trial`: the trial
    number (1-based) at which that window ends.
    """
    s = np.asarray(success, float)
    pre = float(s[max(change_trial - window, 0) : change_trial].mean())
    after = s[change_trial:]
    se = float(np.sqrt(max(pre * (1 - pre), 1e-12) / window))
    c = np.concatenate([[0.0], np.cumsum(after)])
    ks = np.arange(window, after.size + 1)
    rates = (c[ks] - c[ks - window]) / window
    out = {
        "window": window,
        "rate_before": pre,
        "rate_first_window_after": None,
        "rate_min_after": None,
        "trials_to_min": None,
        "dropped": False,
        "recovered_after_trials": None,
        "recovered_within_noise_after_trials": None,
        "recovered_80_after_trials": None,
        "recovered_80_at_trial": None,
        "share": share,
        "rate_last_window": float(s[-window:].mean()),
        "block_rates_after": [
            float(after[i : i + window].mean()) for i in range(0, after.size - window + 1, window)
        ],
    }
    if rates.size == 0:
        return out
    i_min = int(np.argmin(rates))
    strict = np.nonzero(rates[i_min:] >= pre)[0]
    loose = np.nonzero(rates[i_min:] >= pre - 2 * se)[0]
    part = np.nonzero(rates[i_min:] >= share * pre)[0]
    if part.size:
        out.update(
            recovered_80_after_trials=int(ks[i_min + part[0]]),
            recovered_80_at_trial=int(change_trial + ks[i_min + part[0]]),
        )
    out.update(
        rate_first_window_after=float(rates[0]),
        rate_min_after=float(rates[i_min]),
        trials_to_min=int(ks[i_min]),
        dropped=bool(rates[i_min] < pre - 2 * se),
        recovered_after_trials=int(ks[i_min + strict[0]]) if strict.size else None,
        recovered_within_noise_after_trials=int(ks[i_min + loose[0]]) if loose.size else None,
    )
    return out


def doubled_ball(params):
    """The world from the change on: the same params with the ball diameter doubled."""
    return params.replace(ball_diameter=2.0 * params.ball_diameter)


def main(argv=None) -> dict:
    # More data and state slots than Fig. 13: the doubled ball adds a second sensor region.
    parser = add_common_args(
        base_parser(NAME, __doc__.splitlines()[0]),
        trials=1110,
        data_capacity=10240,
        region_capacity=96,
        eval_trials=2000,
        explore_eval_trials=0,
    )
    parser.add_argument(
        "--change-trial", type=positive_int, default=500, help="first trial with the doubled ball"
    )
    parser.add_argument(
        "--window", type=positive_int, default=100, help="trials per success-rate window"
    )
    parser.add_argument(
        "--change-eval-trials",
        type=positive_int,
        default=500,
        help="evaluation trials of the policy held at the change",
    )
    args = smoke_overrides(parser.parse_args(argv))
    if args.smoke:
        args.change_trial, args.window = min(args.change_trial, 20), min(args.window, 5)
        args.change_eval_trials = min(args.change_eval_trials, 50)
    if not 0 < args.change_trial < args.trials:
        parser.error(
            f"--change-trial={args.change_trial} must be inside (0, --trials={args.trials})"
        )
    started = time.perf_counter()
    scene, params, cfg, trainer = setup(
        args, params_after=doubled_ball, change_trial=args.change_trial
    )
    after = doubled_ball(params)
    t0 = time.perf_counter()
    learner, metrics, at_change = train_with_progress(
        trainer,
        jax.random.PRNGKey(args.seed),
        args.trials,
        args.chunk,
        "method 2, ball x2",
        args.change_trial,
    )
    train_wall = time.perf_counter() - t0
    capacity = m2.check_capacity(cfg, metrics)
    ev = evaluate_policy(scene, after, learner, cfg, args.eval_trials, args.seed + 1)
    ev_x = evaluate_policy(
        scene, after, learner, cfg, args.explore_eval_trials, args.seed + 1, cfg.explore
    )
    held_old = evaluate_policy(
        scene, params, at_change, cfg, args.change_eval_trials, args.seed + 2
    )
    held_new = evaluate_policy(scene, after, at_change, cfg, args.change_eval_trials, args.seed + 2)

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    payload = per_trial_payload(metrics)
    rec = recovery(metrics.success, args.change_trial, args.window)
    plot_learning(
        out / "fig15.png",
        metrics,
        f"Method 2, {args.scene} scene ({args.fov:g} deg camera): ball diameter doubled at trial "
        f"{args.change_trial}",
        change_trial=args.change_trial,
        greedy=ev["success_rate"],
        greedy_trials=ev["trials"],
    )
    l20 = last20_rate(metrics.success)
    c = args.change_trial
    windowed = {
        "success_last20_mean_before": float(l20[max(c - args.window, 0) : c].mean()),
        "success_last20_min_after": float(l20[c:].min()),
        "success_last20_mean_last_window": float(l20[-args.window :].mean()),
    }
    payload.update(
        {
            "change_trial": args.change_trial,
            "ball_diameter_before": float(params.ball_diameter),
            "ball_diameter_after": float(after.ball_diameter),
            "recovery": rec,
            "success_last20_summary": windowed,
            "fov_deg": args.fov,
            "params": params,
            "num_states_at_change": int(metrics.num_states[args.change_trial - 1]),
            "success_rate": ev["success_rate"],
            "success_ci95": ev["success_ci95"],
            "eval": ev,
            "success_rate_with_exploration": ev_x and ev_x["success_rate"],
            "eval_with_exploration": ev_x,
            "policy_at_change": {"old_ball": held_old, "new_ball": held_new},
            "capacity": capacity,
            "scene": args.scene,
            "seed": args.seed,
            "smoke": args.smoke,
            "memory": args.memory,
            "config": cfg,
            "train_wall_seconds": train_wall,
            "figures": ["fig15.png"],
        }
    )
    path = finish(out, payload, started)

    def when(k):
        return f"after {k} trials" if k is not None else "not within the run"

    print(
        f"method 2, ball diameter x2 at trial {args.change_trial}: success rate {rec['rate_before']:.2f} over "
        f"the {args.window} trials before; after it, {args.window}-trial rates {rec['block_rates_after']}, "
        f"lowest {rec['rate_min_after']} ({'a drop' if rec['dropped'] else 'within noise'}); back to the "
        f"pre-change rate {when(rec['recovered_after_trials'])}, to {rec['share']:.0%} of it "
        f"{when(rec['recovered_80_after_trials'])} (trial {rec['recovered_80_at_trial']}), within noise "
        f"{when(rec['recovered_within_noise_after_trials'])}; states {payload['num_states_at_change']} -> "
        f"{payload['final_num_states']}. Policy held at the change: {held_old['success_rate']:.3f} (old ball) / "
        f"{held_new['success_rate']:.3f} (new ball); final greedy policy {ev['success_rate']:.3f} over "
        f"{ev['trials']} trials (new ball) -> {path}"
    )
    return payload


if __name__ == "__main__":
    run_cli(main)
