"""Scenario values as differentiable functions of the loop's parameters (for tuning).

A tunable value is named by its scenario key and becomes a traced leaf of the
:class:`~pvfc.sim.loop.LoopParams` a compiled run takes as its argument, so a tuning
step never rebuilds or recompiles the loop (:class:`Tuning`):

=============================== ======================================================
key                             what it sets
=============================== ======================================================
``controller.<gain>``           a design gain of :class:`~pvfc.control.decentralized.
                                DecentralizedGains` (``mu``, ``energy_ref``,
                                ``flywheel_ref``, ``gamma_ref``, ``Kp``, ``Kd``,
                                ``phi_off``, ``feedforward``); the controller's
                                parameters are computed from the design by
                                :func:`~pvfc.control.decentralized.build_controllers`
                                itself (``c_i = μ + ρ_i m``, ``Ē_i = c_i Ē_ref``,
                                ``M_F,i = c_i M_F,ref``, ``γ_i = γ_ref / c_i``, the
                                task's ``m_s,i``), traced
``sensors.force.bandwidth``     ``ω_f`` of the force filter
``sensors.observer.poles``      both φ-observer poles at one value (a double pole)
``sensors.*.noise_std``, …      any scalar leaf of :class:`~pvfc.sensors.suite.
                                SensorParams` (:data:`SENSOR_KEYS`)
=============================== ======================================================

A sensor value is tunable where its branch is on (a filter, an observer, a non-zero
noise); an encoder resolution is not (``floor`` has no useful derivative).
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.control.decentralized import (
    DecentralizedController,
    DecentralizedGains,
    build_controllers,
    with_reference,
)
from pvfc.parts import EstimatingSensors
from pvfc.scenarios.build import Built, _friction, _gains
from pvfc.sensors.observer import observer_matrices
from pvfc.sim.loop import ClosedLoop, LoopParams

Array = jax.Array

POLES = "sensors.observer.poles"
#: scenario key → (the :class:`SensorParams` leaf it sets, the branch that must be on)
SENSOR_KEYS = {
    "sensors.force.bandwidth": ("force_bandwidth", "filter"),
    "sensors.force.noise_std": ("force_noise", "force_noise"),
    "sensors.force.saturation": ("force_saturation", "force_saturation"),
    "sensors.joint_encoder.noise_std": ("phi_noise", "phi_noise"),
    "sensors.encoders.noise_std": ("rate_noise", "rate_noise"),
    "sensors.encoders.angle_noise_std": ("angle_noise", "angle_noise"),
    "sensors.encoders.slip_std": ("slip", "slip"),
    POLES: ("observer_poles", "observer"),
}
#: the decentralized controller's design gains (tunable as ``controller.<name>``)
GAINS = tuple(f.name for f in dataclasses.fields(DecentralizedGains))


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


def _refuse(key: str, why: str):
    sensors = ", ".join(SENSOR_KEYS)
    raise ValueError(
        f"cannot tune {key!r}: {why}; tunable are {sensors} and, for the decentralized "
        f"controller, controller.{{{', '.join(GAINS)}}}"
    )


class Tuning:
    """The loop's parameters as a function of the tuned scenario values.

    Parameters
    ----------
    built : Built
        The built scenario (its loop, believed robots and payload, and scenario: the
        design the controller's parameters are computed from).
    keys : sequence of str
        The tuned scenario keys.

    Raises
    ------
    ValueError
        For a key that cannot be tuned (naming those that can), or whose branch is off.
    """

    def __init__(self, built: Built, keys):
        self.built, self.loop, self.keys = built, built.loop, list(keys)
        s = built.scenario
        branches = self.loop.sensors.branches
        p = self.loop.params()
        values = []
        for key in self.keys:
            if key in SENSOR_KEYS:
                leaf, branch = SENSOR_KEYS[key]
                if not branches[branch]:
                    raise ValueError(f"{key}: the scenario's sensors have no {branch} to tune")
                v = np.asarray(getattr(p.sensors, leaf), dtype=float)
                if key == POLES and v[0] != v[1]:
                    raise ValueError(
                        f"{POLES}: tuning moves a double pole; the scenario has {tuple(v)}"
                    )
                values.append(float(v.reshape(-1)[0]))
                continue
            name = key.removeprefix("controller.")
            if name == key or name not in GAINS:
                _refuse(key, "not a tunable key")
            if not isinstance(self.loop.controller, DecentralizedController):
                _refuse(key, f"the controller is {s.controller.type}")
            values.append(float(getattr(_gains(s.controller), name)))
        self.tunables = [Tunable(k, v) for k, v in zip(self.keys, values, strict=True)]

    def controller_params(self, gains: DecentralizedGains):
        """The decentralized controller's parameters of ``gains`` (traced or not), by
        :func:`~pvfc.control.decentralized.build_controllers` as the scenario's build
        computes them.

        Parameters
        ----------
        gains : DecentralizedGains
            The design gains.
        """
        b, s = self.built, self.built.scenario
        n = len(b.believed_robots)
        rho = s.controller.rho if s.controller.rho is not None else [1.0 / n] * n
        friction, _ = _friction(s, None)
        params = build_controllers(b.believed_robots, b.believed_payload, rho, gains, friction)
        return with_reference(params, self.loop.controller.reference)

    def params(self, values) -> LoopParams:
        """The loop's parameters with the tuned keys at ``values``.

        Parameters
        ----------
        values : (len(keys),) array
            One value per key (traced scalars).

        Returns
        -------
        LoopParams
        """
        p = self.loop.params()
        vals = dict(zip(self.keys, values, strict=True))
        sens = {}
        for key, v in vals.items():
            if key in SENSOR_KEYS:
                leaf = SENSOR_KEYS[key][0]
                sens[leaf] = jnp.stack([v, v]) if key == POLES else jnp.asarray(v, dtype=float)
                if key == POLES:  # the matrices the loop reads, of the poles set
                    sens["observer_matrices"] = observer_matrices(
                        sens[leaf], self.loop.timing.period, p.sensors.observer_matrices
                    )
        gains = {k.removeprefix("controller."): v for k, v in vals.items() if k not in SENSOR_KEYS}
        ctrl = p.controller
        if gains:
            design = dataclasses.replace(_gains(self.built.scenario.controller), **gains)
            ctrl = self.controller_params(design)
        return p._replace(sensors=dataclasses.replace(p.sensors, **sens), controller=ctrl)


def observer_gains(loop: ClosedLoop, params: LoopParams) -> Array:
    """The φ observer's ``L`` of ``params`` (traced), zeros without an observer.

    Parameters
    ----------
    loop : ClosedLoop
        The loop (whether its sensors have an observer).
    params : LoopParams
        Its parameters.
    """
    if not isinstance(loop.sensors, EstimatingSensors):
        return jnp.zeros(2)
    return loop.sensors.observer_gains(params.sensors)
