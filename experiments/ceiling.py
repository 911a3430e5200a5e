"""The ceiling ladder: how well can anything do on this world, from full state down to the features?

    python -m experiments.ceiling [--scene paper] [--seed 0] [--trials 5000] [--smoke] [--out DIR]

Rungs, all on the same starts as Table 1 (`evaluation.make_starts(scene, params, trials,
seed)`), each with the failure taxonomy of `learning.evaluation` (goal, ball_out,
robot_out, timeout and its kinds timeout_loop / timeout_stuck / timeout_other):
  oracle                  the hand-written decision law of `learning.controllers` on the
                          true, current poses (full state)
  observation_controller  the same law on x1..x5, the visibility flags and the lost sides
                          (one tick late), with a small dead-reckoned memory of where the
                          ball and the goal posts are (`ObservationController`)
  observation_memoryless  the same law on the current sighting alone (no memory at all)
  fine_grid_q             tabular Q-learning (`learning.qlearning.train`, as Table 1's
                          previous_work) on a fine grid over x1..x5 + lost codes
                          (`methods.fine_grid`, `--levels` levels per feature at quantiles
                          of the features over fresh starts), `--q-budget` ticks at most
  repeat_forward          the floor: drive straight ahead every tick
  fine_grid_q_odometry    fine_grid_q on the odometry memory's vector (the memory table's kind):
                          a lost object's cell is its remembered features, cut at their own
                          quantiles (`--lost-levels`): a table's rung on that memory
A weak method sits far below the rungs above it; a hard world brings the oracle down too.
Each finished rung is saved under DIR/rungs/ at once; a rerun with the same settings
reuses it (so a killed run resumes), `--fresh` recomputes everything.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np

from experiments.common import base_parser, finish, positive_int, run_cli
from sensorseg_jax.learning import controllers as C
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning import qlearning as QL
from sensorseg_jax.learning.policy import RepeatPrimitive
from sensorseg_jax.methods import fine_grid as FG
from sensorseg_jax.params import ParamError, widened
from sensorseg_jax.results import load_or_run
from sensorseg_jax.rollouts import walked_starts
from sensorseg_jax.scenes import make_scene

CEILING_SCENES = ("paper",)  # scenes whose world and kinematics the controllers know
RUNGS = (
    "oracle",
    "observation_controller",
    "observation_memoryless",
    "law_last_seen",
    "law_efference",
    "law_odometry",
    "law_dead_reckoned",
    "fine_grid_q",
    "repeat_forward",
    "fine_grid_q_odometry",  # last: the other rungs keep their keys (rung_key)
)
# The memory rungs (issue 23): the decision law on a memory kind's sensor vector, with its push
# phase: a lost object's picture is read from its remembered features, through a camera without
# image edges (`ObservationController(memory=False, keep_push=True, memory_camera=...)`).
# Nothing of the scene's kinematics, but for dead_reckoned, the upper rung.
MEMORY_RUNGS = {f"law_{k}": k for k in ("last_seen", "efference", "odometry", "dead_reckoned")}
# The tabular rung on a memory: the fine grid with the remembered features' own cells.
GRID_MEMORY_RUNGS = {"fine_grid_q_odometry": "odometry"}
TAXONOMY = ("goal", "ball_out", "robot_out", "timeout_loop", "timeout_stuck", "timeout_other")
# Table 1 of the paper, drawn as reference lines (success from 5000 trials).
PAPER_TABLE1 = {"previous work (3^5 grid + Q)": 0.774, "proposed (method 1)": 0.833}
MEMORY = {
    "oracle": "push phase (1 flag); sees the true current poses",
    "observation_controller": "ball and both goal posts in its own frame, dead-reckoned from its own "
    "commands between sightings; wheel-speed model; last tick's motion; "
    "push phase (11 floats, 2 flags)",
    "observation_memoryless": "none: the current sighting only",
    **{
        name: f"the sensor vector's {kind} memory (sensing.memory) and the push phase (1 flag)"
        for name, kind in MEMORY_RUNGS.items()
    },
    "fine_grid_q": "the state it holds its primitive in (hold until the state changes)",
    "repeat_forward": "none",
    "fine_grid_q_odometry": "the odometry memory (sensing.memory) in its lost cells, and the "
    "state it holds its primitive in",
}


@dataclasses.dataclass(frozen=True)
class CeilingConfig:
    scene: str = "paper"
    trials: int = 5000
    val_trials: int = 1000
    levels: int = 6  # fine grid: levels per feature
    quantile_starts: int = 16384  # fresh starts whose features give the cut points
    # fine_grid_q_odometry: lost levels per feature, over the remembered features of starts
    # walked 0..memory_walk_ticks ticks by a random primitive (as method 1's lost views)
    lost_levels: int = 4
    memory_walk_ticks: int = 60
    law: C.LawConfig = C.LawConfig()
    # Q-learning on the fine grid: Table 1's previous_work settings, a 150M-tick cap and an
    # earlier stop when validation success stalls (QConfig's rule).
    fine_grid_q: QL.QConfig = QL.QConfig(
        budget_ticks=150_000_000, eval_every_ticks=16_384 * 250 * 5
    )
    params: tuple = ()  # (key, value) overrides of the scene's default params

    @staticmethod
    def smoke(scene: str = "paper", trials: int = 200) -> "CeilingConfig":
        q = QL.QConfig(
            num_envs=256,
            chunk_ticks=50,
            pool_size=512,
            budget_ticks=256 * 50 * 2,
            eval_every_ticks=256 * 50 * 2,
            val_trials=100,
        )
        return CeilingConfig(
            scene=scene,
            trials=trials,
            val_trials=100,
            levels=4,
            lost_levels=2,
            quantile_starts=1024,
            fine_grid_q=q,
        )


def scene_params(scene, overrides):
    """The scene's default params with `overrides` ((key, value) pairs; 'camera.fov_deg' for nested)."""
    params = scene.default_params()
    for key, value in overrides:
        head, _, rest = key.partition(".")
        if not hasattr(params, head):
            raise ParamError(f"--param {key}: {type(params).__name__} has no field {head!r}")
        if rest:
            sub = getattr(params, head)
            if not hasattr(sub, rest):
                raise ParamError(f"--param {key}: {type(sub).__name__} has no field {rest!r}")
            params = params.replace(**{head: sub.replace(**{rest: value})})
        else:
            params = params.replace(**{head: value})
    return params.validate() if hasattr(params, "validate") else params


