"""The paper's real-robot experiments, on the MJX "real robot" stand-in (Figs. 8 and 18).

    python -m experiments.real_robot_standin [--scene mjx|mujoco_c] [--trials 72] [--vectors 20000]

The stand-in (`MjxParams.standin()`) is the MJX scene with the real robot's disturbances
modelled: the 128 x 120 image (features / 4, whole pixels), 1 px sensor noise, tyres
that slip, a ball whose centre of mass is off centre. It is a physics stand-in, not a
real robot.

- Method 2 (paper: 18 states from 151 data after 72 trials): the incremental learner
  for --trials trials, then its greedy policy on --eval-trials evaluation trials;
  fig18.png is the state space in (ball size, goal size) with ball and goal centred
  and the goal frontal.
- Method 1 (paper: 10 states from about 20,000 sampled vectors): the robot's motion is
  logged first, runs of one random primitive repeated from random starts until about
  --vectors vectors are sampled; the state space is then constructed offline from the
  log (`method1.build_from_log`), and evaluated on the same starts; fig8.png is its
  (x1, x3) slice at x2 = x4 = x5 = 0, labelled primitive + stage ("F1": forward, one
  transition from the goal).

Each part is saved under OUT/parts/ as soon as it finishes and reused by a rerun with
the same settings (--fresh recomputes).
"""

from __future__ import annotations

import time
from pathlib import Path

import jax
import numpy as np

from experiments.common import base_parser, finish, positive_float, positive_int, run_cli
from experiments.fig13_incremental import abbreviation, ball_goal_plane, plot_state_slice
from experiments.method2_common import (
    add_method2_args,
    build_config,
    evaluate_policy,
    memory_scene,
    per_trial_payload,
    plot_learning,
    train_with_progress,
)
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.plotting.states import state_map_figure
from sensorseg_jax.results import load_or_run
from sensorseg_jax.scenes import scene_with_fov

NAME = "real_robot_standin"
ENGINES = ("mjx", "mujoco_c")  # the scenes that have the stand-in
PAPER = {
    "method2": {"trials": 72, "num_states": 18, "num_data": 151},
    "method1": {"sampled_vectors": 20000, "num_states": 10},
}


def parse(argv=None):
    parser = base_parser(NAME, __doc__.split("\n\n")[0])
    parser.add_argument(
        "--scene",
        default="mjx",
        choices=ENGINES,
        help="physics engine of the stand-in: MJX, or the same MJCF on C MuJoCo (faster on CPU)",
    )
    parser.add_argument("--trials", type=positive_int, default=72, help="method 2: learning trials")
    parser.add_argument(
        "--eps",
        type=positive_float,
        default=m2.Method2Config.eps,
        help="method 2: merge radius of the data (normalised units); sets how many data are kept",
    )
    add_method2_args(parser)
    parser.add_argument(
        "--method1-fov",
        type=float,
        default=36.0,
        help="method 1's camera angle in degrees (its section's Simulation II camera; --fov is "
        "method 2's)",
    )
    parser.add_argument(
        "--vectors", type=positive_int, default=20000, help="method 1: sensor vectors to log"
    )
    parser.add_argument(
        "--action-ticks",
        type=positive_int,
        default=M.Method1Config.action_ticks,
        help="method 1: the fixed interval, and the length of each logged run",
    )
    parser.add_argument(
        "--eval-trials",
        type=positive_int,
        default=1000,
        help="evaluation trials of each final policy",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="recompute parts even if saved ones match"
    )
    args = parser.parse_args(argv)
    if args.smoke:
        args.trials, args.vectors, args.eval_trials = (
            min(args.trials, 4),
            min(args.vectors, 2000),
            min(args.eval_trials, 50),
        )
    return args


def run_method2(scene, params, cfg: m2.Method2Config, args, out: Path) -> dict:
    trainer = m2.make_trainer(cfg, scene, params)
    t0 = time.perf_counter()
    learner, metrics, _ = train_with_progress(
        trainer, jax.random.PRNGKey(args.seed), args.trials, chunk=8, desc="method 2 (stand-in)"
    )
    train_wall = time.perf_counter() - t0
    evaluation = evaluate_policy(scene, params, learner, cfg, args.eval_trials, args.seed + 1)
    policy = m2.Method2Policy.from_learner(learner, scene, cfg)
    plot_learning(
        out / "method2_learning.png",
        metrics,
        f"Method 2 on the {args.scene} stand-in ({args.fov:g} deg camera): success in the last 20 "
        "trials and states",
        greedy=evaluation["success_rate"],
        greedy_trials=evaluation["trials"],
    )
    slice_info = plot_state_slice(
        out / "fig18.png",
        policy,
        scene,
        f"Method 2 on the {args.scene} stand-in after {args.trials} trials, "
        "x2 = x4 = x5 = 0\nlabel: state id, greedy primitive (* = by Eq. (3))",
    )
    return {
        **per_trial_payload(metrics),
        "success_rate": evaluation["success_rate"],
        "success_ci95": evaluation["success_ci95"],
        "eval": evaluation,
        "fig18": slice_info,
        "capacity": m2.check_capacity(cfg, metrics),
        "train_wall_seconds": train_wall,
        "config": cfg,
        "memory": args.memory,
        "paper": PAPER["method2"],
        "figures": ["fig18.png", "method2_learning.png"],
    }


