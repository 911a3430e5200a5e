"""Parameter sweeps over an experiment's config: a grid file of overrides x seeds.

    python -m experiments.sweep --experiment table1 --grid experiments/grids/table1_example.toml
        [--out DIR] [--smoke] [--seeds 0,1,2] [--backend local|ray] [--ray-address ADDR]
        [--batch-size N] [--workers N] [--retry-failed] [--jax-cache DIR] [--no-progress]

The grid file is TOML (or JSON with the same structure); `sensorseg_jax.sweeps.grid`
documents it: `seeds`, a `[base]` table of overrides for every point, `[[sweep]]`
blocks whose list values are axes (dotted keys into the experiment's config, e.g.
"proposed.coverage_threshold"), and a `[smoke]` table used instead of `[base]`
with --smoke (on the experiment's smoke budget, first two seeds).

Each (config, seed) becomes one record `OUT/records/<key>.json`; a rerun skips what
is recorded (a killed sweep resumes), a config that raises is recorded as failed and
the sweep goes on (`--retry-failed` reruns those). At the end: `OUT/summary.png`
(each metric against each block's swept parameter, mean ± sd over seeds),
`OUT/summary.md`, `OUT/table.csv`, `OUT/results.json`. `load_table(OUT)` loads every
record as a DataFrame. Configs that differ only in array fields run as one jitted
vmap over configs and seeds, sharded over the local devices; `--backend ray` sends
the batches to a Ray cluster (`pip install -e '.[cluster]'`).

Experiment `table1` (`Table1Sweep`): one row of Table 1 per point, chosen by `method`:
  previous_work  hand-designed grid + Q-learning   (run alone, as in experiments.table1)
  proposed       method 1                          (vmapped: `method1.build_batch`)
  fixed_length   method 1 with one-tick actions    (run alone, as in experiments.table1)
  method2        method 2, trained for method2.num_trials trials then its greedy policy
                 (vmapped: `method2.make_train`)
Every point is evaluated on the Table 1 starts of its seed (`--trials` of them), with
the keys experiments.table1 uses, so a previous_work / fixed_length record is that
seed's Table 1 row. `proposed` goes through `build_batch`: `method1.build`'s loop of stages,
each stage one vmapped call over the batch (the same construction; the vmapped ellipsoid fit
can differ from the unbatched one in the last bit).
States are counted with ball and goal observed, as in Table 1 (for method 2, regions
whose data are mostly observed; all regions under `num_states_all`). `memory` (a kind of
`sensing.memory.KINDS`, e.g. `memory = ["lost_side", "last_seen", "odometry"]` in a grid)
makes a point that seed's row of experiments.table1's memory table, run alone: the memory
scene is built per point (odometry fits its model from the seed), so its programs are
compiled per point and served by the persistent cache where they repeat.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import time
from pathlib import Path
from types import SimpleNamespace

import jax
import numpy as np

from experiments import table1 as T1
from experiments.common import (
    ArgumentParser,
    add_debug_flag,
    finish,
    nonneg_int,
    out_dir,
    positive_float,
    positive_int,
    run_cli,
    seed_list,
)
from sensorseg_jax._xla import enable_compilation_cache
from sensorseg_jax.learning import evaluation as ev
from sensorseg_jax.learning import qlearning as QL
from sensorseg_jax.methods import ellipsoids as E
from sensorseg_jax.methods import method1 as M
from sensorseg_jax.methods import method2 as m2
from sensorseg_jax.params import ParamError, check_batch_size
from sensorseg_jax.scenes import make_scene, scene_names
from sensorseg_jax.sensing import memory as MEM
from sensorseg_jax.sweeps import OK, Experiment, load_grid, run_sweep
from sensorseg_jax.sweeps.batching import (
    batch_size,
    batched,
    shard_batch,
    stack,
    structure,
    unstack,
)
from sensorseg_jax.sweeps.plot import summary_plot
from sensorseg_jax.sweeps.store import ResultStore, flat_row

ROWS = ("previous_work", "proposed", "fixed_length", "method2")
KEY_INDEX = {"previous_work": 0, "proposed": 1, "fixed_length": 2, "method2": 3}  # table1's fold_in


@dataclasses.dataclass(frozen=True)
class Table1SweepConfig:
    method: str = "proposed"
    scene: str = "paper"
    world: T1.WorldReadings = T1.WorldReadings()
    eval_epsilon: float = T1.Table1Config().eval_epsilon
    trials: int = 5000
    val_trials: int = 1000
    proposed: M.Method1Config = T1.Table1Config().proposed
    fixed_length: M.Method1Config = T1.Table1Config().fixed_length
    previous_work: QL.QConfig = T1.Table1Config().previous_work
    method2: m2.Method2Config = m2.Method2Config()
    # Memory in the sensor vector (sensing.memory.KINDS): a point under another kind is that
    # seed's row of experiments.table1's memory table (`--memory KIND`), run alone.
    memory: str = "lost_side"

    @staticmethod
    def smoke() -> "Table1SweepConfig":
        t = T1.Table1Config.smoke()
        return Table1SweepConfig(
            trials=t.trials,
            val_trials=t.val_trials,
            proposed=t.proposed,
            fixed_length=t.fixed_length,
            previous_work=t.previous_work,
            method2=m2.Method2Config(num_trials=30).smoke(),
        )

    def table1(self) -> T1.Table1Config:
        return T1.Table1Config(
            scene=self.scene,
            world=self.world,
            eval_epsilon=self.eval_epsilon,
            trials=self.trials,
            val_trials=self.val_trials,
            proposed=self.proposed,
            fixed_length=self.fixed_length,
            previous_work=self.previous_work,
        )

    def validate(self) -> "Table1SweepConfig":
        if self.method not in ROWS:
            raise ParamError(f"method={self.method!r} must be one of {ROWS}")
        if self.scene not in scene_names():
            raise ParamError(f"scene={self.scene!r} must be one of {scene_names()}")
        check_batch_size("trials", self.trials)
        check_batch_size("val_trials", self.val_trials)
        if self.memory not in MEM.KINDS:
            raise ParamError(f"memory={self.memory!r} must be one of {MEM.KINDS}")
        if self.memory != "lost_side" and self.method == "method2":
            raise ParamError(
                f"memory={self.memory!r} with method2: use experiments.method2_multiseed --memory"
            )
        sub = getattr(self, self.method)
        if hasattr(sub, "validate"):
            sub.validate()
        return self


@functools.lru_cache(maxsize=None)
def _scene_of(name: str):
    return make_scene(name)


@functools.lru_cache(maxsize=None)
def _scene(name: str, world: T1.WorldReadings = T1.WorldReadings()):
    """The scene (one object per name: every world point shares its compiled programs, which
    are keyed on the scene) and the point's params."""
    scene = _scene_of(name)
    return scene, world.apply(scene.default_params()).validate()


