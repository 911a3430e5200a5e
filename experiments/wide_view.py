"""The wide-view test (issue 22): every Table 1 row and the ceiling ladder's rungs, seen through wider views.

    python -m experiments.wide_view [--views 36,90,150] [--seed 0] [--trials 2000] [--smoke]
                                    [--out results/wide_view] [--fresh] [--rows ...] [--rungs ...] [--fine-grid]

It tells "the method cannot see" from "the method cannot use what it sees". For each view
angle W the camera keeps the 36 deg camera's focal length and its image is widened
(`params.widened`: image_width = 512 tan(W/2) / tan(18 deg), the height unchanged), so every
feature keeps its scale and an object inside both views has the same x1..x5 in both.

- Starts. The paper scene's reset rejects poses where the ball or the goal is out of view, so
  the starts depend on the camera. The evaluation starts (and the baseline's validation starts)
  are therefore Table 1's: drawn with the 36 deg camera from `--seed` exactly as
  `experiments.table1` draws them, and their first observation re-projected through the wide
  camera (`table1.WorldReadings.starts`, `camera.seen_through`). The poses are the same at every
  view; results.json records each view's pose digest (the same) and observation digest.
- Learning. Each row is built / trained with the wide view (`WorldReadings(view_deg=W)`), with
  Table 1's config and key (`table1._row_compute`): it sees through the wide camera while
  learning too, and its learning resets are drawn with that camera (ball and goal in the wide
  view), as any run with that camera would draw them. The hand-designed grid of previous_work
  keeps its thresholds in pixels (thirds of the nominal ranges): the same grid, so its outer
  x2 / x4 cells take in what the wider image adds.
- Rows: every name in `experiments.table1.METHODS`, read when the run starts (rows added there
  are included). Rungs: the ladder's (`experiments.ceiling.rung_summary`), on the same starts,
  with the wide camera's params (the observation controllers read the wide camera's width;
  fine_grid_q takes its cut points from the features of fresh starts seen through it).
- Each cell (view x row / rung) reports success with its 95% CI, states, search ticks and the
  failure taxonomy (goal, ball_out, robot_out, timeout and its kinds loop / stuck / other).
  Each finished cell is saved under OUT/cells/ at once (`results.load_or_run`): a killed run
  resumes; `--fresh` recomputes. Writes OUT/results.json, wide_view.md and wide_view.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from experiments import ceiling as CL
from experiments import table1 as T1
from experiments.common import base_parser, finish, positive_int, run_cli
from sensorseg_jax._xla import enable_compilation_cache
from sensorseg_jax.results import load_or_run
from sensorseg_jax.scenes import make_scene

DEFAULT_VIEWS = (36.0, 90.0, 150.0)
SCENE = "paper"  # the ladder's controllers know this scene's world; the camera model is its own
# fine_grid_q (tabular Q on the 6^5 grid, up to 150M ticks) is behind --fine-grid: it cost 536 s at 36 deg
# (2000 trials, one core shared with other jobs), against 9-40 s for each of the other rungs. The
# tabular rung on the odometry memory (issue 23) is the memory table's; `--rungs` can name it.
FINE_GRID_RUNGS = ("fine_grid_q", "fine_grid_q_odometry")
DEFAULT_RUNGS = tuple(r for r in CL.RUNGS if r not in FINE_GRID_RUNGS)
TAXONOMY = (
    "goal",
    "ball_out",
    "robot_out",
    "timeout",
    "timeout_loop",
    "timeout_stuck",
    "timeout_other",
)


def views_type(text: str) -> tuple:
    """argparse type: comma-separated distinct view angles in degrees, each in (0, 180)."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(
            f"{text!r}: give comma-separated view angles in degrees, e.g. 36,90,150"
        )
    views = []
    for p in parts:
        try:
            v = float(p)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{p!r} is not a number of degrees") from None
        if not np.isfinite(v) or not 0 < v < 180:
            raise argparse.ArgumentTypeError(f"{p} must be a view angle in (0, 180) degrees")
        views.append(v)
    if len(set(views)) != len(views):
        raise argparse.ArgumentTypeError(f"{text!r} has duplicate views")
    return tuple(views)


def rows_type(text: str) -> tuple:
    """argparse type: comma-separated Table 1 rows (the names in table1.METHODS now)."""
    names = tuple(r.strip() for r in text.split(",") if r.strip())
    unknown = [n for n in names if n not in T1.METHODS]
    if unknown or not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text!r}: rows are {', '.join(T1.METHODS)}")
    return names


