"""The scenario schema: pydantic v2 models, SI units and radians (ARCHITECTURE.md)."""

from __future__ import annotations

from typing import Annotated, ClassVar, Literal

from pydantic import Field, field_validator, model_validator

from pvfc.scenarios.base import Model

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec2 = tuple[float, float]


# -- robots ---------------------------------------------------------------------------
class RobotOverrides(Model):
    """Any subset of :class:`pvfc.models.RobotParams` fields (SI units)."""

    m_b: PositiveFloat | None = None
    I_b: PositiveFloat | None = None
    a: float | None = None
    r_w: PositiveFloat | None = None
    b: PositiveFloat | None = None
    I_w: NonNegFloat | None = None
    d: PositiveFloat | None = None
    L: PositiveFloat | None = None
    h: float | None = None
    castor_mass: NonNegFloat | None = None
    castor_inertia: NonNegFloat | None = None

    @field_validator("h")
    @classmethod
    def _h(cls, v):
        if v is not None and v == 0:
            raise ValueError("h must be ≠ 0 m (det J_x = −h); e.g. 0.1")
        return v


class RobotsSpec(Model):
    """A preset plus overrides for all robots and, optionally, per robot."""

    preset: Literal["nomad_scout"] = "nomad_scout"
    overrides: RobotOverrides = RobotOverrides()
    each: list[RobotOverrides] | None = None


# -- payloads -------------------------------------------------------------------------
class RodSpec(Model):
    type: Literal["rod"] = "rod"
    half_length: PositiveFloat = 0.4
    mass: PositiveFloat = 2.0
    inertia: PositiveFloat | None = None


class RigidBodySpec(Model):
    type: Literal["rigid_body"] = "rigid_body"
    mass: PositiveFloat
    inertia: PositiveFloat
    attachments: list[Vec2] = Field(min_length=2)


class PolygonSpec(Model):
    type: Literal["polygon"] = "polygon"
    n: int = Field(3, ge=2)
    radius: PositiveFloat = 0.5
    mass: PositiveFloat = 3.0
    inertia: PositiveFloat | None = None


PayloadSpec = Annotated[RodSpec | RigidBodySpec | PolygonSpec, Field(discriminator="type")]


# -- fields ---------------------------------------------------------------------------
class CircleSpec(Model):
    type: Literal["circle"] = "circle"
    center: Vec2 = (0.0, 0.0)
    radius: PositiveFloat = 1.0
    speed: PositiveFloat = 0.2
    epsilon: NonNegFloat = 0.05
    clockwise: bool = False


class EllipseSpec(Model):
    ANGLES: ClassVar[tuple[str, ...]] = ("angle",)
    type: Literal["ellipse"] = "ellipse"
    center: Vec2 = (0.0, 0.0)
    semi_axes: tuple[PositiveFloat, PositiveFloat] = (1.5, 1.0)
    angle: float = 0.0
    speed: PositiveFloat = 0.2
    gain: PositiveFloat = 2.0
    clockwise: bool = False


FieldSpec = Annotated[CircleSpec | EllipseSpec, Field(discriminator="type")]


# -- controllers ----------------------------------------------------------------------
class ConstantSignal(Model):
    type: Literal["constant"] = "constant"
    value: float = 0.0


class StepSignal(Model):
    type: Literal["step"] = "step"
    before: float = 0.0
    after: float = 1.0
    time: NonNegFloat = 1.0


class SineSignal(Model):
    type: Literal["sine"] = "sine"
    offset: float = 0.0
    amplitude: float = 1.0
    frequency: PositiveFloat = 0.5


Signal = Annotated[ConstantSignal | StepSignal | SineSignal, Field(discriminator="type")]


class AssumedPayload(Model):
    """What the controllers believe of the payload (a model mismatch when it differs)."""

    mass: PositiveFloat | None = None
    inertia: PositiveFloat | None = None


class _ControllerBase(Model):
    """What every controller shares: the minor loop (``mu``), the energy design
    (``energy_ref``, ``flywheel_ref``, ``gamma_ref``), the orientation PD and reference,
    the internal-force command and the payload the controller believes in."""

    ANGLES: ClassVar[tuple[str, ...]] = ("phi_off",)
    mu: PositiveFloat = 1.0
    energy_ref: PositiveFloat = 0.5
    flywheel_ref: PositiveFloat = 1.0
    gamma_ref: PositiveFloat = 10.0
    Kp: NonNegFloat = 2.0
    Kd: NonNegFloat = 1.0
    phi_off: float = 0.0
    feedforward: bool = False
    v_I: float | Signal = 0.0
    assumed_payload: AssumedPayload = AssumedPayload()


