"""One jitted `vmap` per batch of configs x seeds, split over the local devices.

Configs are pytrees (`@pytree_dataclass`): their array fields are leaves that
`vmap` can sweep, their static fields are part of the tree structure. Configs that
differ only in leaves therefore stack into one batched pytree and run as one
compiled call; `same_structure` tells which can.

Across devices the batch axis is sharded with `jax.sharding` (a 1-D mesh named
"batch"): the batch is padded to a multiple of the device count by repeating its
last member (dropped from the output), placed with `NamedSharding(mesh, P("batch"))`
and the jitted vmap is partitioned by XLA. Members never interact, so a member's
result does not depend on the others (up to float reassociation that a different
batch size may bring).
"""

from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def structure(tree):
    """Hashable tree structure, static fields included: equal -> stackable."""
    return jax.tree.structure(tree)


def same_structure(trees) -> bool:
    return len({structure(t) for t in trees}) <= 1


def stack(trees: Sequence):
    """[tree, ...] -> one tree with a leading batch axis."""
    if not same_structure(trees):
        raise ValueError(
            "cannot stack configs whose static fields differ: "
            f"{sorted({str(structure(t)) for t in trees})[:2]}"
        )
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def unstack(tree, n: int) -> list:
    """The inverse of `stack` (host numpy leaves)."""
    tree = jax.device_get(tree)
    return [jax.tree.map(lambda a: a[i], tree) for i in range(n)]


def batch_size(tree) -> int:
    sizes = {np.shape(x)[0] for x in jax.tree.leaves(tree)}
    if len(sizes) != 1:
        raise ValueError(f"batched inputs disagree on the batch size: {sorted(sizes)}")
    return sizes.pop()


def pad_batch(tree, multiple: int):
    """Pad the leading axis to a multiple of `multiple` by repeating the last member."""
    n = batch_size(tree)
    extra = (-n) % multiple
    if not extra:
        return tree
    return jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], extra, axis=0)]), tree)


def batch_mesh(devices=None) -> Mesh:
    devices = jax.local_devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), ("batch",))


def shard_batch(tree, devices=None):
    """Pad and place a batched pytree with its leading axis split over `devices`."""
    mesh = batch_mesh(devices)
    tree = pad_batch(tree, mesh.size)
    return jax.device_put(tree, NamedSharding(mesh, PartitionSpec("batch")))


def batched(fn: Callable, devices=None) -> Callable:
    """`fn(*members) -> out` -> `call(*batched_args) -> out` with a leading batch axis.

    One `jax.jit(jax.vmap(fn))` (compiled once per input structure and shape); with
    more than one device the inputs are sharded over them. Keep the returned callable
    to reuse its compilation. Outputs come back as host numpy arrays.
    """
    jitted = jax.jit(jax.vmap(fn))

    def call(*args):
        n = batch_size(args)
        devs = jax.local_devices() if devices is None else list(devices)
        if len(devs) > 1:
            args = shard_batch(args, devs)
        out = jax.device_get(jitted(*args))
        return jax.tree.map(lambda a: a[:n], out)

    call.jitted = jitted
    return call
