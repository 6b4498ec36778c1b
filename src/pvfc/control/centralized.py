"""Centralized PVFC (the paper's ref. 7; MODEL.md §5, end) and its object-level tools.

One controller with all robots' signals runs PVFC on the reduced system

    M_c = diag((Nμ + m) I₂, I_o + μ Σ|a_j|²)   in (x_o, φ),
    field (V(x_o), ∇φ_d·V − k_φ wrap(φ − φ_d)),

with its own flywheel, distributes the object wrench with ``W⁺``, adds internal force in
``ker W``, and closes every robot's minor loop (MODEL.md §5 step 6). With every joint a
point mass ``μ`` and ``ν_i = ν'_i − μ φ̇² R a_i``, the object obeys
``M_c (ẍ_o, φ̈) = Σ`` of the distributed wrench (for ``Σ a_i = 0``), so no ``φ̈`` is
fed back.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.control.decentralized import (
    ControlOutput,
    DecentralizedGains,
    FlywheelState,
    FlywheelSteps,
    build_controllers,
    energy_guard,
    friction_compensation,
    minor_loop,
    object_from_robot,
)
from pvfc.control.objectlevel import grasp_pinv
from pvfc.core.pvfc import pvfc_law
from pvfc.fields.reference import FieldReference
from pvfc.linalg import mtv, mv, perp, rot, vdot, wrap
from pvfc.models.payload import Payload
from pvfc.params import pytree_dataclass

Array = jax.Array


@pytree_dataclass
class CentralController:
    """Static knowledge of an object-level controller (centralized PVFC or tracking).

    Attributes
    ----------
    robots : RobotController
        Per-robot knowledge, stacked: robot parameters, ``a_i``, squeeze ``n_i``
        (built with equal ``ρ_i``; only those fields are used).
    wrench_rows : (N, 2, 3) array
        ``W_b⁺`` split per robot (object frame).
    mass : scalar array
        ``Nμ + m`` (kg), the translational mass of the reduced system ``M_c``.
    rot_inertia : scalar array
        ``I_o + μ Σ|a_j|²`` (kg m²), its rotational inertia.
    total_energy : scalar array
        ``Ē = (Nμ + m) Ē_ref`` (J).
    total_flywheel : scalar array
        ``M_F = (Nμ + m) M_F,ref``.
    total_gamma : scalar array
        ``γ = γ_ref / (Nμ + m)``.
    k_phi : scalar array
        ``k_φ`` (1/s), the orientation component's attraction to ``φ_d``.
    omega_n : scalar array
        Closed-loop bandwidth of the timed-trajectory baseline (rad/s).
    radius : scalar array
        Radius of the baseline's timed circle (m).
    rate : scalar array
        Signed angular rate of the timed circle (rad/s, CCW positive).
    theta0 : scalar array
        Its initial angle (rad).
    mu : (N,) array
        Every robot's minor-loop mass ``μ`` (kg).
    Kp, Kd : scalar array
        Orientation PD gains of the baseline (N m/rad, N m s/rad); ``Kd`` also feeds
        MODEL.md §7's margins.
    phi_off : scalar array
        ``φ_off`` (rad).
    """

    robots: object  # RobotController, stacked: robot params, a_i, squeeze n_i
    wrench_rows: Array  # (N, 2, 3) W_b⁺
    mass: Array  # N μ + m
    rot_inertia: Array  # I_o + μ Σ|a|²
    total_energy: Array  # Ē
    total_flywheel: Array  # M_F
    total_gamma: Array  # γ
    k_phi: Array  # 1/s
    # timed-trajectory baseline
    omega_n: Array  # closed-loop bandwidth (rad/s)
    radius: Array
    rate: Array  # signed angular rate of the timed circle (rad/s)
    theta0: Array  # its initial angle
    mu: Array  # (N,) every robot's minor-loop mass
    Kp: Array
    Kd: Array
    phi_off: Array


def build_central(
    robots,
    payload: Payload,
    gains: DecentralizedGains,
    k_phi: float = 2.0,
    omega_n: float | None = None,
    radius: float = 1.0,
    rate: float = 0.2,
    theta0: float = 0.0,
    friction=(0.0, 0.0, 0.05),
) -> CentralController:
    """Object-level controller parameters with the decentralized gains' totals:
    ``Ē = (Nμ + m) Ē_ref``, ``M_F = (Nμ + m) M_F,ref``, ``γ = γ_ref/(Nμ + m)``.

    Parameters
    ----------
    robots : RobotParams or sequence of RobotParams
        The robots as the controller knows them (one per attachment, or one for all).
    payload : Payload
        The object as the controller assumes it.
    gains : DecentralizedGains
        Design parameters: ``μ``, the reference energy, flywheel and gain, ``Kp``,
        ``Kd``, ``φ_off``.
    k_phi : float
        ``k_φ`` (1/s) of the reduced field's orientation component.
    omega_n : float, optional
        Bandwidth of the timed-trajectory baseline (rad/s); default
        ``2 γ_ref Ē_ref``, the PVFC's convergence rate (P4).
    radius : float
        Radius of the baseline's timed circle (m).
    rate : float
        Its signed angular rate (rad/s).
    theta0 : float
        Its initial angle (rad).
    friction : tuple of float
        ``(b, c, ω_s)``: the believed wheel friction times the compensation fraction
        (N m s/rad, N m, rad/s) that every minor loop adds back.

    Returns
    -------
    CentralController
    """
    N = payload.n_robots
    per = build_controllers(robots, payload, np.full(N, 1.0 / N), gains, friction)
    a = np.asarray(payload.attachments, dtype=float)
    mass = N * gains.mu + payload.mass
    rot_inertia = payload.inertia + gains.mu * float(np.sum(a**2))
    if omega_n is None:
        omega_n = 2.0 * gains.gamma_ref * gains.energy_ref  # the PVFC's convergence rate (P4)

    def full(v):
        return jnp.full(N, float(v))

    return CentralController(
        robots=per,
        wrench_rows=jnp.asarray(grasp_pinv(a)),
        mass=jnp.asarray(mass),
        rot_inertia=jnp.asarray(rot_inertia),
        total_energy=jnp.asarray(mass * gains.energy_ref),
        total_flywheel=jnp.asarray(mass * gains.flywheel_ref),
        total_gamma=jnp.asarray(gains.gamma_ref / mass),
        k_phi=jnp.asarray(float(k_phi)),
        omega_n=jnp.asarray(float(omega_n)),
        radius=jnp.asarray(float(radius)),
        rate=jnp.asarray(float(rate)),
        theta0=jnp.asarray(float(theta0)),
        mu=full(gains.mu),
        Kp=jnp.asarray(float(gains.Kp)),
        Kd=jnp.asarray(float(gains.Kd)),
        phi_off=jnp.asarray(float(gains.phi_off)),
    )


def object_estimate(K: CentralController, meas):
    """``(x_o, ẋ_o, φ, φ̇)``: the mean of every robot's own estimate.

    Parameters
    ----------
    K : CentralController
        The controller's static knowledge.
    meas : Measurement
        Every robot's measurement row, stacked.

    Returns
    -------
    xo : (2,) array
        Object centre (m).
    xo_dot : (2,) array
        Its velocity (m/s).
    phi : scalar array
        Object angle (rad).
    phi_dot : scalar array
        Its rate (rad/s).
    """
    xo, xod = jax.vmap(lambda k, m: object_from_robot(k.robot, k.attachment, m))(K.robots, meas)
    return xo.mean(0), xod.mean(0), meas.phi.mean(), meas.phi_dot.mean()


def distribute(K: CentralController, meas, phi, dphi, wrench_world, v_I) -> Array:
    """Every robot's torques for an object wrench (world frame) and internal force:
    ``ν'_i = R W_b⁺_i [Rᵀ F, T] + R n_i v_I``, ``ν_i = ν'_i − μ φ̇² R a_i``, minor loops.

    Parameters
    ----------
    K : CentralController
        The controller's static knowledge.
    meas : Measurement
        Every robot's measurement row (headings, ``η_i``, ``λ_i`` for the minor loops).
    phi : scalar array
        Object angle ``φ`` (rad).
    dphi : scalar array
        Its rate ``φ̇`` (rad/s).
    wrench_world : (3,) array
        Object wrench ``(F_x, F_y, T)`` to realise (N, N, N m; world frame).
    v_I : (N,) array
        Internal-force command per robot (N).

    Returns
    -------
    u : (N, 2) array
        Wheel torques (N m).
    nu_prime : (N, 2) array
        ``ν'_i`` (N, world frame).
    """
    R = rot(phi)
    wb = jnp.concatenate([mtv(R, wrench_world[:2]), wrench_world[2:]])
    nu_b = mv(K.wrench_rows, wb) + K.robots.squeeze * v_I[:, None]
    nu_prime = mv(R, nu_b)
    Ra = mv(R, K.robots.attachment)
    nu = nu_prime - K.mu[:, None] * dphi**2 * Ra
    u = jax.vmap(minor_loop)(K.robots.robot, K.mu, meas.pose[:, 2], meas.eta, meas.force, nu)
    return u, nu_prime


def reduced_field(reference: FieldReference, phi_off, k_phi):
    """``V_c(x_o, φ) = (V(x_o), ∇φ_d·V − k_φ wrap(φ − φ_d))`` on the reduced system.

    The reference's ``φ_d`` (``radial``, the paper's; ``tangent`` or ``constant``,
    :meth:`~pvfc.fields.reference.FieldReference.orientation_along`, whose ``φ̇_d``
    along ``ẋ = V`` is ``∇φ_d·V``).

    Parameters
    ----------
    reference : FieldReference
        The task: ``V(x_o)`` (m/s) and the orientation reference.
    phi_off : float
        Offset of ``φ_d`` from the radial direction (rad).
    k_phi : float
        Orientation convergence gain ``k_φ`` (1/s).

    Returns
    -------
    callable
        ``V_c``: (3,) ``(x_o, φ)`` (m, rad) → (3,) ``(ẋ_o, φ̇)`` (m/s, rad/s).
    """
    field = reference.field
    if reference.kind != "radial":

        def Vc_other(q):
            xo, phi = q[:2], q[2]
            V = field(xo)
            phi_d, rate = reference.orientation_along(xo, V, phi, phi_off)
            return jnp.concatenate([V, (rate - k_phi * wrap(phi - phi_d))[None]])

        return Vc_other
    center = jnp.asarray(reference.center)

    def Vc(q):
        # the radial reference's gradient in closed form (kept as it was: bit-identical)
        xo, phi = q[:2], q[2]
        V = field(xo)
        r = xo - center
        grad = perp(r) / vdot(r, r)
        phi_d = jnp.arctan2(r[1], r[0]) + phi_off
        return jnp.concatenate([V, (vdot(grad, V) - k_phi * wrap(phi - phi_d))[None]])

    return Vc


def central_control(
    reference: FieldReference, K: CentralController, meas, qF0, v_I
) -> ControlOutput:
    """Centralized PVFC (MODEL.md §5, end): one reduced PVFC, forces by ``W⁺``.

    ``qF0``: the one flywheel's velocity; ``v_I``: the internal-force command per robot.
    ``tau_flywheel`` of the output is that flywheel's ``τ_F`` (a scalar).

    Parameters
    ----------
    reference : FieldReference
        The task: ``V(x_o)`` and ``φ_d`` (static, :func:`reduced_field`).
    K : CentralController
        The controller's static knowledge.
    meas : Measurement
        Every robot's measurement row, stacked.
    qF0 : scalar array
        The flywheel's velocity.
    v_I : (N,) array
        Internal-force command per robot (N).

    Returns
    -------
    ControlOutput
        Leaves per robot (``energy`` each robot's share ``E/N``), except the scalar
        ``tau_flywheel``.
    """
    N = meas.phi.shape[0]
    xo, xod, phi, dphi = object_estimate(K, meas)
    q = jnp.concatenate([xo, phi[None]])
    qd = jnp.concatenate([xod, dphi[None]])
    Vc = reduced_field(reference, K.phi_off, K.k_phi)
    V, J = Vc(q), jax.jacfwd(Vc)(q)
    Mdiag = jnp.stack([K.mass, K.mass, K.rot_inertia])
    MF, Ebar = K.total_flywheel, K.total_energy
    VF = jnp.sqrt((2.0 / MF) * (Ebar - 0.5 * jnp.sum(Mdiag * V**2)))
    dVF = -mtv(J, Mdiag * V) / (MF * VF)
    qbar = jnp.concatenate([qd, qF0[None]])
    w = jnp.concatenate([Mdiag * mv(J, qd), (MF * vdot(dVF, qd))[None]])
    P = jnp.concatenate([Mdiag * V, (MF * VF)[None]])
    p = jnp.concatenate([Mdiag * qd, (MF * qF0)[None]])
    tau = pvfc_law(w, P, p, qbar, Ebar, K.total_gamma)
    u, nu_prime = distribute(K, meas, phi, dphi, tau[:3], v_I)
    energy = 0.5 * jnp.sum(Mdiag * qd**2) + 0.5 * MF * qF0**2
    phi_d, _ = reference.orientation_along(xo, xod, phi, K.phi_off)
    return ControlOutput(
        u=u,
        tau_flywheel=tau[3],
        energy=jnp.full(N, energy / N),
        phi_desired=jnp.full(N, phi_d),
        nu_prime=nu_prime,
        xo=jnp.tile(xo, (N, 1)),
        xo_dot=jnp.tile(xod, (N, 1)),
    )


def initial_central_flywheel(K: CentralController, nu0) -> Array:
    """``q̇_F(0)`` holding ``Ē − ½ ν₀ᵀ M_c ν₀`` (the one flywheel).

    Parameters
    ----------
    K : CentralController
        The controller's static knowledge.
    nu0 : (3,) array
        The object's initial twist ``(ẋ_o, ẏ_o, φ̇)``.

    Returns
    -------
    scalar array
        Initial flywheel velocity.
    """
    Mdiag = jnp.stack([K.mass, K.mass, K.rot_inertia])
    ke = 0.5 * jnp.sum(Mdiag * jnp.asarray(nu0) ** 2)
    return jnp.sqrt(2.0 * (K.total_energy - ke) / K.total_flywheel)


class ObjectLevelController:
    """Common part of the object-level controllers (one law for all robots, from every
    robot's measurement): construction, parameters, friction compensation, checks' inputs.

    Parameters
    ----------
    reference
        The task (:class:`~pvfc.fields.reference.FieldReference`: a field without
        coordinates of its own; the reduced system has no pseudo-time).
    params
        The concrete :class:`CentralController`.
    period
        Control period ``T_c`` (s).
    v_I
        The internal-force command ``v_I(t)`` (N).
    compensate
        Add the believed wheel friction to every robot's torques.
    guard
        Cap the one virtual energy at ``Ē`` every period (centralized PVFC only).
    """

    def __init__(self, reference: FieldReference, params: CentralController, period, v_I,
                 compensate: bool = False, guard: bool = False):  # fmt: skip
        if not isinstance(reference, FieldReference):
            raise ValueError(
                f"an object-level controller follows a field, not a {type(reference).__name__} "
                "(a self-paced path needs controller.type = decentralized)"
            )
        self.reference = reference
        self.defaults = params
        self.period = period
        self.v_I = v_I
        self.compensate = compensate
        self.guard = guard
        self.n = int(np.shape(params.mu)[0])

    def params(self) -> CentralController:
        """The concrete parameters it was built with.

        Implements :meth:`pvfc.parts.Controller.params`.
        """
        return self.defaults

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """Energies (each robot's share), flywheel, the object estimate (per robot).

        Implements :meth:`pvfc.parts.Controller.log_layout`.
        """
        N = self.n
        return {
            "energy": (N,), "flywheel_velocity": (N,), "xo_hat": (N, 2), "xo_dot_hat": (N, 2),
        }  # fmt: skip

    def _v_I(self, t):
        return jnp.full(self.n, self.v_I(t))

    def _compensated(self, K: CentralController, out: ControlOutput, meas) -> ControlOutput:
        if not self.compensate:
            return out
        R = K.robots
        comp = jax.vmap(friction_compensation)(
            R.robot, meas.eta, R.comp_viscous, R.comp_coulomb, R.comp_smoothing
        )
        return out._replace(u=out.u + comp)

    def _log(self, out: ControlOutput, state) -> dict:
        qF = 0.0 if state is None else state.flywheel
        return {
            "energy": out.energy, "flywheel_velocity": jnp.full(self.n, qF),
            "xo_hat": out.xo, "xo_dot_hat": out.xo_dot,
        }  # fmt: skip

    def margin_inputs(self, params) -> dict:
        """``μ``, ``K_d``; ``K_p`` is ``None``: no ``φ̈`` is fed back (module docstring),

        Implements :meth:`pvfc.parts.Controller.margin_inputs`.
        so the orientation loop of §7 does not exist."""
        return {"mu": float(params.mu[0]), "Kp": None, "Kd": float(params.Kd)}

    def phi_offset(self, params):
        """``φ_off`` of the orientation reference.

        Implements :meth:`pvfc.parts.Controller.phi_offset`.

        Parameters
        ----------
        params
            The controller's parameters.
        """
        return params.phi_off


class CentralizedController(FlywheelSteps, ObjectLevelController):
    """:class:`pvfc.parts.Controller`: centralized PVFC (:func:`central_control`).

    The state is the one flywheel's velocity (a scalar); the log reports it for every
    robot and each robot's share ``E/N`` of the one energy.
    """

    def init(self, params: CentralController, twist0) -> FlywheelState:
        """The flywheel holding ``Ē`` minus the initial kinetic energy.

        Implements :meth:`pvfc.parts.Controller.init`.
        """
        return FlywheelState(initial_central_flywheel(params, twist0), self.reference.init(()))

    def _guarded(self, K: CentralController, state: FlywheelState, meas) -> FlywheelState:
        if not self.guard:
            return state
        _, xod, _, dphi = object_estimate(K, meas)
        # the reduced system's kinetic energy: (Nμ + m)|v̂|² and I_c φ̂̇², as one "c |v|²"
        v = jnp.concatenate([jnp.sqrt(K.mass) * xod, jnp.sqrt(K.rot_inertia) * dphi[None]])
        qF = energy_guard(1.0, K.total_flywheel, K.total_energy, v, state.flywheel)
        return state._replace(flywheel=qF)

    def _outputs(self, K, state: FlywheelState, meas, t):
        out = central_control(self.reference, K, meas, state.flywheel, self._v_I(t))
        return self._compensated(K, out, meas), ()

    @staticmethod
    def _inertia(params):
        return params.total_flywheel

    def energy_levels(self, params):
        """Each robot's share ``(Ē/N, (Nμ + m)/N)`` of the one energy.

        Implements :meth:`pvfc.parts.Controller.energy_levels`.
        """
        N = self.n
        share = jnp.full(N, 1.0 / N)
        return share * params.total_energy, share * params.mass