class DecentralizedSpec(_ControllerBase):
    """Each robot's own PVFC with consistent scaling ``c_i = μ + ρ_i m`` (MODEL.md §5);
    ``rho``: the load shares ``ρ_i`` (default equal)."""

    type: Literal["decentralized"] = "decentralized"
    rho: list[NonNegFloat] | None = None


class CentralizedSpec(_ControllerBase):
    """One PVFC on the reduced system ``(x_o, φ)`` (the paper's ref. 7; MODEL.md §5, end);
    ``k_phi`` (1/s): the rate of the orientation part of its field."""

    type: Literal["centralized"] = "centralized"
    k_phi: PositiveFloat = 2.0


class TrackingSpec(_ControllerBase):
    """Computed-torque PD on a timed circle at the field's speed, bandwidth ``bandwidth``
    (rad/s; default ``2 γ_ref Ē_ref``, the PVFC's convergence rate)."""

    type: Literal["tracking"] = "tracking"
    bandwidth: PositiveFloat | None = None


#: controller type → its spec (the registry of scenarios/build.py has the builders)
CONTROLLER_SPECS = {"decentralized": DecentralizedSpec, "centralized": CentralizedSpec,
                    "tracking": TrackingSpec}  # fmt: skip

ControllerSpec = Annotated[
    DecentralizedSpec | CentralizedSpec | TrackingSpec, Field(discriminator="type")
]


# -- sensors --------------------------------------------------------------------------
class ForceSensorSpec(Model):
    filter: Literal["first_order", "ideal"] = "first_order"
    bandwidth: PositiveFloat = 10.0
    noise_std: NonNegFloat = 0.0
    bias: Vec2 = (0.0, 0.0)


class ObserverSpec(Model):
    type: Literal["minimal_order", "exact"] = "minimal_order"
    poles: tuple[float, float] = (-50.0, -50.0)

    @field_validator("poles")
    @classmethod
    def _poles(cls, v):
        if not all(p < 0 for p in v):
            raise ValueError(f"observer poles must be < 0 (1/s), got {list(v)}")
        return v


class EncoderSpec(Model):
    counts_per_rev: NonNegFloat = 0.0
    velocity: Literal["rate", "difference"] = "rate"
    noise_std: NonNegFloat = 0.0


class JointEncoderSpec(Model):
    noise_std: NonNegFloat = 0.0


class SensorsSpec(Model):
    force: ForceSensorSpec = ForceSensorSpec()
    observer: ObserverSpec = ObserverSpec()
    encoders: EncoderSpec = EncoderSpec()
    joint_encoder: JointEncoderSpec = JointEncoderSpec()
    dead_reckoning: bool = True


# -- timing, plant, initial state -------------------------------------------------------
class TimingSpec(Model):
    mode: Literal["sampled", "continuous"] = "sampled"
    period: PositiveFloat = 0.002
    physics_step: PositiveFloat | None = None
    substeps: int | None = Field(None, ge=1)
    log_every: int = Field(1, ge=1)

    @model_validator(mode="after")
    def _steps(self):
        if self.physics_step is not None:
            ratio = self.period / self.physics_step
            if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
                raise ValueError(
                    f"period = {self.period:g} s must be an integer multiple of "
                    f"physics_step = {self.physics_step:g} s (ratio {ratio:.6g})"
                )
            if self.substeps is not None and self.substeps != round(ratio):
                raise ValueError(
                    f"substeps = {self.substeps} disagrees with period/physics_step = {round(ratio)}"
                )
        return self

    @property
    def n_substeps(self) -> int:
        if self.substeps is not None:
            return self.substeps
        if self.physics_step is not None:
            return round(self.period / self.physics_step)
        return 2


