"""The scenario schema: pydantic v2 models, SI units and radians (ARCHITECTURE.md).

The four sections that name a part, ``controller``, ``sensors``, ``plant`` and
``field`` (the reference), are discriminated unions on ``type`` of the part types
registered in :data:`pvfc.registry.PARTS`; the built-in types register themselves at
the end of this module through the public functions, and a type registered later (a
plugin) rebuilds the unions (:func:`_rebuild`), so that its section is validated like a
built-in one. Each section's model derives from its kind's base
(:class:`ControllerSpecBase`, :class:`SensorsSpecBase`, :class:`PlantSpecBase`,
:class:`FieldSpecBase`) and states what it needs of the other sections in
:meth:`Section.consistent`, which :class:`Scenario` calls: no branch on a type's name.
"""

from __future__ import annotations

import math
from typing import Annotated, ClassVar, Literal, Union

from pydantic import Field, field_validator, model_validator
from pydantic.fields import FieldInfo

from pvfc.registry import (
    PARTS,
    PartType,
    register_controller,
    register_plant,
    register_reference,
    register_sensor,
)
from pvfc.scenarios.base import Model
from pvfc.scenarios.schedule import ChangeSpec, check_schedule

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
Vec2 = tuple[float, float]


# -- robots ---------------------------------------------------------------------------
class RobotOverrides(Model):
    """Any subset of :class:`pvfc.models.RobotParams` fields (SI units).

    ``None`` keeps the preset's value.

    Attributes
    ----------
    m_b : float, optional
        Body mass (kg), > 0.
    I_b : float, optional
        Body yaw inertia about its centre of mass (kg m²), > 0.
    a : float, optional
        Centre-of-mass offset ahead of the axle midpoint ``Q`` (m).
    r_w : float, optional
        Wheel radius (m), > 0.
    b : float, optional
        Half track (m), > 0.
    I_w : float, optional
        Wheel spin inertia (kg m²), >= 0.
    d : float, optional
        Castor offset (m), > 0.
    L : float, optional
        Steering axis distance behind ``Q`` (m), > 0.
    h : float, optional
        Passive-joint offset, joint at ``Q − h f`` (m), ≠ 0.
    castor_mass : float, optional
        Castor wheel mass (kg), >= 0.
    castor_inertia : float, optional
        Castor wheel yaw inertia (kg m²), >= 0.
    """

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
    """A preset plus overrides for all robots and, optionally, per robot.

    Attributes
    ----------
    preset : str
        ``"nomad_scout"`` (:func:`pvfc.models.nomad_scout`).
    overrides : RobotOverrides
        Changes for every robot.
    each : list of RobotOverrides, optional
        One entry per robot, applied after ``overrides``.
    """

    preset: Literal["nomad_scout"] = "nomad_scout"
    overrides: RobotOverrides = RobotOverrides()
    each: list[RobotOverrides] | None = None


# -- payloads -------------------------------------------------------------------------
class RodSpec(Model):
    """A rod of length ``2 l`` with a joint at each end (the paper's object, §3.2).

    Attributes
    ----------
    type : str
        ``"rod"``.
    half_length : float
        ``l`` (m), > 0.
    mass : float
        ``m`` (kg), > 0.
    inertia : float, optional
        ``I_o`` (kg m²); default that of a uniform rod, ``m (2l)²/12``.
    """

    type: Literal["rod"] = "rod"
    half_length: PositiveFloat = 0.4
    mass: PositiveFloat = 2.0
    inertia: PositiveFloat | None = None


class RigidBodySpec(Model):
    """A general planar rigid body with ``N >= 2`` attachment points.

    Attributes
    ----------
    type : str
        ``"rigid_body"``.
    mass : float
        ``m`` (kg), > 0.
    inertia : float
        ``I_o`` about the centre of mass (kg m²), > 0.
    attachments : list of (float, float)
        Joint points ``a_i`` in the object frame, relative to the centre of mass (m).
    """

    type: Literal["rigid_body"] = "rigid_body"
    mass: PositiveFloat
    inertia: PositiveFloat
    attachments: list[Vec2] = Field(min_length=2)


class PolygonSpec(Model):
    """A plate with ``n`` attachment points on a circle (:func:`pvfc.models.regular_polygon`).

    Attributes
    ----------
    type : str
        ``"polygon"``.
    n : int
        Number of attachment points (robots), >= 2.
    radius : float
        Radius of the circle through them (m), > 0.
    mass : float
        ``m`` (kg), > 0.
    inertia : float, optional
        ``I_o`` (kg m²); default a uniform disc, ``m r²/2``.
    """

    type: Literal["polygon"] = "polygon"
    n: int = Field(3, ge=2)
    radius: PositiveFloat = 0.5
    mass: PositiveFloat = 3.0
    inertia: PositiveFloat | None = None


PayloadSpec = Annotated[RodSpec | RigidBodySpec | PolygonSpec, Field(discriminator="type")]


class Section(Model):
    """A section that names a part type (``type``): what it needs of the others."""

    def consistent(self, scenario: Scenario) -> None:
        """Check what this type needs of the other sections (the schema of each section
        alone cannot); the default needs nothing.

        Parameters
        ----------
        scenario : Scenario
            The whole scenario, every section validated.

        Raises
        ------
        ValueError
            Naming the keys that disagree.
        """


# -- fields ---------------------------------------------------------------------------
class FieldSpecBase(Section):
    """The base of a ``field`` section: the task's velocity field
    (:func:`pvfc.registry.register_reference`)."""


class CircleSpec(FieldSpecBase):
    """The regularised Lyapunov circle field (MODEL.md §2, :class:`pvfc.fields.CircleField`).

    Attributes
    ----------
    type : str
        ``"circle"``.
    center : (float, float)
        Circle centre ``c`` (m).
    radius : float
        ``R`` (m), > 0.
    speed : float
        ``v0`` (m/s), > 0.
    epsilon : float
        Regularisation ``ε`` (m), >= 0.
    clockwise : bool
        Travel direction (default counter-clockwise, as in the paper).
    """

    type: Literal["circle"] = "circle"
    center: Vec2 = (0.0, 0.0)
    radius: PositiveFloat = 1.0
    speed: PositiveFloat = 0.2
    epsilon: NonNegFloat = 0.05
    clockwise: bool = False