def rungs_type(text: str) -> tuple:
    """argparse type: comma-separated ladder rungs, or 'none'."""
    if text.strip() == "none":
        return ()
    names = tuple(r.strip() for r in text.split(",") if r.strip())
    unknown = [n for n in names if n not in CL.RUNGS]
    if unknown or not names or len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"{text!r}: rungs are {', '.join(CL.RUNGS)} (or none)")
    return names


def view_label(view: float) -> str:
    return f"{view:g}"


@dataclasses.dataclass(frozen=True)
class WideViewConfig:
    table1: T1.Table1Config = T1.Table1Config(trials=2000)
    ladder: CL.CeilingConfig = CL.CeilingConfig(trials=2000)

    @staticmethod
    def make(trials: int, smoke: bool) -> "WideViewConfig":
        t1 = T1.Table1Config.smoke(SCENE) if smoke else T1.Table1Config(scene=SCENE)
        ladder = CL.CeilingConfig.smoke(SCENE) if smoke else CL.CeilingConfig(scene=SCENE)
        return WideViewConfig(
            table1=dataclasses.replace(t1, trials=trials),
            ladder=dataclasses.replace(ladder, trials=trials, val_trials=t1.val_trials),
        )

    def at(self, view: float) -> T1.Table1Config:
        """Table 1's config seen through `view` degrees."""
        return dataclasses.replace(
            self.table1, world=dataclasses.replace(self.table1.world, view_deg=float(view))
        )


def cell_record(kind: str, name: str, view: float, raw: dict) -> dict:
    """One cell in the common shape of rows and rungs (`raw`: the row's or rung's own record)."""
    tax = raw["taxonomy"] if kind == "row" else raw["failures"]
    return {
        "kind": kind,
        "name": name,
        "view_deg": view,
        "success_rate": raw["success_rate"],
        "success_ci95": raw["success_ci95"],
        "trials": raw["trials"],
        "successes": raw["successes"],
        "num_states": raw.get("num_states"),
        "search_ticks": raw.get("search_ticks", 0),
        "failures": {k: tax.get(k) for k in TAXONOMY},
        "mean_ticks_to_goal": raw.get("mean_ticks_to_goal"),
        "wall_seconds": raw["wall_seconds"],
        "starts_digest": raw.get("starts_digest"),
    }


def row_spec(t1cfg: T1.Table1Config, method: str, seed: int) -> dict:
    """What a row's saved cell is keyed on: Table 1's config less the sections of the rows it
    does not read (a field named after a row of METHODS; `table1.sections_of`), so a row added
    to table1 later (with its config field) does not invalidate the cells already saved; any
    other change does."""
    others = set(T1.METHODS) - T1.sections_of(method)
    cfg = {
        f.name: getattr(t1cfg, f.name) for f in dataclasses.fields(t1cfg) if f.name not in others
    }
    return {"kind": "row", "method": method, "cfg": cfg, "seed": seed}


def run_view(
    cfg: WideViewConfig, view: float, seed: int, rows, rungs, out: Path, fresh: bool, progress: bool
):
    """Every row and rung of one view (each loaded or computed and saved at once), and the starts' digests."""
    t1cfg = cfg.at(view)
    scene = make_scene(SCENE)
    params = t1cfg.world.apply(scene.default_params()).validate()
    folder = out / "cells" / f"view{view_label(view)}"
    drawn = {}

    def starts_of(
        kind,
    ):  # drawn on first use: a rerun that reuses every cell draws only the digests
        if kind not in drawn:
            n, s = (
                (cfg.ladder.val_trials, seed + 1_000_003)
                if kind == "val"
                else (cfg.ladder.trials, seed)
            )
            drawn[kind] = t1cfg.world.starts(scene, n, s)
        return drawn[kind]

    starts = starts_of("eval")
    digests = {
        "pose_digest": T1.starts_digest(starts.world),
        "starts_digest": T1.starts_digest(starts),
        "image_width": float(params.camera.image_width),
        "fov_deg": float(params.camera.fov_deg),
        "focal_px": float(params.camera.focal_px),
        "both_in_view": float(np.mean(np.all(np.asarray(starts.obs.visible), axis=1))),
    }
    cells = {}
    for method in rows:
        raw = load_or_run(
            folder / f"{method}.json",
            row_spec(t1cfg, method, seed),
            lambda method=method: T1._row_compute(t1cfg, seed, method, progress=progress),
            fresh,
        )
        cells[method] = {**cell_record("row", method, view, raw), "record": raw}
        _report(cells[method], progress)
    for name in rungs:

        def compute(name=name):
            t0 = time.perf_counter()
            summary, extra = CL.rung_summary(
                name,
                scene,
                params,
                cfg.ladder,
                CL.rung_key(seed, name),
                starts_of("eval"),
                lambda: starts_of("val"),
                seed,
                progress,
            )
            return {
                **CL.rung_result(name, summary, time.perf_counter() - t0, **extra),
                "starts_digest": digests["starts_digest"],
            }

        raw = load_or_run(
            folder / f"rung_{name}.json",
            {
                "kind": "rung",
                "rung": name,
                "cfg": cfg.ladder,
                "view_deg": float(view),
                "seed": seed,
            },
            compute,
            fresh,
        )
        cells[name] = {**cell_record("rung", name, view, raw), "record": raw}
        _report(cells[name], progress)
    return cells, digests