class MujocoSpec(Model):
    """MuJoCo's settings for ``plant.type = mujoco`` (defaults from the project's MuJoCo
    measurements, contacts stiffened for the no-slip limit; README "MuJoCo plant").

    ``timestep`` (s) divides the control period; ``integrator`` one that
    ``mj_step1``/``mj_step2`` support; ``iterations``/``tolerance`` of the Newton
    solver; ``friction`` the ground's sliding coefficient μ; ``solref``
    ``(timeconst, dampratio)`` and ``solimp`` ``(dmin, dmax, width, midpoint, power)`` the
    wheel–ground contact softness; ``condim`` the contact dimensionality (3: sliding
    friction); ``impratio`` of the elliptic cone; ``noslip_iterations`` MuJoCo's no-slip
    post-solver; ``castor``: ``sphere`` (frictionless ball, as the minimal model's massless
    castor) or ``swivel`` (steering hinge with a wheel, β measured)."""

    timestep: PositiveFloat = 0.001
    integrator: Literal["implicitfast", "implicit", "Euler"] = "implicitfast"
    iterations: int = Field(50, ge=1)
    tolerance: PositiveFloat = 1e-10
    friction: NonNegFloat = 1.0
    solref: tuple[PositiveFloat, PositiveFloat] = (0.004, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.0005, 0.5, 2.0)
    condim: Literal[1, 3, 4, 6] = 3
    impratio: PositiveFloat = 10.0
    noslip_iterations: int = Field(0, ge=0)
    castor: Literal["sphere", "swivel"] = "sphere"

    @field_validator("solimp")
    @classmethod
    def _solimp(cls, v):
        if not (0 < v[0] < 1 and 0 < v[1] < 1 and v[2] > 0 and 0 < v[3] < 1 and v[4] >= 1):
            raise ValueError(
                "solimp must be (dmin, dmax, width, midpoint, power) with 0 < dmin, dmax < 1, "
                f"width > 0, 0 < midpoint < 1, power >= 1; got {list(v)}"
            )
        return v


class PlantSpec(Model):
    """The plant: ``type`` ``minimal`` (minimal coordinates, RK4) or ``mujoco`` (MuJoCo's
    contact physics, settings under ``mujoco``); wheel friction and torque limit for both."""

    type: Literal["minimal", "mujoco"] = "minimal"
    viscous: NonNegFloat = 0.0
    coulomb: NonNegFloat = 0.0
    coulomb_smoothing: PositiveFloat = 0.05
    torque_limit: PositiveFloat | None = None
    mujoco: MujocoSpec = MujocoSpec()


class ObjectPose(Model):
    ANGLES: ClassVar[tuple[str, ...]] = ("phi",)
    x: float = 1.3
    y: float = 0.0
    phi: float | Literal["desired"] = "desired"


class InitialSpec(Model):
    """Initial state. ``heading``: ``against_travel`` (the stable, towed heading for
    ``h > 0``, MODEL.md §3), ``along_travel``, or one angle ``θ_i`` (rad) per robot.
    ``castor``: ``trailing`` (behind the steering axis for the initial direction of
    travel) or one angle per robot. ``velocity``: ``(ẋ_o, ẏ_o, φ̇)``."""

    ANGLES: ClassVar[tuple[str, ...]] = ("heading", "castor")
    object: ObjectPose = ObjectPose()
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading: Literal["against_travel", "along_travel"] | list[float] = "against_travel"
    castor: Literal["trailing"] | list[float] = "trailing"


# -- disturbances and contact on the object -------------------------------------------
class PushSpec(Model):
    """A force pulse on the object's centre (N), half-sine or rectangular in time."""

    type: Literal["push"] = "push"
    start: NonNegFloat = 20.0
    duration: PositiveFloat = 0.5
    force: Vec2 = (0.0, -5.0)
    torque: float = 0.0
    shape: Literal["half_sine", "rectangular"] = "half_sine"


class WallSpec(Model):
    """A stiff spring–damper half-plane: ``normal`` points out of the wall into free
    space through ``point``; it pushes the object's centre back (never pulls)."""

    type: Literal["wall"] = "wall"
    point: Vec2 = (0.0, 0.9)
    normal: Vec2 = (0.0, -1.0)
    stiffness: PositiveFloat = 2.0e4
    damping: NonNegFloat = 200.0

    @field_validator("normal")
    @classmethod
    def _normal(cls, v):
        if (v[0] ** 2 + v[1] ** 2) ** 0.5 < 1e-9:
            raise ValueError(f"wall normal must be non-zero, got {list(v)}")
        return v


class PostSpec(Model):
    """A stiff round post of ``radius`` about ``center`` that blocks the object's centre."""

    type: Literal["post"] = "post"
    center: Vec2 = (0.0, 1.0)
    radius: PositiveFloat = 0.1
    stiffness: PositiveFloat = 2.0e4
    damping: NonNegFloat = 200.0


