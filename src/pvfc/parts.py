"""The contracts of the closed loop's parts: Plant, Sensors, Controller and the task,
its Reference (docs/extending.md).

A run is one pure function composed by :class:`pvfc.sim.loop.ClosedLoop` from three
parts and the task the controller holds (:class:`Reference`), as dm_control splits
physics from task and diffrax solvers expose ``init`` / ``step``. Each part owns its
state as an opaque pytree; the loop never looks inside.
Parameters (``params``) are pytrees passed as arguments of the compiled loop, so a
batch varies them without recompiling; everything else a part holds is structure.

Data between the parts:

* :class:`Truth` — what the plant exposes to the sensors (true signals, world frame);
* :class:`Measurement` — what robot ``i``'s own sensors report to its controller;
* the wheel torques ``u`` (N, 2) the controller returns, held over the control period.

The true plant state never reaches a controller: a controller sees only
:class:`Measurement` rows, and the decentralized one only its own row.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax

Array = jax.Array


class Truth(NamedTuple):
    """True signals of the plant at one instant (world frame, SI units).

    Attributes
    ----------
    wheel_angles : (N, 2) wheel angles ``(ϕ_R, ϕ_L)`` (rad)
    wheel_rates : (N, 2) wheel rates (rad/s)
    robot_pose : (N, 3) axle midpoint and heading ``(x, y, θ)`` of each robot
    robot_twist : (N, 2) ``η_i = (ζ1, ζ2)``: forward speed (m/s) and yaw rate (rad/s)
    castor : (N,) castor angles ``β_i`` (rad)
    joint_angle : (N,) ``φ − θ_i``, what robot ``i``'s joint encoder measures (rad)
    object_pose : (3,) ``(x_o, y_o, φ)``
    object_twist : (3,) ``(ẋ_o, ẏ_o, φ̇)``
    joint_force : (N, 2) ``λ_i``, the force robot ``i`` applies to the object, as the
        plant last evaluated it: at the start of its last step, under the torques
        then applied (a force depends on the input, so a sampled force sensor reads
        the value of the previous sample)
    object_accel : (3,) ``ν̇`` at the same instant as ``joint_force``
    """

    wheel_angles: Array
    wheel_rates: Array
    robot_pose: Array
    robot_twist: Array
    castor: Array
    joint_angle: Array
    object_pose: Array
    object_twist: Array
    joint_force: Array
    object_accel: Array


class Measurement(NamedTuple):
    """What a robot's own sensors report (world frame); leaves stacked over robots.

    Attributes
    ----------
    pose : (3,) axle ``(x, y, θ)`` estimate (dead reckoning)
    eta : (2,) ``(ζ1, ζ2)`` from the wheel encoders
    force : (2,) its joint force ``λ_i`` (force sensor, in the world frame by its own
        heading estimate)
    phi, phi_dot, phi_ddot : the object's angle from the joint encoder and the robot's
        heading, and the φ observer's estimates of its first two derivatives
    """

    pose: Array
    eta: Array
    force: Array
    phi: Array
    phi_dot: Array
    phi_ddot: Array


class Wrench(NamedTuple):
    """An external wrench model and its state, handed to :meth:`Plant.step`.

    ``fn(t, xo, nu, state) -> (F_x, F_y, T)`` at the object's centre, for the object
    position ``xo`` (2,) and twist ``nu`` (3,) at any instant inside the period;
    ``state`` is the environment's state latched at the period's start.

    Attributes
    ----------
    fn : callable
        ``fn(t, xo, nu, state) -> (3,)`` wrench ``(F_x, F_y, T)`` (N, N, N m).
    state : pytree
        The environment's state (e.g. :meth:`pvfc.models.environment.Environment.step`).
    """

    fn: Any
    state: Any


class Analog(NamedTuple):
    """Continuous-time sensor dynamics (an analog filter), integrated by the plant.

    ``rate(y, truth) -> ẏ`` with ``truth`` the :class:`Truth` at the integrator's stage;
    ``y`` is the filter's state at the period's start.

    Attributes
    ----------
    rate : callable
        ``rate(y, truth) -> ẏ``, a pytree shaped like ``y`` whose leaves an integrator
        multiplies by its step coefficients (``c · ẏ``; a
        :class:`~pvfc.sensors.force.FilterRate` leaf forms ``(c ω_f) e``).
    y : pytree of arrays
        The filters' state at the period's start (e.g. ``(N, 2)`` force-filter outputs).
    """

    rate: Any
    y: Any


@runtime_checkable
class Plant(Protocol):
    """Physics of the robots and the object over one control period.

    A plant may integrate however it likes (RK4 in minimal coordinates, a
    Lagrange-multiplier DAE, an external engine). Required attributes: ``n`` (robots).

    Parameters
    ----------
    params : pytree
        (of every method) The plant's parameter values, as :meth:`params` returns them
        or traced (an argument of the compiled loop).
    initial : pytree
        (:meth:`init`) The run's initial condition (e.g. a
        :class:`pvfc.models.plant.PlantState`).
    state : pytree
        The plant's own state, as :meth:`init` or :meth:`step` returned it.
    u : (N, 2) array
        (:meth:`step`) Wheel torques ``(τ_R, τ_L)`` (N m), held over the period.
    t : scalar array
        (:meth:`step`) The period's start time (s).
    period : float
        (:meth:`step`) The control period ``T_c`` (s).
    wrench : Wrench, optional
        (:meth:`step`) External wrench on the object; ``None`` for none.
    analog : Analog, optional
        (:meth:`step`) Analog sensor dynamics to integrate with the physics.
    row : dict
        (:meth:`signals`) One logged sample's entries of :meth:`log_layout`.
    """

    n: int

    def params(self) -> Any:
        """Its default parameter values (a pytree: an argument of the compiled loop)."""

    def init(self, params: Any, initial: Any) -> Any:
        """The plant's state at ``t = 0`` from its parameters and initial condition."""

    def step(
        self,
        params: Any,
        state: Any,
        u: Array,
        t: Array,
        period: float,
        wrench: Wrench | None = None,
        analog: Analog | None = None,
    ) -> tuple[Any, Any, dict]:
        """Advance one control period with the torques ``u`` (N, 2) held.

        Returns ``(state, analog_y, log)``: the new state, the analog sensors' state
        at the period's end (``None`` without ``analog``), and the plant's log entries
        at the period's start (see :meth:`log_layout`).
        """

    def truth(self, params: Any, state: Any) -> Truth:
        """The true signals at the state's instant (what sensors may read)."""

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """Name → shape of each entry of the log that :meth:`step` returns. Every
        plant logs the object's ``xo`` (2,), ``phi``, ``nu`` (3,), the robots' headings
        ``theta`` and castor angles ``beta`` (N,), the joint forces ``lam`` (N, 2), the
        external ``wrench`` (3,) and the ``work`` (2,) of the environment and actuators."""

    def signals(self, params: Any, row: dict) -> dict:
        """``{"robot_pose": (N, 3), "robot_twist": (N, 2)}`` at one logged sample
        (``row``: that sample's entries of :meth:`log_layout`)."""


