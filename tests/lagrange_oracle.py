"""An independent model of the cooperative plant, derived with sympy (issue 14, item 3).

Nothing here calls :mod:`pvfc`: the robot is rebuilt from its bodies and its rolling
constraints (MODEL.md §3; paper §3.1, eqs. 7–14), the object from Newton–Euler
(MODEL.md §4), and the passive joints are constraints with Lagrange multipliers
(eqs. 20–30). Only the geometry is shared with the package, as the contract states it:

* robot coordinates ``q = (x, y, θ, β, ϕ_R, ϕ_L)``, ``Q = (x, y)`` the axle midpoint,
  forward ``f(θ) = (−sin θ, cos θ)``, axle ``g(θ) = (cos θ, sin θ)``;
* bodies: the body (mass ``m_b`` at ``Q + a f``, yaw inertia ``I_b`` about it), two
  wheels spinning with inertia ``I_w``, the castor (mass ``m_c`` at
  ``Q − L f + d(−cos β f + sin β g)``, yaw inertia ``I_c`` turning at ``θ̇ + β̇``);
* constraints (nonholonomic, linear in ``q̇``): no side slip of the axle, both wheels
  roll without slipping (right wheel at ``Q + b g``), the castor wheel does not slip
  across its fork; the joint ``p = Q − h f`` coincides with ``x_o + R(φ) a_i``.

The kinetic energy ``T(q, q̇)`` is written out symbolically; its Hessian in ``q̇`` is the
mass matrix and ``(∂(M q̇)/∂q) q̇ − ∂T/∂q`` the velocity terms (Euler–Lagrange). The
symbolic work is done once per process (``functools.lru_cache``, about a second) and
lambdified to numpy.
"""

from __future__ import annotations

import functools

import numpy as np
import sympy as sp

PARAMS = ("m_b", "I_b", "a", "r_w", "b", "I_w", "d", "L", "h", "castor_mass", "castor_inertia")


@functools.lru_cache(maxsize=1)
def robot_model():
    """Lambdified single-robot quantities; every function takes ``(q, ..., params)``.

    Returns a dict of numpy functions:

    ``M(q, p)`` 6×6 mass matrix, ``bias(q, qd, p)`` Euler–Lagrange velocity terms,
    ``A(q, p)`` 4×6 rolling constraints, ``Adot_qd(q, qd, p)`` ``Ȧ q̇``,
    ``S(q, p)`` 6×2 lift ``q̇ = S η`` (``η = (Q̇·f, θ̇)``, solved from the constraints),
    ``Sdot_eta(q, eta, p)`` ``Ṡ η`` along ``q̇ = S η``, ``joint(q, p)`` ``p = Q − h f``,
    ``Jp(q, p)`` 2×6 ``∂p/∂q``, ``Jpdot_qd(q, qd, p)`` ``J̇_p q̇``.
    """
    q = sp.Matrix(sp.symbols("x y theta beta phiR phiL", real=True))
    qd = sp.Matrix(sp.symbols("xd yd thetad betad phiRd phiLd", real=True))
    m_b, I_b, a, r_w, b, I_w, d, L, h, m_c, I_c = sym = sp.symbols(PARAMS, real=True)
    x, y, th, be, _, _ = q
    f = sp.Matrix([-sp.sin(th), sp.cos(th)])
    g = sp.Matrix([sp.cos(th), sp.sin(th)])
    Q = sp.Matrix([x, y])

    def vel(point):
        return point.jacobian(q) * qd

    com = Q + a * f
    castor = Q - L * f + d * (-sp.cos(be) * f + sp.sin(be) * g)
    T = (
        m_b * vel(com).dot(vel(com)) / 2
        + I_b * qd[2] ** 2 / 2
        + I_w * (qd[4] ** 2 + qd[5] ** 2) / 2
        + m_c * vel(castor).dot(vel(castor)) / 2
        + I_c * (qd[2] + qd[3]) ** 2 / 2
    )
    M = sp.hessian(T, qd)
    bias = (M * qd).jacobian(q) * qd - sp.Matrix([T]).jacobian(q).T

    # rolling constraints, each "velocity of a contact point along a direction"
    fork = -sp.cos(be) * f + sp.sin(be) * g
    fork_normal = sp.Matrix([-fork[1], fork[0]])
    cons = [
        vel(Q).dot(g),  # axle: no side slip (eq. 13)
        vel(Q + b * g).dot(f) - r_w * qd[4],  # right wheel rolls
        vel(Q - b * g).dot(f) - r_w * qd[5],  # left wheel rolls
        vel(castor).dot(fork_normal),  # castor wheel: no slip across its fork
    ]
    A = sp.Matrix([[sp.diff(c, v) for v in qd] for c in cons])
    Adot_qd = (A * qd).jacobian(q) * qd

    # the lift: solve the constraints together with ζ1 = Q̇·f, ζ2 = θ̇
    eta = sp.Matrix(sp.symbols("zeta1 zeta2", real=True))
    defs = sp.Matrix([vel(Q).dot(f) - eta[0], qd[2] - eta[1]])
    sol = sp.solve(list(A * qd) + list(defs), list(qd), dict=True)[0]
    S = sp.Matrix([sp.simplify(sol[v]) for v in qd]).jacobian(eta)
    qd_of_eta = S * eta
    Sdot_eta = (S * eta).jacobian(q) * qd_of_eta

    joint = Q - h * f
    Jp = joint.jacobian(q)
    Jpdot_qd = (Jp * qd).jacobian(q) * qd

    def lam(args, expr):
        return sp.lambdify(args, expr, modules="numpy", cse=True)

    P = sp.Matrix(sym)
    return {
        "M": lam((q, P), M),
        "bias": lam((q, qd, P), bias),
        "A": lam((q, P), A),
        "Adot_qd": lam((q, qd, P), Adot_qd),
        "S": lam((q, P), S),
        "Sdot_eta": lam((q, eta, P), Sdot_eta),
        "joint": lam((q, P), joint),
        "Jp": lam((q, P), Jp),
        "Jpdot_qd": lam((q, qd, P), Jpdot_qd),
    }


