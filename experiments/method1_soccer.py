"""Simulation II with method 1 (paper Fig. 6): build the state space, then 5000 trials.

    python -m experiments.method1_soccer [--scene paper] [--action-ticks 100] [--seed 0] [--smoke]

Writes results/method1_soccer/results.json (num_states with ball and goal observed,
states_per_stage, search_ticks, coverage, success_rate over --trials evaluation
trials) and fig6.png: slices of the ellipsoids in (x1, x2, x3) at x4 = x5 = 0.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import numpy as np

from experiments.common import base_parser, finish, positive_int, run_cli, unit_fraction
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.plotting.scene_views import save_state_png
from sensorseg_jax.plotting.states import ellipsoid_slices_figure
from sensorseg_jax.scenes import EVENT_NAMES, GOAL, make_scene, scene_names


def save_trial_picture(scene, params, starts, policy, result, path):
    """Top view and camera view of the first evaluation trial that scored, with its path."""
    final = ev.run_trials(scene, params, starts, policy)
    scored = np.flatnonzero(np.asarray(final.event) == GOAL)
    i = int(scored[0]) if scored.size else 0
    start = jax.tree.map(lambda a: a[i], starts)
    states, _ = ev.trace_trial(scene, params, start, policy, int(final.t[i]))
    w = states.world
    traj = {"robot": np.asarray(w.robot_xy), "ball": np.asarray(w.ball_xy)}
    save_state_png(
        path,
        w.robot_xy[0],
        w.theta[0],
        w.ball_xy[0],
        params,
        trajectory=traj,
        title=f"evaluation trial {i}: method 1 policy, {int(final.t[i])} ticks, "
        f"{EVENT_NAMES[int(final.event[i])]}",
    )


def main(argv=None):
    parser = base_parser("method1_soccer", __doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="paper", choices=scene_names(), help="scene engine")
    parser.add_argument("--trials", type=positive_int, default=5000, help="evaluation trials")
    parser.add_argument(
        "--action-ticks",
        type=positive_int,
        default=M.Method1Config.action_ticks,
        help="the fixed interval: most ticks one primitive is repeated in construction",
    )
    parser.add_argument(
        "--coverage",
        type=unit_fraction,
        default=M.Method1Config.coverage_threshold,
        help="stop construction when this share of observed vectors lies in a state",
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    scene = make_scene(args.scene)
    params = scene.default_params().validate()
    cfg = M.Method1Config(action_ticks=args.action_ticks, coverage_threshold=args.coverage)
    if args.smoke:
        cfg = dataclasses.replace(
            cfg, rollouts_per_stage=2048, max_stages=3, coverage_samples=1024, lost_rollouts=1024
        )
        args.trials = min(args.trials, 200)
    # The key of Table 1's proposed row: at the defaults this run is that row.
    built = M.build(scene, params, cfg, jax.random.fold_in(jax.random.PRNGKey(args.seed), 1))
    summary = M.summary(scene, cfg, built)
    starts = ev.make_starts(scene, params, args.trials, args.seed)
    result = ev.evaluate(scene, params, starts, built.policy.compact())

    args.out.mkdir(parents=True, exist_ok=True)
    if args.scene == "paper":
        save_trial_picture(scene, params, starts, built.policy, result, args.out / "trial.png")
    ellipsoid_slices_figure(
        summary["states"],
        scene.feature_names,
        args.out / "fig6.png",
        title=f"method 1 on `{args.scene}`: ellipsoids at x4 = x5 = 0",
    )
    payload = {
        **summary,
        **result,
        "paper": {"num_states": 33, "search_ticks": 41_000_000, "success_rate": 0.833},
        "config": {"scene": args.scene, "params": params, "method1": cfg},
        "seed": args.seed,
        "smoke": args.smoke,
    }
    path = finish(args.out, payload, started)
    print(
        f"method 1 on {args.scene}: {summary['num_states']} states {summary['states_per_stage']} (paper 33), "
        f"search {summary['search_ticks'] / 1e6:.1f}M ticks (paper 41M), coverage {summary['coverage']:.3f}, "
        f"success {100 * result['success_rate']:.1f}% over {result['trials']} trials (paper 83.3%)"
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    run_cli(main)
