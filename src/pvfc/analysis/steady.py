"""The steady motion of the sampled loop on the circle field, as a fixed point.

In steady motion the object runs along the circle at constant speed with constant
``φ − φ_d``, every robot repeats the same motion rotated, and each wheel turns by the
same angle per period. In the frame rotating with the object this is a fixed point of
the one-period map composed with the symmetries of :mod:`pvfc.analysis.carry`. On the
*slice* (the object on the ray ``ψ = 0`` from the centre, wheel angles and work integrals
zero, the previous encoder readings relative to the wheels) the reduced period map
``g(r) = slice(F(lift(r)))`` has the steady motion as an ordinary fixed point.

Two families of fixed points remain on the slice, both neutral (multiplier 1):

* the flywheel energy: PVFC keeps the virtual energy, so each energy level has its
  own steady speed (in the sampled loop up to the small digital leaks of MODEL.md §9);
* with dead reckoning, a constant error of each robot's heading estimate: nothing
  corrects it, and the loop settles to a slightly different motion.

Newton's step ``(J_g − I)⁺ (g(r) − r)`` therefore drops the directions of the smallest
singular values, as many as these families have dimensions (a pseudo-inverse): it
converges to the member of the family nearest the start, the one the run had reached.
A configuration that does not converge in a run (unstable) is reached by continuation
in the loop's parameters from one that does (``start``).
"""

from __future__ import annotations

import time as _time
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.analysis import carry as cy
from pvfc.parts import EstimatingSensors
from pvfc.sim.loop import Carry, ClosedLoop, LoopParams


class SteadyStateError(RuntimeError):
    """The steady motion was not found (the run diverged, or Newton did not converge)."""


def observer_gains(loop: ClosedLoop) -> np.ndarray:
    """The φ observer's ``L`` (zeros without an observer: its ``z`` is unused).

    Parameters
    ----------
    loop
        The closed loop.
    """
    if not isinstance(loop.sensors, EstimatingSensors):
        return np.zeros(2)
    return np.asarray(loop.sensors.observer_gains(loop.params().sensors), dtype=float)


def neutral_on_slice(loop: ClosedLoop) -> int:
    """Dimensions of the families of fixed points on the slice (module notes): the
    flywheel energy when the controller has flywheels, and one heading-estimate error
    per robot with dead reckoning.

    Parameters
    ----------
    loop
        The closed loop.
    """
    n = 1 if loop.controller.energy_levels(loop.params().controller) is not None else 0
    if isinstance(loop.sensors, EstimatingSensors):
        n += loop.sensors.free_headings()
    return n


def _strong(fn):
    """``fn(p, *args)`` with every leaf of the parameters ``p`` of a strong type (its
    dtype kept: a weak float64 is the same float64)."""

    def call(p, *args):
        return fn(jax.tree.map(lambda x: jnp.asarray(x, dtype=jnp.result_type(x)), p), *args)

    call.jitted = fn  # its traces can be counted (tests/test_analysis.py)
    return call


