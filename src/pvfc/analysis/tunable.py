"""Scenario values as differentiable functions of the loop's parameters (for tuning).

A tunable parameter is named by its scenario key (``controller.Kp``) and set on the
:class:`~pvfc.sim.loop.LoopParams` a compiled run takes as its argument, so a tuning
step never rebuilds or recompiles the loop. Most keys are leaves of the decentralized
controller's :class:`~pvfc.control.decentralized.RobotController` (one value for all
robots); a few are design values from which several leaves are derived
(MODEL.md §5, consistent scaling with ``c_i = μ + ρ_i m``):

=========================== ==================================================
key                         leaves set
=========================== ==================================================
``controller.Kp``, ``Kd``,  the leaf of the same name, every robot
``phi_off``, ``feedforward``
``controller.gamma_ref``    ``γ_i = γ_ref / c_i``
``controller.energy_ref``   ``Ē_i = c_i Ē_ref`` (the initial flywheels follow)
``controller.flywheel_ref`` ``M_F,i = c_i M_F,ref``
``controller.mu``           ``μ``, ``c_i = μ + ρ_i m`` and the three above
``sensors.observer.poles``  both φ-observer poles at one value (a double pole)
=========================== ==================================================

The observer's poles are structure of :class:`~pvfc.sensors.suite.SensorSuite` (its
discretisation is computed once, in numpy). To trace them without changing that class,
:class:`TracedObserverSensors` wraps a suite: its parameters are ``(robots, poles)``
and it computes the observer's matrices in JAX (``jax.scipy.linalg.expm``) at every
call, then runs the suite's own ``step`` with them. It agrees with the suite to
rounding (the same formulas; scipy's and JAX's matrix exponentials differ in the last
bits), so a tuning that varies the poles starts from the run the scenario gives.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import jax.scipy.linalg
import numpy as np

from pvfc.control.decentralized import RobotController
from pvfc.sensors.observer import ObserverState
from pvfc.sensors.suite import SensorSuite
from pvfc.sim.loop import ClosedLoop, LoopParams

Array = jax.Array

#: controller leaves set directly (every robot the same value)
DIRECT = ("Kp", "Kd", "phi_off", "feedforward")
#: design values with derived leaves
DERIVED = ("gamma_ref", "energy_ref", "flywheel_ref", "mu")
POLES = "sensors.observer.poles"


def observer_matrices(poles: Array, period: float) -> tuple:
    """``(L, Φ, Γ0, Γ1)`` of :mod:`pvfc.sensors.observer` for traced poles.

    Parameters
    ----------
    poles
        (2,) the observer's poles (1/s).
    period
        The sampling period (s).
    """
    p1, p2 = poles[0], poles[1]
    L = jnp.stack([-(p1 + p2), p1 * p2])
    F = jnp.array([[0.0, 1.0], [0.0, 0.0]]) - jnp.outer(L, jnp.array([1.0, 0.0]))
    M = jnp.zeros((4, 4))
    M = M.at[:2, :2].set(F).at[:2, 2].set(F @ L).at[2, 3].set(1.0 / period)
    X = jax.scipy.linalg.expm(M * period)
    return L, X[:2, :2], X[:2, 2], X[:2, 3]


class TracedObserverSensors:
    """A :class:`~pvfc.sensors.suite.SensorSuite` whose observer poles are parameters.

    Parameters
    ----------
    suite
        The suite (with an observer).

    The parameters are ``(robots, poles)``: the suite's own (the robots as known) and
    the two poles (1/s).
    """

    def __init__(self, suite: SensorSuite):
        if suite.observer is None:
            raise ValueError("sensors.observer.poles can be tuned only with an observer")
        self.suite = suite
        self.n = suite.n
        self.period = suite.period
        self.dead_reckoning = suite.dead_reckoning
        self.observer = suite.observer

    @property
    def noisy(self) -> bool:
        """The suite's :attr:`~pvfc.sensors.suite.SensorSuite.noisy`."""
        return self.suite.noisy

    @property
    def analog(self):
        """The suite's :attr:`~pvfc.sensors.suite.SensorSuite.analog` (filter rate or
        ``None``)."""
        return self.suite.analog

    def margin_inputs(self) -> dict:
        """The suite's :meth:`~pvfc.sensors.suite.SensorSuite.margin_inputs` (its own
        observer poles, not the traced ones)."""
        return self.suite.margin_inputs()

    def log_layout(self) -> dict:
        """Implements :meth:`pvfc.parts.Sensors.log_layout` (the suite's)."""
        return self.suite.log_layout()

    def _with(self, poles) -> SensorSuite:
        s = copy.copy(self.suite)
        object.__setattr__(s, "_obs", observer_matrices(poles, self.period))
        return s

    def init(self, params, truth):
        """:meth:`pvfc.parts.Sensors.init`, ``z(0)`` by the traced gains.

        Parameters
        ----------
        params
            ``(robots, poles)``.
        truth
            The plant's :class:`~pvfc.parts.Truth` at ``t = 0``.
        """
        robots, poles = params
        state, y = self.suite.init(robots, truth)
        L = observer_matrices(poles, self.period)[0]
        w0 = jnp.stack([truth.object_twist[2], jnp.zeros(())])
        z0 = jnp.tile(w0 - L * truth.object_pose[2], (self.n, 1))
        obs = ObserverState(z0, state.observer.phi_prev, state.observer.started)
        return state._replace(observer=obs), y

    def step(self, params, state, truth, analog_y, key):
        """:meth:`pvfc.parts.Sensors.step` with the observer's matrices of ``poles``.

        Parameters
        ----------
        params
            ``(robots, poles)``.
        state, truth, analog_y, key
            As for :meth:`pvfc.sensors.suite.SensorSuite.step`.
        """
        robots, poles = params
        return SensorSuite.step(self._with(poles), robots, state, truth, analog_y, key)