@runtime_checkable
class Sensors(Protocol):
    """Every robot's sensors: encoders, dead reckoning, force sensor, joint encoder,
    φ observer, noise. ``analog(params)`` is the :class:`Analog` rate function of the
    analog filters (its numbers from ``params``), or ``None`` without them.

    Parameters
    ----------
    params : pytree
        (of every method) The sensors' parameter values, traced: every number
        (bandwidths, noise levels, observer poles, resolutions) and the robots as the
        robots know them (e.g. :class:`~pvfc.sensors.suite.SensorParams`).
    truth : Truth
        The plant's true signals at the sample.
    state : pytree
        The sensors' own state, as :meth:`init` or :meth:`step` returned it.
    analog_y : pytree or None
        (:meth:`step`) The analog filters' state at the sample, integrated by the plant.
    key : PRNG key or None
        (:meth:`step`) This period's key (``None`` when not :attr:`noisy`).
    """

    noisy: bool

    def init(self, params: Any, truth: Truth) -> tuple[Any, Any]:
        """``(state, analog_y)`` at ``t = 0`` (``analog_y`` is ``None`` without filters)."""

    def step(
        self, params: Any, state: Any, truth: Truth, analog_y: Any, key: Array | None
    ) -> tuple[Any, Measurement, dict]:
        """Sample every sensor: ``(state, measurement per robot, log)``.

        ``key``: a PRNG key for this period (``None`` when not :attr:`noisy`).
        """

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """Name → shape of each entry of the log that :meth:`step` returns."""


