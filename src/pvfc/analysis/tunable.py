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
``robots.overrides.m_b``,       every robot's body mass or yaw inertia (the plant's;
``robots.overrides.I_b``        the controllers' and sensors' belief with it where the
                                scenario's ``controller.model.robots`` keeps it)
``payload.mass``                the payload's mass (its inertia with it where the
                                scenario derives it from the mass; the controllers'
                                belief with it where ``controller.model.payload.mass``
                                is null): ``c_i = μ + ρ_i m`` and the rest follow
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
from pvfc.registry import PARTS
from pvfc.scenarios import schema as sc
from pvfc.scenarios.build import Built, _friction, _gains, build_believed_robots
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
#: scenario key → the :class:`~pvfc.models.RobotParams` field it sets on every robot
ROBOT_KEYS = {"robots.overrides.m_b": "m_b", "robots.overrides.I_b": "I_b"}
PAYLOAD_MASS = "payload.mass"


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
    sensors = ", ".join([*SENSOR_KEYS, *ROBOT_KEYS, PAYLOAD_MASS])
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
            if key in ROBOT_KEYS or key == PAYLOAD_MASS:
                values.append(self._model_value(key, p))
                continue
            name = key.removeprefix("controller.")
            if name == key or name not in GAINS:
                _refuse(key, "not a tunable key")
            if not isinstance(self.loop.controller, DecentralizedController):
                _refuse(key, f"the controller is {s.controller.type}")
            values.append(float(getattr(_gains(s.controller), name)))
        self.tunables = [Tunable(k, v) for k, v in zip(self.keys, values, strict=True)]

    def _model_value(self, key: str, p: LoopParams) -> float:
        """The scenario's value of a robot or payload key (refusing what cannot be
        traced: robots that differ, a plant that compiles its model in, a controller
        whose parameters are not built here)."""
        if not isinstance(self.loop.controller, DecentralizedController):
            _refuse(key, f"the controller is {self.built.scenario.controller.type}")
        if not PARTS.part("plant", self.built.scenario.plant.type).traced:
            _refuse(key, "the plant compiles its model in (not traced)")
        if key == PAYLOAD_MASS:
            return float(p.plant.payload.mass)
        v = np.asarray(getattr(p.plant.robots, ROBOT_KEYS[key]), dtype=float)
        if np.any(v != v[0]):
            raise ValueError(f"{key}: tuning moves every robot's value; the scenario has {v}")
        return float(v[0])

    def _follows(self, name: str) -> bool:
        """Whether the believed robots' ``name`` is the plant's (no belief of its own
        in ``controller.model.robots``): probed by building the belief of robots whose
        ``name`` is doubled."""
        b = self.built
        plant = [dataclasses.replace(r, **{name: 2.0 * getattr(r, name)}) for r in b.robots]
        believed = build_believed_robots(b.scenario, plant)
        return all(getattr(x, name) == getattr(r, name) for x, r in zip(believed, plant, strict=True))

    def _payload(self, payload, m):
        """``payload`` of mass ``m`` (traced); its inertia ``m``'s where the scenario
        derives it from the mass (:func:`~pvfc.models.rod`, ``regular_polygon``: the
        same expressions)."""
        spec = self.built.scenario.payload
        inertia = payload.inertia
        if getattr(spec, "inertia", 0.0) is None:
            if isinstance(spec, sc.RodSpec):
                inertia = m * (2.0 * spec.half_length) ** 2 / 12.0
            elif isinstance(spec, sc.PolygonSpec):
                inertia = 0.5 * m * spec.radius**2
        return dataclasses.replace(payload, mass=m, inertia=inertia)

    def _model(self, vals: dict):
        """``(plant robots, plant payload, believed robot list, believed payload)``
        with the tuned robot and payload values (traced; ``None`` without any)."""
        tuned = {ROBOT_KEYS[k]: v for k, v in vals.items() if k in ROBOT_KEYS}
        mass = vals.get(PAYLOAD_MASS)
        if not tuned and mass is None:
            return None
        b, p = self.built, self.loop.params()
        n = len(b.believed_robots)
        full = {k: jnp.broadcast_to(jnp.asarray(v, dtype=float), (n,)) for k, v in tuned.items()}
        robots = dataclasses.replace(p.plant.robots, **full)
        believed = list(b.believed_robots)
        for name, v in tuned.items():
            if self._follows(name):
                believed = [dataclasses.replace(r, **{name: v}) for r in believed]
        payload, belief = p.plant.payload, b.believed_payload
        if mass is not None:
            payload = self._payload(payload, mass)
            if self.built.scenario.controller.model.payload.mass is None:
                belief = dataclasses.replace(belief, mass=mass)
                if self.built.scenario.controller.model.payload.inertia is None:
                    belief = dataclasses.replace(belief, inertia=payload.inertia)
        return robots, payload, believed, belief

    def controller_params(self, gains: DecentralizedGains, model=None):
        """The decentralized controller's parameters of ``gains`` (traced or not), by
        :func:`~pvfc.control.decentralized.build_controllers` as the scenario's build
        computes them.

        Parameters
        ----------
        gains : DecentralizedGains
            The design gains.
        model : tuple, optional
            :meth:`_model`'s believed robots and payload (traced); default the built
            scenario's.
        """
        b, s = self.built, self.built.scenario
        n = len(b.believed_robots)
        rho = s.controller.rho if s.controller.rho is not None else [1.0 / n] * n
        friction, _ = _friction(s, None)
        robots, payload = (b.believed_robots, b.believed_payload) if model is None else model
        # the robots are stacked by NumPy in build_controllers: build with the scenario's
        # (concrete) and put the traced stack in their place
        params = build_controllers(b.believed_robots, payload, rho, gains, friction)
        if model is not None:
            params = dataclasses.replace(params, robot=stack_traced(robots))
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
        gains = {k.removeprefix("controller."): v for k, v in vals.items()
                 if k.startswith("controller.")}  # fmt: skip
        model = self._model(vals)
        ctrl, plant = p.controller, p.plant
        if model is not None:
            robots, payload, believed, _ = model
            plant = dataclasses.replace(plant, robots=robots, payload=payload)
            sens["robots"] = stack_traced(believed)
        if gains or model is not None:
            design = dataclasses.replace(_gains(self.built.scenario.controller), **gains)
            ctrl = self.controller_params(design, None if model is None else model[2:])
        return p._replace(
            plant=plant, sensors=dataclasses.replace(p.sensors, **sens), controller=ctrl
        )


def stack_traced(robots) -> object:
    """:func:`~pvfc.models.stack_robots` for robots whose values may be traced
    (``jnp.stack``; concrete values give the same arrays).

    Parameters
    ----------
    robots : sequence of RobotParams
        One per robot.
    """
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x, dtype=float) for x in xs]), *robots)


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
