"""The readings table: every Table 1 row under each alternative of each open reading.

    python -m experiments.readings [--seed 0] [--trials 2000] [--smoke] [--out DIR] [--fresh]

One reading changes at a time from the defaults (docs/readings.md). A reading of the
world (ball friction's unit, walls) rebuilds and retrains every row. A reading of how
policies run reuses the default rows' state spaces and Q-table and only evaluates again:
method 1's decision rule and lost switch, the baseline's kept table, run-time epsilon,
and the time limit of the evaluation trials. The same sweep runs through
`experiments.sweep --grid experiments/grids/readings.toml`, which rebuilds every point.
Each world's rows are saved under DIR/parts/ as they finish; a rerun resumes.
Writes results.json (`readings`: one entry per alternative, with each row's success,
failure taxonomy, states and search ticks), readings.md and readings.png.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax

from experiments import table1 as T1
from experiments.common import base_parser, finish, positive_int, run_cli
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning import qlearning as QL
from sensorseg_jax.methods import grid as G
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.plotting.states import readings_figure
from sensorseg_jax.results import load_or_run
from sensorseg_jax.scenes import make_scene

# (reading, alternative, Table1Config.world overrides) that rebuild every row.
WORLDS = (
    ("ball friction's unit", "x0.8 per second", {"ball_decay_period": 1.0}),
    ("field boundary", "walls", {"walls": True}),
)
TRIAL_LIMITS = (250, 1000)
EPSILON = 0.1


def _row(result: dict, states: int, ticks: int) -> dict:
    keep = ("success_rate", "success_ci95", "failures", "taxonomy")
    return {"num_states": states, "search_ticks": ticks, **{k: result.get(k) for k in keep}}


def build_rows(cfg: T1.Table1Config, seed: int, progress: bool):
    """The three rows' learned objects (policies, Q tables) and their states / ticks."""
    scene = make_scene(cfg.scene)
    params = cfg.world.apply(scene.default_params()).validate()
    val_starts = ev.make_starts(scene, params, cfg.val_trials, seed + 1_000_003)
    th = G.GridThresholds.thirds()
    policy_of = lambda q: G.GridQPolicy(thresholds=th, q=q)  # noqa: E731
    best = {"rate": -1.0, "q": None}

    def validate(policy):  # keep="last" training, remembering the best-validation table too
        rate = ev.evaluate(scene, params, val_starts, policy)["success_rate"]
        if rate > best["rate"]:
            best.update(rate=rate, q=policy.q)
        return rate

    key = lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i)  # noqa: E731  (table1's keys)
    qcfg = dataclasses.replace(cfg.previous_work, keep="last")
    q_last, log = QL.train(
        scene,
        params,
        lambda o: G.grid_state(th, o),
        G.NUM_STATES,
        policy_of,
        qcfg,
        key(0),
        validate,
        progress,
        easiness=G.easiness,
    )
    rows = {
        "previous_work": {
            "policy": policy_of(best["q"]),
            "last": policy_of(q_last),
            "states": G.NUM_OBSERVED_STATES,
            "ticks": log["search_ticks"],
        }
    }
    for i, name in ((1, "proposed"), (2, "fixed_length")):
        m1 = getattr(cfg, name)
        built = M.build(scene, params, m1, key(i), progress)
        s = M.summary(scene, m1, built)
        rows[name] = {
            "policy": built.policy.compact(),
            "states": s["num_states"],
            "ticks": s["search_ticks"],
            "states_per_stage": s["states_per_stage"],
        }
    return scene, params, rows


