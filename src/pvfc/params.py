"""Immutable parameter pytrees and their validation."""

from __future__ import annotations

import dataclasses
import numbers

import jax
import numpy as np


def pytree_dataclass(cls=None, *, meta: tuple[str, ...] = ()):
    """A frozen dataclass registered as a JAX pytree (fields not in ``meta`` are leaves).

    Used as ``@pytree_dataclass`` or ``@pytree_dataclass(meta=(...))``.

    Parameters
    ----------
    cls : type, optional
        The class to decorate; ``None`` when called with keyword arguments only.
    meta : tuple of str
        Names of fields that are static structure (hashable, part of the compiled
        function's identity) rather than array leaves.

    Returns
    -------
    type or callable
        The frozen, pytree-registered dataclass, or (with ``cls`` ``None``) the
        decorator that makes one.
    """

    def wrap(c):
        c = dataclasses.dataclass(frozen=True)(c)
        names = [f.name for f in dataclasses.fields(c)]
        data = [n for n in names if n not in meta]
        return jax.tree_util.register_dataclass(c, data_fields=data, meta_fields=list(meta))

    return wrap if cls is None else wrap(cls)


def is_concrete(value) -> bool:
    """True for plain numbers and numpy values (validation skips JAX tracers).

    Parameters
    ----------
    value : object
        A parameter value: a Python number, a numpy array or scalar, or a JAX array
        or tracer.

    Returns
    -------
    bool
        Whether ``value`` is known now (not traced), so it can be validated.
    """
    return isinstance(value, numbers.Number | np.ndarray | np.generic)


def require(
    obj, name: str, low: float | None = None, *, strict: bool = True, owner: str = ""
) -> None:
    """Raise ``ValueError`` naming the field when a concrete value is out of range.

    A value that is not concrete (:func:`is_concrete`: a JAX tracer) is not checked.

    Parameters
    ----------
    obj : object
        The parameter object that holds the field.
    name : str
        The field's name (an attribute of ``obj``).
    low : float, optional
        Lower bound; ``None`` checks finiteness only.
    strict : bool
        ``value > low`` when true, ``value >= low`` when false.
    owner : str
        Prefix of the field's name in the message (e.g. the class name).

    Raises
    ------
    ValueError
        When any element is not finite or violates the bound.
    """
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