def _report(cell, progress):
    if progress:
        f = cell["failures"]
        print(
            f"  {view_label(cell['view_deg']):>5} deg  {cell['name']:24s} {100 * cell['success_rate']:5.1f} %  "
            f"ball out {f['ball_out']} / robot out {f['robot_out']} / time-out {f['timeout']}  "
            f"({cell['wall_seconds']:.0f} s)",
            flush=True,
        )


NOTES = """How it is run (`experiments.wide_view`):
- Camera: the 36° camera's focal length kept, the image widened to 512 tan(W/2) / tan(18°) px
  (`params.widened`), the height unchanged: an object inside both views has the same x1..x5.
- Starts: the paper scene's reset rejects poses where the ball or the goal is out of view, so the
  starts depend on the camera. Every cell runs on Table 1's starts: drawn with the 36° camera from the
  seed (the same key as `experiments.table1`), their first observation re-projected through the view.
  The pose digest is the same at every view (results.json, `starts.per_view`). previous_work's
  validation starts are drawn the same way.
- Learning: each row is built / trained through the view with Table 1's config and key; its learning
  resets are drawn with the wide camera (ball and goal in the wide view). previous_work keeps the
  hand-designed grid's thresholds in pixels (thirds of the nominal ranges), so its outer x2 / x4 cells
  take in what the wider image adds. fine_grid_q takes its cut points from starts seen through the view.
- The rungs' laws read the wide camera's geometry; the oracle sees the true poses (the same at every view)."""