class EllipseSpec(FieldSpecBase):
    """An ellipse as a level-set field (:func:`pvfc.fields.ellipse_field`).

    Attributes
    ----------
    type : str
        ``"ellipse"``.
    center : (float, float)
        Ellipse centre (m).
    semi_axes : (float, float)
        Semi-axes ``(a, b)`` (m), > 0.
    angle : float
        Rotation of the ellipse (rad; or ``angle_deg`` in degrees).
    speed : float
        ``v0`` (m/s), > 0.
    gain : float
        Attraction to the contour ``k`` (1/m), > 0.
    clockwise : bool
        Travel direction (default counter-clockwise).
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("angle",)
    type: Literal["ellipse"] = "ellipse"
    center: Vec2 = (0.0, 0.0)
    semi_axes: tuple[PositiveFloat, PositiveFloat] = (1.5, 1.0)
    angle: float = 0.0
    speed: PositiveFloat = 0.2
    gain: PositiveFloat = 2.0
    clockwise: bool = False


class PathSpec(FieldSpecBase):
    """A path through ``points`` (waypoints, or samples of a parametric curve): a cubic
    spline, periodic when ``closed``, natural and extended by its end tangents when
    open; ``length`` (m) is the convergence length ``ℓ`` (keep it below the smallest
    radius of curvature); ``samples`` per segment seed the closest-point search.

    Attributes
    ----------
    type : str
        ``"path"``.
    points : list of (float, float)
        The spline's knots (m), at least 2 (3 when closed).
    closed : bool
        Periodic spline through the points back to the first (a loop).
    speed : float
        ``v0`` (m/s), > 0, the speed everywhere.
    length : float
        Convergence length ``ℓ`` (m), > 0: the approach angle is ``atan(e/ℓ)``.
    samples : int
        Samples per segment for the closest-point search's initial guess, 2 to 10 000
        (each is evaluated at every field evaluation: a bound on the work).
    """

    type: Literal["path"] = "path"
    points: list[Vec2] = Field(min_length=2, max_length=100_000)
    closed: bool = False
    speed: PositiveFloat = 0.2
    length: PositiveFloat = 0.3
    samples: int = Field(16, ge=2, le=10_000)

    @model_validator(mode="after")
    def _enough(self):
        if self.closed and len(self.points) < 3:
            raise ValueError(f"a closed path needs >= 3 points, got {len(self.points)}")
        return self


class LineSpec(FieldSpecBase):
    """The straight line through ``point`` travelled at ``angle`` (rad).

    Attributes
    ----------
    type : str
        ``"line"``.
    point : (float, float)
        A point of the line (m).
    angle : float
        Direction of travel (rad, CCW from the x axis; or ``angle_deg`` in degrees).
    speed : float
        ``v0`` (m/s), > 0, the speed everywhere.
    length : float
        Convergence length ``ℓ`` (m), > 0.
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("angle",)
    type: Literal["line"] = "line"
    point: Vec2 = (0.0, 0.0)
    angle: float = 0.0
    speed: PositiveFloat = 0.2
    length: PositiveFloat = 0.5


class PointSpec(FieldSpecBase):
    """Point attractor to ``goal``, speed ``v0 d/sqrt(d² + r²)`` (``radius`` = r).

    Attributes
    ----------
    type : str
        ``"point"``.
    goal : (float, float)
        The attractor ``g`` (m).
    speed : float
        ``v0`` (m/s), > 0, the speed far from the goal.
    radius : float
        ``r`` (m), > 0: the speed vanishes linearly (rate ``v0/r``) within about ``r``.
    """

    type: Literal["point"] = "point"
    goal: Vec2 = (0.0, 0.0)
    speed: PositiveFloat = 0.2
    radius: PositiveFloat = 0.2


class CircleObstacleSpec(Model):
    """A round obstacle (:func:`pvfc.fields.obstacles.circle_obstacle`).

    Attributes
    ----------
    type : str
        ``"circle"``.
    center : (float, float)
        Centre (m).
    radius : float
        Radius (m), > 0.
    inflate : float
        Added to the radius (m), >= 0 (e.g. the robots' footprint).
    """

    type: Literal["circle"] = "circle"
    center: Vec2
    radius: PositiveFloat
    inflate: NonNegFloat = 0.0


class BoxObstacleSpec(Model):
    """A box (``half_sizes``, ``angle`` rad) as a superquadric of ``exponent``.

    Attributes
    ----------
    type : str
        ``"box"``.
    center : (float, float)
        Centre (m).
    half_sizes : (float, float)
        Half widths along the box's axes (m), > 0.
    angle : float
        Rotation of the box (rad; or ``angle_deg`` in degrees).
    exponent : int
        Superquadric exponent ``p >= 1`` (6: nearly square corners).
    inflate : float
        Added to both half widths (m), >= 0.
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("angle",)
    type: Literal["box"] = "box"
    center: Vec2
    half_sizes: tuple[PositiveFloat, PositiveFloat]
    angle: float = 0.0
    exponent: int = Field(6, ge=1)
    inflate: NonNegFloat = 0.0


class SuperquadricObstacleSpec(Model):
    """A superquadric obstacle ``Γ(x) ≤ 1`` (:class:`pvfc.fields.obstacles.Superquadric`).

    Attributes
    ----------
    type : str
        ``"superquadric"``.
    center : (float, float)
        Centre ``c`` (m).
    semi_axes : (float, float)
        Semi-axes ``(a, b)`` (m), > 0.
    angle : float
        Rotation ``α`` (rad; or ``angle_deg`` in degrees).
    exponent : int
        ``p >= 1``: 1 an ellipse, large a box with rounded corners (default 2).
    inflate : float
        Added to both semi-axes (m), >= 0.
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("angle",)
    type: Literal["superquadric"] = "superquadric"
    center: Vec2
    semi_axes: tuple[PositiveFloat, PositiveFloat]
    angle: float = 0.0
    exponent: int = Field(2, ge=1)
    inflate: NonNegFloat = 0.0


class PaceCorrectionSpec(Model):
    """Each robot pulls its own pseudo-time toward the parameter ``s*_i`` of its own
    object estimate's projection on the path, no communication:
    ``ds_i/dt = ṡ_i + gain (s*_i − s_i)``. The energy identity is unchanged
    (:class:`pvfc.fields.reference.PacedReference` Notes; docs/fields.md "Self-paced
    copies kept together"). The copies then differ as the robots' estimates do, along
    the path: measured on ``figure_eight`` with the experiment's sensing, 70 s, gain
    0.5 s⁻¹: copies 0.31 rad apart (open 0.46), estimates 0.57 m apart (both), contour
    error max 0.062 m (open 0.255; tracking loop 400 rad/s).

    Attributes
    ----------
    gain : float
        ``k_s`` (1/s), ≥ 0 (0 only with ``force > 0``).
    steps : int
        Newton steps of the projection from the current ``s_i``, ≥ 1.
    localize : float
        ``k_b`` (1/s), ≥ 0: each robot estimates its own dead-reckoning offset from the
        path (map matching) and projects its de-offset estimate
        (:class:`pvfc.fields.reference.PacedReference`); 0, off.
    force : float
        ``k_f`` (rad/(N s)), ≥ 0: each robot also slows its pseudo-time by the tangential
        part of its own force sensor's excess over the force it expects from its own law
        (the consensus through the object, :class:`pvfc.fields.reference.PacedReference`
        Notes); 0, off. With ``force > 0``, ``gain`` may be 0 (the consensus alone).
    clock : float
        ``k_c`` (1/s), ≥ 0: each robot also pulls its pseudo-time toward its own clock's
        nominal pace ``s0 + ω t`` (no estimate enters; beyond ``1/k_c`` the path is then
        time-parameterized, not self-paced; docs/missions.md); 0, off. With
        ``clock > 0``, ``gain`` may be 0.
    """

    gain: NonNegFloat = 0.5
    steps: int = Field(3, ge=1, le=20)
    localize: NonNegFloat = 0.0
    force: NonNegFloat = 0.0
    clock: NonNegFloat = 0.0

    @model_validator(mode="after")
    def _something_corrects(self):
        if self.gain == 0 and self.force == 0 and self.clock == 0:
            raise ValueError(
                "field.correction.gain = 0 with field.correction.force = 0 and "
                "field.correction.clock = 0 corrects nothing: gain must be > 0 1/s, or "
                "force > 0 rad/(N s), or clock > 0 1/s"
            )
        if self.localize > 0 and self.gain == 0:
            raise ValueError(
                f"field.correction.localize = {self.localize} needs field.correction.gain "
                "> 0 1/s (the offset moves the projection's target), got gain = 0"
            )
        return self