@runtime_checkable
class Controller(Protocol):
    """A control law with its own state (e.g. the virtual flywheels) and the task it
    follows, its :attr:`reference`, whose state it holds (each robot its own copy in
    the decentralized law). It logs at least ``energy`` and ``flywheel_velocity`` (N,)
    (zeros where it has none) and its reference's entries.

    Parameters
    ----------
    params : pytree
        (of every method) The controller's parameter values (gains, energies, the
        robots and payload as the controller assumes them), as :meth:`params` returns
        them or traced.
    twist0 : (3,) array
        (:meth:`init`) The object's initial twist ``(ẋ_o, ẏ_o, φ̇)``.
    state : pytree
        The controller's own state, as :meth:`init` or :meth:`step` returned it.
    meas : Measurement
        Every robot's measurement row (a decentralized law uses only row ``i`` for
        robot ``i``).
    t : scalar array
        Time at the sample (s).
    """

    reference: Reference

    def params(self) -> Any:
        """Its default parameter values (a pytree: an argument of the compiled loop)."""

    def phi_offset(self, params: Any) -> Array:
        """``φ_off`` (rad) of its orientation reference (the logged ``phi_desired``)."""

    def init(self, params: Any, twist0: Array) -> Any:
        """Its state at ``t = 0``; ``twist0`` is the object's initial twist as the run's
        initial condition states it (known to every part at the start)."""

    def step(
        self, params: Any, state: Any, meas: Measurement, t: Array
    ) -> tuple[Any, Array, dict]:
        """One control period: ``(state, u (N, 2), log)`` from the measurement only."""

    def law(self, params: Any, state: Any, meas: Measurement, t: Array) -> tuple[Array, Any, dict]:
        """The continuous-time law: ``(u, d state/dt, log)`` (continuous timing)."""

    def energy_levels(self, params: Any) -> tuple[Any, Any] | None:
        """``(Ē_i, c_i)`` per robot for the pre-run energy check, or ``None``."""

    def margin_inputs(self, params: Any) -> dict:
        """What MODEL.md §7's margins need: ``{"mu", "Kp", "Kd"}`` (``Kp`` ``None``
        when the law does not feed ``φ̈`` back)."""

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """Name → shape of each entry of the log that :meth:`step` returns."""


