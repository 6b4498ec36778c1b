"""The velocity-field protocol and plain user functions as fields (MODEL.md §2)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, runtime_checkable

import jax
import jax.numpy as jnp

Array = jax.Array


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
    form; ``check_field`` compares either against central differences.
    """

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
        return jax.jacfwd(self.__call__)(jnp.asarray(x, dtype=jnp.float64))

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