class FigureEightSpec(FieldSpecBase):
    """A self-paced figure eight (lemniscate of Gerono) for the object's centre:
    ``q_d(s) = c + R(α) (a sin s, b sin 2s)``, which crosses itself at ``c``, followed
    with a pseudo-time ``s`` (paper §2.1 and refs. (4)(5); docs/fields.md, "Self-paced
    paths"; :func:`pvfc.fields.selfpaced.figure_eight_field`). Needs
    ``controller.type = decentralized`` and ``orientation`` ``tangent`` or ``constant``.

    Attributes
    ----------
    type : str
        ``"figure_eight"``.
    center : (float, float)
        The crossing point ``c`` (m).
    semi_axes : (float, float)
        Half-width ``a`` and half-height ``b`` (m), > 0.
    angle : float
        Rotation ``α`` (rad; or ``angle_deg`` in degrees).
    speed : float
        Mean speed along the path at the nominal pace (m/s), > 0: the pseudo-time's rate
        is ``ω = 2π speed / L`` (``L`` the perimeter).
    gain : float
        ``K`` (1/s), > 0: attraction of the object to the path point ``q_d(s)``.
    length : float
        ``ℓ`` (m), > 0: the attraction saturates at ``K ℓ`` (m/s).
    s0 : float
        The pseudo-time at ``t = 0`` (rad): the path point ``q_d(s0)`` the object is
        first drawn to (``0``: the crossing).
    pacing_inertia : float
        ``m_s,ref`` (m²/rad²), > 0: the pseudo-time's inertia per kg of each robot's
        virtual mass (``m_s,i = c_i m_s,ref``); default ``(L/2π)²``, so that at the
        nominal pace the pseudo-time holds about as much kinetic energy as the object.
    correction : PaceCorrectionSpec, optional
        Self-paced copies kept together from each robot's own estimate (default: none,
        each copy open, as the paper's).
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("angle",)
    type: Literal["figure_eight"] = "figure_eight"
    center: Vec2 = (0.0, 0.0)
    semi_axes: tuple[PositiveFloat, PositiveFloat] = (2.0, 1.0)
    angle: float = 0.0
    speed: PositiveFloat = 0.2
    gain: PositiveFloat = 1.0
    length: PositiveFloat = 0.3
    s0: float = 0.0
    pacing_inertia: PositiveFloat | None = None
    correction: PaceCorrectionSpec | None = None

    def consistent(self, scenario: Scenario) -> None:
        """A controller that drives the pseudo-time (registered ``paced``), and an
        orientation reference other than ``radial`` (:meth:`Section.consistent`).

        Parameters
        ----------
        scenario : Scenario
            The whole scenario.
        """
        c = scenario.controller
        if not PARTS.part("controller", c.type).paced:
            paced = [p.name for p in PARTS.types("controller") if p.paced]
            raise ValueError(
                f"field.type = {self.type} (a self-paced path) needs "
                f"controller.type = {' or '.join(paced)} (a controller that drives its "
                f"pseudo-time), got {c.type!r}"
            )
        if c.orientation == "radial":
            raise ValueError(
                f"field.type = {self.type}: controller.orientation = radial is "
                "singular where the path crosses its centre; allowed: tangent, constant"
            )


ObstacleSpec = Annotated[
    CircleObstacleSpec | BoxObstacleSpec | SuperquadricObstacleSpec, Field(discriminator="type")
]

#: the fields obstacles may wrap (``field.field``): every field type but ``obstacles``
BaseFieldSpec = Annotated[
    CircleSpec | EllipseSpec | PathSpec | LineSpec | PointSpec | FigureEightSpec,
    Field(discriminator="type"),
]


class ObstaclesSpec(FieldSpecBase):
    """``field`` modulated round ``obstacles`` (pvfc.fields.obstacles): ``margin`` (m),
    the influence beyond each inflated boundary; ``tangent_gain``, the tangential
    speed-up ``1 + k_t w`` near it.

    Attributes
    ----------
    type : str
        ``"obstacles"``.
    field : field spec
        The base field (``circle``, ``ellipse``, ``path``, ``line`` or ``point``; a
        mapping without ``type`` is a circle).
    obstacles : list of obstacle specs
        At least one circle, box or superquadric.
    margin : float
        Influence margin ``δ`` (m), > 0.
    tangent_gain : float
        ``k_t`` (dimensionless), >= 0.
    """

    type: Literal["obstacles"] = "obstacles"
    field: BaseFieldSpec
    obstacles: list[ObstacleSpec] = Field(min_length=1)
    margin: PositiveFloat = 0.3
    tangent_gain: NonNegFloat = 1.0

    @model_validator(mode="before")
    @classmethod
    def _inner_type(cls, data):
        inner = data.get("field") if isinstance(data, dict) else None
        if isinstance(inner, dict) and "type" not in inner:
            data = {**data, "field": {"type": "circle", **inner}}
        return data

    def consistent(self, scenario: Scenario) -> None:
        """What the wrapped field needs (:meth:`Section.consistent`).

        Parameters
        ----------
        scenario : Scenario
            The whole scenario.
        """
        self.field.consistent(scenario)


FieldSpec = Annotated[
    CircleSpec | EllipseSpec | PathSpec | LineSpec | PointSpec | ObstaclesSpec | FigureEightSpec,
    Field(discriminator="type"),
]


def field_spec(d: dict):
    """A ``field`` section validated on its own (a schedule's ``set.field``).

    Parameters
    ----------
    d : dict
        The section.

    Returns
    -------
    field spec
        The member of the scenario's field union (the current one: plugins rebuild it).
    """
    from pydantic import TypeAdapter  # only schedules with field changes need it

    # with the field's own FieldInfo: its discriminator picks the member by ``type``, so
    # an error names that member's key (not one "unknown key" per other member)
    info = Scenario.model_fields["field"]
    return TypeAdapter(Annotated[info.annotation, info]).validate_python(d)


# -- controllers ----------------------------------------------------------------------
class ConstantSignal(Model):
    """A constant signal.

    Attributes
    ----------
    type : str
        ``"constant"``.
    value : float
        Its value (e.g. N for ``v_I``).
    """

    type: Literal["constant"] = "constant"
    value: float = 0.0


class StepSignal(Model):
    """A step from ``before`` to ``after`` at ``time``.

    Attributes
    ----------
    type : str
        ``"step"``.
    before : float
        Value for ``t < time``.
    after : float
        Value for ``t >= time``.
    time : float
        Step time (s), >= 0.
    """

    type: Literal["step"] = "step"
    before: float = 0.0
    after: float = 1.0
    time: NonNegFloat = 1.0


class SineSignal(Model):
    """``offset + amplitude · sin(2π · frequency · t)``.

    Attributes
    ----------
    type : str
        ``"sine"``.
    offset : float
        Mean value.
    amplitude : float
        Amplitude.
    frequency : float
        Frequency (Hz), > 0.
    """

    type: Literal["sine"] = "sine"
    offset: float = 0.0
    amplitude: float = 1.0
    frequency: PositiveFloat = 0.5


Signal = Annotated[ConstantSignal | StepSignal | SineSignal, Field(discriminator="type")]


class BelievedPayload(Model):
    """What the controllers believe of the payload (a model mismatch when it differs):
    its mass and inertia in the object-level dynamics (MODEL.md §5) and the attachment
    points of the grasp matrix and the internal-force basis (MODEL.md §4).

    ``null`` (the default) is the true payload's value, stated explicitly in every
    preset (issue 28): an identified payload (``pvfc identify``) gives numbers here.

    Attributes
    ----------
    mass, inertia : float or None
        Believed mass (kg) and yaw inertia (kg m²); ``None``: the true value.
    attachments : list of (float, float) or None
        Believed joint points ``a_i`` in the object frame (m), one per robot;
        ``None``: the true ones.
    """

    mass: PositiveFloat | None = None
    inertia: PositiveFloat | None = None
    attachments: list[Vec2] | None = Field(default=None, min_length=2)


class BelievedRobots(Model):
    """The robots as the controllers and sensors know them (identified parameters).

    Without ``preset`` the belief starts from the plant's own robots (no mismatch);
    with it, from the preset's nominal values. ``overrides`` (all robots) and ``each``
    (per robot) change fields from there: a wheel radius ``r_w`` or half track ``b``
    that differs from the plant's is an odometry calibration error.

    Attributes
    ----------
    preset : str or None
        ``nomad_scout`` (the identified nominal robot), or unset: the plant's robots.
    overrides : RobotOverrides
        Fields changed for every robot.
    each : list of RobotOverrides or None
        Fields changed per robot (one entry per robot).
    """

    preset: Literal["nomad_scout"] | None = None
    overrides: RobotOverrides = RobotOverrides()
    each: list[RobotOverrides] | None = None


class BelievedFriction(Model):
    """The wheel friction the controller compensates (MODEL.md §6).

    Attributes
    ----------
    viscous : float or None
        N m s/rad per wheel; unset: the plant's.
    coulomb : float or None
        N m per wheel; unset: the plant's.
    coulomb_smoothing : float or None
        ``ω_s`` (rad/s) of ``tanh(ϕ̇/ω_s)``; unset: the plant's.
    """

    viscous: NonNegFloat | None = None
    coulomb: NonNegFloat | None = None
    coulomb_smoothing: PositiveFloat | None = None


class ModelSpec(Model):
    """The believed model, used by every model-based part of the controller and of the
    sensors (minor loop, dead reckoning, wheel-rate → η conversion, friction
    compensation) and by the margins. Default: equal to the plant.

    Attributes
    ----------
    robots : BelievedRobots
        The robots as identified.
    payload : BelievedPayload
        The payload as believed.
    friction : BelievedFriction
        The wheel friction as identified.
    """

    robots: BelievedRobots = BelievedRobots()
    payload: BelievedPayload = BelievedPayload()
    friction: BelievedFriction = BelievedFriction()


class ControllerSpecBase(Section):
    """The base of a ``controller`` section (:func:`pvfc.registry.register_controller`):
    what every controller shares, the minor loop (``mu``), the energy design
    (``energy_ref``, ``flywheel_ref``, ``gamma_ref``), the orientation PD and reference
    (``orientation``: ``radial`` ``φ_d = atan2(x_o − c) + φ_off``, the paper's;
    ``tangent`` ``φ_d = atan2(V(x_o)) + φ_off``, along the field; ``constant``
    ``φ_d = φ_off``),
    the internal-force command, the believed ``model``, the friction ``compensation``
    (fraction 0–1 of the believed wheel friction added to the torques) and the
    ``energy_guard`` (docs/passivity.md: each period the flywheel gives up the virtual
    energy above ``Ē_i``; not used by the tracking baseline, which has no flywheel).

    ``assumed_payload`` (deprecated) is read as ``model.payload``.

    Attributes
    ----------
    mu : float
        ``μ`` (kg), > 0: the minor loop's apparent mass.
    energy_ref, flywheel_ref, gamma_ref : float
        The energy design ``Ē_ref`` (J), ``q̇_F,ref`` (rad/s) and ``γ_ref`` (1/s), > 0.
    Kp, Kd : float
        The orientation PD's gains, >= 0.
    phi_off : float
        ``φ_off`` (rad; or ``phi_off_deg``).
    orientation : {"radial", "tangent", "constant"}
        The orientation reference.
    feedforward : bool
        Add the ``I_o φ̈_d`` feed-forward to the orientation PD.
    v_I : float or signal
        The internal-force command (N).
    model : ModelSpec
        The robots, payload and friction as the controller believes them.
    compensation : float
        Fraction (0–1) of the believed wheel friction added to the torques.
    energy_guard : bool
        The flywheel gives up the virtual energy above ``Ē_i`` each period.
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("phi_off",)
    mu: PositiveFloat = 1.0
    energy_ref: PositiveFloat = 0.5
    flywheel_ref: PositiveFloat = 1.0
    gamma_ref: PositiveFloat = 10.0
    Kp: NonNegFloat = 2.0
    Kd: NonNegFloat = 1.0
    phi_off: float = 0.0
    orientation: Literal["radial", "tangent", "constant"] = "radial"
    feedforward: bool = False
    v_I: float | Signal = 0.0
    model: ModelSpec = ModelSpec()
    compensation: Annotated[float, Field(ge=0, le=1)] = 0.0
    energy_guard: bool = False

    @model_validator(mode="before")
    @classmethod
    def _assumed_payload(cls, data):
        if isinstance(data, dict) and "assumed_payload" in data:
            import warnings

            data = dict(data)
            old = data.pop("assumed_payload")
            warnings.warn(
                "controller.assumed_payload is deprecated: use controller.model.payload",
                DeprecationWarning,
                stacklevel=2,
            )
            if old:
                model = dict(data.get("model") or {})
                stated = model.get("payload") or {}
                # a preset states the true payload as nulls (BelievedPayload): no conflict
                if not isinstance(stated, dict) or any(v is not None for v in stated.values()):
                    raise ValueError("give controller.model.payload, not also assumed_payload")
                model["payload"] = old
                data["model"] = model
        return data


class EnergyRecoverySpec(Model):
    """The closed-loop energy compensation of Dang et al. (IEEE Access 2025): each robot
    adds the power ``k ⌊Ē_i(t) − E_i⌋₊^α`` to its flywheel from its own energy estimate
    (:mod:`pvfc.control.scheduled`; docs/missions.md), restoring what the environment
    took; zero at and above the target.

    Attributes
    ----------
    gain : float
        ``k`` (W/J^α), > 0.
    exponent : float
        ``α``, in ``(0, 1]``: below 1 the deficit closes in finite time.
    """

    gain: PositiveFloat
    exponent: Annotated[float, Field(gt=0, le=1)] = 0.5


class DecentralizedSpec(ControllerSpecBase):
    """Each robot's own PVFC with consistent scaling ``c_i = μ + ρ_i m`` (MODEL.md §5);
    ``rho``: the load shares ``ρ_i`` (default equal).

    Attributes
    ----------
    type : str
        ``"decentralized"``.
    rho : list of float, optional
        Load shares ``ρ_i >= 0``, one per robot, summing to 1; default ``1/N`` each.
    energy_recovery : EnergyRecoverySpec, optional
        The closed-loop energy compensation (Dang et al.); unset: the energy is only
        supplied where a schedule changes it.
    rotation_compensation : float, optional
        ``β`` in ``[0, 1]``: the fraction of the virtual joint masses' rotational inertia
        ``μΣ|a_i|²`` that step 5 cancels with each robot's estimated ``φ̈``
        (:func:`pvfc.control.decentralized.rotation_term`; docs/network.md: with a large
        ``μ`` the full cancellation makes the orientation loop unstable, and a command
        delay more so). Unset: all of it, the paper's step 5, bit for bit.
    """

    type: Literal["decentralized"] = "decentralized"
    rho: list[NonNegFloat] | None = None
    energy_recovery: EnergyRecoverySpec | None = None
    rotation_compensation: Annotated[float, Field(ge=0, le=1)] | None = None

    def consistent(self, scenario: Scenario) -> None:
        """One load share per robot, summing to 1 (:meth:`Section.consistent`).

        Parameters
        ----------
        scenario : Scenario
            The whole scenario.
        """
        n = n_robots(scenario)
        if self.rho is not None:
            if len(self.rho) != n:
                raise ValueError(f"controller.rho has {len(self.rho)} entries for {n} robots")
            if abs(sum(self.rho) - 1.0) > 1e-9:
                raise ValueError(
                    f"controller.rho must sum to 1, got {sum(self.rho):.12g} ({self.rho})"
                )


class CentralizedSpec(ControllerSpecBase):
    """One PVFC on the reduced system ``(x_o, φ)`` (the paper's ref. 7; MODEL.md §5, end);
    ``k_phi`` (1/s): the rate of the orientation part of its field.

    Attributes
    ----------
    type : str
        ``"centralized"``.
    k_phi : float
        ``k_φ`` (1/s), > 0.
    """

    type: Literal["centralized"] = "centralized"
    k_phi: PositiveFloat = 2.0


class TrackingSpec(ControllerSpecBase):
    """Computed-torque PD on a timed circle at the field's speed, bandwidth ``bandwidth``
    (rad/s; default ``2 γ_ref Ē_ref``, the PVFC's convergence rate).

    Attributes
    ----------
    type : str
        ``"tracking"``.
    bandwidth : float, optional
        Closed-loop bandwidth ``ω_n`` (rad/s), > 0.
    """

    type: Literal["tracking"] = "tracking"
    bandwidth: PositiveFloat | None = None

    def consistent(self, scenario: Scenario) -> None:
        """A circle field: it tracks a timed circle (:meth:`Section.consistent`).

        Parameters
        ----------
        scenario : Scenario
            The whole scenario.
        """
        if scenario.field.type != "circle":
            raise ValueError(
                "controller.type = tracking needs a circle field (it tracks a timed circle)"
            )


ControllerSpec = Annotated[
    DecentralizedSpec | CentralizedSpec | TrackingSpec, Field(discriminator="type")
]


# -- sensors --------------------------------------------------------------------------
class ForceSensorSpec(Model):
    """The joint force sensor: the filter ``ω_f/(s+ω_f)`` (``bandwidth`` rad/s) or
    ``ideal`` (the sampled force, one period old); white noise (N), a constant bias (N,
    robot frame) and a saturation (N, per axis; unset: none).

    Attributes
    ----------
    filter : {"first_order", "ideal"}
        The analog filter, or none (the sampled force, one period old).
    bandwidth : float
        ``ω_f`` (rad/s).
    noise_std : float
        White noise per axis (N).
    bias : (float, float)
        Constant bias in the robot frame (N).
    saturation : float or None
        The range per axis (N); unset: unlimited.
    """

    filter: Literal["first_order", "ideal"] = "first_order"
    bandwidth: PositiveFloat = 10.0
    noise_std: NonNegFloat = 0.0
    bias: Vec2 = (0.0, 0.0)
    saturation: PositiveFloat | None = None


class ObserverSpec(Model):
    """The φ observer (MODEL.md §6).

    Attributes
    ----------
    type : str
        ``"minimal_order"`` or ``"exact"`` (the true ``φ̇`` and the previous sample's
        ``φ̈``).
    poles : (float, float)
        Observer poles (1/s), both < 0; ``(−50, −50)`` in the paper.
    """

    type: Literal["minimal_order", "exact"] = "minimal_order"
    poles: tuple[float, float] = (-50.0, -50.0)

    @field_validator("poles")
    @classmethod
    def _poles(cls, v):
        if not all(p < 0 for p in v):
            raise ValueError(f"observer poles must be < 0 (1/s), got {list(v)}")
        return v


class EncoderSpec(Model):
    """Wheel encoders (per wheel): ``counts_per_rev`` (0: exact angles), the velocity
    from a tachometer (``rate``), the increments over the period (``difference``) or an
    estimator on the counts (``tracking_loop``, ``kalman``: :mod:`pvfc.sensors.velocity`),
    ``noise_std`` (rad/s) on the rates, ``angle_noise_std`` (rad) on the angles before
    dead reckoning, and ``slip_std``: the odometry model's random slip, a relative
    error on every period's increments (``Δϕ (1 + ε)``, ``ε ~ N(0, slip_std²)``).

    Attributes
    ----------
    counts_per_rev : float
        Counts per wheel revolution (0: exact angles).
    velocity : {"rate", "difference"}
        Tachometer rates or increments over the period.
    noise_std : float
        White noise on the rates (rad/s).
    angle_noise_std : float
        White noise on the angles before quantisation (rad).
    slip_std : float
        Relative random slip of the increments.
    bandwidth : float
        The ``tracking_loop`` estimator's bandwidth ``ω_b`` (rad/s; both poles at
        ``e^{−ω_b T}``, :mod:`pvfc.sensors.velocity`).
    acceleration_std : float
        The ``kalman`` estimator's process noise ``σ_a`` (rad/s² per wheel); its
        measurement variance is the quantisation's ``q²/12``.
    """

    counts_per_rev: NonNegFloat = 0.0
    velocity: Literal["rate", "difference", "tracking_loop", "kalman"] = "rate"
    noise_std: NonNegFloat = 0.0
    angle_noise_std: NonNegFloat = 0.0
    slip_std: NonNegFloat = 0.0
    bandwidth: PositiveFloat = 100.0
    acceleration_std: PositiveFloat = 10.0


class JointEncoderSpec(Model):
    """The passive joint's encoder of ``φ − θ_i``: ``counts_per_rev`` (0: exact) and
    white noise (rad).

    Attributes
    ----------
    noise_std : float
        White noise (rad).
    counts_per_rev : float
        Counts per revolution (0: exact).
    """

    noise_std: NonNegFloat = 0.0
    counts_per_rev: NonNegFloat = 0.0


class LocalisationSpec(Model):
    """Each robot's own external pose sensor (motion capture, UWB, markers) fused with
    its dead reckoning by its own EKF (:mod:`pvfc.sensors.localisation`, issue 31).

    Attributes
    ----------
    rate : float
        Fixes per second (Hz); ``1/rate`` a whole number of control periods.
    noise : (float, float)
        Standard deviations of a fix: position (m, per axis), heading (rad).
    latency : float
        The fixes' age on arrival (s), a whole number of control periods.
    dropout : float
        Probability that a fix is lost, in ``[0, 1)``.
    odometry_std : float
        The filter's relative standard deviation of a wheel increment (``κ``).
    """

    rate: PositiveFloat = 20.0
    noise: tuple[NonNegFloat, NonNegFloat] = (0.005, 0.01)
    latency: NonNegFloat = 0.0
    dropout: Annotated[float, Field(ge=0, lt=1)] = 0.0
    odometry_std: NonNegFloat = 0.005


class SensorsSpecBase(Section):
    """The base of a ``sensors`` section: every robot's sensors
    (:func:`pvfc.registry.register_sensor`)."""


class SensorsSpec(SensorsSpecBase):
    """Every robot's sensors (MODEL.md §6): the suite of :class:`pvfc.sensors.suite.SensorSuite`.

    Attributes
    ----------
    type : str
        ``"suite"``.
    force : ForceSensorSpec
        The joint force sensor.
    observer : ObserverSpec
        The φ observer.
    encoders : EncoderSpec
        The wheel encoders.
    joint_encoder : JointEncoderSpec
        The joint encoder.
    dead_reckoning : bool
        Pose from the wheel encoders (else the true pose).
    localisation : LocalisationSpec or None
        Each robot's external pose sensor fused with its dead reckoning; unset: none.
    """

    type: Literal["suite"] = "suite"
    force: ForceSensorSpec = ForceSensorSpec()
    observer: ObserverSpec = ObserverSpec()
    encoders: EncoderSpec = EncoderSpec()
    joint_encoder: JointEncoderSpec = JointEncoderSpec()
    dead_reckoning: bool = True
    localisation: LocalisationSpec | None = None

    def consistent(self, scenario: Scenario) -> None:
        """Ideal sensing under continuous timing, localisation in whole periods on
        dead reckoning (:meth:`Section.consistent`).

        Parameters
        ----------
        scenario : Scenario
            The whole scenario.
        """
        if scenario.timing.mode == "continuous" and (
            self.force.filter != "ideal" or self.observer.type != "exact" or self.dead_reckoning
        ):
            raise ValueError(
                "timing.mode = continuous needs ideal sensing: sensors.force.filter = ideal, "
                "sensors.observer.type = exact, sensors.dead_reckoning = false"
            )
        loc = self.localisation
        if loc is not None:
            if not self.dead_reckoning:
                raise ValueError("sensors.localisation needs sensors.dead_reckoning = true")
            T = scenario.timing.period
            for name, n in (("1/rate", 1.0 / (loc.rate * T)), ("latency", loc.latency / T)):
                if abs(n - round(n)) > 1e-6 or round(n) < (1 if name == "1/rate" else 0):
                    raise ValueError(
                        f"sensors.localisation: {name} must be a whole number of control "
                        f"periods ({T:g} s), got {n:.6g} periods"
                    )


# -- timing, plant, initial state -------------------------------------------------------
class TimingSpec(Model):
    """How time advances (:class:`pvfc.sim.timing.Timing`).

    Attributes
    ----------
    mode : str
        ``"sampled"`` (digital controller, zero-order hold) or ``"continuous"`` (ideal
        sensing only).
    period : float
        Control period ``T_c`` (s), > 0; 2 ms in the paper.
    physics_step : float, optional
        Integrator step (s); ``period`` must be a whole multiple of it.
    substeps : int, optional
        Integrator steps per period, >= 1 (default 2, or ``period / physics_step``).
    log_every : int
        Log every k-th control period, >= 1.
    """

    mode: Literal["sampled", "continuous"] = "sampled"
    period: PositiveFloat = 0.002
    physics_step: PositiveFloat | None = None
    substeps: int | None = Field(None, ge=1)
    log_every: int = Field(1, ge=1)

    @model_validator(mode="after")
    def _steps(self):
        if self.physics_step is not None:
            ratio = self.period / self.physics_step
            if not math.isfinite(ratio) or abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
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
        """Integrator steps per control period: ``substeps``, else ``period /
        physics_step``, else 2."""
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
    castor) or ``swivel`` (steering hinge with a wheel, β measured).

    Attributes
    ----------
    timestep : float
        MuJoCo's integration step (s), > 0.
    integrator : str
        ``implicitfast``, ``implicit`` or ``Euler``.
    iterations : int
        Newton solver's iterations, >= 1.
    tolerance : float
        Newton solver's tolerance, > 0.
    friction : float
        Ground sliding friction coefficient μ (dimensionless), >= 0.
    solref : (float, float)
        Contact ``(timeconst (s), dampratio)``.
    solimp : (float, float, float, float, float)
        Contact impedance ``(dmin, dmax, width (m), midpoint, power)``.
    condim : int
        Contact dimensionality: 1, 3, 4 or 6.
    impratio : float
        Ratio of frictional to normal impedance of the elliptic cone, > 0.
    noslip_iterations : int
        Iterations of the no-slip post-solver, >= 0 (0: off).
    castor : str
        ``sphere`` or ``swivel``.
    """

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


class CurrentLoopSpec(Model):
    """The drives' current loop: each wheel's applied torque ``τ_a`` follows the commanded
    one through a first-order lag ``τ̇_a = (τ_cmd − τ_a)/T_i`` (``plant.torque_limit`` and
    the friction then act on ``τ_a``; :class:`pvfc.models.PlantOptions`).

    Attributes
    ----------
    time_constant : float
        ``T_i`` (s), > 0.
    """

    time_constant: PositiveFloat


class PlantSpecBase(Section):
    """The base of a ``plant`` section (:func:`pvfc.registry.register_plant`): the
    wheel friction and torque limit every plant has
    (:class:`pvfc.models.PlantOptions`).

    Attributes
    ----------
    viscous : float
        Wheel viscous friction (N m s/rad), >= 0.
    coulomb : float
        Wheel Coulomb friction (N m), >= 0.
    coulomb_smoothing : float
        ``ω_s`` of its ``tanh(ϕ̇/ω_s)`` smoothing (rad/s), > 0.
    torque_limit : float, optional
        Wheel torque saturation (N m); ``None``: none.
    castor_rolling : float
        The castor wheel's rolling resistance ``F_r`` (N), >= 0 (the minimal plant;
        MuJoCo's castor has its own contact).
    castor_smoothing : float
        ``v_s`` of its ``tanh`` (m/s), > 0.
    current_loop : CurrentLoopSpec, optional
        The drives' current-loop lag (the minimal plant); ``None``: the command is the
        applied torque.
    """

    viscous: NonNegFloat = 0.0
    coulomb: NonNegFloat = 0.0
    coulomb_smoothing: PositiveFloat = 0.05
    torque_limit: PositiveFloat | None = None
    castor_rolling: NonNegFloat = 0.0
    castor_smoothing: PositiveFloat = 0.01
    current_loop: CurrentLoopSpec | None = None


class PlantSpec(PlantSpecBase):
    """The plant: ``type`` ``minimal`` (minimal coordinates, RK4) or ``mujoco`` (MuJoCo's
    contact physics, settings under ``mujoco``); wheel friction and torque limit for both
    (:class:`pvfc.models.PlantOptions`).

    Attributes
    ----------
    type : {"minimal", "mujoco"}
        Which plant integrates the physics.
    viscous : float
        Wheel viscous friction (N m s/rad), >= 0.
    coulomb : float
        Wheel Coulomb friction (N m), >= 0.
    coulomb_smoothing : float
        ``ω_s`` of its ``tanh(ϕ̇/ω_s)`` smoothing (rad/s), > 0.
    torque_limit : float, optional
        Wheel torque saturation (N m); ``None``: none.
    mujoco : MujocoSpec
        MuJoCo's settings (``type: mujoco`` only).
    """

    type: Literal["minimal", "mujoco"] = "minimal"
    viscous: NonNegFloat = 0.0
    coulomb: NonNegFloat = 0.0
    coulomb_smoothing: PositiveFloat = 0.05
    torque_limit: PositiveFloat | None = None
    mujoco: MujocoSpec = MujocoSpec()


class ObjectPose(Model):
    """The object's initial pose.

    Attributes
    ----------
    x, y : float
        Centre (m).
    phi : float or str
        Angle (rad; or ``phi_deg``), or ``"desired"`` for ``φ_d`` at the start.
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("phi",)
    x: float = 1.3
    y: float = 0.0
    phi: float | Literal["desired"] = "desired"