class PeriodMaps:
    """The compiled maps of one loop structure; parameters are arguments, so every
    parameter value of that structure (a grid, a continuation, a tuning) shares them.

    Parameters
    ----------
    loop
        The closed loop (sampled timing).
    template
        A carry of the loop (e.g. the initial one): it supplies the discrete states and
        the environment's state, taken as in a running loop (health alive, the observer
        started); its continuous states are ignored.
    k
        The period index at which the map is evaluated (the loop must be time-invariant,
        so any index gives the same map).
    """

    def __init__(self, loop: ClosedLoop, template: Carry, k: int):
        self.loop = loop
        obs = template.sensors.observer
        self.template = template._replace(
            sensors=template.sensors._replace(observer=obs._replace(started=jnp.array(True)))
        )
        self.k = jnp.asarray(k)
        self.center = jnp.asarray(loop.controller.reference.center)
        self.gains = jnp.asarray(observer_gains(loop))
        self.layout = cy.layout_of(template)
        self.keep = cy.reduced_indices(self.layout)
        self._fill = np.asarray(cy.flatten(cy.to_slice(self.template, self.center, self.gains)))
        # the period is compiled twice (each costs seconds on a cold cache): in the
        # warm-up loop (which also gives one period) and in its Jacobian over the flat
        # state; the reduced and the co-rotating Jacobians follow by the chain rule from
        # the Jacobians of the slice and of the rotation, which hold no period
        # the parameters enter with their weak types made strong: a Python number's
        # leaf (weak) and the same leaf computed (strong) would each trace and compile
        # the maps again (the paper preset and its heavy-robot variant: 4.7 s more,
        # session 20), though the values and the program are the same
        self.advance = _strong(jax.jit(self._advance))
        self.raw_and_jacobian = _strong(jax.jit(
            jax.jacfwd(lambda p, v: (self._raw(p, v),) * 2, argnums=1, has_aux=True)
        ))  # fmt: skip
        self.slice_and_jacobian = jax.jit(jax.jacfwd(lambda v: (self._slice(v),) * 2, has_aux=True))
        self.rotation_jacobian = jax.jit(jax.jacfwd(self._rotate))
        self.error_jacobian = _strong(jax.jit(jax.jacfwd(self._errors, argnums=1)))

    def step(self, p: LoopParams, c: Carry) -> Carry:
        """One period (by the warm-up's compiled loop).

        Parameters
        ----------
        p : LoopParams
            The parameters.
        c : Carry
            The carry at the period's start.

        Returns
        -------
        Carry
            The carry one period later.
        """
        return self.advance(p, c, self.k, jnp.asarray(1))

    def reduced_and_jacobian(self, p: LoopParams, r) -> tuple[np.ndarray, np.ndarray]:
        """``(∂g/∂r, g(r))`` of the reduced period map ``g = slice ∘ F ∘ lift``.

        Parameters
        ----------
        p : LoopParams
            The parameters.
        r : (m,) array
            Reduced coordinates (:meth:`reduce`).

        Returns
        -------
        jacobian : (m, m) ndarray
            ``∂g/∂r``.
        value : (m,) ndarray
            ``g(r)``.
        """
        v = self._fill.copy()
        v[self.keep] = np.asarray(r)
        JF, Fv = self.raw_and_jacobian(p, jnp.asarray(v))
        D, sv = self.slice_and_jacobian(Fv)
        D, JF, sv = np.asarray(D), np.asarray(JF), np.asarray(sv)
        return D[self.keep] @ JF[:, self.keep], sv[self.keep]

    def reduced(self, p: LoopParams, r) -> np.ndarray:
        """``g(r)``: the reduced period map.

        Parameters
        ----------
        p : LoopParams
            The parameters.
        r : (m,) array
            Reduced coordinates (:meth:`reduce`).

        Returns
        -------
        (m,) ndarray
            The reduced coordinates one period later, moved to the slice.
        """
        return self.reduced_and_jacobian(p, r)[1]

    def full_jacobian(self, p: LoopParams, v, dpsi) -> np.ndarray:
        """The Jacobian of the period map in the frame rotated back by ``dpsi`` (flat
        coordinates; the shifts of the cyclic coordinates do not change it).

        Parameters
        ----------
        p
            The parameters.
        v
            The flat state (:func:`pvfc.analysis.carry.flatten`).
        dpsi
            The rotation per period.
        """
        JF, Fv = self.raw_and_jacobian(p, jnp.asarray(v))
        return np.asarray(self.rotation_jacobian(Fv, jnp.asarray(dpsi))) @ np.asarray(JF)

    def _raw(self, p: LoopParams, v):
        return cy.flatten(self._step(p, cy.unflatten(v, self.template)))

    def _slice(self, v):
        return cy.flatten(cy.to_slice(cy.unflatten(v, self.template), self.center, self.gains))

    def _rotate(self, v, dpsi):
        return cy.flatten(cy.rotate(cy.unflatten(v, self.template), -dpsi, self.center, self.gains))

    def _step(self, p: LoopParams, c: Carry) -> Carry:
        return self.loop.step(p, c, self.k, False)[0]

    def _advance(self, p: LoopParams, c: Carry, k0, n):
        return jax.lax.fori_loop(0, n, lambda i, cc: self.loop.step(p, cc, k0 + i, False)[0], c)

    def _errors(self, p: LoopParams, v):
        """The flat state in error coordinates (:func:`pvfc.analysis.carry.error_coordinates`)."""
        c = cy.unflatten(v, self.template)
        return cy.error_coordinates(c, lambda s: self.loop.plant.truth(p.plant, s), self.gains)

    def lift(self, r) -> Carry:
        """The carry on the slice with reduced coordinates ``r``.

        Parameters
        ----------
        r : (m,) array
            Reduced coordinates; the other flat entries are the template's, on the slice.

        Returns
        -------
        Carry
        """
        v = self._fill.copy()
        v[self.keep] = np.asarray(r)
        return cy.unflatten(jnp.asarray(v), self.template)

    def reduce(self, c: Carry) -> np.ndarray:
        """The reduced coordinates of any carry (moved to the slice first).

        Parameters
        ----------
        c : Carry
            A carry of the loop.

        Returns
        -------
        (m,) ndarray
        """
        return np.asarray(self._slice(cy.flatten(c)))[self.keep]