def levels_type(text: str) -> int:
    """argparse type: levels per feature, an int >= 2."""
    value = positive_int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"{value} must be an int >= 2")
    return value


def rungs_type(text: str) -> tuple:
    """argparse type: comma-separated rung names."""
    names = tuple(r.strip() for r in text.split(",") if r.strip())
    unknown = [n for n in names if n not in RUNGS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"{text!r}: rungs are {', '.join(RUNGS)}")
    return names


def parse_param(text: str):
    if "=" not in text:
        raise ParamError(f"--param {text!r}: expected KEY=VALUE")
    key, value = text.split("=", 1)
    try:
        value = ast.literal_eval(value)
    except (ValueError, SyntaxError):
        pass  # a plain string
    return key.strip(), value


def rung_result(name, summary, wall, **extra):
    """The rung's record: name, success, the taxonomy as `failures`, and the rest."""
    return {
        "name": name,
        "success_rate": summary["success_rate"],
        "success_ci95": summary["success_ci95"],
        "failures": summary["taxonomy"],
        "trials": summary["trials"],
        "successes": summary["successes"],
        "mean_ticks_to_goal": summary["mean_ticks_to_goal"],
        "eval_ticks": summary["eval_ticks"],
        "memory": MEMORY[name],
        "wall_seconds": wall,
        **extra,
    }