@runtime_checkable
class Reference(Protocol):
    """The task: a velocity field, its own coordinates (self-pacing's pseudo-time) and
    the orientation reference ``φ_d`` (MODEL.md §1 "Self-pacing", §2, §5 steps 2–3).

    A controller holds the reference and its state: robot ``i``'s copy of the state
    lives in robot ``i``'s controller state (vmapped with the rest of its law). The
    task adds :attr:`dim` coordinates ``r`` to each robot's virtual system; on the
    augmented coordinates ``z = (x_o, r)`` its field is time-invariant, so PVFC applies
    to the augmented virtual mass (:meth:`virtual_mass`) unchanged. Per period a law calls
    :meth:`velocity`, runs PVFC, then :meth:`orientation` with the accelerations of
    ``r`` that PVFC produced, and :meth:`advance` (or :meth:`rate`, continuous timing).
    The state methods (:meth:`advance`, :meth:`rate`, :meth:`log`) are elementwise:
    they apply to one robot's state and to every robot's stacked alike.
    (:class:`pvfc.fields.reference.FieldReference`,
    :class:`~pvfc.fields.reference.PacedReference`.)

    Parameters
    ----------
    params : pytree
        (of the methods) Robot ``i``'s values of the task, as :meth:`params` gives them
        (stacked over robots in the controller's parameters).
    state : pytree
        Robot ``i``'s reference state (``()`` when :attr:`dim` is 0).
    xo, xo_dot : (2,) arrays
        Robot ``i``'s estimate of the object's centre (m) and velocity (m/s).
    accel : array
        The accelerations of the reference coordinates, ``(dim,)``.
    phi, phi_off : scalar arrays
        The measured ``φ`` and the controller's ``φ_off`` (rad).
    c : array
        Robot ``i``'s virtual mass ``c_i = μ + ρ_i m`` (kg; (N,) in :meth:`params`).
    V, dV : arrays
        (:meth:`orientation`) :meth:`velocity`'s ``V̄`` and ``∂V̄/∂z`` at ``z``.
    period : float
        (:meth:`advance`) The control period ``T_c`` (s).
    n : int
        (:meth:`log_layout`) The number of robots.
    points : (K, 2) array
        (:meth:`contour_distances`, :meth:`obstacle_clearances`) Positions (m).
    row : dict
        (:meth:`signals`) One logged sample's entries.
    """

    dim: int
    field: Any
    center: Any
    nominal_rate: float | None
    signal_inputs: tuple[str, ...]

    def params(self, c: Array) -> Any:
        """Its values for robots of virtual masses ``c`` (N,), stacked like ``c``."""

    def init(self, params: Any) -> Any:
        """Its state at ``t = 0``."""

    def virtual_mass(self, c: Array, params: Any) -> Array:
        """The augmented virtual mass: ``c_i`` (scalar: ``c_i I₂``) or the diagonal
        ``(c_i, c_i, m_s,i, …)``."""

    def augment(self, params: Any, state: Any, xo: Array, xo_dot: Array) -> tuple:
        """``(z, ż)``: the augmented coordinates and velocity."""

    def velocity(self, params: Any, state: Any, xo: Array) -> tuple[Array, Array]:
        """``(V̄(z), ∂V̄/∂z)`` at the augmented coordinates."""

    def orientation(
        self, params: Any, state: Any, accel: Any, xo: Array, xo_dot: Array, V: Array,
        dV: Array, phi: Array, phi_off: Array,
    ) -> tuple[Array, Array, Array]:  # fmt: skip
        """``(φ_d, φ̇_d, φ̈_d)`` (``V``, ``dV``: :meth:`velocity`'s)."""

    def kinetic(self, params: Any, state: Any) -> Any:
        """The kinetic energy of its own coordinates (J)."""

    def guard_velocity(self, params: Any, state: Any, c: Array, xo_dot: Array) -> Array:
        """The velocity ``v`` with ``½ c |v|²`` the augmented kinetic energy (the guard)."""

    def drive(self, params: Any, state: Any, xo: Array, accel: Any) -> Any:
        """What :meth:`advance` and :meth:`rate` take: the law's ``accel`` and, where the
        task corrects its state from robot ``i``'s own estimate ``xo``, that correction
        (self-paced copies, :class:`~pvfc.fields.reference.PacedReference`)."""

    def advance(self, state: Any, accel: Any, period: float) -> Any:
        """Its state one sampled period later, the accelerations held."""

    def rate(self, state: Any, accel: Any) -> Any:
        """Its state's time derivative (continuous timing)."""

    def reserved_energy(self, params: Any) -> Any:
        """Energy its coordinates hold at the nominal pace (the pre-run energy check)."""

    def log_layout(self, n: int) -> dict[str, tuple[int, ...]]:
        """Name → shape of its log entries for ``n`` robots."""

    def log(self, state: Any) -> dict:
        """Its log entries of every robot's stacked state."""

    def signals(self, row: dict, phi_off: Array) -> dict:
        """``{"phi_desired", "field"}`` at one logged sample (the true pose); reads the
        plant's entries and :attr:`signal_inputs`."""

    def start_velocity(self, xo: Any) -> Any:
        """The desired velocity at the start (m/s), (2,)."""

    def start_orientation(self, xo: Any, phi_off: float) -> float:
        """``φ_d`` at the start (rad): an initial condition ``phi: desired``."""

    def contour_distances(self, points: Any) -> Any:
        """Distances of positions (K, 2) from the task's contour (m; the metrics)."""

    def obstacle_clearances(self, points: Any) -> Any:
        """Clearances of positions (K, 2) from the obstacles (m), or ``None``."""