class InitialSpec(Model):
    """Initial state. ``heading``: ``against_travel`` (the stable, towed heading for
    ``h > 0``, MODEL.md §3), ``along_travel``, or one angle ``θ_i`` (rad) per robot.
    ``castor``: ``trailing`` (behind the steering axis for the initial direction of
    travel) or one angle per robot. ``velocity``: ``(ẋ_o, ẏ_o, φ̇)``.

    Attributes
    ----------
    object : ObjectPose
        The object's pose.
    velocity : (float, float, float)
        The object's twist ``(ẋ_o, ẏ_o, φ̇)`` (m/s, m/s, rad/s).
    heading : str or list of float
        ``"against_travel"``, ``"along_travel"`` or ``θ_i`` per robot (rad; or
        ``heading_deg``).
    castor : str or list of float
        ``"trailing"`` or ``β_i`` per robot (rad; or ``castor_deg``).
    """

    ANGLES: ClassVar[tuple[str, ...]] = ("heading", "castor")
    object: ObjectPose = ObjectPose()
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    heading: Literal["against_travel", "along_travel"] | list[float] = "against_travel"
    castor: Literal["trailing"] | list[float] = "trailing"


# -- disturbances and contact on the object -------------------------------------------
class PushSpec(Model):
    """A force pulse on the object's centre (N), half-sine or rectangular in time.

    Attributes
    ----------
    type : str
        ``"push"``.
    start : float
        Onset (s), >= 0.
    duration : float
        Length (s), > 0.
    force : (float, float)
        Peak force ``(F_x, F_y)`` (N, world frame).
    torque : float
        Peak torque (N m).
    shape : str
        ``"half_sine"`` or ``"rectangular"``.
    """

    type: Literal["push"] = "push"
    start: NonNegFloat = 20.0
    duration: PositiveFloat = 0.5
    force: Vec2 = (0.0, -5.0)
    torque: float = 0.0
    shape: Literal["half_sine", "rectangular"] = "half_sine"