def run_fine_grid_q(
    scene, params, cfg: CeilingConfig, key, starts, val_starts, seed, progress, lost_levels=0
):
    """Q-learn the fine grid; with `lost_levels` (a memory scene), over walked starts' lost
    views too."""
    k_cuts, k_train = jax.random.split(key)
    if lost_levels:
        sample, _ = walked_starts(scene, params, k_cuts, cfg.quantile_starts, cfg.memory_walk_ticks)
    else:
        sample = ev.make_starts(scene, params, cfg.quantile_starts, seed + 2_000_003)
    grid = FG.FineGrid.from_quantiles(sample.obs.x, sample.obs.visible, cfg.levels, lost_levels)
    policy_of = lambda q: FG.FineGridQPolicy(grid=grid, q=q)  # noqa: E731
    validate = lambda pol: ev.evaluate(scene, params, val_starts, pol)["success_rate"]  # noqa: E731
    q, log = QL.train(
        scene,
        params,
        lambda o: FG.fine_state(grid, o),
        grid.num_states,
        policy_of,
        cfg.fine_grid_q,
        k_train,
        validate,
        progress,
    )
    summary = ev.evaluate(scene, params, starts, policy_of(q))
    return summary, {
        "num_states": grid.num_states,
        "num_observed_states": grid.num_observed_states,
        "levels": cfg.levels,
        "cuts": np.asarray(grid.cuts).tolist(),
        **(
            {"lost_levels": lost_levels, "lost_cuts": np.asarray(grid.lost_cuts).tolist()}
            if lost_levels
            else {}
        ),
        "search_ticks": log["search_ticks"],
        "learning": log,
    }


