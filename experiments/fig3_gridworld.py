"""Simulation I (paper Fig. 3): method 1 in the 100 x 100 toy world.

    python -m experiments.fig3_gridworld [--size 100] [--step 1] [--seed 0] [--smoke]

Writes results/fig3_gridworld/results.json (num_states, states_per_stage, coverage,
search_ticks, and the same for other coverage thresholds) and fig3.png.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.common import base_parser, finish, positive_float, run_cli, unit_fraction
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.params import GridParams
from sensorseg_jax.plotting.states import plane_figure
from sensorseg_jax.scenes import make_scene

THRESHOLDS = (0.9, 0.95, 0.99)  # "almost covered": the paper gives no number, so we show several


def config_for(size: float, step: float, smoke: bool) -> M.Method1Config:
    """The interval is one world-width of moves: any single move direction can cross the world."""
    return M.Method1Config(
        action_ticks=int(np.ceil(size / step)),
        rollouts_per_stage=4096 if smoke else 32768,
        coverage_samples=4096 if smoke else 16384,
        max_stages=6,
        lost_rollouts=16,
    )


def label_plane(result: M.Method1Result, size: float, pixels: int = 200):
    xs = (np.arange(pixels) + 0.5) * size / pixels
    grid = jnp.asarray(np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2), jnp.float32)
    slots, _ = E.classify_batch(result.policy.ells, grid)
    return np.asarray(slots).reshape(pixels, pixels)


def main(argv=None):
    parser = base_parser("fig3_gridworld", __doc__.split("\n\n")[0])
    parser.add_argument(
        "--size", type=positive_float, default=100.0, help="side of the square world (grid units)"
    )
    parser.add_argument(
        "--step", type=positive_float, default=1.0, help="length of one primitive move"
    )
    parser.add_argument(
        "--coverage",
        type=unit_fraction,
        default=M.Method1Config.coverage_threshold,
        help="coverage threshold that stops construction (the headline run)",
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    scene = make_scene("gridworld")
    params = GridParams(size=args.size, goal_radius=0.05 * args.size, step=args.step).validate()
    base = config_for(args.size, args.step, args.smoke)
    key = jax.random.PRNGKey(args.seed)

    runs = {}
    for threshold in sorted(set(THRESHOLDS) | {args.coverage}):
        cfg = dataclasses.replace(base, coverage_threshold=threshold)
        result = M.build(scene, params, cfg, key)
        runs[threshold] = (cfg, result, M.summary(scene, cfg, result))
    cfg, result, summary = runs[args.coverage]

    args.out.mkdir(parents=True, exist_ok=True)
    stages = np.asarray(result.policy.ells.rank)
    actions = [scene.primitive_names[a] for a in np.asarray(result.policy.actions)]
    plane_figure(
        label_plane(result, args.size),
        stages,
        actions,
        args.size,
        args.out / "fig3.png",
        title=f"method 1, {summary['num_states']} states (coverage >= {args.coverage})",
    )
    payload = {
        "num_states": summary["num_states"],
        "states_per_stage": summary["states_per_stage"],
        "coverage": summary["coverage"],
        "search_ticks": summary["search_ticks"],
        "coverage_per_stage": summary["coverage_per_stage"],
        "states": summary["states"],
        "by_coverage_threshold": {
            str(t): {
                k: s[k] for k in ("num_states", "states_per_stage", "coverage", "search_ticks")
            }
            for t, (_, _, s) in runs.items()
        },
        "paper": {"num_states": 12, "states_per_stage": [4, 4, 4]},
        "config": {"scene": params, "method1": cfg},
        "seed": args.seed,
        "smoke": args.smoke,
    }
    path = finish(args.out, payload, started)
    print(
        f"Simulation I: {summary['num_states']} states {summary['states_per_stage']} "
        f"(paper: 12), coverage {summary['coverage']:.3f}, search {summary['search_ticks']:,} ticks"
    )
    for t, (_, _, s) in runs.items():
        print(f"  coverage threshold {t}: {s['num_states']} states {s['states_per_stage']}")
    print(f"wrote {path}")


if __name__ == "__main__":
    run_cli(main)