@dataclass
class SteadyState:
    """The steady motion found (a fixed point of the reduced period map).

    Attributes
    ----------
    carry : the full carry on the slice (wheel angles and work zero)
    reduced : its reduced coordinates
    residual : ``max |g(r) − r|`` (SI units of each state)
    rotation : the object's rotation about the centre per period ``Δψ`` (rad)
    wheel_increments : (N, 2) each wheel's turn per period (rad)
    work_increments : (2,) environment and actuator work per period (J)
    iterations : Newton iterations in all (continuation steps included)
    history : the residual after each Newton iteration
    settle_s : simulated warm-up time (s)
    start : what the warm-up ran (``"scenario"`` or the overrides of the start)
    continuation : parameter steps from the start to the scenario (0: none)
    wall_s : seconds spent
    """

    carry: Carry
    reduced: np.ndarray
    residual: float
    rotation: float
    wheel_increments: np.ndarray
    work_increments: np.ndarray
    iterations: int
    history: list = field(default_factory=list)
    settle_s: float = 0.0
    start: object = "scenario"
    continuation: int = 0
    wall_s: float = 0.0

    def summary(self, loop: ClosedLoop) -> dict:
        """Physical description: radius, speed, ``φ − φ_d``, flywheels, wheel rates.

        Parameters
        ----------
        loop : ClosedLoop
            The closed loop, for its centre, period and ``φ_off``.

        Returns
        -------
        dict
            ``radius_m`` (m), ``speed_m_s`` (m/s), ``angular_rate_rad_s`` (rad/s),
            ``phi_minus_phi_d_rad`` (rad), ``flywheel_velocity`` and
            ``wheel_rates_rad_s`` ((N, 2), rad/s).
        """
        q = self.carry.plant.q
        c = np.asarray(loop.controller.reference.center)
        r = np.asarray(q.xo) - c
        T = loop.timing.period
        phi_d = float(np.arctan2(r[1], r[0]))
        phi_d += float(loop.controller.phi_offset(loop.params().controller))
        e = float(np.angle(np.exp(1j * (float(q.phi) - phi_d))))
        return {
            "radius_m": float(np.hypot(*r)),
            "speed_m_s": float(np.hypot(*np.asarray(q.nu[:2]))),
            "angular_rate_rad_s": self.rotation / T,
            "phi_minus_phi_d_rad": e,
            "flywheel_velocity": np.atleast_1d(np.asarray(self.carry.controller.flywheel)).tolist(),
            "wheel_rates_rad_s": (np.asarray(self.wheel_increments) / T).tolist(),
        }