class HoldSpec(Model):
    """The object pinned by a stiff spring–damper for ``duration`` seconds, as when a
    person stops it: to ``point``, or (``point: null``) where it is at ``start``."""

    type: Literal["hold"] = "hold"
    start: NonNegFloat = 20.0
    duration: PositiveFloat = 3.0
    point: Vec2 | None = None
    stiffness: PositiveFloat = 2.0e4
    damping: NonNegFloat = 200.0


Disturbance = Annotated[PushSpec | WallSpec | PostSpec | HoldSpec, Field(discriminator="type")]


class MetricsSpec(Model):
    window: tuple[NonNegFloat, NonNegFloat] | None = None
    last: PositiveFloat | None = None
    recovery_tolerance: PositiveFloat = 0.01

    @model_validator(mode="after")
    def _one(self):
        if self.window is not None and self.last is not None:
            raise ValueError("give metrics.window or metrics.last, not both")
        if self.window is not None and not self.window[1] > self.window[0]:
            raise ValueError(
                f"metrics.window must be (start, end) with end > start, got {self.window}"
            )
        return self


class Scenario(Model):
    """A complete, validated scenario (every run's input, stored in its result)."""

    name: str = "scenario"
    description: str = ""
    robots: RobotsSpec = RobotsSpec()
    payload: PayloadSpec = RodSpec()
    field: FieldSpec = CircleSpec()
    controller: ControllerSpec = DecentralizedSpec()
    sensors: SensorsSpec = SensorsSpec()
    timing: TimingSpec = TimingSpec()
    plant: PlantSpec = PlantSpec()
    initial: InitialSpec = InitialSpec()
    metrics: MetricsSpec = MetricsSpec()
    disturbances: list[Disturbance] = Field(default_factory=list)
    duration: PositiveFloat = 60.0
    seed: int = Field(0, ge=0)

    @model_validator(mode="before")
    @classmethod
    def _default_types(cls, data):
        """A section given without ``type`` takes the default one (rod, circle, …)."""
        if isinstance(data, dict):
            data = dict(data)
            for key, default in (
                ("payload", "rod"),
                ("field", "circle"),
                ("controller", "decentralized"),
            ):
                if isinstance(data.get(key), dict) and "type" not in data[key]:
                    data[key] = {"type": default, **data[key]}
        return data

    @model_validator(mode="after")
    def _consistent(self):
        n = n_robots(self)
        c = self.controller
        if getattr(c, "rho", None) is not None:
            if len(c.rho) != n:
                raise ValueError(f"controller.rho has {len(c.rho)} entries for {n} robots")
            if abs(sum(c.rho) - 1.0) > 1e-9:
                raise ValueError(f"controller.rho must sum to 1, got {sum(c.rho):.12g} ({c.rho})")
        if self.robots.each is not None and len(self.robots.each) != n:
            raise ValueError(f"robots.each has {len(self.robots.each)} entries for {n} robots")
        for key in ("heading", "castor"):
            v = getattr(self.initial, key)
            if isinstance(v, list) and len(v) != n:
                raise ValueError(f"initial.{key} has {len(v)} entries for {n} robots")
        if self.timing.mode == "continuous":
            s = self.sensors
            if s.force.filter != "ideal" or s.observer.type != "exact" or s.dead_reckoning:
                raise ValueError(
                    "timing.mode = continuous needs ideal sensing: sensors.force.filter = ideal, "
                    "sensors.observer.type = exact, sensors.dead_reckoning = false"
                )
        holds = [d for d in self.disturbances if d.type == "hold" and d.point is None]
        if len(holds) > 1:
            raise ValueError(
                "disturbances: at most one hold may anchor where the object is (point: null)"
            )
        if self.controller.type == "tracking" and self.field.type != "circle":
            raise ValueError(
                "controller.type = tracking needs a circle field (it tracks a timed circle)"
            )
        if self.duration < self.timing.period * self.timing.log_every:
            raise ValueError(
                f"duration = {self.duration:g} s is shorter than one logged period "
                f"({self.timing.period * self.timing.log_every:g} s)"
            )
        return self


def n_robots(s: Scenario) -> int:
    p = s.payload
    if isinstance(p, RodSpec):
        return 2
    if isinstance(p, PolygonSpec):
        return p.n
    return len(p.attachments)
