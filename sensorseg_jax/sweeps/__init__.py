"""Parameter sweeps: grids of configs x seeds, batched with vmap, sharded over local devices,
optionally on Ray; one atomic JSON record per (config, seed); `load_table` for analysis.

This package knows nothing of any particular experiment (it imports no method and no
`experiments` module): an experiment plugs in as an `Experiment` subclass.
"""

from sensorseg_jax.sweeps.batching import batched, shard_batch, stack, unstack
from sensorseg_jax.sweeps.grid import Grid, Point, apply_overrides, load_grid, parse_grid
from sensorseg_jax.sweeps.runner import Experiment, execute_batch, plan, run_sweep
from sensorseg_jax.sweeps.store import FAILED, OK, ResultStore, load_table, record_key

__all__ = [
    "batched",
    "shard_batch",
    "stack",
    "unstack",
    "Grid",
    "Point",
    "apply_overrides",
    "load_grid",
    "parse_grid",
    "Experiment",
    "execute_batch",
    "plan",
    "run_sweep",
    "FAILED",
    "OK",
    "ResultStore",
    "load_table",
    "record_key",
]
