"""Why method 1 fails, state by state, at each view (issue 22's diagnosis).

    python -m experiments.method1_diagnosis [--views 36,90,150] [--seed 0] [--trials 2000] [--smoke]

For each view (focal length fixed, image widened: `params.widened`), method 1 is built
exactly as Table 1's proposed row (its config and key) and run from Table 1's starts seen
through that view. Per state (a slot, or a lost code) it reports: the decisions taken
there, how long its action was held in execution against the longest run among the
successes that built it, how the trials ended while it was held, and its over-coverage
(the share of fresh starts it owns from which repeating its primitive does not reach a
lower stage or the goal within the interval). Then the same for the proposed_plus map
(the same states, each primitive chosen by trial). Each view is saved at once (resumable).
Writes results.json and diagnosis.md.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import numpy as np

from experiments import table1 as T1
from experiments.common import base_parser, finish, positive_int, run_cli
from experiments.wide_view import views_type
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.methods import action_search as AS
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.methods import method1_diagnosis as D
from sensorseg_jax.results import load_or_run
from sensorseg_jax.scenes import make_scene

COVERAGE_STARTS = 16384


def _full_ids(compact_policy, full_policy, rows):
    """Rename a compact policy's slot_i to the build's slot numbers."""
    order = np.asarray(E.compact_order(full_policy.ells, compact_policy.ells.active.shape[0]))
    for r in rows:
        if r["state"].startswith("slot_"):
            r["state"] = f"slot_{order[int(r['state'][5:])]}"
    return rows


def diagnose_view(cfg: T1.Table1Config, seed: int, cover_key) -> dict:
    scene = make_scene(cfg.scene)
    params = cfg.world.apply(scene.default_params()).validate()
    starts = cfg.world.starts(scene, cfg.trials, seed)
    key = jax.random.fold_in(jax.random.PRNGKey(seed), T1.METHODS.index("proposed"))
    built = M.build(scene, params, cfg.proposed, key, progress=False)
    summary = M.summary(scene, cfg.proposed, built)
    out = {"num_states": summary["num_states"], "states_per_stage": summary["states_per_stage"]}
    policy = built.policy
    searched, log = AS.search_method1_actions(
        scene,
        params,
        policy.compact(),
        jax.random.fold_in(key, 0xAC7),
        cfg.proposed_plus,
        progress=False,
    )
    for name, pol in (("proposed", policy), ("proposed_plus", searched)):
        stats = D.execution_stats(scene, params, starts, pol)
        cover = D.over_coverage(
            scene, params, pol, cover_key, COVERAGE_STARTS, cfg.proposed.action_ticks
        )
        rows = D.per_state_table(scene, pol, summary if pol is policy else {}, stats, cover)
        if pol is searched:
            rows = _full_ids(pol, policy, rows)
            built_max = {f"slot_{j}": t for j, t in enumerate(summary["slot_run_ticks"])}
            for r in rows:
                r["built_run_max"] = built_max.get(r["state"])
        result = ev.evaluate(scene, params, starts, pol)
        out[name] = {
            "success_rate": result["success_rate"],
            "taxonomy": result["taxonomy"],
            "inside_share": cover["inside_share"],
            "states": rows,
        }
    out["proposed_plus"]["changes"] = [
        {**c, "from": scene.primitive_names[c["from"]], "to": scene.primitive_names[c["to"]]}
        for c in log["changes"]
    ]
    return out


def markdown(views: dict) -> str:
    lines = []
    for view, res in views.items():
        for name in ("proposed", "proposed_plus"):
            r = res[name]
            outs = r["taxonomy"]["robot_out"]
            lines += [
                f"### {name} at {view}° ({100 * r['success_rate']:.1f} %, {outs} robot-outs, "
                f"{res['num_states']} states {res['states_per_stage']})",
                "",
                "| state | stage | action | decisions | held mean / max | built run max | goal | robot out "
                "| ball out | over-coverage |",
                "|---|---|---|---|---|---|---|---|---|---|",
            ]
            for s in sorted(r["states"], key=lambda s: -s["ended_robot_out"] - s["ended_goal"]):
                if s["decisions"] < 20:
                    continue
                cover = "—" if s["broken_share"] is None else f"{100 * s['broken_share']:.0f} %"
                lines.append(
                    f"| {s['state']} | {s['stage'] or 'lost'} | {s['action']} | {s['decisions']} | "
                    f"{s['held_mean']:.1f} / {s['held_max']} | {s['built_run_max'] or '—'} | "
                    f"{s['ended_goal']} | {s['ended_robot_out']} | {s['ended_ball_out']} | {cover} |"
                )
            lines.append("")
    return "\n".join(lines)


def main(argv=None):
    parser = base_parser("method1_diagnosis", __doc__.split("\n\n")[0])
    parser.add_argument(
        "--views",
        type=views_type,
        default=(36.0, 90.0, 150.0),
        help="comma-separated view angles in degrees, each in (0, 180) (36: Table 1's camera)",
    )
    parser.add_argument(
        "--trials",
        type=positive_int,
        default=None,
        help="Table 1 starts per view (default 2000; 200 with --smoke)",
    )
    parser.add_argument(
        "--fresh", action="store_true", help="recompute every view even if a saved one matches"
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    base = T1.Table1Config.smoke() if args.smoke else T1.Table1Config()
    base = dataclasses.replace(base, trials=args.trials or (200 if args.smoke else 2000))
    cover_key = jax.random.PRNGKey(args.seed + 17)
    views = {}
    for view in args.views:
        cfg = dataclasses.replace(base, world=dataclasses.replace(base.world, view_deg=float(view)))
        path = Path(args.out) / "views" / f"{view:g}.json"
        views[f"{view:g}"] = load_or_run(
            path,
            {"cfg": cfg, "seed": args.seed},
            lambda cfg=cfg: diagnose_view(cfg, args.seed, cover_key),
            args.fresh,
        )
        print(
            f"{view:g}°: proposed {100 * views[f'{view:g}']['proposed']['success_rate']:.1f} %, "
            f"proposed_plus {100 * views[f'{view:g}']['proposed_plus']['success_rate']:.1f} %",
            flush=True,
        )
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "diagnosis.md").write_text(markdown(views))
    path = finish(
        args.out,
        {
            "views": views,
            "config": base,
            "seed": args.seed,
            "smoke": args.smoke,
            "coverage_starts": COVERAGE_STARTS,
        },
        started,
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    run_cli(main)