def evaluate_world(
    cfg: T1.Table1Config, seed: int, progress: bool, with_policy_readings: bool
) -> list[dict]:
    """Every row under `cfg`; with the policy readings evaluated on the same learned rows."""
    scene, params, rows = build_rows(cfg, seed, progress)
    starts = ev.make_starts(scene, params, cfg.trials, seed)

    def score(policy, p=params, s=starts, epsilon=0.0):
        return ev.evaluate(scene, p, s, T1.with_epsilon(scene, policy, epsilon))

    def entry(reading, alternative, results):
        return {
            "reading": reading,
            "alternative": alternative,
            "rows": {m: _row(r, rows[m]["states"], rows[m]["ticks"]) for m, r in results.items()},
        }

    out = [entry("defaults", "defaults", {m: score(r["policy"]) for m, r in rows.items()})]
    if not with_policy_readings:
        return out
    proposed = rows["proposed"]["policy"]
    for rule in M.SWITCH_RULES:
        if rule != proposed.switch_on:
            out.append(
                entry(
                    "method 1's decision rule",
                    rule,
                    {"proposed": score(proposed.replace(switch_on=rule))},
                )
            )
    out.append(
        entry(
            "method 1's lost switch",
            "off" if proposed.lost_switch else "on",
            {"proposed": score(proposed.replace(lost_switch=not proposed.lost_switch))},
        )
    )
    out.append(
        entry(
            "what the baseline keeps",
            "last table",
            {"previous_work": score(rows["previous_work"]["last"])},
        )
    )
    out.append(
        entry(
            "loops",
            f"epsilon {EPSILON}",
            {m: score(r["policy"], epsilon=EPSILON) for m, r in rows.items()},
        )
    )
    for limit in TRIAL_LIMITS:
        p = params.replace(trial_ticks=limit)  # the same starts: the limit only ends trials
        out.append(
            entry(
                "trial time limit",
                f"{limit} ticks (evaluation)",
                {m: score(r["policy"], p) for m, r in rows.items()},
            )
        )
    return out