def _f(v):
    return np.asarray(v, dtype=float)


def params_vector(robot) -> np.ndarray:
    """The :data:`PARAMS` of a ``RobotParams``-like object (attribute access only)."""
    return np.array([float(getattr(robot, n)) for n in PARAMS])


def reduced_robot(q, eta, p):
    """Lagrange–d'Alembert reduction onto ``η`` of one robot (MODEL.md §3, eq. 34).

    Returns ``(M_r, f_r, G, S)`` with ``M_r η̇ + f_r = G u``: ``M_r = SᵀMS``,
    ``f_r = Sᵀ(M Ṡη + bias(q, Sη))``, ``G = Sᵀ B``, ``B`` putting ``u = (τ_R, τ_L)``
    on ``(ϕ_R, ϕ_L)``.
    """
    R = robot_model()
    q, eta = _f(q), _f(eta)
    S = _f(R["S"](q, p))
    M = _f(R["M"](q, p))
    qd = S @ eta
    fr = S.T @ (M @ _f(R["Sdot_eta"](q, eta, p)).ravel() + _f(R["bias"](q, qd, p)).ravel())
    B = np.zeros((6, 2))
    B[4, 0] = B[5, 1] = 1.0
    return S.T @ M @ S, fr, S.T @ B, S


def _rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