class WallSpec(Model):
    """A stiff spring–damper half-plane: ``normal`` points out of the wall into free
    space through ``point``; it pushes the object's centre back (never pulls).

    Attributes
    ----------
    type : str
        ``"wall"``.
    point : (float, float)
        A point on the wall's surface (m).
    normal : (float, float)
        Outward normal (non-zero; normalised).
    stiffness : float
        Contact stiffness (N/m), > 0.
    damping : float
        Contact damping (N s/m), >= 0.
    """

    type: Literal["wall"] = "wall"
    point: Vec2 = (0.0, 0.9)
    normal: Vec2 = (0.0, -1.0)
    stiffness: PositiveFloat = 2.0e4
    damping: NonNegFloat = 200.0

    @field_validator("normal")
    @classmethod
    def _normal(cls, v):
        if math.hypot(v[0], v[1]) < 1e-9:  # hypot: no overflow for huge components
            raise ValueError(f"wall normal must be non-zero, got {list(v)}")
        return v


class PostSpec(Model):
    """A stiff round post of ``radius`` about ``center`` that blocks the object's centre.

    Attributes
    ----------
    type : str
        ``"post"``.
    center : (float, float)
        Post centre (m).
    radius : float
        Post radius (m), > 0.
    stiffness : float
        Contact stiffness (N/m), > 0.
    damping : float
        Contact damping (N s/m), >= 0.
    """

    type: Literal["post"] = "post"
    center: Vec2 = (0.0, 1.0)
    radius: PositiveFloat = 0.1
    stiffness: PositiveFloat = 2.0e4
    damping: NonNegFloat = 200.0


