"""The sweep runner: points (config overrides x seed) -> one record each in a `ResultStore`.

    run_sweep(experiment, grid.points, out)                  # this machine
    run_sweep(experiment, grid.points, out, backend="ray")   # a Ray cluster (pip install -e '.[cluster]')

1. Every point is resolved to a config (`experiment.resolve`); one that does not
   resolve (unknown field, invalid value) is recorded as failed at once.
2. Resolved points are grouped by `experiment.batch_key(config)` (equal keys: the
   configs differ only in array leaves and run as one jitted vmap; None: alone),
   in grid order, and cut into batches of at most `batch_size`. Batches depend on
   the grid only, never on what has finished, so a resumed sweep runs the very
   batches an uninterrupted one would.
3. A batch whose records all exist is skipped; otherwise it runs whole and only its
   missing records are written (existing records are never rewritten).
4. A batch that raises is rerun one point at a time, so a config that raises is
   recorded as failed (error and traceback) and its batch-mates still finish.
Records are written by this process, as batches finish (with Ray or local workers, in
completion order); a kill loses at most the batches in flight.

Local backend, `workers`: 1 runs the batches in this process, one after another (XLA
uses every core for each, and may sum in another order than one thread: other low bits).
N > 1 runs them in N worker processes (`one_core_pool`), each pinned to one
core with one XLA thread (`sensorseg_jax._xla.pin_to_one_core`): on the 2-core CPU this
layout ran the paper step 1.6-1.75x more env-ticks per CPU second than one process
with XLA's default thread pool (results/throughput/flags_ab.json). `workers=0`: one per available
core, at most one per batch. A worker that dies loses its batch (not recorded, the
next run retries it), like a lost Ray worker. On Ray, a batch whose worker or
node is lost (after Ray's own task retries) is not recorded: the next run retries it.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import time
import traceback as tb
from datetime import datetime, timezone
from typing import Any, Hashable, Iterable, Sequence

from sensorseg_jax._xla import worker_count
from sensorseg_jax.results import to_jsonable, write_json_atomic
from sensorseg_jax.sweeps.grid import Point, apply_overrides
from sensorseg_jax.sweeps.store import FAILED, OK, ResultStore, record_key


class Experiment:
    """What the runner needs from an experiment. Subclass; keep instances picklable (Ray).

    `base_config()`: the config every point's overrides apply to.
    `resolve(overrides)`: the point's config; raise for a bad one (recorded as failed).
    `batch_key(config)`: hashable; equal keys may share one `run_batch` call; None: alone.
    `run_batch(configs, seeds)`: one metrics dict per (config, seed), in order (an
        exception instance in its place records that point as failed).
    `identity(config)`: what identifies a point's config (hashed into its record key,
        stored in the record); default the whole config.
    """

    name = "experiment"
    summary_metrics: tuple[str, ...] = ()

    def base_config(self):
        raise NotImplementedError

    def resolve(self, overrides: dict):
        config = apply_overrides(self.base_config(), overrides)
        return config.validate() if hasattr(config, "validate") else config

    def batch_key(self, config) -> Hashable | None:
        return None

    def run_batch(self, configs: Sequence, seeds: Sequence[int]) -> list[dict]:
        return [self.run_one(c, s) for c, s in zip(configs, seeds)]

    def run_one(self, config, seed: int) -> dict:
        raise NotImplementedError

    def identity(self, config):
        return config


@dataclasses.dataclass
class Task:
    point: Point
    key: str
    config: Any = None
    error: str | None = None
    traceback: str | None = None


@dataclasses.dataclass
class Batch:
    index: int
    tasks: list[Task]


def _failure(exc: BaseException) -> dict:
    return {
        "status": FAILED,
        "error": f"{type(exc).__name__}: {exc}",
        "traceback": "".join(tb.format_exception(exc)),
    }


def execute_batch(experiment: Experiment, configs: Sequence, seeds: Sequence[int]) -> list[dict]:
    """Run one batch; returns one outcome per point. A failing batch is retried point by point."""
    t0 = time.perf_counter()
    try:
        metrics = experiment.run_batch(list(configs), list(seeds))
        if len(metrics) != len(configs):
            raise RuntimeError(
                f"{experiment.name}.run_batch returned {len(metrics)} results "
                f"for {len(configs)} points"
            )
        wall = time.perf_counter() - t0
        timing = {
            "batch_wall_seconds": wall,
            "wall_seconds": wall / len(configs),
            "isolated": False,
        }
        return [
            {**_failure(m), **timing}
            if isinstance(m, BaseException)
            else {"status": OK, "metrics": to_jsonable(m), **timing}
            for m in metrics
        ]
    except Exception as exc:  # noqa: BLE001 - recorded, the sweep goes on
        if len(configs) == 1:
            return [{**_failure(exc), "wall_seconds": time.perf_counter() - t0, "isolated": False}]
    outcomes = []
    for c, s in zip(configs, seeds):
        (one,) = execute_batch(experiment, [c], [s])
        outcomes.append({**one, "isolated": True})
    return outcomes


def plan(experiment: Experiment, points: Iterable[Point], batch_size: int | None = None):
    """Resolve points and cut them into batches (see the module docstring). Returns
    (batches, unresolved tasks)."""
    groups: dict[Hashable, list[Task]] = {}
    unresolved, seen = [], set()
    for i, p in enumerate(points):
        try:
            config = experiment.resolve(p.overrides)
            task = Task(
                point=p,
                key=record_key(experiment.name, experiment.identity(config), p.seed),
                config=config,
            )
        except Exception as exc:  # noqa: BLE001
            fail = _failure(exc)
            task = Task(
                point=p,
                key=record_key(experiment.name, {"unresolved": p.overrides}, p.seed),
                error=fail["error"],
                traceback=fail["traceback"],
            )
            unresolved.append(task)
            continue
        if task.key in seen:  # the same (config, seed) listed twice: one record
            continue
        seen.add(task.key)
        bk = experiment.batch_key(task.config)
        groups.setdefault(("alone", i) if bk is None else ("batch", bk), []).append(task)
    batches = []
    for tasks in groups.values():
        step = batch_size or len(tasks)
        for lo in range(0, len(tasks), step):
            batches.append(Batch(index=len(batches), tasks=tasks[lo : lo + step]))
    return batches, unresolved


def _meta(run_meta: dict, **extra) -> dict:
    return {
        "finished_at": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        **run_meta,
        **extra,
    }


def make_record(
    experiment: Experiment, task: Task, outcome: dict, batch: Batch | None, run_meta: dict
) -> dict:
    p = task.point
    return {
        "key": task.key,
        "experiment": experiment.name,
        "status": outcome["status"],
        "seed": p.seed,
        "params": dict(p.overrides),
        "block": p.block,
        "swept": list(p.swept),
        "metrics": outcome.get("metrics"),
        "error": outcome.get("error"),
        "traceback": outcome.get("traceback"),
        "batch": None
        if batch is None
        else {
            "index": batch.index,
            "size": len(batch.tasks),
            "isolated": outcome.get("isolated", False),
        },
        "config": None if task.config is None else to_jsonable(experiment.identity(task.config)),
        "meta": _meta(
            run_meta,
            wall_seconds=outcome.get("wall_seconds"),
            batch_wall_seconds=outcome.get("batch_wall_seconds"),
        ),
    }


def _finished(record: dict | None, retry_failed: bool) -> bool:
    return record is not None and (record["status"] == OK or not retry_failed)


def run_sweep(
    experiment: Experiment,
    points: Sequence[Point],
    out,
    *,
    backend: str = "local",
    batch_size: int | None = None,
    retry_failed: bool = False,
    progress: bool = True,
    ray_address: str | None = None,
    ray_num_cpus: float = 1,
    run_meta: dict | None = None,
    workers: int = 1,
) -> dict:
    """Run every point not yet recorded under `out`; returns counts and the points' record keys."""
    from tqdm.auto import tqdm

    if backend not in ("local", "ray"):
        raise ValueError(f"backend={backend!r} must be 'local' or 'ray'")
    store = ResultStore(out)
    run_meta = dict(run_meta or {}, backend=backend)
    batches, unresolved = plan(experiment, points, batch_size)
    counts = {"points": len(points), "skipped": 0, "ok": 0, "failed": 0, "lost": 0}
    for task in unresolved:
        if _finished(store.get(task.key), retry_failed):
            counts["skipped"] += 1
            continue
        store.put(
            make_record(
                experiment,
                task,
                {"status": FAILED, "error": task.error, "traceback": task.traceback},
                None,
                run_meta,
            )
        )
        counts["failed"] += 1
    todo = []
    for b in batches:
        pending = [t for t in b.tasks if not _finished(store.get(t.key), retry_failed)]
        counts["skipped"] += len(b.tasks) - len(pending)
        if pending:
            todo.append((b, {t.key for t in pending}))
    write_json_atomic(
        store.out / "sweep.json",
        {
            "experiment": experiment.name,
            "backend": backend,
            "batch_size": batch_size,
            "keys": [t.key for b in batches for t in b.tasks] + [t.key for t in unresolved],
            "batches": [[t.key for t in b.tasks] for b in batches],
            **run_meta,
        },
    )

    bar = tqdm(
        total=sum(len(p) for _, p in todo),
        desc=f"sweep {experiment.name}",
        unit="run",
        disable=not progress,
        smoothing=0.1,
    )

    def record(batch: Batch, pending: set, outcomes: list[dict]):
        for task, outcome in zip(batch.tasks, outcomes):
            if task.key in pending:
                store.put(make_record(experiment, task, outcome, batch, run_meta))
                counts[outcome["status"]] += 1
        bar.update(len(pending))
        bar.set_postfix(ok=counts["ok"], failed=counts["failed"], skipped=counts["skipped"])

    def lost(batch: Batch, pending: set, exc: BaseException):
        # Infrastructure, not the config: nothing is recorded, so a rerun retries the batch.
        counts["lost"] += len(pending)
        bar.write(
            f"batch {batch.index} lost ({type(exc).__name__}: {exc}); rerun the sweep to retry it"
        )

    try:
        # The local backend: `workers` processes, or with 0 one per available core.
        n_workers = worker_count(workers, len(todo)) if backend == "local" else 0
        if backend == "local" and n_workers <= 1:
            for batch, pending in todo:
                record(
                    batch,
                    pending,
                    execute_batch(
                        experiment,
                        [t.config for t in batch.tasks],
                        [t.point.seed for t in batch.tasks],
                    ),
                )
        elif backend == "local":
            _run_on_workers(experiment, todo, record, lost, n_workers)
        else:
            _run_on_ray(experiment, todo, record, lost, ray_address, ray_num_cpus)
    finally:
        bar.close()
    counts["keys"] = [t.key for b in batches for t in b.tasks] + [t.key for t in unresolved]
    return counts


