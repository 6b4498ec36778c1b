"""Explicit Runge–Kutta methods whose coefficients are data (Butcher tableaux)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

Array = jax.Array


def zeros_like(shapes):
    """Zeros in the structure, shapes and dtypes of ``shapes``.

    Parameters
    ----------
    shapes : pytree
        Of arrays or :class:`jax.ShapeDtypeStruct` (e.g. from :func:`jax.eval_shape`).

    Returns
    -------
    pytree of arrays
    """
    return jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), shapes)


def keep_first(i, held, new):
    """A loop's slot for what its first iteration computed: ``new`` at ``i = 0``,
    ``held`` after (the aux of :meth:`ExplicitRungeKutta.step` at its first stage; a
    control period's start, its first substep's first stage).

    Parameters
    ----------
    i : int array
        The iteration's index.
    held : pytree
        What the slot holds so far.
    new : pytree
        Iteration ``i``'s value, in ``held``'s structure.

    Returns
    -------
    pytree
        ``new`` when ``i = 0``, else ``held``.
    """
    return jax.tree.map(lambda a, b: jnp.where(i == 0, b, a), held, new)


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
    def chained(self) -> bool:
        """Whether each stage uses only the previous stage's slope (``a_ij = 0`` for
        ``j < i − 1``), as RK4, Heun and Euler do: :meth:`step` then carries one slope
        instead of a table of them."""
        return all(all(v == 0.0 for v in row[:-1]) for row in self.a[1:])

    @property
    def stages(self) -> int:
        """Number of stages ``s`` (function evaluations per step)."""
        return len(self.b)

    def step(
        self,
        f: Callable[[Array, Array], Array],
        t: Array,
        y,
        h: float,
        k1=None,
        *,
        has_aux: bool = False,
    ):
        """One step of size ``h`` for ``ẏ = f(t, y)``; ``y`` may be any pytree.

        The stages run in one ``fori_loop`` whose body evaluates ``f`` once, the
        tableau read from arrays by the stage index: a compiled step holds one copy of
        ``f`` instead of one per stage, and that is most of what compiling a closed loop
        costs (issue 37; each loop chunk alone in a new process, empty cache, one
        sitting: ``paper`` 1.77 → 1.03 s, ``experiment`` 4.04 → 1.93 s, ``goal``'s
        continuous timing 5.63 → 3.36 s, the energy budget of ``experiment``
        14.9 → 4.4 s). It costs the run some speed: ``paper``'s loop 1.02–1.16× the
        written-out stages' (``benchmarks/floor.py``, interleaved; a batch lane of 64 is
        not slower, ``benchmarks/vector_floor.py``). A method whose stages each use only
        the previous slope (:attr:`chained`: RK4, Heun, Euler) carries that slope and
        the weighted sum through the loop; any other keeps a table of the slopes. Stage
        ``i`` adds ``(h a_ij) k_j`` in the order ``j = 0, 1, …``, its zero coefficients
        too: those terms are exact zeros, so wherever the slopes are finite the stages
        are the written-out method's arithmetic, operation for operation. With FMA
        contraction off (``--xla_cpu_max_isa=AVX``) the ``experiment``, ``paper`` and
        ``goal`` presets' arrays are the written-out stages' bit for bit (114 of 114);
        with it on, LLVM contracts other multiply–adds in the two programs and the runs
        round apart (every preset within 1.8e-9 of a variable's scale,
        ``tools/baseline.py``). A non-finite slope that a zero coefficient leaves out
        makes the later stages NaN where the written-out method kept ``±inf``: the step
        is non-finite either way.

        ``k1``: ``f(t, y)`` when the caller has it already (the first stage is at
        ``c_1 = 0``), so it is not evaluated twice. ``has_aux``: ``f`` returns
        ``(ẏ, aux)`` and the step ``(y(t + h), aux at the first stage)``, i.e. at
        ``(t, y)`` itself: what a caller logs at the step's start (the joint forces, the
        torques) then comes from the stage that computed it, not from one more copy of
        ``f``.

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
            ``f(t, y)``, already evaluated; allowed only when ``c[0] = 0`` and without
            ``has_aux``.
        has_aux : bool
            ``f`` returns ``(ẏ, aux)``, ``aux`` any pytree.

        Returns
        -------
        pytree of arrays
            The state at ``t + h``; with ``has_aux``, ``(state, aux)``, ``aux`` of the
            first stage.
        """
        if k1 is not None and self.c[0] != 0.0:
            raise ValueError(f"{self.name}: k1 can be reused only when c[0] = 0")
        if k1 is not None and has_aux:
            raise ValueError(f"{self.name}: k1 and has_aux exclude each other (the first "
                             "stage's aux is computed with its slope)")  # fmt: skip
        s = self.stages
        rate = f if has_aux else (lambda tt, yy: (f(tt, yy), ()))
        shapes, aux_shapes = jax.eval_shape(rate, t, y) if k1 is None else (k1, ())
        aux0 = zeros_like(aux_shapes)
        first = 0 if k1 is None else 1
        C = jnp.asarray(np.asarray(self.c, dtype=float))

        if self.chained:
            # each stage from the previous slope alone (RK4, Heun, Euler): the loop
            # carries that slope and the weighted sum, no table of slopes to index
            A = jnp.asarray([0.0] + [self.a[i][i - 1] for i in range(1, s)])
            B = jnp.asarray(np.asarray(self.b, dtype=float))

            def stage(i, carry):
                kp, out, aux = carry
                hi = h * A[i]
                ki, ai = rate(t + C[i] * h, jax.tree.map(lambda u, k: u + hi * k, y, kp))
                hb = h * B[i]
                out = jax.tree.map(lambda u, k: u + hb * k, out, ki)
                return ki, out, keep_first(i, aux, ai)

            if k1 is None:
                kp = zeros_like(shapes)
                out = y
            else:
                kp = k1
                out = jax.tree.map(lambda u, k: u + (h * self.b[0]) * k, y, k1)
            _, out, aux0 = jax.lax.fori_loop(first, s, stage, (kp, out, aux0))
            return (out, aux0) if has_aux else out

        ks = jax.tree.map(lambda k: jnp.zeros((s, *jnp.shape(k)), jnp.result_type(k)), shapes)
        if k1 is not None:
            ks = jax.tree.map(lambda K, k: K.at[0].set(k), ks, k1)
        a = np.zeros((s, s))
        for i, row in enumerate(self.a):
            a[i, :i] = row
        # the slopes some later stage uses: the others are never added
        used = [j for j in range(s) if np.any(a[:, j] != 0.0)]
        A = jnp.asarray(a)

        def stage_table(i, carry):
            ks, aux = carry
            yi = y
            for j in used:
                hij = h * A[i, j]
                kj = jax.tree.map(lambda K, j=j: K[j], ks)
                yi = jax.tree.map(lambda u, k, hij=hij: u + hij * k, yi, kj)
            ki, ai = rate(t + C[i] * h, yi)
            return jax.tree.map(lambda K, k: K.at[i].set(k), ks, ki), keep_first(i, aux, ai)

        ks, aux0 = jax.lax.fori_loop(first, s, stage_table, (ks, aux0))
        out = y
        for i, bi in enumerate(self.b):
            if bi != 0.0:
                ki = jax.tree.map(lambda K, i=i: K[i], ks)
                out = jax.tree.map(lambda u, kk, bi=bi: u + (h * bi) * kk, out, ki)
        return (out, aux0) if has_aux else out


RK4 = ExplicitRungeKutta(
    name="rk4",
    a=((), (0.5,), (0.0, 0.5), (0.0, 0.0, 1.0)),
    b=(1 / 6, 1 / 3, 1 / 3, 1 / 6),
    c=(0.0, 0.5, 0.5, 1.0),
)

EULER = ExplicitRungeKutta(name="euler", a=((),), b=(1.0,), c=(0.0,))

HEUN = ExplicitRungeKutta(name="heun", a=((), (1.0,)), b=(0.5, 0.5), c=(0.0, 1.0))

METHODS = {m.name: m for m in (RK4, HEUN, EULER)}