@functools.lru_cache(maxsize=None)
def _starts(scene_name: str, trials: int, seed: int, world: T1.WorldReadings = T1.WorldReadings()):
    scene = _scene_of(scene_name)
    return world.starts(scene, trials, seed)


def _key(seed: int, method: str):
    return jax.random.fold_in(jax.random.PRNGKey(seed), KEY_INDEX[method])


def _eval_summary(event, t) -> dict:
    return ev.summarize(SimpleNamespace(event=np.asarray(event), t=np.asarray(t)))


_BATCHED: dict = {}  # (method, scene, config structure) -> compiled batched function (per process)


def _world(scene_name: str, world: T1.WorldReadings):
    """A point's world params, prepared to be stacked and passed traced (`Scene.prepare`)."""
    scene, params = _scene(scene_name, world)
    return scene.prepare(params)


def _method1_eval(scene_name: str, world_structure, eval_epsilon):
    """The batched evaluation of built method 1 policies (one compile per batch structure)."""
    key = ("proposed", scene_name, world_structure, eval_epsilon)
    if key not in _BATCHED:
        scene = _scene_of(scene_name)

        def one(params, policy, starts):
            final = ev.run_trials(
                scene, params, starts, T1.with_epsilon(scene, policy, eval_epsilon)
            )
            return final.event, final.t

        _BATCHED[key] = batched(one)
    return _BATCHED[key]