class HoldSpec(Model):
    """The object pinned by a stiff spring–damper for ``duration`` seconds, as when a
    person stops it: to ``point``, or (``point: null``) where it is at ``start``.

    Attributes
    ----------
    type : str
        ``"hold"``.
    start : float
        When it begins (s), >= 0.
    duration : float
        How long it holds (s), > 0.
    point : (float, float), optional
        Anchor (m); ``None``: where the object is at ``start``.
    stiffness : float
        Spring constant (N/m), > 0.
    damping : float
        Damping (N s/m), >= 0.
    """

    type: Literal["hold"] = "hold"
    start: NonNegFloat = 20.0
    duration: PositiveFloat = 3.0
    point: Vec2 | None = None
    stiffness: PositiveFloat = 2.0e4
    damping: NonNegFloat = 200.0


Disturbance = Annotated[PushSpec | WallSpec | PostSpec | HoldSpec, Field(discriminator="type")]


class MetricsSpec(Model):
    """The metrics window and the recovery criterion (:func:`pvfc.sim.metrics.compute_metrics`).

    Attributes
    ----------
    window : (float, float), optional
        ``(t0, t1)`` (s) with ``t1 > t0``.
    last : float, optional
        The last seconds of the run (s); not with ``window``. Neither: the last third.
    recovery_tolerance : float
        Contour error (m) below which the run counts as recovered after a disturbance.
    """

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


