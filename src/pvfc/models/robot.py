"""The three-wheeled robot, type (2,0) (paper §3.1, eqs. 7–14, 34; MODEL.md §3).

Pose of the axle midpoint ``Q``: ``(x, y, θ)``; forward ``f(θ) = (−sin θ, cos θ)``;
axle direction ``g(θ) = (cos θ, sin θ)``; velocities ``η = (ζ1, ζ2)``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from pvfc.core.system import MechanicalSystem
from pvfc.linalg import cos, sin
from pvfc.params import pytree_dataclass, require

Array = jax.Array


@pytree_dataclass
class RobotParams:
    """Parameters of one robot (SI units).

    Attributes
    ----------
    m_b : body mass (kg), > 0
    I_b : body yaw inertia about its centre of mass (kg m²), > 0
    a : centre-of-mass offset ahead of ``Q`` along ``f`` (m)
    r_w : wheel radius (m), > 0
    b : half track, right wheel at ``Q + b g`` (m), > 0
    I_w : wheel spin inertia (kg m²), >= 0
    d : castor offset, steering axis to castor wheel (m), > 0
    L : steering axis distance behind ``Q`` (m), > 0
    h : passive-joint offset, joint at ``Q − h f`` (m), ≠ 0
    castor_mass, castor_inertia : castor wheel mass (kg) and yaw inertia about its
        centre (kg m²), >= 0; zero by default (massless castor)
    """

    m_b: float = 25.0
    I_b: float = 0.5
    a: float = 0.0
    r_w: float = 0.05
    b: float = 0.17
    I_w: float = 0.005
    d: float = 0.03
    L: float = 0.12
    h: float = 0.1
    castor_mass: float = 0.0
    castor_inertia: float = 0.0

    def __post_init__(self):
        for name in ("m_b", "I_b", "r_w", "b", "d", "L"):
            require(self, name, 0.0, owner="robot")
        for name in ("I_w", "castor_mass", "castor_inertia"):
            require(self, name, 0.0, strict=False, owner="robot")
        require(self, "a", owner="robot")
        require(self, "h", owner="robot")
        h = self.h
        if isinstance(h, int | float) and h == 0:
            raise ValueError(
                "robot.h must be ≠ 0 m (the joint offset; det J_x = −h), got 0 — "
                "use e.g. h = 0.1 (joint behind the axle)"
            )

    def replace(self, **changes) -> RobotParams:
        """A copy with some fields changed (validated again).

        Parameters
        ----------
        **changes
            New values of fields by name (e.g. ``h=-0.1``), in SI units.

        Returns
        -------
        RobotParams
        """
        return dataclasses.replace(self, **changes)


def nomad_scout(**overrides) -> RobotParams:
    """A Nomadic Technologies Nomad Scout as in the paper's experiment (§5).

    Measured or published: the wheel radius ``r_w = 0.05 m`` and the track 0.34 m
    (``b = 0.17 m``). Estimates (the paper identified them off-line but does not
    print them): body mass 25 kg, yaw inertia 0.5 kg m², wheel spin inertia
    0.005 kg m² (motor and gearbox reflected), centre of mass on the axle (``a = 0``),
    castor geometry ``d = 0.03 m``, ``L = 0.12 m``, joint offset ``h = 0.1 m``,
    massless castor.

    Parameters
    ----------
    **overrides
        Fields of :class:`RobotParams` to change from these values (SI units).

    Returns
    -------
    RobotParams
    """
    return RobotParams(**overrides)


def forward(theta: Array) -> Array:
    """``f(θ) = (−sin θ, cos θ)``.

    Parameters
    ----------
    theta : scalar array
        Heading ``θ`` (rad).

    Returns
    -------
    (2,) array
        The robot's forward unit vector (world frame).
    """
    return jnp.stack([-sin(theta), cos(theta)])


def axle(theta: Array) -> Array:
    """``g(θ) = (cos θ, sin θ)``.

    Parameters
    ----------
    theta : scalar array
        Heading ``θ`` (rad).

    Returns
    -------
    (2,) array
        The axle's unit vector towards the right wheel (world frame).
    """
    return jnp.stack([cos(theta), sin(theta)])


def base_mass_matrix(p: RobotParams) -> Array:
    """``M_r`` of body and wheels (MODEL.md §3), constant.

    ``M_r = diag(m_b + 2 I_w/r_w², I_b + m_b a² + 2 I_w b²/r_w²)``.

    Parameters
    ----------
    p : RobotParams
        The robot.

    Returns
    -------
    (2, 2) array
        Inertia for ``η = (ζ1, ζ2)``: kg (forward), kg m² (yaw).
    """
    m11 = p.m_b + 2.0 * p.I_w / p.r_w**2
    m22 = p.I_b + p.m_b * p.a**2 + 2.0 * p.I_w * p.b**2 / p.r_w**2
    return jnp.array([[m11, 0.0], [0.0, m22]])


def base_bias(p: RobotParams, eta: Array) -> Array:
    """``f_r(η) = (−m_b a ζ2², m_b a ζ1 ζ2)``: workless (``ηᵀ f_r = 0``).

    Parameters
    ----------
    p : RobotParams
        The robot.
    eta : (2,) array
        ``η = (ζ1, ζ2)``: forward speed (m/s) and yaw rate (rad/s).

    Returns
    -------
    (2,) array
        Velocity-dependent force (N) and torque (N m) of eq. 34.
    """
    z1, z2 = eta[0], eta[1]
    return jnp.stack([-p.m_b * p.a * z2**2, p.m_b * p.a * z1 * z2])


def castor_rate(p: RobotParams, beta: Array, eta: Array) -> Array:
    """``β̇ = −(ζ1 sin β + ζ2 (d + L cos β)) / d`` (eq. 12).

    Parameters
    ----------
    p : RobotParams
        The robot (castor geometry ``d``, ``L``).
    beta : scalar array
        Castor angle ``β`` (rad).
    eta : (2,) array
        ``η = (ζ1, ζ2)`` (m/s, rad/s).

    Returns
    -------
    scalar array
        ``β̇`` (rad/s).
    """
    return -(eta[0] * sin(beta) + eta[1] * (p.d + p.L * cos(beta))) / p.d


def castor_center(p: RobotParams, q: Array) -> Array:
    """Castor wheel centre for ``q = (x, y, θ, β)``: ``Q − L f + d(−cos β f + sin β g)``.

    ``β = 0`` puts the wheel trailing behind the steering axis when driving forward.

    Parameters
    ----------
    p : RobotParams
        The robot.
    q : (4,) array
        ``(x, y, θ, β)``: axle midpoint (m), heading and castor angle (rad).

    Returns
    -------
    (2,) array
        The castor wheel's centre (m, world frame).
    """
    th, be = q[2], q[3]
    f, g = forward(th), axle(th)
    return q[:2] - p.L * f + p.d * (-cos(be) * f + sin(be) * g)


def _castor_lift(p: RobotParams, q: Array) -> Array:
    """``S(q)`` with ``(ẋ, ẏ, θ̇, β̇) = S(q) η``."""
    th, be = q[2], q[3]
    f = forward(th)
    return jnp.array(
        [
            [f[0], 0.0],
            [f[1], 0.0],
            [0.0, 1.0],
            [-sin(be) / p.d, -(p.d + p.L * cos(be)) / p.d],
        ]
    )


def castor_rolling_force(p: RobotParams, theta: Array, beta: Array, eta: Array, force,
                         smoothing) -> Array:  # fmt: skip
    """The castor wheel's rolling resistance as a generalized force on ``η`` (N, N m).

    The castor wheel rolls along its plane, ``u = cos β f − sin β g`` (it cannot slip
    sideways: eq. 12 keeps its centre's velocity ``ċ = J_c S η`` along ``u``); the floor
    resists with ``F = −F_r tanh((u·ċ)/v_s) u`` at the wheel (``F_r = C_rr N_c``, the
    rolling-resistance coefficient times the castor's load), whose power ``F·ċ ≤ 0``
    is a loss. Its generalized force is ``(J_c S)ᵀ F`` (Lagrange–d'Alembert, as
    :func:`castor_terms`).

    Parameters
    ----------
    p : RobotParams
        The robot (castor geometry ``d``, ``L``).
    theta, beta : scalar arrays
        Heading and castor angle (rad).
    eta : (2,) array
        ``η = (ζ1, ζ2)`` (m/s, rad/s).
    force : scalar array
        ``F_r`` (N), >= 0.
    smoothing : scalar array
        ``v_s`` (m/s) of the ``tanh`` (Coulomb's sign, smoothed), > 0.

    Returns
    -------
    (2,) array
        ``(J_c S)ᵀ F``: the force along ``f`` (N) and the torque about the axle
        midpoint (N m) it is equivalent to.
    """
    q = jnp.stack([0.0 * theta, 0.0 * theta, theta, beta])
    Jc = jax.jacfwd(lambda qq: castor_center(p, qq))(q) @ _castor_lift(p, q)
    u = cos(beta) * forward(theta) - sin(beta) * axle(theta)
    cdot = Jc @ eta
    return Jc.T @ (-force * jnp.tanh((u @ cdot) / smoothing) * u)


def castor_terms(p: RobotParams, theta: Array, beta: Array, eta: Array) -> tuple[Array, Array]:
    """Castor mass contribution ``(ΔM(β), Δf(β, η))`` to ``M_r`` and ``f_r``.

    The castor's kinetic energy ``½ m_c |ċ|² + ½ I_c (θ̇ + β̇)²`` in the coordinates
    ``q = (x, y, θ, β)``, reduced by the nonholonomic lift ``q̇ = S(q) η``
    (Lagrange–d'Alembert): ``ΔM = SᵀM_cS``, ``Δf = Sᵀ(M_c Ṡη + C_c Sη)`` with the
    Christoffel ``C_c`` by automatic differentiation.

    Parameters
    ----------
    p : RobotParams
        The robot (``castor_mass``, ``castor_inertia``, ``d``, ``L``).
    theta : scalar array
        Heading ``θ`` (rad).
    beta : scalar array
        Castor angle ``β`` (rad).
    eta : (2,) array
        ``η = (ζ1, ζ2)`` (m/s, rad/s).

    Returns
    -------
    dM : (2, 2) array
        Added inertia ``SᵀM_cS``.
    df : (2,) array
        Added velocity terms (N, N m).
    """
    e = jnp.array([0.0, 0.0, 1.0, 1.0])

    def Mc(q):
        Jc = jax.jacfwd(lambda qq: castor_center(p, qq))(q)
        return p.castor_mass * Jc.T @ Jc + p.castor_inertia * jnp.outer(e, e)

    q = jnp.stack([0.0 * theta, 0.0 * theta, theta, beta])
    S = _castor_lift(p, q)
    qdot = S @ eta
    _, Sdot = jax.jvp(lambda qq: _castor_lift(p, qq), (q,), (qdot,))
    M = Mc(q)
    C = MechanicalSystem(Mc).coriolis(q, qdot)
    return S.T @ M @ S, S.T @ (M @ (Sdot @ eta) + C @ qdot)


def mass_matrix(p: RobotParams, theta: Array, beta: Array, castor: bool = False) -> Array:
    """``M_r`` (eq. 34): body and wheels, plus the castor's when ``castor`` is True.

    Parameters
    ----------
    p : RobotParams
        The robot.
    theta : scalar array
        Heading ``θ`` (rad); used with ``castor`` only.
    beta : scalar array
        Castor angle ``β`` (rad); used with ``castor`` only.
    castor : bool
        Add the castor's mass and inertia (:func:`castor_terms`).

    Returns
    -------
    (2, 2) array
        ``M_r`` for ``η``.
    """
    M = base_mass_matrix(p)
    if castor:
        M = M + castor_terms(p, theta, beta, jnp.zeros(2))[0]
    return M


def bias(p: RobotParams, theta: Array, beta: Array, eta: Array, castor: bool = False) -> Array:
    """``f_r(η)`` (eq. 34), plus the castor's velocity terms when ``castor`` is True.

    Parameters
    ----------
    p : RobotParams
        The robot.
    theta : scalar array
        Heading ``θ`` (rad); used with ``castor`` only.
    beta : scalar array
        Castor angle ``β`` (rad); used with ``castor`` only.
    eta : (2,) array
        ``η = (ζ1, ζ2)`` (m/s, rad/s).
    castor : bool
        Add the castor's velocity terms (:func:`castor_terms`).

    Returns
    -------
    (2,) array
        ``f_r`` (N, N m).
    """
    f = base_bias(p, eta)
    if castor:
        f = f + castor_terms(p, theta, beta, eta)[1]
    return f


def input_matrix(p: RobotParams) -> Array:
    """``G = (1/r_w) [[1, 1], [b, −b]]``: wheel torques ``(τ_R, τ_L)`` to ``(F, T)``.

    Parameters
    ----------
    p : RobotParams
        The robot (``r_w``, ``b``).

    Returns
    -------
    (2, 2) array
        ``G`` of eq. 34: forward force (N) and yaw torque (N m) per wheel torque (N m).
    """
    return jnp.array([[1.0, 1.0], [p.b, -p.b]]) / p.r_w


def input_matrix_inv(p: RobotParams) -> Array:
    """``G⁻¹ = (r_w/2) [[1, 1/b], [1, −1/b]]``.

    Parameters
    ----------
    p : RobotParams
        The robot (``r_w``, ``b``).

    Returns
    -------
    (2, 2) array
        Wheel torques ``(τ_R, τ_L)`` (N m) per ``(F, T)``.
    """
    return 0.5 * p.r_w * jnp.array([[1.0, 1.0 / p.b], [1.0, -1.0 / p.b]])


def joint_jacobian(p: RobotParams, theta: Array) -> Array:
    """``J_x(θ) = [[−sin θ, h cos θ], [cos θ, h sin θ]]`` (eqs. 24–27, 37); ``det = −h``.

    Parameters
    ----------
    p : RobotParams
        The robot (joint offset ``h``).
    theta : scalar array
        Heading ``θ`` (rad).

    Returns
    -------
    (2, 2) array
        ``ṗ = J_x η``: the joint point's velocity (m/s, world frame) from ``η``.
    """
    s, c = sin(theta), cos(theta)
    return jnp.array([[-s, p.h * c], [c, p.h * s]])


def joint_jacobian_inv(p: RobotParams, theta: Array) -> Array:
    """``J_x⁻¹ = [[−sin θ, cos θ], [cos θ/h, sin θ/h]]``.

    Parameters
    ----------
    p : RobotParams
        The robot (joint offset ``h ≠ 0``).
    theta : scalar array
        Heading ``θ`` (rad).

    Returns
    -------
    (2, 2) array
        ``η = J_x⁻¹ ṗ``.
    """
    s, c = sin(theta), cos(theta)
    return jnp.array([[-s, c], [c / p.h, s / p.h]])


def joint_jacobian_dot_eta(p: RobotParams, theta: Array, eta: Array) -> Array:
    """``J̇_x η = ζ2 (−ζ1 cos θ − h ζ2 sin θ, −ζ1 sin θ + h ζ2 cos θ)``.

    Parameters
    ----------
    p : RobotParams
        The robot (joint offset ``h``).
    theta : scalar array
        Heading ``θ`` (rad).
    eta : (2,) array
        ``η = (ζ1, ζ2)`` (m/s, rad/s).

    Returns
    -------
    (2,) array
        The velocity-product part of the joint's acceleration, ``p̈ = J_x η̇ + J̇_x η``
        (m/s², MODEL.md §3).
    """
    s, c = sin(theta), cos(theta)
    z1, z2 = eta[0], eta[1]
    return z2 * jnp.stack([-z1 * c - p.h * z2 * s, -z1 * s + p.h * z2 * c])


def wheel_rates(p: RobotParams, eta: Array) -> Array:
    """``(ϕ̇_R, ϕ̇_L) = ((ζ1 + bζ2)/r_w, (ζ1 − bζ2)/r_w)``.

    Parameters
    ----------
    p : RobotParams
        The robot (``r_w``, ``b``).
    eta : (2,) array
        ``η = (ζ1, ζ2)`` (m/s, rad/s).

    Returns
    -------
    (2,) array
        Right and left wheel rates (rad/s).
    """
    return jnp.stack([eta[0] + p.b * eta[1], eta[0] - p.b * eta[1]]) / p.r_w


def eta_from_wheel_rates(p: RobotParams, rates: Array) -> Array:
    """Inverse of :func:`wheel_rates`.

    Parameters
    ----------
    p : RobotParams
        The robot (``r_w``, ``b``).
    rates : (2,) array
        Right and left wheel rates ``(ϕ̇_R, ϕ̇_L)`` (rad/s).

    Returns
    -------
    (2,) array
        ``η = (ζ1, ζ2)`` (m/s, rad/s).
    """
    return jnp.stack(
        [0.5 * p.r_w * (rates[0] + rates[1]), 0.5 * p.r_w * (rates[0] - rates[1]) / p.b]
    )


def joint_point(p: RobotParams, pose: Array) -> Array:
    """``p = Q − h f(θ)`` (eq. 24).

    Parameters
    ----------
    p : RobotParams
        The robot (joint offset ``h``).
    pose : (3,) array
        ``(x, y, θ)`` of the axle midpoint ``Q`` (m, m, rad).

    Returns
    -------
    (2,) array
        The passive joint's position (m, world frame).
    """
    return pose[:2] - p.h * forward(pose[2])


def apparent_masses(p: RobotParams) -> tuple[float, float]:
    """Apparent mass at the joint: forward ``M_r[0,0]``, sideways ``M_r[1,1]/h²`` (§7).

    Parameters
    ----------
    p : RobotParams
        The robot (massless castor: :func:`base_mass_matrix`).

    Returns
    -------
    forward, sideways : scalar array
        Masses (kg) that set the force loop's gains ``k = m_app/μ − 1``
        (MODEL.md §7).
    """
    M = base_mass_matrix(p)
    return M[0, 0], M[1, 1] / p.h**2