@dataclass(frozen=True)
class Tunable:
    """One tunable scenario value.

    Attributes
    ----------
    key : the scenario key
    value : its value in the scenario
    """

    key: str
    value: float

    def assignment(self, x: float) -> str:
        """The ``key=value`` override that puts ``x`` in the scenario.

        Parameters
        ----------
        x : float
            The value (for the observer poles: both poles, 1/s).

        Returns
        -------
        str
            ``key=json`` (``[x, x]`` for the observer poles).
        """
        if self.key == POLES:
            return f"{POLES}={json.dumps([float(x), float(x)])}"
        return f"{self.key}={json.dumps(float(x))}"


def tunables(loop: ClosedLoop, keys) -> list[Tunable]:
    """The :class:`Tunable` s for ``keys`` with their current values.

    Parameters
    ----------
    loop
        The scenario's closed loop.
    keys
        Scenario keys.

    Raises
    ------
    ValueError
        For a key this module cannot set (naming the ones it can).
    """
    p = loop.params()
    k = p.controller
    out = []
    for key in keys:
        if key == POLES:
            obs = getattr(loop.sensors, "observer", None)
            if obs is None:
                raise ValueError("sensors.observer.poles: the scenario has no observer")
            if obs.poles[0] != obs.poles[1]:
                raise ValueError("sensors.observer.poles: tuning moves a double pole; "
                                 f"the scenario has {obs.poles}")  # fmt: skip
            out.append(Tunable(key, float(obs.poles[0])))
            continue
        name = key.removeprefix("controller.")
        if not isinstance(k, RobotController) or key == name:
            raise ValueError(
                f"cannot tune {key!r}: tunable are {POLES} and, for the decentralized "
                f"controller, controller.{{{', '.join(DIRECT + DERIVED)}}}"
            )
        if name in DIRECT or name == "mu":
            v = float(np.asarray(getattr(k, name))[0])
        elif name == "gamma_ref":
            v = float(np.asarray(k.gamma * k.c)[0])
        elif name == "energy_ref":
            v = float(np.asarray(k.energy / k.c)[0])
        elif name == "flywheel_ref":
            v = float(np.asarray(k.flywheel / k.c)[0])
        else:
            raise ValueError(
                f"cannot tune {key!r}: tunable are {POLES} and "
                f"controller.{{{', '.join(DIRECT + DERIVED)}}}"
            )
        out.append(Tunable(key, v))
    return out


def traced_loop(loop: ClosedLoop, keys) -> ClosedLoop:
    """The loop with its sensors wrapped when the observer poles are tuned (else itself).

    Parameters
    ----------
    loop
        The scenario's closed loop.
    keys
        The tuned keys.
    """
    if POLES not in keys:
        return loop
    p = loop.params()
    sens = TracedObserverSensors(loop.sensors)
    poles = jnp.asarray(np.asarray(loop.sensors.observer.poles, dtype=float))
    return ClosedLoop(
        loop.plant, sens, loop.controller, loop.timing, loop.initial,
        field=loop.field, center=loop.center, environment=loop.environment,
        divergence=loop.divergence, params=p._replace(sensors=(p.sensors, poles)),
    )  # fmt: skip


def apply(p: LoopParams, keys, values) -> LoopParams:
    """``p`` with the tunables ``keys`` set to ``values`` (traced scalars).

    Parameters
    ----------
    p
        The parameters of a :func:`traced_loop` (``sensors = (robots, poles)`` when the
        poles are tuned).
    keys
        Scenario keys (:func:`tunables`).
    values
        One scalar each.
    """
    k = p.controller
    sens = p.sensors
    vals = dict(zip(keys, values, strict=True))
    if POLES in vals:
        robots, _ = sens
        sens = (robots, jnp.stack([vals[POLES], vals[POLES]]))
    ctrl = {}
    names = {key.removeprefix("controller."): v for key, v in vals.items() if key != POLES}
    if names:
        ones = jnp.ones_like(k.c)
        c_old = k.c
        # the design values implied by the current leaves (consistent scaling)
        rho_m = k.c - k.mu
        design = {
            "gamma_ref": k.gamma * c_old,
            "energy_ref": k.energy / c_old,
            "flywheel_ref": k.flywheel / c_old,
        }
        for n in ("gamma_ref", "energy_ref", "flywheel_ref"):
            if n in names:
                design[n] = names[n] * ones
        mu = names["mu"] * ones if "mu" in names else k.mu
        c = mu + rho_m
        ctrl = {
            "mu": mu,
            "c": c,
            "gamma": design["gamma_ref"] / c,
            "energy": design["energy_ref"] * c,
            "flywheel": design["flywheel_ref"] * c,
        }
        for n in DIRECT:
            if n in names:
                ctrl[n] = names[n] * ones
    k = dataclasses.replace(k, **ctrl)
    return p._replace(sensors=sens, controller=k)