def newton(
    maps: PeriodMaps, p: LoopParams, r0, n_null: int, tol: float = 1e-11, max_iter: int = 12
) -> tuple[np.ndarray, float, list[float]]:
    """Newton on ``g(r) = r`` with the ``n_null`` neutral directions dropped.

    Stops at ``max |g(r) − r| <= tol``, or when the residual no longer decreases
    (the floor of the digital energy leak or of rounding). Returns the best
    ``(r, residual, history)``.

    Parameters
    ----------
    maps
        The compiled maps.
    p
        The parameters.
    r0
        The start (reduced coordinates).
    n_null
        Neutral directions to drop (:func:`neutral_on_slice`).
    tol
        Target residual.
    max_iter
        Most iterations.
    """
    r = np.asarray(r0, dtype=float)
    Jg, g = maps.reduced_and_jacobian(p, r)
    res = g - r
    err = float(np.max(np.abs(res)))
    best = (r, err)
    hist = [err]
    stall = 0
    for _ in range(max_iter):
        if not np.isfinite(err) or err <= tol:
            break
        A = Jg - np.eye(r.size)
        if not np.all(np.isfinite(A)):
            break
        U, S, Vt = np.linalg.svd(A)
        k = r.size - n_null
        dr = -(Vt[:k].T @ ((U[:, :k].T @ res) / S[:k]))
        r = r + dr
        Jg, g = maps.reduced_and_jacobian(p, r)
        res = g - r
        err = float(np.max(np.abs(res)))
        hist.append(err)
        if err < best[1]:
            best = (r, err)
            stall = 0
        else:
            stall += 1
            if stall >= 3:
                break
    return best[0], best[1], hist


def _interpolate(a, b, s):
    def mix(x, y):
        x, y = np.asarray(x), np.asarray(y)
        if np.issubdtype(y.dtype, np.floating):
            return jnp.asarray((1.0 - s) * x + s * y)
        return jnp.asarray(y)

    return jax.tree.map(mix, a, b)