def _method1_batch(scene_name: str, configs, params, world, keys, starts, eval_epsilon):
    """Method 1 built for every point of a batch (`method1.build_batch`: each stage one vmapped
    call), then each point's compacted policy evaluated on its own starts. With several local
    devices the batch is padded and split over them, and every jitted stage follows its inputs."""
    scene = _scene_of(scene_name)
    n = batch_size(keys)
    if len(jax.local_devices()) > 1:
        configs, params, keys, starts = shard_batch((configs, params, keys, starts))
    res = M.build_batch(scene, params, configs, keys)
    size = E.compact_size(res.policy.ells)  # the largest member's: one shape for the batch
    policy = jax.vmap(lambda p: p.compact_to(size))(res.policy)
    event, t = _method1_eval(scene_name, world, eval_epsilon)(params, policy, starts)
    return jax.tree.map(lambda a: a[:n], (jax.device_get(res), event, t))


def _method2_batched(scene_name: str, config: m2.Method2Config, world_structure):
    key = ("method2", scene_name, structure(config), world_structure)
    if key not in _BATCHED:
        scene = _scene_of(scene_name)

        def one(cfg, params, k, starts):
            learner, metrics = m2.make_trainer(config, scene, params).train(k, cfg)
            policy = m2.Method2Policy.from_learner(learner, scene, cfg)
            final = ev.run_trials(scene, params, starts, policy)
            return metrics, learner.goal_count, final.event, final.t

        _BATCHED[key] = batched(one)
    return _BATCHED[key]


