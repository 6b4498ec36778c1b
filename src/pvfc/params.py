"""Immutable parameter pytrees and their validation."""

from __future__ import annotations

import dataclasses
import numbers

import jax
import numpy as np


def pytree_dataclass(cls=None, *, meta: tuple[str, ...] = ()):
    """A frozen dataclass registered as a JAX pytree (fields not in ``meta`` are leaves)."""

    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in meta]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(meta))

    return wrap if cls is None else wrap(cls)


def is_concrete(value) -> bool:
    """True for plain numbers and numpy values (validation skips JAX tracers)."""
    return isinstance(value, numbers.Number | np.ndarray | np.generic)


def require(
    obj, name: str, low: float | None = None, *, strict: bool = True, owner: str = ""
) -> None:
    """Raise ``ValueError`` naming the field when a concrete value is out of range."""
    value = getattr(obj, name)
    if not is_concrete(value):
        return
    arr = np.asarray(value, dtype=float)
    label = f"{owner}.{name}" if owner else name
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{label} must be finite, got {value!r}")
    if low is not None:
        bad = arr <= low if strict else arr < low
        if np.any(bad):
            rel = ">" if strict else ">="
            raise ValueError(f"{label} must be {rel} {low:g}, got {value!r}")
