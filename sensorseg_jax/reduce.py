"""Index reductions that vectorise on CPU.

XLA on CPU runs argmin's value-and-index reduction as a scalar loop over the reduced axis, where
a plain min reduces vectorised. In the tick of a batched rollout or of method 2's learner that
loop dominated: `benchmarks.classify` (method 1's classify, 2.0-5.2x) and method 2's nearest
datum among 6144 (25 us against 3 us per call, one core).
"""

from __future__ import annotations

import jax.numpy as jnp


def first_argmin(v):
    """`jnp.argmin` over the last axis: the same index (the first minimum, or the first NaN),
    as a min and a min of the indices that hold it."""
    nan = jnp.isnan(v)  # argmin's NaN is the least value; XLA's vectorised min may skip it
    hit = jnp.where(jnp.any(nan, axis=-1, keepdims=True), nan, v == jnp.min(v, -1, keepdims=True))
    first = jnp.where(hit, jnp.arange(v.shape[-1], dtype=jnp.float32), v.shape[-1])
    return jnp.min(first, axis=-1).astype(jnp.int32)