def markdown(entries: list[dict], meta: str) -> str:
    methods = ("previous_work", "proposed", "fixed_length")
    lines = [
        "| reading | alternative | "
        + " | ".join(f"{m}: success % / states / ticks" for m in methods)
        + " |",
        "|---|---|" + "---|" * len(methods),
    ]
    for e in entries:
        cells = []
        for m in methods:
            r = e["rows"].get(m)
            cells.append(
                "—"
                if r is None
                else f"{100 * r['success_rate']:.1f} / {r['num_states']} / {r['search_ticks'] / 1e6:.1f}M"
            )
        lines.append(f"| {e['reading']} | {e['alternative']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + f"\n\n{meta}\n"


# The readings.toml grid point (dotted override, value) that is each alternative's: the same
# point rebuilt by `experiments.sweep`. The evaluation-only trial limits have none (the grid's
# `world.trial_ticks` retrains every row under that limit: another point).
SWEEP_POINTS = {
    ("defaults", "defaults"): None,
    ("ball friction's unit", "x0.8 per second"): ("world.ball_decay_period", 1.0),
    ("field boundary", "walls"): ("world.walls", True),
    **{("method 1's decision rule", r): ("proposed.switch_on", r) for r in M.SWITCH_RULES},
    ("method 1's lost switch", "off"): ("proposed.lost_switch", False),
    ("what the baseline keeps", "last table"): ("previous_work.keep", "last"),
    ("loops", f"epsilon {EPSILON}"): ("eval_epsilon", EPSILON),
}
COMPARED = ("success_rate", "num_states", "search_ticks", "failures")


def sweep_agreement(entries: list[dict], sweep_dir: Path) -> tuple[list[dict], int]:
    """Each (alternative, row) of `entries` against the record of the same point in a sweep of
    experiments/grids/readings.toml (`experiments.sweep --out sweep_dir`). Returns one line per
    point both ran (which fields differ, if any) and the number that differ."""
    records = {}
    for path in sorted((Path(sweep_dir) / "records").glob("*.json")):
        rec = json.loads(path.read_text())
        if rec.get("status") != "ok":
            continue
        over = {k: v for k, v in rec["params"].items() if k not in ("method", "trials")}
        records[(rec["params"]["method"], tuple(sorted(over.items())))] = rec["metrics"]
    lines, differ = [], 0
    for e in entries:
        if (e["reading"], e["alternative"]) not in SWEEP_POINTS:
            continue  # (an evaluation-only trial limit: no grid point is the same)
        point = SWEEP_POINTS[e["reading"], e["alternative"]]
        over = () if point is None else (point,)
        for method, row in e["rows"].items():
            rec = records.get((method, over))
            if rec is None:
                continue
            bad = [k for k in COMPARED if rec.get(k) != row.get(k)]
            differ += bool(bad)
            lines.append(
                {
                    "reading": e["reading"],
                    "alternative": e["alternative"],
                    "method": method,
                    "success_rate": row["success_rate"],
                    "sweep_success_rate": rec.get("success_rate"),
                    "differs": bad,
                }
            )
    return lines, differ


def agreement_markdown(lines: list[dict], differ: int, sweep_dir) -> str:
    out = [
        f"Readings against the sweep in `{sweep_dir}` (experiments/grids/readings.toml), every "
        f"point both ran; compared: {', '.join(COMPARED)}.",
        "",
        "| reading | alternative | row | success % (readings / sweep) | differs |",
        "|---|---|---|---|---|",
    ]
    for x in lines:
        sweep = x["sweep_success_rate"]
        out.append(
            f"| {x['reading']} | {x['alternative']} | {x['method']} | "
            f"{100 * x['success_rate']:.2f} / {100 * sweep:.2f} | {', '.join(x['differs']) or '—'} |"
        )
    out += ["", f"{len(lines)} points compared, {differ} differ."]
    return "\n".join(out) + "\n"


def main(argv=None):
    parser = base_parser("readings", __doc__.split("\n\n")[0])
    parser.add_argument(
        "--trials",
        type=positive_int,
        default=None,
        help="evaluation trials per point (default 2000; 100 with --smoke)",
    )
    parser.add_argument("--fresh", action="store_true", help="recompute saved parts")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    parser.add_argument(
        "--check-sweep",
        metavar="DIR",
        default=None,
        help="also compare every point with its record in DIR, a sweep of "
        "experiments/grids/readings.toml (experiments.sweep --out DIR): writes "
        "sweep_agreement.md and exits 1 if any differs",
    )
    args = parser.parse_args(argv)
    started = time.perf_counter()
    base = T1.Table1Config.smoke() if args.smoke else T1.Table1Config()
    base = dataclasses.replace(base, trials=args.trials or (100 if args.smoke else 2000))
    worlds = (("defaults", "defaults", {}),) + WORLDS
    entries = []
    for reading, alternative, world in worlds:
        cfg = dataclasses.replace(base, world=T1.WorldReadings(**world))
        part = load_or_run(
            Path(args.out) / "parts" / f"{reading}-{alternative}.json".replace(" ", "_"),
            {"cfg": cfg, "seed": args.seed, "policy_readings": not world},
            lambda cfg=cfg, world=world: {
                "entries": evaluate_world(
                    cfg, args.seed, not args.no_progress, with_policy_readings=not world
                )
            },
            args.fresh,
        )
        for e in part["entries"]:
            entries.append(
                {
                    **e,
                    "reading": reading if world else e["reading"],
                    "alternative": alternative if world else e["alternative"],
                }
            )
    Path(args.out).mkdir(parents=True, exist_ok=True)
    readings_figure(entries, Path(args.out) / "readings.png")
    payload = {"readings": entries, "config": base, "seed": args.seed, "smoke": args.smoke}
    path = finish(args.out, payload, started)
    (Path(args.out) / "readings.md").write_text(
        markdown(
            entries,
            f"Seed {args.seed}, {base.trials} evaluation "
            f"trials per point, {time.perf_counter() - started:.0f} s wall.",
        )
    )
    print((Path(args.out) / "readings.md").read_text())
    print(f"wrote {path}")
    if args.check_sweep:
        lines, differ = sweep_agreement(entries, Path(args.check_sweep))
        text = agreement_markdown(lines, differ, args.check_sweep)
        (Path(args.out) / "sweep_agreement.md").write_text(text)
        print(text)
        if differ or not lines:
            raise SystemExit(1)


if __name__ == "__main__":
    run_cli(main)
