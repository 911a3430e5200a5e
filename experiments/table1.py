"""Table 1 of the paper, reproduced: hand-designed Q-learning vs method 1 vs fixed action length.

    python -m experiments.table1 [--scene paper] [--seed 0] [--trials 5000] [--smoke] [--out DIR]
                                 [--memory odometry] [--memory-only]

Rows (all evaluated on the same `--trials` starts drawn from `--seed`):
  previous_work  the 3^5 hand-designed grid + Q-learning (Asada et al. 1995a)
  proposed       method 1, actions repeated until the target zone (up to action_ticks)
  fixed_length   method 1 with a fixed action length of one 33 ms tick
  proposed_plus  beyond the paper: the proposed row's own states, each state's primitive
                 chosen by trial (`methods.action_search`); its search ticks count the
                 construction and every tick of the search
  fixed_length_plus  the same search over the fixed_length row's states
Beside them, the memory table (beyond the paper, issue 23): previous_work, proposed,
fixed_length and proposed_plus again, with `--memory KIND` in the sensor vector
(`sensing.memory`; default odometry, lost_side: none). The grid gets bins of the memory,
method 1 lost-view states over it; the memory's own experience counts in the search ticks.
Each finished row is saved under DIR/rows/ at once; a rerun with the same settings
reuses it (so a killed run resumes), `--fresh` recomputes everything. The rows run side by
side, one process per core with one XLA thread each (`--workers`, default one per core);
`--workers 1` runs them one after another in this process. The numbers are the same.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import time
from pathlib import Path

import jax
import numpy as np

from experiments.common import base_parser, finish, nonneg_int, positive_int, run_cli
from sensorseg_jax import timing as TM
from sensorseg_jax._xla import (
    enable_compilation_cache,
    one_core_pool,
    one_xla_thread_here,
    worker_count,
)
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning import qlearning as QL
from sensorseg_jax.learning.policy import EpsilonPolicy
from sensorseg_jax.methods import action_search as AS
from sensorseg_jax.methods import grid as G
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.params import ParamError, widened
from sensorseg_jax.plotting.states import table1_figure
from sensorseg_jax.results import load_or_run
from sensorseg_jax.scenes import make_scene, scene_names
from sensorseg_jax.scenes.memory import memory_key, with_memory
from sensorseg_jax.sensing import memory as MEM
from sensorseg_jax.sensing.camera import seen_through

PAPER = {
    "previous_work": {"num_states": 243, "search_ticks": 500_000_000, "success_rate": 0.774},
    "proposed": {"num_states": 33, "search_ticks": 41_000_000, "success_rate": 0.833},
    # The paper gives no figures for this row, only "about half" of the previous work's
    # states and search time and a success rate "not improved" over 77.4 %.
    "fixed_length": {
        "num_states": 121,
        "search_ticks": 250_000_000,
        "success_rate": None,
        "note": "about half of 243 states and of 500M ticks; success not better than 77.4 %",
    },
}
METHODS = ("previous_work", "proposed", "fixed_length", "proposed_plus", "fixed_length_plus")
PAPER_METHODS = METHODS[:3]  # the paper's rows; the others go beyond it
SEARCHED = {
    "proposed_plus": "proposed",
    "fixed_length_plus": "fixed_length",
}  # row -> the row it searches


def sections_of(method: str) -> set:
    """The Table1Config fields named after rows that `method` reads: its own, and for a
    searched row the searched row's and the search's (`proposed_plus`)."""
    return {method} | ({SEARCHED[method], "proposed_plus"} if method in SEARCHED else set())


LONGEST_FIRST = ("previous_work", "fixed_length_plus", "proposed_plus", "fixed_length", "proposed")
# Beyond the paper (issue 23): the rows run again with memory in the sensor vector, beside the
# paper's table. `--memory KIND` picks the kind; lost_side gives the paper's table alone.
MEMORY_METHODS = ("previous_work", "proposed", "fixed_length", "proposed_plus")
DEFAULT_MEMORY = "odometry"


def with_row_memory(scene, params, kind: str, seed: int):
    """The scene a memory row runs on (`kind` lost_side: the scene itself)."""
    return with_memory(scene, MEM.MemoryConfig(kind=kind), params, memory_key(seed))


@dataclasses.dataclass(frozen=True)
class WorldReadings:
    """Overrides of the scene's world readings (None: the scene's default; docs/readings.md)."""

    ball_decay_period: float | None = None  # s the ball's speed takes to fall by x0.8
    walls: bool | None = None  # walled field instead of an open one
    trial_ticks: int | None = None  # time limit of a trial
    fov_deg: float | None = None  # the camera's horizontal angle (deg), its image width kept
    # The wide-view test (issue 22, experiments.wide_view): the robot sees through a camera of
    # this horizontal angle (deg), its focal length kept and the image widened
    # (`params.widened`), while learning and in evaluation. The evaluation starts stay the
    # scene camera's (Table 1's poses, drawn at 36 deg), their first view re-projected
    # (`starts`). None: the scene's camera (Table 1, bit-identical).
    view_deg: float | None = None

    def __post_init__(self):
        for name in ("fov_deg", "view_deg"):
            v = getattr(self, name)
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < 180):
                raise ParamError(f"{name}={v!r} must be a view angle in degrees in (0, 180)")

    def apply(self, params):
        changes = {
            k: v
            for k, v in dataclasses.asdict(self).items()
            if v is not None and k not in ("view_deg", "fov_deg")
        }
        params = params.replace(**changes) if changes else params
        if self.fov_deg is not None:
            params = params.replace(camera=params.camera.replace(fov_deg=float(self.fov_deg)))
        return (
            params
            if self.view_deg is None
            else params.replace(camera=widened(params.camera, self.view_deg))
        )

    def starts(self, scene, num_trials: int, seed: int):
        """`evaluation.make_starts` under these readings. With view_deg set, the poses are drawn
        without it (the scene camera's: Table 1's poses with the same key) and their first
        observation is re-projected through the widened camera (`camera.seen_through`)."""
        params = self.apply(scene.default_params()).validate()
        if self.view_deg is None:
            return ev.make_starts(scene, params, num_trials, seed)
        drawn = dataclasses.replace(self, view_deg=None).apply(scene.default_params()).validate()
        starts = ev.make_starts(scene, drawn, num_trials, seed)
        return (
            starts if params == drawn else seen_through(scene, starts, params)
        )  # the scene's own angle: as drawn


@dataclasses.dataclass(frozen=True)
class Table1Config:
    scene: str = "paper"
    world: WorldReadings = WorldReadings()
    # Run-time randomness of every row's policy (the reading "how loops are handled",
    # docs/readings.md): a random primitive on this share of ticks; 0 = greedy.
    eval_epsilon: float = 0.0
    trials: int = 5000
    val_trials: int = 1000
    proposed: M.Method1Config = M.Method1Config()
    # One-tick actions: starts from an exploration run (random resets are almost never one
    # tick from the goal: 0 goals in 2.1M one-tick rollouts from resets).
    fixed_length: M.Method1Config = M.Method1Config(
        action_ticks=1, max_stages=30, explore_envs=16384
    )
    previous_work: QL.QConfig = QL.QConfig()
    # Beyond the paper: the proposed (fixed_length) row's states with their primitives chosen
    # by trial; the same search config serves both rows.
    proposed_plus: AS.SearchConfig = AS.SearchConfig()
    # Memory rows (issue 23): method 1 builds lost-view states over the memory
    # (`Method1Config.lost_views="states"`) from starts walked up to this many ticks.
    memory_walk_ticks: int = 60

    @staticmethod
    def smoke(scene: str = "paper", trials: int = 200) -> "Table1Config":
        m1 = M.Method1Config(
            rollouts_per_stage=2048, max_stages=3, coverage_samples=1024, lost_rollouts=1024
        )
        return Table1Config(
            scene=scene,
            trials=trials,
            val_trials=100,
            proposed=m1,
            fixed_length=dataclasses.replace(
                m1, action_ticks=1, explore_envs=512, explore_ticks=50
            ),
            previous_work=QL.QConfig(
                num_envs=256,
                chunk_ticks=50,
                pool_size=512,
                budget_ticks=256 * 50 * 2,
                eval_every_ticks=256 * 50,
            ),
            proposed_plus=AS.SearchConfig(trials=32),
            memory_walk_ticks=10,
        )


def starts_digest(starts) -> str:
    leaves = [np.asarray(x) for x in jax.tree.leaves(starts)]
    h = hashlib.sha256()
    for leaf in leaves:
        h.update(leaf.tobytes())
    return h.hexdigest()[:16]


def with_epsilon(scene, policy, epsilon: float):
    """The policy a row is evaluated with: its own, with `epsilon` random primitives."""
    return (
        EpsilonPolicy(base=policy, epsilon=epsilon, num_primitives=scene.num_primitives)
        if epsilon
        else policy
    )


def run_previous_work(scene, params, cfg: Table1Config, key, starts, val_starts, progress):
    th = G.GridThresholds.thirds()
    bins = scene.memory_kind != "lost_side"  # memory: the designer's bins of it
    num_states = G.NUM_MEMORY_STATES if bins else G.NUM_STATES
    policy_of = lambda q: with_epsilon(  # noqa: E731
        scene, G.GridQPolicy(thresholds=th, q=q, memory_bins=bins), cfg.eval_epsilon
    )
    validate = lambda pol: ev.evaluate(scene, params, val_starts, pol)["success_rate"]  # noqa: E731
    with TM.phase("q_learning"):
        q, log = QL.train(
            scene,
            params,
            lambda o: G.grid_state(th, o, bins),
            num_states,
            policy_of,
            cfg.previous_work,
            key,
            validate,
            progress,
            easiness=G.easiness,
        )
    with TM.phase("evaluation"):
        result = ev.evaluate(scene, params, starts, policy_of(q))
    return {
        "num_states": G.NUM_OBSERVED_STATES,
        "num_states_with_lost": num_states,
        "search_ticks": log["search_ticks"],
        **result,
        "learning": log,
    }


def run_method1(
    scene, params, m1cfg: M.Method1Config, key, starts, progress, eval_epsilon: float = 0.0
):
    with TM.phase("construction"):
        built = M.build(scene, params, m1cfg, key, progress)
        summary = M.summary(scene, m1cfg, built)
    with TM.phase("evaluation"):
        result = ev.evaluate(
            scene,
            params,
            starts,
            with_epsilon(scene, built.policy.compact(), eval_epsilon),
            shrink=True,
        )
    return {
        "num_states": summary["num_states"],
        "search_ticks": summary["search_ticks"],
        **result,
        "construction": {
            k: v for k, v in summary.items() if k not in ("num_states", "search_ticks")
        },
    }


def run_searched(scene, params, cfg: Table1Config, m1cfg: M.Method1Config, key, starts, progress):
    """A method 1 row's construction (its config and key: the same states), then each state's
    primitive chosen by trial on starts drawn from `key` (not the evaluation's)."""
    with TM.phase("construction"):
        built = M.build(scene, params, m1cfg, key, progress)
        summary = M.summary(scene, m1cfg, built)
    with TM.phase("action_search"):
        policy, log = AS.search_method1_actions(
            scene,
            params,
            built.policy.compact(),
            jax.random.fold_in(key, 0xAC7),
            cfg.proposed_plus,
            progress,
        )
        names = scene.primitive_names
        log["changes"] = [
            {**c, "from": names[c["from"]], "to": names[c["to"]]} for c in log["changes"]
        ]
    with TM.phase("evaluation"):
        result = ev.evaluate(
            scene, params, starts, with_epsilon(scene, policy, cfg.eval_epsilon), shrink=True
        )
    return {
        "num_states": summary["num_states"],
        "search_ticks": summary["search_ticks"] + log["search_ticks"],
        **result,
        "construction": {
            k: v for k, v in summary.items() if k not in ("num_states", "search_ticks")
        },
        "construction_ticks": summary["search_ticks"],
        "action_search": log,
        "lost_actions_searched": [names[a] for a in np.asarray(policy.lost_actions)],
    }


def _memory_config(cfg: Table1Config) -> Table1Config:
    """The config under memory: method 1's rows build lost-view states over the memory."""
    lost = lambda m: dataclasses.replace(  # noqa: E731
        m, lost_views="states", lost_walk_ticks=cfg.memory_walk_ticks
    )
    return dataclasses.replace(
        cfg, proposed=lost(cfg.proposed), fixed_length=lost(cfg.fixed_length)
    )


def _row_compute(
    cfg: Table1Config, seed: int, method: str, progress: bool = False, memory: str = "lost_side"
):
    """One row from scratch (the starts are redrawn from `seed`: the same in every process).
    `memory`: the row under that memory kind (the memory table); lost_side: the paper's row."""
    scene = make_scene(cfg.scene)
    params = cfg.world.apply(scene.default_params()).validate()
    t0 = time.perf_counter()
    if memory != "lost_side" and cfg.world.view_deg is not None:
        raise ParamError("a memory row with view_deg set is not supported (wide view: lost_side)")
    with TM.PhaseTimer() as timer:  # timing: compile vs run seconds, per phase
        if memory != "lost_side":
            with TM.phase("memory_fit"):  # the odometry model's fit: this row's time too
                scene = with_row_memory(scene, params, memory, seed)
            cfg = _memory_config(cfg)
        starts = cfg.world.starts(scene, cfg.trials, seed)
        key = jax.random.fold_in(jax.random.PRNGKey(seed), METHODS.index(method))
        if method == "previous_work":
            val_starts = cfg.world.starts(scene, cfg.val_trials, seed + 1_000_003)
            row = run_previous_work(scene, params, cfg, key, starts, val_starts, progress)
        elif method in SEARCHED:  # the searched row's key and config: its states are that row's
            base = SEARCHED[method]
            key = jax.random.fold_in(jax.random.PRNGKey(seed), METHODS.index(base))
            row = run_searched(scene, params, cfg, getattr(cfg, base), key, starts, progress)
        else:
            row = run_method1(
                scene, params, getattr(cfg, method), key, starts, progress, cfg.eval_epsilon
            )
    if memory != "lost_side":
        fit = scene.memory_ticks  # the memory's own experience is search time too
        row = {
            "memory": memory,
            **row,
            "search_ticks": row["search_ticks"] + fit,
            "memory_fit_ticks": fit,
        }
    return {
        "method": method,
        **row,
        "wall_seconds": time.perf_counter() - t0,
        "starts_digest": starts_digest(starts),
        "timing": timer.summary(),
        "process": os.getpid(),
    }


def _row_spec(cfg: Table1Config, seed: int, method: str, memory: str) -> dict:
    spec = {"method": method, "cfg": cfg, "seed": seed}
    return spec if memory == "lost_side" else {**spec, "memory": memory}


def _row_path(out: Path, method: str, memory: str) -> Path:
    return out / "rows" / (f"{method}.json" if memory == "lost_side" else f"{memory}/{method}.json")


def _row_call(cfg, seed, method, memory, progress):
    if memory == "lost_side":  # (the paper's rows: the call as it always was)
        return _row_compute(cfg, seed, method, progress=progress)
    return _row_compute(cfg, seed, method, progress=progress, memory=memory)


def _row_job(cfg: Table1Config, seed: int, method: str, memory: str, path: Path, fresh: bool):
    """A worker's row: computed and written at once (or reloaded when saved with these settings)."""
    TM.compile_totals()  # this process's compile seconds are recorded from here on
    return load_or_run(
        path,
        _row_spec(cfg, seed, method, memory),
        lambda: _row_call(cfg, seed, method, memory, False),
        fresh,
    )


def run_rows(
    cfg: Table1Config,
    seed: int,
    out: Path,
    fresh: bool = False,
    progress: bool = True,
    workers: int = 1,
    memory: str = "lost_side",
    paper_table: bool = True,
    methods: tuple[str, ...] = METHODS,
):
    """Run (or reload) every row; each finished row is written at once. With a `memory` kind
    other than lost_side, the MEMORY_METHODS rows run again under it (the memory table);
    `paper_table=False` runs the memory table alone; `methods` are the rows of the paper's table
    (PAPER_METHODS: the paper's three alone).
    Returns (the paper's table rows, the memory table rows: [] for lost_side).

    workers > 1 runs the rows side by side in that many processes, each on its own core with
    one XLA thread (`one_core_pool`): less wall time on a multi-core CPU, and the numbers of
    one XLA thread (the CLI's --workers 1 pins itself to match; a caller whose JAX runs more
    threads may see other low bits in the construction's sums). The longest rows go first.
    """
    from tqdm.auto import tqdm

    jobs = [(m, "lost_side") for m in methods] if paper_table else []
    if memory != "lost_side":
        jobs += [(m, memory) for m in MEMORY_METHODS]
    n = worker_count(workers, len(jobs))
    make_bar = functools.partial(
        tqdm, total=len(jobs), desc="Table 1", unit="row", disable=not progress
    )
    done = {}
    if n == 1:
        bar = make_bar()
        for method, mem in jobs:
            bar.set_postfix(row=method if mem == "lost_side" else f"{method} ({mem})")
            done[method, mem] = load_or_run(
                _row_path(out, method, mem),
                _row_spec(cfg, seed, method, mem),
                lambda method=method, mem=mem: _row_call(cfg, seed, method, mem, progress),
                fresh,
            )
            bar.update(1)
    else:
        from concurrent.futures import as_completed

        # Longest first (measured: previous_work ~ fixed_length > proposed), so the rows finish
        # together; a memory row after its paper row.
        order = sorted(jobs, key=lambda j: (LONGEST_FIRST.index(j[0]), j[1] != "lost_side"))
        with one_core_pool(n) as pool:
            futures = {  # submitted before the bar starts its thread: the workers can fork
                pool.submit(_row_job, cfg, seed, m, mem, _row_path(out, m, mem), fresh): (m, mem)
                for m, mem in order
            }
            bar = make_bar()
            bar.set_postfix(workers=n)
            for future in as_completed(futures):
                done[futures[future]] = future.result()
                bar.set_postfix(workers=n, done=futures[future][0])
                bar.update(1)
    bar.close()
    return [done[j] for j in jobs if j[1] == "lost_side"], [
        done[j] for j in jobs if j[1] != "lost_side"
    ]


def markdown(rows, meta: str) -> str:
    lines = [
        "| system | states (ours / paper) | search ticks (ours / paper) | success % (ours, 95% CI / paper) |",
        "|---|---|---|---|",
    ]
    for r in rows:
        p = PAPER.get(r["method"], {"success_rate": None})
        paper_rate = "—" if p["success_rate"] is None else f"{100 * p['success_rate']:.1f}"
        if r["method"] not in PAPER:  # beyond the paper
            paper_states, paper_ticks = "—", "—"
        elif r["method"] == "fixed_length":
            paper_states, paper_ticks, paper_rate = (
                "≈121 (about half)",
                "≈250M (about half)",
                "≤ 77.4",
            )
        else:
            paper_states, paper_ticks = str(p["num_states"]), f"{p['search_ticks'] / 1e6:.0f}M"
        lo, hi = r["success_ci95"]
        lines.append(
            f"| {r['method']} | {r['num_states']} / {paper_states} | "
            f"{r['search_ticks'] / 1e6:.1f}M / {paper_ticks} | "
            f"{100 * r['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] / {paper_rate} |"
        )
    return "\n".join(lines) + f"\n\n{meta}\n"


def failures_text(r) -> str:
    f = r.get("failures", {})
    return " / ".join(str(f.get(k, 0)) for k in ("ball_out", "robot_out", "timeout"))


def memory_markdown(rows, kind: str) -> str:
    """The memory table: the rows under `kind`, states counted the paper's way with the
    lost-view states beside them, and how the trials fail."""
    lines = [
        f"Under memory `{kind}` (beyond the paper; the paper's rows above keep lost_side):",
        "",
        "| system | states in view (+ lost-view) | search ticks | success % (95% CI) | "
        "ball out / robot out / time-out |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = r["success_ci95"]
        extra = (
            r["construction"]["num_lost_view_states"]
            if "construction" in r
            else r["num_states_with_lost"] - r["num_states"]
        )
        lines.append(
            f"| {r['method']} | {r['num_states']} (+ {extra}) | {r['search_ticks'] / 1e6:.1f}M | "
            f"{100 * r['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] | {failures_text(r)} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None):
    parser = base_parser("table1", __doc__.split("\n\n")[0])
    parser.add_argument("--scene", default="paper", choices=scene_names(), help="scene engine")
    parser.add_argument(
        "--trials",
        type=positive_int,
        default=None,
        help="evaluation trials per row (default 5000; 200 with --smoke)",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="recompute rows even if saved ones match"
    )
    parser.add_argument(
        "--easy-missions",
        type=nonneg_int,
        default=0,
        metavar="TICKS",
        help="Q-learning baseline learns from easy missions (near ball and goal first), "
        "widening to all starts over this many ticks; 0 = off",
    )
    parser.add_argument(
        "--workers",
        type=nonneg_int,
        default=0,
        help="processes running the rows side by side, each on its own core with one XLA "
        "thread (0: one per available core, at most 3; 1: one after another in this process, on "
        "one core, with per-row progress bars). The numbers are the same either way",
    )
    parser.add_argument(
        "--memory",
        default=DEFAULT_MEMORY,
        choices=MEM.KINDS,
        help="memory in the sensor vector for the second table (beyond the paper: the rows "
        f"{', '.join(MEMORY_METHODS)} run again under it; docs/readings.md, Memory). lost_side: "
        "the paper's own memory, the paper's table alone. dead_reckoned reads the scene's "
        "kinematics: an upper rung, not a method's memory",
    )
    parser.add_argument(
        "--memory-only",
        action="store_true",
        help="run the memory table alone (for more seeds: the paper's table is not run)",
    )
    parser.add_argument(
        "--paper-only",
        action="store_true",
        help="the paper's three rows alone (previous_work, proposed, fixed_length), no memory "
        "table; written to results/table1_paper unless --out is given",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    args = parser.parse_args(argv)
    if args.memory_only and args.memory == "lost_side":
        parser.error("--memory-only needs a --memory kind other than lost_side")
    if args.paper_only and args.memory_only:
        parser.error("--paper-only and --memory-only exclude each other")
    if args.paper_only:
        args.memory = "lost_side"
        if args.out == parser.get_default("out"):
            args.out = args.out.parent / "table1_paper"
    started = time.perf_counter()
    if args.workers == 1:  # a worker's one XLA thread here too: the same bits (sensorseg_jax._xla)
        one_xla_thread_here()
    cache = enable_compilation_cache()  # SENSORSEG_JAX_CACHE=off disables it
    TM.compile_totals()  # from here on, compile seconds are recorded (results.json `compile_seconds`)
    cfg = Table1Config.smoke(args.scene) if args.smoke else Table1Config(scene=args.scene)
    if args.trials is not None:
        cfg = dataclasses.replace(cfg, trials=args.trials)
    if args.easy_missions:
        cfg = dataclasses.replace(
            cfg, previous_work=dataclasses.replace(cfg.previous_work, easy_ticks=args.easy_missions)
        )
    rows, memory_rows = run_rows(
        cfg,
        args.seed,
        args.out,
        args.fresh,
        not args.no_progress,
        args.workers,
        args.memory,
        paper_table=not args.memory_only,
        methods=PAPER_METHODS if args.paper_only else METHODS,
    )
    args.out.mkdir(parents=True, exist_ok=True)
    if rows:
        table1_figure(rows, PAPER, args.out / "table1.png")
    if memory_rows:
        table1_figure(memory_rows, {}, args.out / "table1_memory.png")
    total = time.perf_counter() - started
    everything = rows + memory_rows
    payload = {
        "rows": rows,
        "memory": {"kind": args.memory, "methods": list(MEMORY_METHODS), "rows": memory_rows},
        "paper": PAPER,
        "config": cfg,
        "seed": args.seed,
        "smoke": args.smoke,
        "total_wall_seconds": total,
        "compilation_cache": None if cache is None else str(cache),
        "workers": worker_count(args.workers, len(everything)),
        # this process's compile time, plus the rows' own where they ran in worker processes
        "compile_seconds": TM.compile_seconds_between(0.0, time.time())
        + sum(
            r["timing"]["compile_s"]
            for r in everything
            if r.get("process") not in (None, os.getpid())
        ),
    }
    path = finish(args.out, payload, started)
    meta = json.loads(path.read_text())
    where = (
        f"Scene `{cfg.scene}`, seed {args.seed}, {cfg.trials} trials "
        f"per row, {total:.0f} s wall on {meta['device']['kind']} "
        f"({meta['device']['cpu_count']} CPUs), commit {meta['commit']}."
    )
    (args.out / "table1.md").write_text(
        (markdown(rows, where) if rows else where + "\n")
        + ("\n" + memory_markdown(memory_rows, args.memory) if memory_rows else "")
    )
    print((args.out / "table1.md").read_text())
    print(f"wrote {path}")


if __name__ == "__main__":
    run_cli(main)