def _run_on_workers(experiment, todo, record, lost, n_workers: int):
    from concurrent.futures import as_completed

    from sensorseg_jax._xla import one_core_pool

    with one_core_pool(n_workers) as pool:
        futures = {
            pool.submit(
                execute_batch,
                experiment,
                [t.config for t in b.tasks],
                [t.point.seed for t in b.tasks],
            ): (b, p)
            for b, p in todo
        }
        for future in as_completed(futures):
            batch, pending = futures[future]
            try:
                outcomes = future.result()
            except Exception as exc:  # noqa: BLE001 - a dead worker (config errors never get here)
                lost(batch, pending, exc)
                continue
            record(batch, pending, outcomes)


def _run_on_ray(experiment, todo, record, lost, address, num_cpus):
    try:
        import ray
    except ImportError as e:
        raise ImportError("backend='ray' needs ray: pip install -e '.[cluster]'") from e
    if not ray.is_initialized():
        ray.init(address=address)
    remote = ray.remote(num_cpus=num_cpus)(execute_batch)
    exp_ref = ray.put(experiment)
    refs = {
        remote.remote(exp_ref, [t.config for t in b.tasks], [t.point.seed for t in b.tasks]): (b, p)
        for b, p in todo
    }
    while refs:
        done, _ = ray.wait(list(refs), num_returns=1)
        for ref in done:
            batch, pending = refs.pop(ref)
            try:
                outcomes = ray.get(ref)
            except Exception as exc:  # noqa: BLE001 - lost worker/node (config errors never get here)
                lost(batch, pending, exc)
                continue
            record(batch, pending, outcomes)