@dataclasses.dataclass(frozen=True)
class Table1Sweep(Experiment):
    """Table 1 rows (and method 2) as a sweepable experiment; see the module docstring."""

    smoke: bool = False
    name = "table1"
    summary_metrics = {
        "success_rate": "success rate (Table 1 starts)",
        "num_states": "states (ball and goal observed)",
    }

    def base_config(self) -> Table1SweepConfig:
        return Table1SweepConfig.smoke() if self.smoke else Table1SweepConfig()

    def identity(self, c: Table1SweepConfig) -> dict:
        out = {
            "method": c.method,
            "scene": c.scene,
            "trials": c.trials,
            c.method: getattr(c, c.method),
        }
        if (
            c.world != T1.WorldReadings()
        ):  # (absent at the defaults: earlier records keep their keys)
            out["world"] = c.world
        if c.eval_epsilon and c.method != "method2":
            out["eval_epsilon"] = c.eval_epsilon
        if c.method == "previous_work":
            out["val_trials"] = c.val_trials
        if c.memory != "lost_side":  # (absent without memory: earlier records keep their keys)
            out["memory"] = c.memory
        return out

    def batch_key(self, c: Table1SweepConfig):
        """Points that differ only in leaves (the method's floats, the world's params) batch."""
        if c.memory != "lost_side":
            return None  # a memory row runs alone, as experiments.table1 runs it
        world = structure(_world(c.scene, c.world))
        if c.method == "proposed" and not (c.proposed.explore_envs or c.proposed.start_walk_ticks):
            return ("proposed", c.scene, c.trials, structure(c.proposed), world, c.eval_epsilon)
        if c.method == "method2":
            return ("method2", c.scene, c.trials, structure(c.method2), world)
        return None

    def run_batch(self, configs, seeds):
        c0 = configs[0]
        if self.batch_key(c0) is None:
            return [self.run_one(c, s) for c, s in zip(configs, seeds)]
        keys = np.stack([np.asarray(_key(s, c0.method)) for s in seeds])
        starts = stack([_starts(c.scene, c.trials, s, c.world) for c, s in zip(configs, seeds)])
        worlds = [_world(c.scene, c.world) for c in configs]
        params, world = stack(worlds), structure(worlds[0])
        if c0.method == "proposed":
            sub = [c.proposed for c in configs]
            res, event, t = _method1_batch(
                c0.scene, stack(sub), params, world, keys, starts, c0.eval_epsilon
            )
            return [
                self._method1_metrics(c0.scene, cfg, r, e, tt)
                for cfg, r, e, tt in zip(sub, unstack(res, len(sub)), event, t)
            ]
        sub = [c.method2 for c in configs]
        metrics, goals, event, t = _method2_batched(c0.scene, sub[0], world)(
            stack(sub), params, keys, starts
        )
        return [
            self._method2_metrics(cfg, mt, g, e, tt)
            for cfg, mt, g, e, tt in zip(sub, unstack(metrics, len(sub)), goals, event, t)
        ]

    def run_one(self, c: Table1SweepConfig, seed: int) -> dict:
        if c.memory != "lost_side":  # experiments.table1's memory row: its scene, keys, starts
            return T1._row_compute(c.table1(), seed, c.method, memory=c.memory)
        scene, params = _scene(c.scene, c.world)
        starts = _starts(c.scene, c.trials, seed, c.world)
        key = _key(seed, c.method)
        if c.method == "previous_work":
            val_starts = ev.make_starts(scene, params, c.val_trials, seed + 1_000_003)
            row = T1.run_previous_work(
                scene, params, c.table1(), key, starts, val_starts, progress=False
            )
        elif c.method in ("proposed", "fixed_length"):
            row = T1.run_method1(
                scene,
                params,
                getattr(c, c.method),
                key,
                starts,
                progress=False,
                eval_epsilon=c.eval_epsilon,
            )
        else:
            return self.run_batch([c], [seed])[0]
        row["starts_digest"] = T1.starts_digest(starts)
        return row

    @staticmethod
    def _method1_metrics(scene_name, cfg, res, event, t) -> dict:
        scene = _scene_of(scene_name)
        s = M.summary(scene, cfg, res)
        return {
            **_eval_summary(event, t),
            "num_states": s["num_states"],
            "search_ticks": s["search_ticks"],
            "coverage": s["coverage"],
            "num_stages": len(s["states_per_stage"]),
            "states_per_stage": s["states_per_stage"],
            "lost_actions": s["lost_actions"],
        }

    @staticmethod
    def _method2_metrics(cfg, mt, goal_count, event, t):
        try:
            capacity = m2.check_capacity(cfg, mt)
        except m2.CapacityError as exc:
            return exc
        success = np.asarray(mt.success)
        tail = success[-min(100, success.size) :]
        return {
            **_eval_summary(event, t),
            "num_states": int(mt.num_observed_states[-1]),
            "num_states_all": int(mt.num_states[-1]),
            "num_data": int(mt.num_data[-1]),
            "search_ticks": int(np.asarray(mt.ticks, np.int64).sum()),
            "learning_trials": int(success.size),
            "learning_successes": int(success.sum()),
            "learning_success_last100": float(tail.mean()),
            "goal_views_seen": float(goal_count),
            "capacity": capacity,
        }


EXPERIMENTS = {"table1": Table1Sweep}