Probability = Annotated[float, Field(ge=0, le=1)]


class JitterSpec(Model):
    """The channel's jitter (:mod:`pvfc.sim.channel`).

    Attributes
    ----------
    distribution : str
        ``"none"``, ``"uniform"`` (on ``[0, 2 scale]``) or ``"exponential"`` (mean
        ``scale``).
    scale : float
        ``s_J`` (s), >= 0.
    """

    distribution: Literal["none", "uniform", "exponential"] = "none"
    scale: NonNegFloat = 0.0


class LossSpec(Model):
    """The channel's losses (:mod:`pvfc.sim.channel`).

    Attributes
    ----------
    model : str
        ``"none"``, ``"bernoulli"`` (each command lost with ``p``) or
        ``"gilbert_elliott"`` (a good and a bad state per robot).
    p : float
        Bernoulli loss probability, in [0, 1].
    p_gb, p_bg : float
        Gilbert–Elliott transitions per period (good → bad, bad → good), in [0, 1].
    loss_good, loss_bad : float
        Gilbert–Elliott loss probability in each state, in [0, 1].
    """

    model: Literal["none", "bernoulli", "gilbert_elliott"] = "none"
    p: Probability = 0.0
    p_gb: Probability = 0.01
    p_bg: Probability = 0.3
    loss_good: Probability = 0.0
    loss_bad: Probability = 1.0


class NetworkSpec(Model):
    """The link between each robot's controller and its wheels (issue 30;
    docs/network.md): a seeded channel model on the commands, and whether the run
    computes the period as the deployed processes do.

    Attributes
    ----------
    split : bool
        Run the period cut at the wire, the robots' steps compiled on their own
        (:mod:`pvfc.deploy.lockstep`): the arrays of ``pvfc plant`` with ``pvfc robot``
        processes in lockstep, bit for bit.
    delay : float
        Fixed one-way delay of each command (s), >= 0.
    jitter : JitterSpec
        Its jitter.
    loss : LossSpec
        Its losses.
    reorder : bool
        A command may arrive before an older one (else first in, first out).
    max_delay : float
        The longest delay the plant waits for (s), > 0: a later command counts as lost.
    seed : int
        The channel's seed, >= 0.
    """

    split: bool = False
    delay: NonNegFloat = 0.0
    jitter: JitterSpec = JitterSpec()
    loss: LossSpec = LossSpec()
    reorder: bool = True
    max_delay: PositiveFloat = 0.05
    seed: int = Field(0, ge=0)

    @property
    def ideal(self) -> bool:
        """No delay, jitter or loss: the channel is the identity."""
        return (self.delay == 0 and (self.jitter.distribution == "none" or self.jitter.scale == 0)
                and self.loss.model == "none")  # fmt: skip

    def consistent(self, scenario: Scenario) -> None:
        """Sampled timing; the buffer holds the delay; the split needs the
        decentralized controller.

        Parameters
        ----------
        scenario : Scenario
        """
        if scenario.timing.mode != "sampled":
            raise ValueError("network: needs timing.mode = sampled (a digital controller)")
        if self.delay > self.max_delay:
            raise ValueError(
                f"network.delay = {self.delay:g} s exceeds network.max_delay = {self.max_delay:g} s"
            )
        if self.max_delay / scenario.timing.period > 10_000:
            raise ValueError(
                f"network.max_delay = {self.max_delay:g} s is over 10 000 periods of buffer"
            )
        if self.split and not PARTS.part("controller", scenario.controller.type).per_robot:
            raise ValueError("network.split needs controller.type = decentralized")