class CooperativeDAE:
    """``N`` robots and a rigid object in maximal coordinates with multipliers.

    Coordinates: ``(q_1, …, q_N, x_o, y_o, φ)``, ``q_i`` as in :func:`robot_model`.
    Constraints: every robot's four rolling constraints and its joint
    ``p_i(q_i) − x_o − R(φ) a_i = 0`` (differentiated once). Equations::

        M q̈ + bias = B_u u_eff + B_w w + Aᵀ μ,    A q̈ = −Ȧ q̇

    and ``λ_i = −μ_joint,i``: the joint multiplier acts on the object as ``−μ_i``, so
    ``−μ_i`` is the force robot ``i`` applies to the object.

    Parameters
    ----------
    robots : sequence of parameter vectors (:func:`params_vector`), one per robot.
    mass, inertia : the object's.
    attachments : (N, 2) ``a_i`` in the object frame.
    friction : ``(viscous, coulomb, smoothing, torque_limit)`` of the wheels.
    """

    def __init__(self, robots, mass, inertia, attachments, friction=(0.0, 0.0, 0.05, np.inf)):
        self.p = [np.asarray(r, float) for r in robots]
        self.N = len(self.p)
        self.m, self.Io = float(mass), float(inertia)
        self.att = np.asarray(attachments, float)
        self.friction = friction
        self.R = robot_model()
        self.n = 6 * self.N + 3

    def coordinates(self, xo, phi, theta, beta, wheels):
        """Maximal coordinates of a minimal state: ``Q_i = x_o + R(φ) a_i + h f(θ_i)``."""
        q = np.zeros(self.n)
        for i, p in enumerate(self.p):
            h = p[PARAMS.index("h")]
            f = np.array([-np.sin(theta[i]), np.cos(theta[i])])
            Q = np.asarray(xo) + _rot(phi) @ self.att[i] + h * f
            q[6 * i : 6 * i + 6] = [Q[0], Q[1], theta[i], beta[i], wheels[i][0], wheels[i][1]]
        q[-3:] = [xo[0], xo[1], phi]
        return q

    def constraints(self, q, qd=None):
        """``A`` (6N × (6N + 3): 4 rolling and 2 joint rows per robot), and ``Ȧ q̇`` with ``qd``."""
        rows, drift = [], []
        phi = q[-1]
        for i, p in enumerate(self.p):
            sl = slice(6 * i, 6 * i + 6)
            qi = q[sl]
            Ai = np.zeros((4, self.n))
            Ai[:, sl] = _f(self.R["A"](qi, p))
            Jo = np.zeros((2, self.n))
            Jo[:, sl] = _f(self.R["Jp"](qi, p))
            Jo[:, -3:-1] = -np.eye(2)
            Ra = _rot(phi) @ self.att[i]
            Jo[:, -1] = -np.array([-Ra[1], Ra[0]])  # −∂(R(φ) a_i)/∂φ = −E R(φ) a_i
            rows += [Ai, Jo]
            if qd is not None:
                qdi = qd[sl]
                drift.append(_f(self.R["Adot_qd"](qi, qdi, p)).ravel())
                # d/dt(−E R(φ) a_i) φ̇ = R(φ) a_i φ̇²
                drift.append(_f(self.R["Jpdot_qd"](qi, qdi, p)).ravel() + Ra * qd[-1] ** 2)
        A = np.concatenate(rows)
        return (A, np.concatenate(drift)) if qd is not None else A

    def velocities(self, q, nu):
        """``q̇`` with all constraints satisfied and object twist ``ν``."""
        A = self.constraints(q)
        sel = np.zeros((3, self.n))
        sel[:, -3:] = np.eye(3)
        return np.linalg.solve(np.vstack([A, sel]), np.concatenate([np.zeros(len(A)), nu]))

    def _wheel_torques(self, u, rates):
        visc, coul, smooth, limit = self.friction
        u = np.clip(u, -limit, limit)
        return u - visc * rates - coul * np.tanh(rates / smooth)

    def dynamics(self, q, qd, u, wrench=None):
        """``(q̈, λ)``: accelerations of all coordinates and joint forces (N, 2)."""
        n = self.n
        M = np.zeros((n, n))
        force = np.zeros(n)
        for i, p in enumerate(self.p):
            sl = slice(6 * i, 6 * i + 6)
            M[sl, sl] = _f(self.R["M"](q[sl], p))
            force[sl] -= _f(self.R["bias"](q[sl], qd[sl], p)).ravel()
            force[6 * i + 4 : 6 * i + 6] += self._wheel_torques(
                np.asarray(u[i], float), qd[6 * i + 4 : 6 * i + 6]
            )
        M[-3:, -3:] = np.diag([self.m, self.m, self.Io])
        if wrench is not None:
            force[-3:] += wrench
        A, drift = self.constraints(q, qd)
        k = len(A)
        K = np.block([[M, -A.T], [A, np.zeros((k, k))]])
        sol = np.linalg.solve(K, np.concatenate([force, -drift]))
        qdd, mu = sol[:n], sol[n:]
        lam = np.stack([-mu[6 * i + 4 : 6 * i + 6] for i in range(self.N)])
        return qdd, lam

    def kinetic_energy(self, q, qd):
        T = 0.5 * self.m * qd[-3:-1] @ qd[-3:-1] + 0.5 * self.Io * qd[-1] ** 2
        for i, p in enumerate(self.p):
            sl = slice(6 * i, 6 * i + 6)
            T += 0.5 * qd[sl] @ _f(self.R["M"](q[sl], p)) @ qd[sl]
        return T