# -- capabilities: what a part can do beyond its protocol, declared and checked when the
# loop is built (pvfc.sim.loop.ClosedLoop, pvfc.sim.driver.Driver), never probed
@runtime_checkable
class Watched(Protocol):
    """A part whose state the divergence check watches in part only: :meth:`watched`
    names the leaves with dynamics of their own (each leaf checked costs a kernel a
    period; a part without it is watched whole).

    Parameters
    ----------
    state : pytree
        The part's state.
    """

    def watched(self, state: Any) -> Any:
        """The leaves of ``state`` the check watches."""


@runtime_checkable
class Guarding(Protocol):
    """A controller with an energy guard (docs/passivity.md): sampled, its :meth:`step`
    applies it at every period's start; in continuous timing the loop does, through
    :meth:`guard_state`, when :meth:`guarding` says the guard is on.

    Parameters
    ----------
    params : pytree
        The controller's parameters.
    state : pytree
        Its state at the period's start.
    meas : Measurement
        The exact signals there (the guard reads the velocities only).
    t : scalar array
        The period's start (s).
    """

    def guarding(self) -> bool:
        """Whether the guard is on (static: the loop compiles it in or leaves it out)."""

    def guard_state(self, params: Any, state: Any, meas: Measurement, t: Array) -> Any:
        """The state after the guard."""


@runtime_checkable
class EstimatingSensors(Protocol):
    """Sensors whose state holds estimates the analysis treats by their symmetry
    (:mod:`pvfc.analysis`: the steady motion, its Floquet multipliers, the tuning's
    slice): the φ observer's gains that move its ``z`` under a rotation, and the heading
    estimates that drift freely (dead reckoning without a correction: a family of fixed
    points per robot). Sensors without it hold no such estimate.

    Parameters
    ----------
    params : pytree
        The sensors' parameters (traced or not).
    """

    def observer_gains(self, params: Any) -> Array:
        """The φ observer's ``L`` (2,), zeros without an observer (its ``z`` unused)."""

    def free_headings(self) -> int:
        """How many heading estimates drift freely (``N`` with dead reckoning, else 0)."""


@runtime_checkable
class ContinuousPlant(Protocol):
    """A plant for ``continuous`` timing (MODEL.md §6): the controller runs at every
    integrator stage and the loop closes the algebraic loop in ``(λ, φ̈)`` exactly
    (:class:`pvfc.plants.MinimalPlant`).

    Parameters
    ----------
    params, state
        The plant's parameters and state.
    u : (N, 2) array
        Wheel torques (N m).
    t : scalar array
        Time (s).
    wrench : Wrench, optional
        External wrench.
    truth : Truth
        The true signals under ``u`` (:meth:`derivative`'s).
    w : (3,) array or None
        The external wrench at that instant.
    """

    def derivative(
        self, params: Any, state: Any, u: Array, t: Array, wrench: Wrench | None = None
    ) -> tuple[Any, Truth, Any]:
        """``(d state/dt, truth under u, wrench)`` at one instant."""

    def stage_truth(self, params: Any, state: Any) -> Truth:
        """The true signals at an integrator stage, before the torques are known."""

    def with_outputs(self, state: Any, truth: Truth) -> Any:
        """``state`` holding the forces and acceleration of ``truth`` (the next log)."""

    def continuous_log(self, state: Any, truth: Truth, w: Any) -> dict:
        """The plant's log entries at the period's start."""