class Scenario(Model):
    """A complete, validated scenario (every run's input, stored in its result).

    Attributes
    ----------
    name : str
        Short name (figure titles, summaries).
    description : str
        Free text.
    robots : RobotsSpec
        The robots.
    payload : RodSpec or RigidBodySpec or PolygonSpec
        The carried object (its attachment count is the robot count).
    field : field spec
        The task's velocity field (``circle``, ``ellipse``, ``path``, ``line``,
        ``point``, ``obstacles`` or the self-paced ``figure_eight``).
    controller : DecentralizedSpec or CentralizedSpec or TrackingSpec
        The control law and its gains.
    sensors : SensorsSpec
        The sensors.
    timing : TimingSpec
        Control period, integrator steps, logging.
    plant : PlantSpec
        Friction and saturation.
    initial : InitialSpec
        The initial state.
    metrics : MetricsSpec
        How the metrics are computed.
    disturbances : list of PushSpec, WallSpec, PostSpec or HoldSpec
        External wrenches on the object.
    duration : float
        Simulated time (s), > 0.
    seed : int
        Seed of the sensor noise, >= 0.
    network : NetworkSpec, optional
        The link between the controllers and the wheels (docs/network.md); none: the
        simulation's own period.
    schedule : list of ChangeSpec
        Changes of the controller's values at times or on events
        (:mod:`pvfc.scenarios.schedule`; docs/missions.md); empty: none.
    """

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
    network: NetworkSpec | None = None
    schedule: list[ChangeSpec] = Field(default_factory=list)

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
                ("sensors", "suite"),
                ("plant", "minimal"),
            ):
                if isinstance(data.get(key), dict) and "type" not in data[key]:
                    data[key] = {"type": default, **data[key]}
        return data

    @model_validator(mode="after")
    def _consistent(self):
        n = n_robots(self)
        self.controller.consistent(self)
        if self.robots.each is not None and len(self.robots.each) != n:
            raise ValueError(f"robots.each has {len(self.robots.each)} entries for {n} robots")
        for key in ("heading", "castor"):
            v = getattr(self.initial, key)
            if isinstance(v, list) and len(v) != n:
                raise ValueError(f"initial.{key} has {len(v)} entries for {n} robots")
        self.sensors.consistent(self)
        self.plant.consistent(self)
        holds = [d for d in self.disturbances if d.type == "hold" and d.point is None]
        if len(holds) > 1:
            raise ValueError(
                "disturbances: at most one hold may anchor where the object is (point: null)"
            )
        self.field.consistent(self)
        paced = self.field.type == "figure_eight" or (
            self.field.type == "obstacles" and self.field.field.type == "figure_eight"
        )  # fmt: skip
        check_schedule(self.schedule, self.duration, paced,
                       PARTS.part("controller", self.controller.type).per_robot,
                       field_spec)  # fmt: skip
        if self.network is not None:
            self.network.consistent(self)
        if self.duration < self.timing.period * self.timing.log_every:
            raise ValueError(
                f"duration = {self.duration:g} s is shorter than one logged period "
                f"({self.timing.period * self.timing.log_every:g} s)"
            )
        return self


def n_robots(s: Scenario) -> int:
    """Number of robots: the payload's attachment count.

    Parameters
    ----------
    s : Scenario
        The scenario.

    Returns
    -------
    int
    """
    p = s.payload
    if isinstance(p, RodSpec):
        return 2
    if isinstance(p, PolygonSpec):
        return p.n
    return len(p.attachments)


# -- the built-in part types, registered as a plugin's are -----------------------------
# The builders are named, not imported: they need JAX, which validating a scenario
# (`pvfc validate`) does not (start-up time); the registry imports them on first build.
_BUILD = "pvfc.scenarios.build"
register_controller("decentralized", DecentralizedSpec, f"{_BUILD}:_decentralized",
                    passive=True, paced=True, per_robot=True)  # fmt: skip
register_controller("centralized", CentralizedSpec, f"{_BUILD}:_centralized", passive=True)
register_controller("tracking", TrackingSpec, f"{_BUILD}:_tracking")
register_sensor("suite", SensorsSpec, f"{_BUILD}:_sensor_suite")
register_plant("minimal", PlantSpec, f"{_BUILD}:_minimal_plant", traced=True)
register_plant("mujoco", PlantSpec, f"{_BUILD}:_mujoco_plant")
for _spec in (CircleSpec, EllipseSpec, PathSpec, LineSpec, PointSpec, FigureEightSpec):
    register_reference(_spec.model_fields["type"].default, _spec, f"{_BUILD}:builtin_field")
register_reference("obstacles", ObstaclesSpec, f"{_BUILD}:builtin_field", modulable=False)

#: part kind → the base model of its section
SECTION_BASES = {"controller": ControllerSpecBase, "sensors": SensorsSpecBase,
                 "plant": PlantSpecBase, "reference": FieldSpecBase}  # fmt: skip


def section_union(kind: str, *, modulable: bool = False):
    """The annotation of a section: the discriminated union on ``type`` of the
    registered configs of ``kind`` (one config: the config itself).

    Parameters
    ----------
    kind : str
        A part kind (:data:`pvfc.registry.KINDS`).
    modulable : bool
        Only the references obstacles may wrap (``field.field``).

    Returns
    -------
    type or typing.Annotated
    """
    parts = [p for p in PARTS.types(kind) if p.modulable or not modulable]
    configs = tuple(dict.fromkeys(p.config for p in parts))
    if len(configs) == 1:
        return configs[0]
    return Annotated[Union[configs], Field(discriminator="type")]  # noqa: UP007


def _rebuild(part: PartType) -> None:
    """Refuse a config that does not derive from its section's base, else rebuild the
    section unions of :class:`ObstaclesSpec` and :class:`Scenario` from the registry."""
    base = SECTION_BASES[part.kind]
    if not issubclass(part.config, base):
        raise TypeError(
            f"{part.kind} {part.name!r}: {part.config.__name__} must derive from "
            f"pvfc.scenarios.schema.{base.__name__}"
        )
    fields = ObstaclesSpec.model_fields
    fields["field"] = FieldInfo.from_annotated_attribute(
        section_union("reference", modulable=True), fields["field"].default
    )
    ObstaclesSpec.model_rebuild(force=True)
    fields = Scenario.model_fields
    for kind, key in (("controller", "controller"), ("sensors", "sensors"),
                      ("plant", "plant"), ("reference", "field")):  # fmt: skip
        fields[key] = FieldInfo.from_annotated_attribute(section_union(kind), fields[key].default)
    Scenario.model_rebuild(force=True)


# the unions above are the built-ins'; a type registered from now on rebuilds them
PARTS.subscribe(_rebuild)