def rung_key(seed: int, name: str):
    """The key of rung `name` (only fine_grid_q draws from it)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), 100 + RUNGS.index(name))


def rung_summary(
    name, scene, params, cfg: CeilingConfig, key, starts, val_starts, seed, progress=False
):
    """One rung on `starts`: (evaluation summary, extra record). `val_starts()` gives the
    validation starts (called by fine_grid_q only); `key` is `rung_key(seed, name)`."""
    if name == "oracle":
        return ev.evaluate(scene, params, starts, C.oracle_for_scene(scene, params, cfg.law)), {}
    if name in ("observation_controller", "observation_memoryless"):
        pol = C.ObservationController.for_scene(
            scene, params, cfg.law, memory=name == "observation_controller"
        )
        return ev.evaluate(scene, params, starts, pol), {}
    if name in MEMORY_RUNGS:
        from experiments.table1 import with_row_memory

        mem = with_row_memory(scene, params, MEMORY_RUNGS[name], seed)
        pol = C.ObservationController.for_scene(
            scene,
            params,
            cfg.law,
            memory=False,
            keep_push=True,
            memory_camera=widened(params.camera, 179.0),  # remembered features pass the edges
        )
        summary = ev.evaluate(mem, params, ev.make_starts(mem, params, cfg.trials, seed), pol)
        return summary, {"memory_fit_ticks": mem.memory_ticks}
    if name == "repeat_forward":
        return ev.evaluate(
            scene, params, starts, RepeatPrimitive(scene.primitive_names.index("forward"))
        ), {}
    if name == "fine_grid_q":
        return run_fine_grid_q(scene, params, cfg, key, starts, val_starts(), seed, progress)
    if name in GRID_MEMORY_RUNGS:
        from experiments.table1 import with_row_memory

        mem = with_row_memory(scene, params, GRID_MEMORY_RUNGS[name], seed)
        summary, extra = run_fine_grid_q(
            mem,
            params,
            cfg,
            key,
            ev.make_starts(mem, params, cfg.trials, seed),
            ev.make_starts(mem, params, cfg.val_trials, seed + 1_000_003),
            seed,
            progress,
            cfg.lost_levels,
        )
        return summary, {**extra, "memory_fit_ticks": mem.memory_ticks}
    raise ParamError(f"unknown rung {name!r}; rungs are {', '.join(RUNGS)}")


def run_rungs(
    cfg: CeilingConfig, seed: int, out: Path, fresh: bool = False, progress: bool = True, only=RUNGS
):
    """Run (or reload) every rung (of `only`); each finished rung is written at once."""
    from experiments.table1 import starts_digest

    scene = make_scene(cfg.scene)
    C.check_primitives(scene)
    params = scene_params(scene, cfg.params)
    drawn = {}

    def starts_of(kind):  # drawn on first use only: a rerun that reuses every rung draws nothing
        if kind not in drawn:
            if kind == "val":
                drawn["val"] = ev.make_starts(scene, params, cfg.val_trials, seed + 1_000_003)
            else:
                drawn["eval"] = ev.make_starts(scene, params, cfg.trials, seed)
                drawn["digest"] = starts_digest(drawn["eval"])
        return drawn[kind]

    rungs = []
    for name in RUNGS:
        if name not in only:
            continue
        key = rung_key(seed, name)

        def compute(name=name, key=key):
            t0 = time.perf_counter()
            summary, extra = rung_summary(
                name,
                scene,
                params,
                cfg,
                key,
                starts_of("eval"),
                lambda: starts_of("val"),
                seed,
                progress,
            )
            return {
                **rung_result(name, summary, time.perf_counter() - t0, **extra),
                "starts_digest": starts_of("digest"),
            }

        rung = load_or_run(
            out / "rungs" / f"{name}.json", {"rung": name, "cfg": cfg, "seed": seed}, compute, fresh
        )
        if progress:
            print(
                f"  {name:24s} {100 * rung['success_rate']:5.1f} %  {rung['failures']}  "
                f"({rung['wall_seconds']:.0f} s)",
                flush=True,
            )
        rungs.append(rung)
    return rungs


def ceiling_figure(rungs, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["name"] for r in rungs]
    y = np.arange(len(rungs))[::-1]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 0.9 * len(rungs) + 1.8), sharey=True)
    rate = np.array([r["success_rate"] for r in rungs])
    lo = np.array([r["success_ci95"][0] for r in rungs])
    hi = np.array([r["success_ci95"][1] for r in rungs])
    ax1.barh(y, 100 * rate, xerr=100 * np.stack([rate - lo, hi - rate]), color="#4c72b0", capsize=4)
    for yy, rr in zip(y, rate):
        ax1.text(100 * rr + 1.5, yy, f"{100 * rr:.1f} %", va="center", fontsize=9)
    styles = iter(["--", ":"])
    for label, value in PAPER_TABLE1.items():
        ax1.axvline(
            100 * value,
            color="grey",
            ls=next(styles),
            lw=1,
            label=f"paper: {label} {100 * value:.1f} %",
        )
    ax1.set_xlim(0, 112)
    ax1.set_yticks(y, names)
    ax1.set_xlabel("success % (95% CI)")
    ax1.legend(loc="lower right", fontsize=7)
    colours = {
        "goal": "#55a868",
        "ball_out": "#c44e52",
        "robot_out": "#dd8452",
        "timeout_loop": "#8172b3",
        "timeout_stuck": "#937860",
        "timeout_other": "#8c8c8c",
    }
    left = np.zeros(len(rungs))
    for kind in TAXONOMY:
        share = np.array([(r["failures"].get(kind) or 0) / r["trials"] for r in rungs])
        ax2.barh(y, 100 * share, left=100 * left, color=colours[kind], label=kind)
        left += share
    ax2.set_xlim(0, 100)
    ax2.set_xlabel("% of trials")
    ax2.legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=3, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(rungs, meta: str) -> str:
    lines = [
        "| rung | success % (95% CI) | goal | ball_out | robot_out | timeout: loop / stuck / other | wall s |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rungs:
        f = r["failures"]
        lo, hi = r["success_ci95"]
        lines.append(
            f"| {r['name']} | {100 * r['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] | {f['goal']} | "
            f"{f['ball_out']} | {f['robot_out']} | {f['timeout']}: {f['timeout_loop']} / "
            f"{f['timeout_stuck']} / {f['timeout_other']} | {r['wall_seconds']:.0f} |"
        )
    return "\n".join(lines) + f"\n\n{meta}\n"


def main(argv=None):
    parser = base_parser("ceiling", __doc__.split("\n\n")[0])
    parser.add_argument(
        "--scene",
        default="paper",
        choices=CEILING_SCENES,
        help="scene engine: the oracle reads the true poses from the paper scene's world "
        "(robot_xy, theta, ball_xy), the observation controller its kinematics",
    )
    parser.add_argument(
        "--trials",
        type=positive_int,
        default=None,
        help="evaluation trials per rung, the Table 1 starts (default 5000; 200 with --smoke)",
    )
    parser.add_argument(
        "--levels",
        type=levels_type,
        default=None,
        help="fine grid: levels per feature (default 6; 4 with --smoke)",
    )
    parser.add_argument(
        "--lost-levels",
        type=levels_type,
        default=None,
        help="fine_grid_q_odometry: levels per remembered feature of a lost object (default 4)",
    )
    parser.add_argument(
        "--q-budget",
        type=positive_int,
        default=None,
        metavar="TICKS",
        help="fine grid Q-learning: most env-ticks of learning (default 150M; it may stop "
        "earlier when validation success stalls)",
    )
    parser.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scene param (repeatable), e.g. --param walls=True "
        "--param ball_decay_period=1.0 --param camera.fov_deg=65",
    )
    parser.add_argument(
        "--rungs",
        type=rungs_type,
        default=RUNGS,
        help="comma-separated rungs to run (for probes; results.json lists only these)",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="recompute rungs even if saved ones match"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress output")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    cfg = CeilingConfig.smoke(args.scene) if args.smoke else CeilingConfig(scene=args.scene)
    if args.trials is not None:
        cfg = dataclasses.replace(cfg, trials=args.trials)
    if args.levels is not None:
        cfg = dataclasses.replace(cfg, levels=args.levels)
    if args.lost_levels is not None:
        cfg = dataclasses.replace(cfg, lost_levels=args.lost_levels)
    if args.q_budget is not None:
        cfg = dataclasses.replace(
            cfg, fine_grid_q=cfg.fine_grid_q.replace(budget_ticks=args.q_budget)
        )
    if args.param:
        cfg = dataclasses.replace(cfg, params=tuple(parse_param(p) for p in args.param))
    scene_params(
        make_scene(cfg.scene), cfg.params
    )  # a bad --param fails here, before anything runs
    cfg.fine_grid_q.validate()
    rungs = run_rungs(cfg, args.seed, args.out, args.fresh, not args.no_progress, args.rungs)
    args.out.mkdir(parents=True, exist_ok=True)
    total = time.perf_counter() - started
    payload = {
        "rungs": rungs,
        "config": cfg,
        "seed": args.seed,
        "smoke": args.smoke,
        "budgets": {
            "trials": cfg.trials,
            "val_trials": cfg.val_trials,
            "fine_grid_q_budget_ticks": cfg.fine_grid_q.budget_ticks,
            "fine_grid_q_search_ticks": next(
                (r["search_ticks"] for r in rungs if r["name"] == "fine_grid_q"), None
            ),
            "trial_ticks": int(scene_params(make_scene(cfg.scene), cfg.params).trial_ticks),
        },
        "wall_seconds": {r["name"]: r["wall_seconds"] for r in rungs},
        "paper_table1": PAPER_TABLE1,
        "total_wall_seconds": total,
    }
    path = finish(args.out, payload, started)
    meta = json.loads(path.read_text())
    note = (
        f"Scene `{cfg.scene}`{' with ' + ', '.join(f'{k}={v}' for k, v in cfg.params) if cfg.params else ''}, "
        f"seed {args.seed}, {cfg.trials} trials per rung, {total:.0f} s wall on {meta['device']['kind']} "
        f"({meta['device']['cpu_count']} CPUs), commit {meta['commit']}."
    )
    ceiling_figure(
        rungs,
        args.out / "ceiling.png",
        f"Ceiling ladder: scene {cfg.scene}, seed {args.seed}, "
        f"{cfg.trials} trials per rung, commit {meta['commit']}",
    )
    (args.out / "ceiling.md").write_text(markdown(rungs, note))
    print((args.out / "ceiling.md").read_text())
    print(f"wrote {path}")


if __name__ == "__main__":
    run_cli(main)
