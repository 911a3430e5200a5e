"""Immutable dataclasses that are JAX pytrees.

Fields are array leaves (so `vmap` can sweep them) unless marked `static()`,
which makes them hashable metadata that fixes shapes or code paths.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax


def static(default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A dataclass field that is pytree metadata, not a leaf."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def derived(default: Any = None) -> Any:
    """A leaf field computed from the others (e.g. `params.prepare_soccer`), never set by hand:
    `replace` clears it unless named, and it is left out of equality, repr and JSON."""
    return dataclasses.field(default=default, repr=False, compare=False, metadata={"derived": True})


def is_derived(field: dataclasses.Field) -> bool:
    return bool(field.metadata.get("derived", False))


def pytree_dataclass(cls):
    """`@dataclass(frozen=True)` registered as a pytree (static fields as metadata)."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    stale = [f.name for f in fields if is_derived(f)]  # cleared by any replace not naming them
    if "replace" not in cls.__dict__:  # a class may define its own (e.g. to keep derived fields)
        cls.replace = lambda self, **changes: dataclasses.replace(
            self, **{**dict.fromkeys(stale), **changes}
        )
    return cls


def is_concrete(x: Any) -> bool:
    """True when `x` holds a value we can check in Python (not a tracer)."""
    return not isinstance(x, jax.core.Tracer)
