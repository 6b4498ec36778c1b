"""Explicit Runge–Kutta methods whose coefficients are data (Butcher tableaux)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax

Array = jax.Array


@dataclass(frozen=True)
class ExplicitRungeKutta:
    """An explicit Runge–Kutta method given by its Butcher tableau.

    Parameters
    ----------
    name
        Short name.
    a
        Strictly lower-triangular stage matrix, as a tuple of rows.
    b
        Weights, summing to 1.
    c
        Nodes, ``c_i = Σ_j a_ij``.
    """

    name: str
    a: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    c: tuple[float, ...]

    def __post_init__(self):
        s = len(self.b)
        if len(self.c) != s or len(self.a) != s:
            raise ValueError(
                f"{self.name}: tableau sizes differ (a {len(self.a)}, b {s}, c {len(self.c)})"
            )
        for i, row in enumerate(self.a):
            if len(row) != i:
                raise ValueError(
                    f"{self.name}: row {i} of a must have {i} entries (explicit method)"
                )
            if abs(sum(row) - self.c[i]) > 1e-14:
                raise ValueError(f"{self.name}: c[{i}] = {self.c[i]} differs from sum(a[{i}])")
        if abs(sum(self.b) - 1.0) > 1e-14:
            raise ValueError(f"{self.name}: weights b sum to {sum(self.b)}, not 1")

    @property
    def stages(self) -> int:
        """Number of stages ``s`` (function evaluations per step)."""
        return len(self.b)

    def step(self, f: Callable[[Array, Array], Array], t: Array, y, h: float, k1=None):
        """One step of size ``h`` for ``ẏ = f(t, y)``; ``y`` may be any pytree.

        ``k1``: ``f(t, y)`` when the caller has it already (the first stage is at
        ``c_1 = 0``), so it is not evaluated twice.

        Parameters
        ----------
        f : callable
            Right-hand side ``f(t, y) -> ẏ``, returning a pytree shaped like ``y``.
        t : scalar array
            Time at the step's start (s).
        y : pytree of arrays
            State at ``t``.
        h : float
            Step size (s).
        k1 : pytree of arrays, optional
            ``f(t, y)``, already evaluated; allowed only when ``c[0] = 0``.

        Returns
        -------
        pytree of arrays
            The state at ``t + h``.
        """
        if k1 is not None and self.c[0] != 0.0:
            raise ValueError(f"{self.name}: k1 can be reused only when c[0] = 0")
        ks = []
        for i in range(self.stages):
            if i == 0 and k1 is not None:
                ks.append(k1)
                continue
            yi = y
            for j, aij in enumerate(self.a[i]):
                if aij != 0.0:
                    yi = jax.tree.map(lambda u, k, aij=aij: u + (h * aij) * k, yi, ks[j])
            ks.append(f(t + self.c[i] * h, yi))
        out = y
        for bi, k in zip(self.b, ks, strict=True):
            if bi != 0.0:
                out = jax.tree.map(lambda u, kk, bi=bi: u + (h * bi) * kk, out, k)
        return out


RK4 = ExplicitRungeKutta(
    name="rk4",
    a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    c=(0.0, 0.5, 0.5, 1.0),
)

EULER = ExplicitRungeKutta(name="euler", a=((),), b=(1.0,), c=(0.0,))

HEUN = ExplicitRungeKutta(name="heun", a=((), (1.0,)), b=(0.5, 0.5), c=(0.0, 1.0))

METHODS = {m.name: m for m in (RK4, HEUN, EULER)}
