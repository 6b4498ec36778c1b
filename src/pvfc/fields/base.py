"""The velocity-field protocol and plain user functions as fields (MODEL.md §2).

Every field computes in float64 without a prior :func:`pvfc.configure`: constructing a
:class:`FieldBase` (any of pvfc's fields, or a user's subclass) calls
:func:`pvfc.runtime.ensure_x64`, and its ``__call__``, ``jacobian`` and
``value_and_jacobian`` take their configuration through :func:`as_float64` (a float32
or integer ``x`` is promoted; a float64 one passes unchanged, so compiled loops are
the same bit for bit).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.runtime import ensure_x64

Array = jax.Array

#: the methods of a field whose first argument is the configuration ``x``
_EVALUATIONS = ("__call__", "jacobian", "value_and_jacobian")


def as_float64(x) -> Array:
    """``x`` as a float64 array; a float64 array (traced or not) is returned as it is.

    A float32 value is exact in float64, so a float32 input is evaluated at exactly the
    point given, in double precision; the result is float64 either way.

    Parameters
    ----------
    x : array_like
        A configuration, velocity, … (any real dtype).

    Returns
    -------
    array
        float64 (requires ``jax_enable_x64``: :func:`pvfc.runtime.ensure_x64`).
    """
    if getattr(x, "dtype", None) == jnp.float64:
        return x
    return jnp.asarray(x, dtype=jnp.float64)


def in_blocks(fn, x, n: int) -> np.ndarray:
    """``fn`` (a compiled map over ``n`` points) at every row of ``x``, in blocks of
    ``n`` rows, the last padded with copies of its first row: one compiled shape serves
    any number of points (:func:`pvfc.fields.check_field`'s refinement, the metrics'
    distances).

    Parameters
    ----------
    fn : callable
        ``(n, ...) array -> (n, ...) array``, row by row.
    x : (K, ...) array_like
        The points.
    n : int
        The block's rows.

    Returns
    -------
    (K, ...) ndarray
    """
    x = np.asarray(x)
    if len(x) == 0:
        return np.asarray(fn(jnp.zeros((n, *x.shape[1:]), x.dtype)))[:0]
    out = []
    for i in range(0, len(x), n):
        blk = x[i : i + n]
        pad = np.concatenate([blk, np.repeat(blk[:1], n - len(blk), axis=0)])
        out.append(np.asarray(fn(jnp.asarray(pad)))[: len(blk)])
    return np.concatenate(out)


def _in_float64(method):
    """``method(self, x, ...)`` with ``x`` through :func:`as_float64`."""

    @functools.wraps(method)
    def evaluate(self, x, *args, **kwargs):
        return method(self, as_float64(x), *args, **kwargs)

    evaluate._float64 = True
    return evaluate


@runtime_checkable
class VelocityField(Protocol):
    """A time-invariant desired velocity ``V(x)`` on a configuration space.

    A field is called with a configuration ``x`` of shape ``(n,)`` and returns a
    velocity of the same shape; ``jacobian(x)`` returns ``∂V/∂x`` of shape ``(n, n)``.
    """

    def __call__(self, x: Array) -> Array: ...

    def jacobian(self, x: Array) -> Array:
        """The Jacobian ``∂V/∂x`` at ``x``.

        Parameters
        ----------
        x : (n,) array
            Configuration (for the paper's task: the object's centre ``x_o``, m).

        Returns
        -------
        (n, n) array
            ``J[i, j] = ∂V_i/∂x_j``.
        """
        ...


class FieldBase:
    """Base class: the Jacobian by forward-mode automatic differentiation.

    Subclasses implement ``__call__`` and may override ``jacobian`` with an analytic
    form; ``check_field`` compares either against central differences. Constructing
    one calls :func:`pvfc.runtime.ensure_x64`, and each subclass's ``__call__``,
    ``jacobian`` and ``value_and_jacobian`` receive ``x`` in float64 (module docstring).
    """

    def __new__(cls, *args, **kwargs):
        ensure_x64()  # a field may build arrays at construction: float64 ones
        return super().__new__(cls)

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for name in _EVALUATIONS:
            method = cls.__dict__.get(name)
            if callable(method) and not getattr(method, "_float64", False):
                setattr(cls, name, _in_float64(method))

    def __call__(self, x: Array) -> Array:  # pragma: no cover - abstract
        raise NotImplementedError

    def jacobian(self, x: Array) -> Array:
        """``∂V/∂x`` at ``x`` by ``jax.jacfwd`` of ``__call__`` (in float64).

        Parameters
        ----------
        x : (n,) array
            Configuration.

        Returns
        -------
        (n, n) array
            ``J[i, j] = ∂V_i/∂x_j``.
        """
        return jax.jacfwd(self.__call__)(as_float64(x))

    def value_and_jacobian(self, x: Array) -> tuple[Array, Array]:
        """``(V(x), ∂V/∂x)`` in one pass (used once per control period).

        Parameters
        ----------
        x : (n,) array
            Configuration.

        Returns
        -------
        V : (n,) array
            The desired velocity at ``x``.
        J : (n, n) array
            Its Jacobian ``∂V/∂x``.
        """
        x = as_float64(x)
        return self(x), self.jacobian(x)


class FunctionField(FieldBase):
    """A plain Python/JAX function ``x -> V(x)`` used as a field.

    Parameters
    ----------
    fn
        JAX-traceable function of one array argument.
    jacobian
        Optional analytic Jacobian ``x -> ∂V/∂x``; by default ``jax.jacfwd(fn)``.
    """

    def __init__(
        self, fn: Callable[[Array], Array], jacobian: Callable[[Array], Array] | None = None
    ):
        if not callable(fn):
            raise TypeError(f"fn must be callable x -> V(x), got {type(fn)!r}")
        self._fn = fn
        self._jac = jacobian

    def __call__(self, x: Array) -> Array:
        return jnp.asarray(self._fn(x))

    def jacobian(self, x: Array) -> Array:
        """``∂V/∂x``: the analytic ``jacobian`` if one was given, else by ``jax.jacfwd``.

        Parameters
        ----------
        x : (n,) array
            Configuration.

        Returns
        -------
        (n, n) array
            ``J[i, j] = ∂V_i/∂x_j``.
        """
        if self._jac is None:
            return super().jacobian(x)
        return jnp.asarray(self._jac(x))


def as_field(field: VelocityField | Callable[[Array], Array]) -> VelocityField:
    """Accept a field object or a plain function.

    Parameters
    ----------
    field : VelocityField or callable
        An object with ``__call__`` and ``jacobian`` (returned as it is), or a plain
        JAX-traceable function ``x -> V(x)`` (wrapped in a :class:`FunctionField`).

    Returns
    -------
    VelocityField

    Raises
    ------
    TypeError
        When ``field`` is not callable.
    """
    if hasattr(field, "jacobian") and callable(field):
        return field  # type: ignore[return-value]
    if callable(field):
        return FunctionField(field)
    raise TypeError(f"field must be a VelocityField or a callable x -> V(x), got {type(field)!r}")