def _same_structure(a, b) -> bool:
    ta, tb = jax.tree.structure(a), jax.tree.structure(b)
    if ta != tb:
        return False
    return all(
        np.shape(x) == np.shape(y)
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


def continuation(
    maps: PeriodMaps,
    p_from: LoopParams,
    r_from,
    p_to: LoopParams,
    n_null: int,
    tol: float,
    min_step: float = 1.0 / 256,
) -> tuple[np.ndarray, float, int, int, list]:
    """Follow the fixed point from ``p_from`` to ``p_to`` along the straight line in
    parameter space, halving the step where Newton fails (any stability: Newton does
    not care). Returns ``(r, residual, steps, iterations, history)``.

    Parameters
    ----------
    maps
        The compiled maps.
    p_from, r_from
        A converged fixed point and its parameters.
    p_to
        The parameters to reach (same structure).
    n_null
        Neutral directions (:func:`neutral_on_slice`).
    tol
        Newton's target residual.
    min_step
        The smallest fraction of the way tried before giving up.
    """
    s, ds = 0.0, 1.0
    r = np.asarray(r_from)
    steps = iters = 0
    hist: list = []
    err = np.inf
    while s < 1.0:
        s_try = min(1.0, s + ds)
        p = _interpolate(p_from, p_to, s_try)
        r_try, e, h = newton(maps, p, r, n_null, tol)
        iters += len(h) - 1
        if e <= max(tol, 1e-9) or (s_try == 1.0 and e <= 1e2 * tol):
            s, r, err = s_try, r_try, e
            steps += 1
            hist.extend(h)
            ds = min(1.0, 2.0 * ds)
        else:
            ds /= 2.0
            if ds < min_step:
                raise SteadyStateError(
                    f"continuation from the start stalled at {s:.3g} of the way "
                    f"(Newton residual {e:.3g}); give a start closer to the scenario"
                )
    return r, err, steps, iters, hist


def find_steady_state(
    loop: ClosedLoop,
    params: LoopParams | None = None,
    *,
    settle: float | None = None,
    start: tuple[LoopParams, object] | None = None,
    tol: float = 1e-11,
    maps: PeriodMaps | None = None,
    label: object = "scenario",
) -> tuple[SteadyState, PeriodMaps]:
    """Run to convergence, then Newton on the reduced period map (module notes).

    Parameters
    ----------
    loop
        The closed loop (sampled timing, time-invariant: checked by the caller).
    params
        Its parameters (default: the loop's own).
    settle
        Warm-up simulated time (s); default the loop's duration.
    start
        ``(params, initial)`` of a configuration of the same structure that converges
        in a run (the warm-up runs it, then the fixed point is continued to
        ``params``); default the scenario itself.
    tol
        Newton's target for ``max |g(r) − r|``.
    maps
        Compiled :class:`PeriodMaps` of this loop's structure to reuse.
    label
        What the start was, for the record.

    Raises
    ------
    SteadyStateError
        If the warm-up diverges or Newton does not converge.
    """
    t0 = _time.perf_counter()
    p = loop.params() if params is None else params
    p0, initial = (p, loop.initial) if start is None else start
    if not _same_structure(p0, p):
        raise SteadyStateError("the start's parameters differ in structure from the scenario's")
    T = loop.timing.period
    n = round((loop.timing.duration if settle is None else settle) / T)
    c0 = loop.initial_carry(p0, initial)
    if maps is None:
        maps = PeriodMaps(loop, c0, n)
    c = maps.advance(p0, c0, jnp.asarray(0), jnp.asarray(n))
    if not bool(c.health.alive) or not np.all(np.isfinite(np.asarray(cy.flatten(c)))):
        raise SteadyStateError(
            f"the warm-up run ({label}) diverged before {n * T:g} s: the steady motion "
            "cannot be found by running to it; give a stable start of the same structure"
        )
    # whole turns off the angles (a rotation by 2πk moves no position): a tidy record
    turns = 2.0 * np.pi * np.round(float(c.plant.q.phi) / (2.0 * np.pi))
    c = cy.rotate(c, -turns, maps.center, maps.gains)
    n_null = neutral_on_slice(loop)
    r, err, hist = newton(maps, p0, maps.reduce(c), n_null, tol)
    steps = 0
    iters = len(hist) - 1
    if start is not None:
        if err > max(tol, 1e-9):
            raise SteadyStateError(f"Newton at the start did not converge (residual {err:.3g})")
        r, err, steps, it2, h2 = continuation(maps, p0, r, p, n_null, tol)
        iters += it2
        hist += h2
    if not err <= max(tol, 1e-9):
        raise SteadyStateError(
            f"Newton on the period map stalled at residual {err:.3g} after {iters} "
            "iterations; run longer (settle) before Newton"
        )
    return steady_from(
        maps, p, r, err, hist, iters, settle_s=n * T, label=label, steps=steps, t0=t0
    ), maps


def steady_from(
    maps: PeriodMaps,
    p: LoopParams,
    r,
    err: float,
    hist: list,
    iters: int,
    *,
    settle_s: float = 0.0,
    label: object = "scenario",
    steps: int = 0,
    t0: float | None = None,
) -> SteadyState:
    """The :class:`SteadyState` of the reduced fixed point ``r`` (for parameters ``p``).

    Parameters
    ----------
    maps
        The compiled maps.
    p
        The parameters.
    r
        The reduced fixed point.
    err
        Its residual ``max |g(r) − r|``.
    hist, iters
        Newton's residual history and iteration count.
    settle_s, label, steps
        The warm-up time, what it ran, and the continuation steps (for the record).
    t0
        ``time.perf_counter()`` at the start (for ``wall_s``).
    """
    cs = maps.lift(r)
    c1 = maps.step(p, cs)
    dpsi = float(cy.polar_angle(c1, maps.center))
    return SteadyState(
        carry=cs,
        reduced=np.asarray(r),
        residual=float(err),
        rotation=dpsi,
        wheel_increments=np.asarray(c1.plant.q.wheels),
        work_increments=np.asarray(c1.plant.work),
        iterations=iters,
        history=[float(h) for h in hist],
        settle_s=settle_s,
        start=label,
        continuation=steps,
        wall_s=0.0 if t0 is None else _time.perf_counter() - t0,
    )