def summary_rows(records, metrics) -> list[dict]:
    """Per config (block and its swept values): mean and sd of each metric over seeds, and failures."""
    rows = [flat_row(r) for r in records]
    out = {}
    for r, rec in zip(rows, records):
        ident = (rec["block"],) + tuple(
            (k, json.dumps(rec["params"].get(k))) for k in rec.get("swept", [])
        )
        entry = out.setdefault(
            ident,
            {
                "block": rec["block"],
                **{k: rec["params"].get(k) for k in rec.get("swept", [])},
                "fixed": {k: v for k, v in rec["params"].items() if k not in rec["swept"]},
                "seeds": 0,
                "failed": 0,
                "errors": [],
            },
        )
        if r["status"] == OK:
            entry["seeds"] += 1
            for m in metrics:
                entry.setdefault(f"_{m}", []).append(r.get(m))
        else:
            entry["failed"] += 1
            entry["errors"].append(r["error"])
    table = []
    for entry in out.values():
        for m in metrics:
            vals = np.asarray([v for v in entry.pop(f"_{m}", []) if v is not None], float)
            entry[f"{m}_mean"] = float(vals.mean()) if vals.size else None
            entry[f"{m}_sd"] = float(vals.std(ddof=1)) if vals.size > 1 else None
        entry["errors"] = sorted(set(entry["errors"]))[:3]
        table.append(entry)
    swept = lambda t: [
        str(v) if not isinstance(v, (int, float)) else v  # noqa: E731
        for k, v in t.items()
        if k not in ("block", "fixed", "seeds", "failed", "errors")
        and not k.endswith(("_mean", "_sd"))
    ]
    return sorted(table, key=lambda t: (t["block"], swept(t)))