def method1_slice(policy: M.Method1Policy, scene):
    """Owner slot of each cell of the ball-goal plane (-1: inside no ellipsoid)."""
    x1, x3, x = ball_goal_plane(scene)
    slot, inside = jax.jit(E.classify_batch)(policy.ells, x)
    return x1, x3, np.where(np.asarray(inside), np.asarray(slot), -1).reshape(x3.size, x1.size)


def run_method1(scene, params, cfg: M.Method1Config, args, out: Path) -> dict:
    t0 = time.perf_counter()
    log = M.record_vectors(
        scene,
        params,
        jax.random.fold_in(jax.random.PRNGKey(args.seed), 1),
        args.vectors,
        cfg.action_ticks,
    )
    built = M.build_from_log(scene, cfg, log)
    build_wall = time.perf_counter() - t0
    summary = M.summary(scene, cfg, built)
    starts = ev.make_starts(scene, params, args.eval_trials, args.seed + 1)
    evaluation = ev.evaluate(scene, params, starts, built.policy)
    x1, x3, labels = method1_slice(built.policy, scene)
    rank, actions = np.asarray(built.policy.ells.rank), np.asarray(built.policy.actions)
    texts = {
        k: f"{abbreviation(scene.primitive_names[actions[k]])}{rank[k]}" for k in np.unique(labels)
    }
    slice_info = state_map_figure(
        x1,
        x3,
        labels,
        texts,
        out / "fig8.png",
        f"Method 1 on the {args.scene} stand-in from {int(log.num_vectors)} logged vectors, x2 = x4 = x5 = 0\n"
        "label: primitive + stage (F1: forward, one transition from the goal); white: in no state",
        scene.feature_names[0] + " [px]",
        scene.feature_names[2] + " [px]",
    )
    log_info = {
        "runs": int(log.prim.shape[0]),
        "sampled_vectors": int(log.num_vectors),
        "ticks": int(log.ticks),
        "observed_share": float(np.asarray(log.observed)[np.asarray(log.running)].mean()),
        "goals": int(log.scored.sum()),
    }
    return {
        **summary,
        "log": log_info,
        "success_rate": evaluation["success_rate"],
        "success_ci95": evaluation["success_ci95"],
        "eval": evaluation,
        "fig8": slice_info,
        "build_wall_seconds": build_wall,
        "config": cfg,
        "paper": PAPER["method1"],
        "figures": ["fig8.png"],
    }


def main(argv=None) -> dict:
    args = parse(argv)
    started = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # The camera. The paper gives no angle for its real robot. Each method gets the angle of its own
    # section: method 2 (Fig. 18) the "narrow angle of view (65 deg)" (--fov), method 1 (Fig. 8) the
    # 36 deg of Simulation II, "determined so that they can roughly simulate the real world" (--method1-fov).
    scene, params = scene_with_fov(args.scene, args.fov, standin=True)
    scene1, params1 = (
        (scene, params)
        if args.method1_fov == args.fov
        else scene_with_fov(args.scene, args.method1_fov, standin=True)
    )
    cfg2 = build_config(args)
    cfg1 = M.Method1Config(action_ticks=args.action_ticks)
    common = {"scene": args.scene, "seed": args.seed, "eval_trials": args.eval_trials}
    # --memory is method 2's (method 1 keeps the paper's lost side); the paper's memory leaves
    # the saved part's spec as it was, so parts saved before the flag existed are reused.
    memory = {} if args.memory == "lost_side" else {"memory": args.memory}
    part2 = load_or_run(
        out / "parts" / "method2.json",
        {**common, "params": params, "method2": cfg2, "trials": args.trials, **memory},
        lambda: run_method2(memory_scene(args, scene, params), params, cfg2, args, out),
        args.fresh,
    )
    part1 = load_or_run(
        out / "parts" / "method1.json",
        {**common, "params": params1, "method1": cfg1, "vectors": args.vectors},
        lambda: run_method1(scene1, params1, cfg1, args, out),
        args.fresh,
    )
    payload = {
        "method2": part2,
        "method1": part1,
        "paper": PAPER,
        "scene": args.scene,
        "standin": True,
        "fov_deg": args.fov,
        "memory": args.memory,
        "method1_fov_deg": args.method1_fov,
        "params_method1": params1,
        "params": params,
        "seed": args.seed,
        "smoke": args.smoke,
        "figures": ["fig18.png", "method2_learning.png", "fig8.png"],
    }
    path = finish(out, payload, started)
    print(
        f"stand-in on {args.scene}: method 2 after {part2['trials']} trials: {part2['final_num_states']} states, "
        f"{part2['num_data']} data (paper 18, 151), greedy success {part2['success_rate']:.3f}; "
        f"method 1 from {part1['log']['sampled_vectors']} vectors: {part1['num_states']} states "
        f"{part1['states_per_stage']} (paper 10), success {part1['success_rate']:.3f} over "
        f"{part1['eval']['trials']} trials -> {path}"
    )
    return payload


if __name__ == "__main__":
    run_cli(main)