@runtime_checkable
class ContinuousSensors(Protocol):
    """Sensors for ``continuous`` timing: exact signals, and their log entries.

    Parameters
    ----------
    truth : Truth
        The true signals.
    meas : Measurement
        The ideal measurement the controller saw.
    """

    def continuous_log(self, truth: Truth, meas: Measurement) -> dict:
        """The sensors' log entries of ideal sensing."""


@runtime_checkable
class SteppingPlant(Protocol):
    """A plant that steps itself (an external engine, MuJoCo): driven period by period
    by :class:`pvfc.sim.driver.Driver`, or inside one XLA program by
    :class:`~pvfc.sim.driver.CompiledDriver` through its FFI call
    (:class:`pvfc.plants.mujoco.MujocoPlant`; module :mod:`pvfc.sim.driver`).

    Parameters
    ----------
    params : pytree
        The plant's parameters.
    state : pytree
        The plant's traced state.
    initial : pytree
        The run's initial condition.
    obs, rec
        The engine's observation at the sample and its records of the period before.
    h : scalar array
        The engine's substep (s).
    analog : Analog or None
        Analog sensor dynamics to integrate over the records.
    u : (N, 2) array
        Wheel torques (N m).
    wrench : array, bool or None
        The external wrench (3,) (:meth:`hold`, :meth:`advance`), or whether there is one
        (:meth:`ffi_attrs`).
    out : ndarray, optional
        Where :meth:`advance` writes the engine's records.
    row : dict
        (:meth:`signals`) One logged sample's entries.
    """

    n: int
    substeps: int
    late_entries: tuple[str, ...]
    reason: str | None

    def params(self) -> Any:
        """Its parameter values."""

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """As :meth:`Plant.log_layout`."""

    def signals(self, params: Any, row: dict) -> dict:
        """As :meth:`Plant.signals`."""

    def reset(self, initial: Any) -> Any:
        """The engine at the initial condition: its first observation (Python)."""

    def advance(self, u: Any, wrench: Any, out: Any = None) -> Any:
        """One period of the engine with ``u`` held (Python)."""

    def start(self, params: Any, initial: Any, obs: Any) -> Any:
        """The traced state at ``t = 0``."""

    def absorb(self, params: Any, state: Any, obs: Any, rec: Any, h: Any, analog: Any) -> tuple:
        """``(state, analog_y, late entries)`` from the engine's records of a period."""

    def truth(self, params: Any, state: Any) -> Truth:
        """The true signals at the sample."""

    def hold(self, params: Any, state: Any, u: Array, wrench: Any) -> Any:
        """``state`` holding the period's torques and wrench."""

    def log(self, params: Any, state: Any) -> dict:
        """Its log entries at the sample."""

    def check_stability(self) -> None:
        """Set :attr:`reason` when the engine's run went unstable."""

    def ffi_target(self) -> str | None:
        """The name of its registered FFI period call, or ``None`` where unavailable."""

    def ffi_unavailable(self) -> str | None:
        """Why :meth:`ffi_target` is ``None`` (or ``None``)."""

    def ffi_handle(self) -> Any:
        """The FFI call's first argument."""

    def ffi_attrs(self, wrench: bool) -> dict:
        """The FFI call's attributes."""