def markdown(table, metrics) -> str:
    blocks = sorted({t["block"] for t in table})
    firsts = {b: next(t for t in table if t["block"] == b)["fixed"] for b in blocks}
    common = (
        {k: v for k, v in firsts[blocks[0]].items() if all(f.get(k) == v for f in firsts.values())}
        if blocks
        else {}
    )
    lines = [
        "every point: "
        + (", ".join(f"`{k}={v}`" for k, v in common.items()) or "the experiment's config"),
        "",
    ]
    for block in blocks:
        rows = [t for t in table if t["block"] == block]
        swept = [
            k
            for k in rows[0]
            if k not in ("block", "fixed", "seeds", "failed", "errors")
            and not k.endswith(("_mean", "_sd"))
        ]
        fixed = {k: v for k, v in rows[0]["fixed"].items() if k not in common}
        lines += [
            f"**block {block}**: " + ", ".join(f"`{k}={v}`" for k, v in fixed.items()),
            "",
            "| "
            + " | ".join(swept + [f"{m} (mean ± sd)" for m in metrics] + ["seeds ok", "failed"])
            + " |",
            "|" + "---|" * (len(swept) + len(metrics) + 2),
        ]
        for t in rows:
            cells = [str(t[k]) for k in swept]
            for m in metrics:
                mean, sd = t[f"{m}_mean"], t[f"{m}_sd"]
                cells.append(
                    "—"
                    if mean is None
                    else f"{mean:.3f} ± {sd:.3f}"
                    if sd is not None
                    else f"{mean:.3f}"
                )
            cells += [
                str(t["seeds"]),
                str(t["failed"]) + (f" ({'; '.join(t['errors'])})" if t["failed"] else ""),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def parse_args(argv=None):
    p = ArgumentParser(
        prog="python -m experiments.sweep",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--experiment", default="table1", choices=sorted(EXPERIMENTS))
    p.add_argument("--grid", type=Path, required=True, help="grid file (.toml or .json)")
    p.add_argument(
        "--out",
        type=out_dir,
        default=None,
        help="output folder (default results/<grid name>, with _smoke appended under --smoke)",
    )
    p.add_argument(
        "--smoke", action="store_true", help="the experiment's smoke budget, grid [smoke], 2 seeds"
    )
    p.add_argument(
        "--seeds", type=seed_list, default=None, help="comma-separated seeds instead of the grid's"
    )
    p.add_argument("--backend", default="local", choices=("local", "ray"))
    p.add_argument(
        "--ray-address", default=None, help="Ray cluster address (default: start a local one)"
    )
    p.add_argument("--ray-cpus", type=positive_float, default=1, help="CPUs Ray reserves per batch")
    p.add_argument(
        "--workers",
        type=nonneg_int,
        default=0,
        help="local backend: processes, each on one core with one XLA thread (0: one per core, "
        "1: batches in this process)",
    )
    p.add_argument(
        "--batch-size",
        type=positive_int,
        default=None,
        help="most points per vmapped batch (grid's by default)",
    )
    p.add_argument("--retry-failed", action="store_true", help="rerun points recorded as failed")
    p.add_argument(
        "--jax-cache",
        type=Path,
        default=None,
        help="persistent XLA compilation cache (a resumed sweep skips recompiling)",
    )
    p.add_argument("--no-progress", action="store_true")
    add_debug_flag(p)
    return p.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_args(argv)
    started = time.perf_counter()
    if args.jax_cache:
        jax.config.update("jax_compilation_cache_dir", str(args.jax_cache))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    else:
        enable_compilation_cache()  # the package default (SENSORSEG_JAX_CACHE; off to disable)
    seeds = args.seeds
    # The whole grid ([base], [smoke], every block) is checked before anything runs or is written.
    grid = load_grid(
        args.grid,
        seeds,
        smoke=args.smoke,
        resolve=lambda overrides, smoke: EXPERIMENTS[args.experiment](smoke=smoke).resolve(
            overrides
        ),
    )
    if grid.experiment not in (None, args.experiment):
        raise ParamError(
            f"{args.grid} is a grid for experiment {grid.experiment!r}, not --experiment "
            f"{args.experiment!r}"
        )
    name = grid.name or f"sweep_{args.grid.stem}"
    out = args.out or Path("results") / (name + ("_smoke" if args.smoke else ""))
    experiment = EXPERIMENTS[args.experiment](smoke=args.smoke)
    from sensorseg_jax.results import run_metadata

    meta = run_metadata()
    counts = run_sweep(
        experiment,
        grid.points,
        out,
        backend=args.backend,
        batch_size=args.batch_size or grid.batch_size,
        retry_failed=args.retry_failed,
        progress=not args.no_progress,
        ray_address=args.ray_address,
        ray_num_cpus=args.ray_cpus,
        workers=args.workers,
        run_meta={"commit": meta["commit"], "smoke": args.smoke},
    )
    keys = set(counts.pop("keys"))
    records = [r for r in ResultStore(out).records() if r["key"] in keys]
    metrics = experiment.summary_metrics
    summary_plot(
        records,
        metrics,
        out / "summary.png",
        title=f"{args.experiment} sweep {args.grid.name}"
        + (" (smoke budget)" if args.smoke else ""),
    )
    table = summary_rows(records, metrics)
    (out / "summary.md").write_text(markdown(table, metrics))
    try:
        from sensorseg_jax.sweeps import load_table

        load_table(out, keys).to_csv(out / "table.csv", index=False)
    except ImportError:
        pass
    payload = {
        "experiment": args.experiment,
        "grid": str(args.grid),
        "grid_spec": json.loads(
            json.dumps(
                {
                    "seeds": grid.seeds,
                    "base": grid.base,
                    "blocks": grid.blocks,
                    "batch_size": grid.batch_size,
                }
            )
        ),
        "smoke": args.smoke,
        "counts": counts,
        "records": len(records),
        # compute behind the records (each batch's wall time, whichever run made it); total_wall_seconds
        # is this invocation only (a resumed run skips what was recorded)
        "records_wall_seconds": sum(
            (r.get("meta") or {}).get("wall_seconds") or 0.0 for r in records
        ),
        "summary": table,
        "figures": ["summary.png"],
    }
    path = finish(out, payload, started)
    print(markdown(table, metrics))
    print(
        f"{counts['ok']} run, {counts['failed']} failed, {counts['skipped']} already recorded, "
        f"{counts['lost']} lost; {len(records)} records -> {path}"
    )
    return payload


if __name__ == "__main__":
    # Run the module under its importable name: Ray workers then unpickle the experiment
    # by reference (experiments.sweep.Table1Sweep), not as a copy of __main__.
    from experiments import sweep

    run_cli(sweep.main)