def markdown(cells, views, names, meta: str) -> str:
    """Names x views: success % (ball out / robot out / time-out); then each cell's details."""
    head = "| row / rung | " + " | ".join(f"{view_label(v)}°" for v in views) + " |"
    lines = [
        "Success % (failures: ball out / robot out / time-out), the same starts seen through each view:",
        "",
        head,
        "|---|" + "---|" * len(views),
    ]
    for name in names:
        parts = []
        for v in views:
            c = cells[view_label(v)][name]
            f = c["failures"]
            parts.append(
                f"{100 * c['success_rate']:.1f} ({f['ball_out']} / {f['robot_out']} / {f['timeout']})"
            )
        lines.append(f"| {name} | " + " | ".join(parts) + " |")
    lines += [
        "",
        "| row / rung | view | success % (95% CI) | states | search ticks | goal | ball_out | robot_out | "
        "timeout: loop / stuck / other | wall s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name in names:
        for v in views:
            c = cells[view_label(v)][name]
            f = c["failures"]
            lo, hi = c["success_ci95"]
            states = "—" if c["num_states"] is None else str(c["num_states"])
            ticks = f"{c['search_ticks'] / 1e6:.1f}M" if c["search_ticks"] else "0"
            lines.append(
                f"| {name} | {view_label(v)}° | {100 * c['success_rate']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}] | "
                f"{states} | {ticks} | {f['goal']} | {f['ball_out']} | {f['robot_out']} | "
                f"{f['timeout']}: {f['timeout_loop']} / {f['timeout_stuck']} / {f['timeout_other']} | "
                f"{c['wall_seconds']:.0f} |"
            )
    return "\n".join(lines) + f"\n\n{meta}\n\n{NOTES}\n"


def figure(cells, views, names, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.8))
    x = np.array(views)
    for i, name in enumerate(names):
        cs = [cells[view_label(v)][name] for v in views]
        rate = np.array([c["success_rate"] for c in cs])
        lo = np.array([c["success_ci95"][0] for c in cs])
        hi = np.array([c["success_ci95"][1] for c in cs])
        row = cs[0]["kind"] == "row"
        ax.errorbar(
            x,
            100 * rate,
            yerr=100 * np.stack([rate - lo, hi - rate]),
            marker="o" if row else "s",
            ls="-" if row else "--",
            lw=2 if row else 1.2,
            capsize=3,
            label=f"{name}" + ("" if row else " (rung)"),
            color=f"C{i % 10}",
        )
    ax.set_xticks(x, [f"{view_label(v)}°" for v in views])
    ax.set_xlabel("horizontal view angle (focal length kept, image widened)")
    ax.set_ylabel("success % (95% CI)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center left", bbox_to_anchor=(1.01, 0.5))
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = base_parser("wide_view", __doc__.split("\n\n")[0])
    parser.add_argument(
        "--views",
        type=views_type,
        default=DEFAULT_VIEWS,
        help="comma-separated horizontal view angles in degrees, each in (0, 180); 36 is "
        "Table 1's camera. Each keeps the 36 deg camera's focal length with a wider image",
    )
    parser.add_argument(
        "--trials",
        type=positive_int,
        default=None,
        help="evaluation trials per cell: the first Table 1 starts of --seed, the same at every "
        "view (default 2000; 200 with --smoke)",
    )
    parser.add_argument(
        "--rows",
        type=rows_type,
        default=None,
        help="comma-separated Table 1 rows (default: every row of experiments.table1.METHODS)",
    )
    parser.add_argument(
        "--rungs",
        type=rungs_type,
        default=DEFAULT_RUNGS,
        help="comma-separated ceiling-ladder rungs, or 'none' (default: all but the fine grids)",
    )
    parser.add_argument(
        "--fine-grid",
        action="store_true",
        help="also run the fine_grid_q rung (tabular Q-learning on a 6^5 grid of x1..x5 plus the "
        "lost codes, Table 1's previous_work settings, at most 150M ticks; about 9 min per "
        "view on one shared core, 536 s measured at 36 deg with 2000 trials)",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="recompute every cell even if a saved one matches"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress output")
    args = parser.parse_args(argv)
    if args.smoke and args.trials is None:
        args.trials = 200
    started = time.perf_counter()
    cache = enable_compilation_cache()
    rows = args.rows if args.rows is not None else tuple(T1.METHODS)
    if args.fine_grid and "fine_grid_q" not in args.rungs:
        args.rungs = tuple(r for r in CL.RUNGS if r in args.rungs or r == "fine_grid_q")
    cfg = WideViewConfig.make(args.trials or 2000, args.smoke)
    for v in args.views:  # a bad view or budget fails here, before anything runs
        cfg.at(v).world.apply(make_scene(SCENE).default_params()).validate()
    cfg.ladder.fine_grid_q.validate()
    progress = not args.no_progress
    cells, digests = {}, {}
    for v in args.views:
        if progress:
            print(f"view {view_label(v)} deg", flush=True)
        cells[view_label(v)], digests[view_label(v)] = run_view(
            cfg, v, args.seed, rows, args.rungs, args.out, args.fresh, progress
        )
    poses = {d["pose_digest"] for d in digests.values()}
    if len(poses) != 1:  # the starts' poses must not depend on the view
        raise RuntimeError(f"the starts' poses differ between views: {digests}")
    names = list(rows) + list(args.rungs)
    args.out.mkdir(parents=True, exist_ok=True)
    total = time.perf_counter() - started
    payload = {
        "views": list(args.views),
        "seed": args.seed,
        "smoke": args.smoke,
        "trials": cfg.table1.trials,
        "rows": list(rows),
        "rungs": list(args.rungs),
        "config": cfg,
        "starts": {
            "how": "Table 1's starts: drawn with the scene's 36 deg camera from the seed "
            "(evaluation.make_starts), the first observation re-projected through each view "
            "(camera.seen_through); the baseline's validation starts the same way",
            "same_poses_at_every_view": True,
            "per_view": digests,
        },
        "cells": cells,
        "total_wall_seconds": total,
        # the cells' own wall seconds, summed (a run that reloads saved cells is itself short)
        "cells_wall_seconds": sum(
            c["wall_seconds"] for view in cells.values() for c in view.values()
        ),
        "compilation_cache": None if cache is None else str(cache),
    }
    path = finish(args.out, payload, started)
    meta = json.loads(path.read_text())
    note = (
        f"Scene `{SCENE}`, seed {args.seed}, {cfg.table1.trials} trials per cell (the same starts at every view, "
        f"pose digest {poses.pop()}){', smoke budgets' if args.smoke else ', Table 1 budgets'}; "
        f"the cells took {payload['cells_wall_seconds']:.0f} s wall in all (this run {total:.0f} s) on "
        f"{meta['device']['kind']} ({meta['device']['cpu_count']} CPUs, one core per run, shared), "
        f"commit {meta['commit']}."
    )
    (args.out / "wide_view.md").write_text(markdown(cells, args.views, names, note))
    figure(
        cells,
        args.views,
        names,
        args.out / "wide_view.png",
        f"Wide-view test: seed {args.seed}, {cfg.table1.trials} Table 1 starts per cell, commit {meta['commit']}",
    )
    if progress:
        print((args.out / "wide_view.md").read_text())
        print(f"wrote {path}")
    return payload


if __name__ == "__main__":
    run_cli(main)
