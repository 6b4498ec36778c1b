"""The cooperative plant: conservation laws and two independent formulations (MODEL.md §3–4)."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import lagrange_oracle as lo
from pvfc.integrators import RK4
from pvfc.linalg import E2, rot
from pvfc.models import (
    DAEPlant,
    Plant,
    PlantOptions,
    RobotParams,
    nomad_scout,
    regular_polygon,
    rigid_body,
    rod,
    stack_robots,
)
from pvfc.models import robot as rb

PI = np.pi


def paper_plant(**kw):
    return Plant(nomad_scout(**kw), rod(0.4, 2.0))


def state(P, xo=(1.3, 0.0), phi=0.1, theta=(PI, PI + 0.2), beta=(PI, 2.5), nu=(0.05, 0.2, 0.1)):
    return P.initial_state(xo=xo, phi=phi, theta=jnp.array(theta), beta=jnp.array(beta), nu=nu)


def integrate(dyn, s0, dt, steps, u_fn=None, wrench_fn=None):
    """RK4 of ``dyn(state, u, wrench)``; also integrates ``work_fn``-free energy terms."""

    def f(t, s):
        u = u_fn(t) if u_fn is not None else None
        w = wrench_fn(t) if wrench_fn is not None else None
        return dyn(s, u, w)[0]

    @jax.jit
    def run(s0):
        def step(s, k):
            return RK4.step(f, k * dt, s, dt), s

        sK, ss = jax.lax.scan(step, s0, jnp.arange(steps))
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b[None]]), ss, sK)

    return run(s0)


def zero_u(N):
    return lambda t: jnp.zeros((N, 2))


@pytest.mark.parametrize("castor", [False, True])
def test_energy_conserved_without_torque(castor):
    kw = {"castor_mass": 0.5, "castor_inertia": 0.002} if castor else {}
    P = paper_plant(**kw)
    s0 = state(P)
    traj = integrate(P.dynamics, s0, 5e-4, 20000, zero_u(2))
    # vmapped under one jit: op by op, each operation was its own program (issue 37)
    ke = jax.jit(jax.vmap(P.kinetic_energy))(traj)
    drift = float(jnp.max(jnp.abs(ke / ke[0] - 1)))
    assert drift < 1e-9, drift
    assert float(jnp.linalg.norm(traj.nu[-1] - traj.nu[0])) > 1e-3  # it really moved


@pytest.mark.parametrize(
    "options",
    [
        PlantOptions(),
        PlantOptions(viscous=0.02, coulomb=0.05, coulomb_smoothing=0.1, torque_limit=0.35),
    ],
)
def test_energy_balance_with_torques_and_wrench(options):
    P = Plant(nomad_scout(), rod(0.4, 2.0), options)
    s0 = state(P)

    def u_fn(t):
        return jnp.array([[0.4 * jnp.sin(2 * t), -0.3], [0.2, 0.5 * jnp.cos(3 * t)]])

    def w_fn(t):
        return jnp.array([0.5 * jnp.cos(t), -0.3, 0.05])

    def dyn(aug, u, w):
        s, _ = aug
        d, lam = P.dynamics(s, u, w)
        power = P.wheel_power(s, u) + w @ s.nu
        return (d, power), lam

    traj = integrate(dyn, (s0, jnp.zeros(())), 5e-4, 10000, u_fn, w_fn)
    ss, work = traj
    ke = jax.jit(jax.vmap(P.kinetic_energy))(ss)
    assert float(jnp.max(jnp.abs(work))) > 0.05
    # the wheels' work is that of the effective torques (saturated, minus friction)
    np.testing.assert_allclose(ke - ke[0], work, atol=1e-9)
    if options.viscous:
        raw = P.effective_torques(
            jnp.array([[1.0, -1.0], [0.2, 0.0]]), jnp.array([[2.0, -2.0], [0.0, 1.0]])
        )
        expect = np.array([[0.35, -0.35], [0.2, 0.0]]) - 0.02 * np.array([[2.0, -2.0], [0.0, 1.0]])
        expect = expect - 0.05 * np.tanh(np.array([[2.0, -2.0], [0.0, 1.0]]) / 0.1)
        np.testing.assert_allclose(raw, expect, atol=1e-14)


@given(
    th=st.tuples(st.floats(-PI, PI), st.floats(-PI, PI)),
    be=st.tuples(st.floats(-PI, PI), st.floats(-PI, PI)),
    nu=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1)),
    phi=st.floats(-PI, PI),
)
def test_no_side_slip_and_joints_coincide(th, be, nu, phi):
    P, terms = _slip_and_joints()
    s = state(P, phi=phi, theta=th, beta=be, nu=nu)
    slip, from_robot, joints = terms(s)
    assert np.all(np.abs(np.asarray(slip)) < 1e-12), slip
    np.testing.assert_allclose(from_robot, joints, atol=1e-14)


@functools.cache
def _slip_and_joints():
    """The paper's plant and, compiled once (the examples differ in values only): each
    robot's velocity along its wheel axle under the plant's own motion, and its joint
    point from the robot's pose and from the object's."""
    P = paper_plant()

    def terms(s):
        d, _ = P.dynamics(s, jnp.zeros((2, 2)))
        _, pose_dot = jax.jvp(P.robot_poses, (s,), (d,))
        slip = pose_dot[:, 0] * jnp.cos(s.theta) + pose_dot[:, 1] * jnp.sin(s.theta)
        from_robot = jax.vmap(rb.joint_point)(P.robots, P.robot_poses(s))
        return slip, from_robot, P.joint_points(s)

    return P, jax.jit(terms)


@functools.cache
def _plant_and_dae(castor: bool):
    """The paper's plant (with a massive castor or without) and both its dynamics,
    compiled once: the hypothesis examples differ in values only."""
    kw = {"castor_mass": 0.4, "castor_inertia": 0.001, "a": 0.03} if castor else {}
    P = paper_plant(**kw)
    D = DAEPlant(P)
    return P, jax.jit(lambda s, u, w: (P.dynamics(s, u, w),
                                       D.dynamics(D.from_plant_state(s), u, w)))  # fmt: skip


@given(
    th=st.tuples(st.floats(-PI, PI), st.floats(-PI, PI)),
    be=st.tuples(st.floats(-PI, PI), st.floats(-PI, PI)),
    nu=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-2, 2)),
    u=st.lists(st.floats(-2, 2), min_size=4, max_size=4),
    castor=st.booleans(),
)
def test_plant_agrees_with_dae(th, be, nu, u, castor):
    """The package's own Lagrange-multiplier form (models/dae.py, eqs. 20–30) against its
    minimal-coordinate plant. Both are built from the same robot terms (rb.*), so this
    checks the two assemblies, not those terms: the independent check is
    test_plant_equals_independent_lagrange_multipliers."""
    P, both = _plant_and_dae(castor)
    s = state(P, theta=th, beta=be, nu=nu)
    u = jnp.array(u).reshape(2, 2)
    w = jnp.array([0.3, -0.2, 0.1])
    (d, lam), (dd, lam2) = both(s, u, w)
    np.testing.assert_allclose(lam, lam2, atol=1e-8)
    np.testing.assert_allclose(d.nu, dd.nu, atol=1e-8)
    np.testing.assert_allclose(d.beta, dd.beta, atol=1e-10)


# -- the independent model (tests/lagrange_oracle.py: sympy, bodies and rolling constraints)
def scaled(tol):
    """``assert |a − b| ≤ tol · max(1, max|b|)`` elementwise: round-off relative to the
    size of the quantity compared."""

    def check(a, b):
        b = np.asarray(b, dtype=float)
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(1.0, float(np.max(np.abs(b)))))

    return check


robot_params = st.builds(
    RobotParams,
    m_b=st.floats(5.0, 40.0),
    I_b=st.floats(0.1, 2.0),
    a=st.floats(-0.1, 0.1),
    r_w=st.floats(0.03, 0.1),
    b=st.floats(0.1, 0.3),
    I_w=st.floats(0.0, 0.01),
    d=st.floats(0.02, 0.06),
    L=st.floats(0.05, 0.2),
    h=st.floats(0.05, 0.2) | st.floats(-0.2, -0.05),
    castor_mass=st.floats(0.0, 1.0),
    castor_inertia=st.floats(0.0, 0.005),
)
angle = st.floats(-PI, PI)


@functools.cache
def _robot_terms():
    """The package's robot functions, compiled once with the parameters as arguments."""

    def terms(p, th, be, eta):
        return (
            rb.mass_matrix(p, th, be, castor=True),
            rb.bias(p, th, be, eta, castor=True),
            rb.input_matrix(p),
            rb.joint_jacobian(p, th),
            rb.joint_jacobian_dot_eta(p, th, eta),
            rb.castor_rate(p, be, eta),
            rb.wheel_rates(p, eta),
            rb.forward(th),
            rb.base_mass_matrix(p),
            rb.base_bias(p, eta),
        )

    return jax.jit(terms)


@given(p=robot_params, th=angle, be=angle, eta=st.tuples(st.floats(-1, 1), st.floats(-2, 2)))
def test_robot_terms_equal_the_sympy_lagrangian(p, th, be, eta):
    """MODEL.md §3 / eq. 34 against a second derivation: ``T`` of body, wheels and castor
    in ``(x, y, θ, β, ϕ_R, ϕ_L)``, the lift ``q̇ = S η`` solved from the four rolling
    constraints, ``M_r = SᵀMS``, ``f_r = Sᵀ(MṠη + (∂(Mq̇)/∂q)q̇ − ∂T/∂q)``, ``G = SᵀB``;
    the joint ``p = Q − h f``: ``J_x = (∂p/∂q) S``, ``J̇_x η = d/dt(J_x) η``; β̇ and the
    wheel rates are rows of ``S`` (eq. 12). Measured over 500 random draws: ≤ 3.3e-15
    relative to max(1, largest entry); tolerance 1e-13."""
    pv = lo.params_vector(p)
    q = np.array([0.3, -0.7, th, be, 0.0, 0.0])
    e = np.array(eta)
    Mr, fr, G, S = lo.reduced_robot(q, e, pv)
    R = lo.robot_model()
    Jp = lo._f(R["Jp"](q, pv))
    Jx = Jp @ S
    Jxdot_eta = (
        lo._f(R["Jpdot_qd"](q, S @ e, pv)).ravel() + Jp @ lo._f(R["Sdot_eta"](q, e, pv)).ravel()
    )
    M, f, Gp, J, Jdot, bdot, rates, fwd, M0, f0 = _robot_terms()(p, th, be, jnp.array(e))
    close = scaled(1e-13)
    close(M, Mr)
    close(f, fr)
    close(Gp, G)
    close(J, Jx)
    close(Jdot, Jxdot_eta)
    close(bdot, S[3] @ e)
    close(rates, S[4:] @ e)
    close(S[:2] @ e, e[0] * np.asarray(fwd))
    if p.castor_mass == 0 and p.castor_inertia == 0:  # the massless castor: eq. 34's M_r, f_r
        close(M0, Mr)
        close(f0, fr)


@functools.cache
def _plant_terms(N, friction):
    """``Plant.dynamics`` and friends compiled once per structure; robots, payload and
    state are arguments (``Plant.with_params``)."""
    opts = (
        PlantOptions(viscous=0.02, coulomb=0.05, coulomb_smoothing=0.1, torque_limit=0.8)
        if friction
        else PlantOptions()
    )
    base = Plant(nomad_scout(castor_mass=0.1), regular_polygon(N, 0.5, 1.0), opts)

    def terms(robots, payload, s, u, w):
        P = base.with_params(robots, payload)
        d, lam = P.dynamics(s, u, w)
        return d, lam, P.robot_poses(s), P.kinetic_energy(s)

    return base, jax.jit(terms)


def oracle_check(robots, payload, friction, th, be, nu, u, w, phi=0.4, xo=(0.3, -0.2)):
    """``Plant.dynamics`` against :class:`lagrange_oracle.CooperativeDAE` at one state."""
    N = payload.n_robots
    base, terms = _plant_terms(N, friction)
    o = base.options
    D = lo.CooperativeDAE(
        [lo.params_vector(r) for r in robots],
        payload.mass,
        payload.inertia,
        payload.attachments,
        (o.viscous, o.coulomb, o.coulomb_smoothing, o.torque_limit),
    )
    s = base.initial_state(xo=xo, phi=phi, theta=jnp.array(th), beta=jnp.array(be), nu=nu)
    s = s._replace(wheels=jnp.arange(2.0 * N).reshape(N, 2))
    d, lam, poses, ke = terms(stack_robots(robots), payload, s, jnp.array(u), jnp.array(w))
    q = D.coordinates(np.asarray(s.xo), float(s.phi), th, be, np.asarray(s.wheels))
    qd = D.velocities(q, np.array(nu))
    qdd, lam_o = D.dynamics(q, qd, np.array(u), np.array(w))
    rob = lambda k: np.array([qd[6 * i + k] for i in range(N)])  # noqa: E731
    # velocities: poses, headings, castors and wheels of the minimal plant
    np.testing.assert_allclose(poses[:, :2], [q[6 * i : 6 * i + 2] for i in range(N)], atol=1e-14)
    np.testing.assert_allclose(d.theta, rob(2), atol=1e-12)
    np.testing.assert_allclose(d.beta, rob(3), atol=1e-10)
    np.testing.assert_allclose(d.wheels, np.stack([rob(4), rob(5)], 1), atol=1e-10)
    np.testing.assert_allclose(ke, D.kinetic_energy(q, qd), rtol=1e-12)
    # accelerations and joint forces (the multipliers of the joint constraints)
    scaled(1e-12)(d.nu, qdd[-3:])
    scaled(3e-12)(lam, lam_o)
    return float(np.max(np.abs(lam_o)))


@given(
    p1=robot_params,
    p2=robot_params,
    th=st.tuples(angle, angle),
    be=st.tuples(angle, angle),
    nu=st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-2, 2)),
    u=st.lists(st.floats(-2, 2), min_size=4, max_size=4),
    friction=st.booleans(),
)
def test_plant_equals_independent_lagrange_multipliers(p1, p2, th, be, nu, u, friction):
    """MODEL.md §4 (minimal coordinates, ``ν̇`` and ``λ_i = J_x⁻ᵀ(Gu − f_r − M_r η̇)``)
    against the constrained Euler–Lagrange equations of all bodies in maximal
    coordinates, ``M q̈ + bias = Bu + Aᵀμ``, ``Aq̈ = −Ȧq̇``, solved with numpy (eqs.
    20–30): two different robots (castor mass, CoM offset, either sign of ``h``),
    wheel friction and saturation, an external wrench. Measured over 400 random draws,
    relative to max(1, largest entry): ν̇ 3.6e-14 (tolerance 1e-12), λ 1.5e-13
    (tolerance 3e-12; |λ| up to 1.9 kN, |Δλ| up to 2.7e-11 N)."""
    u = np.array(u).reshape(2, 2)
    oracle_check([p1, p2], rod(0.4, 2.0), friction, th, be, nu, u, [0.3, -0.2, 0.1])


@pytest.mark.parametrize(
    "payload", [regular_polygon(3, 0.5, 3.0), rigid_body(2.5, 0.2, [[-0.4, 0.1], [0.5, 0.0]])]
)
def test_plant_equals_independent_lagrange_multipliers_general_payload(payload):
    """As above for three robots on a triangle and an off-centre two-point body
    (``Σ a_i ≠ 0``), at random states (seeded)."""
    rng = np.random.default_rng(3)
    N = payload.n_robots
    robots = [nomad_scout(a=0.03 * i, castor_mass=0.3, castor_inertia=0.001) for i in range(N)]
    big = 0.0
    for _ in range(10):
        big = max(
            big,
            oracle_check(
                robots,
                payload,
                False,
                rng.uniform(-PI, PI, N),
                rng.uniform(-PI, PI, N),
                tuple(rng.uniform(-1, 1, 3)),
                rng.uniform(-2, 2, (N, 2)),
                rng.uniform(-1, 1, 3),
                phi=float(rng.uniform(-PI, PI)),
            ),
        )
    assert big > 1.0  # real joint forces were compared


def test_newton_on_object():
    P = paper_plant()
    s = state(P)
    u = jnp.array([[0.7, -0.1], [0.3, 0.9]])
    w = jnp.array([0.2, 0.4, -0.05])
    d, lam = P.dynamics(s, u, w)
    m, Io = P.payload.mass, P.payload.inertia
    np.testing.assert_allclose(m * d.nu[:2], lam.sum(0) + w[:2], atol=1e-12)
    moment = sum((E2 @ rot(s.phi) @ P.attachments[i]) @ lam[i] for i in range(2))
    np.testing.assert_allclose(Io * d.nu[2], moment + w[2], atol=1e-12)
    from pvfc.models import grasp_matrix

    W = grasp_matrix(P.payload, s.phi)
    np.testing.assert_allclose(
        W @ lam.reshape(-1) + w, [m * d.nu[0], m * d.nu[1], Io * d.nu[2]], atol=1e-12
    )


@pytest.mark.parametrize("N,payload", [(2, rod(0.4, 2.0)), (3, regular_polygon(3, 0.5, 3.0))])
def test_trajectories_agree_with_dae(N, payload):
    """Integrated trajectories of models/dae.py (Baumgarte-stabilised) and the minimal
    plant agree, and the DAE's joint constraints stay satisfied (same rb.* terms)."""
    P = Plant(nomad_scout(), payload)
    D = DAEPlant(P, baumgarte=20.0)
    th = jnp.linspace(0.5, 2.5, N)
    s0 = P.initial_state(
        xo=(0.2, 0.1), phi=0.3, theta=th, beta=jnp.full(N, 0.3), nu=(0.1, 0.05, 0.2)
    )

    def u_fn(t):
        return 0.3 * jnp.stack([jnp.sin(t + jnp.arange(N)), jnp.cos(2 * t - jnp.arange(N))], 1)

    dt, steps = 5e-4, 10000
    a = integrate(P.dynamics, s0, dt, steps, u_fn)
    b = integrate(D.dynamics, D.from_plant_state(s0), dt, steps, u_fn)
    np.testing.assert_allclose(a.xo, b.xo, atol=1e-6)
    np.testing.assert_allclose(a.phi, b.phi, atol=1e-6)
    np.testing.assert_allclose(a.theta, b.poses[:, :, 2], atol=1e-6)
    poses = jax.jit(jax.vmap(P.robot_poses))(a)
    np.testing.assert_allclose(poses[:, :, :2], b.poses[:, :, :2], atol=1e-6)
    assert float(jnp.max(jnp.abs(jax.jit(jax.vmap(D.constraint))(b)))) < 1e-8
    ke = jax.jit(jax.vmap(P.kinetic_energy))(a)
    assert float(jnp.abs(ke[-1] - ke[0])) > 1e-3  # torques did work


def test_castor_trails():
    P = paper_plant()
    s0 = state(P, theta=(PI / 2, PI / 2), phi=0.0, beta=(0.6, -0.8), nu=(0, 0, 0))
    fwd = integrate(P.dynamics, s0, 1e-3, 8000, lambda t: jnp.full((2, 2), 0.3))
    rev = integrate(P.dynamics, s0, 1e-3, 8000, lambda t: jnp.full((2, 2), -0.3))
    eta_f = P.velocities(jax.tree.map(lambda x: x[-1], fwd))
    eta_r = P.velocities(jax.tree.map(lambda x: x[-1], rev))
    assert float(eta_f[0, 0]) > 0.1 and float(eta_r[0, 0]) < -0.1
    wrap = lambda a: (a + PI) % (2 * PI) - PI  # noqa: E731
    np.testing.assert_allclose(wrap(fwd.beta[-1]), 0.0, atol=1e-3)
    np.testing.assert_allclose(np.abs(wrap(rev.beta[-1])), PI, atol=1e-3)


def test_rotating_the_world_rotates_the_trajectory():
    P = paper_plant()
    psi = 0.9
    s0 = state(P)
    R = rot(psi)
    s1 = s0._replace(
        xo=R @ s0.xo,
        phi=s0.phi + psi,
        theta=s0.theta + psi,
        nu=jnp.concatenate([R @ s0.nu[:2], s0.nu[2:]]),
    )
    u_fn = lambda t: jnp.array([[0.3, 0.1], [-0.2, 0.4 * jnp.sin(t)]])  # noqa: E731
    a = integrate(P.dynamics, s0, 1e-3, 3000, u_fn)
    b = integrate(P.dynamics, s1, 1e-3, 3000, u_fn)
    np.testing.assert_allclose(b.xo, a.xo @ R.T, atol=1e-10)
    np.testing.assert_allclose(b.phi, a.phi + psi, atol=1e-10)
    np.testing.assert_allclose(b.beta, a.beta, atol=1e-10)


def test_permuting_robots_permutes_outputs():
    r1, r2 = nomad_scout(), nomad_scout(m_b=18.0, I_b=0.3, h=0.12)
    att = np.array([[-0.4, 0.05], [0.4, -0.02]])
    P = Plant([r1, r2], rigid_body(2.0, 0.12, att))
    Q = Plant([r2, r1], rigid_body(2.0, 0.12, att[::-1]))
    s = state(P)
    sq = s._replace(theta=s.theta[::-1], beta=s.beta[::-1], wheels=s.wheels[::-1])
    u = jnp.array([[0.3, -0.5], [0.8, 0.1]])
    d, lam = P.dynamics(s, u)
    dq, lamq = Q.dynamics(sq, u[::-1])
    np.testing.assert_allclose(dq.nu, d.nu, atol=1e-12)
    np.testing.assert_allclose(lamq, lam[::-1], atol=1e-12)
    np.testing.assert_allclose(Q.robot_poses(sq), P.robot_poses(s)[::-1], atol=1e-12)


def test_three_robots_triangle_energy():
    P = Plant(nomad_scout(), regular_polygon(3, 0.5, 3.0))
    s0 = P.initial_state(xo=(0, 0), phi=0.2, theta=jnp.array([0.1, 2.0, 4.0]), nu=(0.1, -0.1, 0.3))
    traj = integrate(P.dynamics, s0, 5e-4, 10000, zero_u(3))
    ke = jax.jit(jax.vmap(P.kinetic_energy))(traj)
    assert float(jnp.max(jnp.abs(ke / ke[0] - 1))) < 1e-9


def test_jit_and_vmap():
    P = paper_plant()
    s = state(P)
    u = jnp.ones((5, 2, 2)) * jnp.arange(5.0)[:, None, None]
    d, lam = jax.jit(jax.vmap(P.dynamics, in_axes=(None, 0)))(s, u)
    assert d.nu.shape == (5, 3) and lam.shape == (5, 2, 2)
    _, lam2 = P.dynamics(s, u[3])
    np.testing.assert_allclose(lam[3], lam2, atol=1e-12)


@pytest.mark.parametrize(
    "make,match",
    [
        (lambda: RobotParams(h=0.0), r"robot\.h must be ≠ 0"),
        (lambda: RobotParams(m_b=-1.0), r"robot\.m_b must be > 0"),
        (lambda: RobotParams(I_b=0.0), r"robot\.I_b must be > 0"),
        (lambda: RobotParams(I_w=-0.1), r"robot\.I_w must be >= 0"),
        (lambda: rod(0.4, -2.0), r"payload\.mass must be > 0"),
        (lambda: rigid_body(2.0, 0.0, [[0, 0], [1, 0]]), r"payload\.inertia must be > 0"),
        (lambda: rigid_body(2.0, 0.1, [[0, 0]]), r"at least 2 robots"),
        (lambda: rigid_body(2.0, 0.1, [[0, 0], [0, 0]]), r"coincide"),
        (lambda: Plant([nomad_scout()] * 3, rod()), r"robots: 3 given for 2"),
    ],
)
def test_bad_input(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_robot_closed_forms():
    p = nomad_scout(a=0.05)
    th = 0.7
    J = rb.joint_jacobian(p, th)
    np.testing.assert_allclose(np.linalg.det(J), -p.h, atol=1e-14)
    np.testing.assert_allclose(rb.joint_jacobian_inv(p, th) @ J, np.eye(2), atol=1e-14)
    np.testing.assert_allclose(rb.input_matrix_inv(p) @ rb.input_matrix(p), np.eye(2), atol=1e-14)
    eta = jnp.array([0.3, -0.7])
    assert abs(float(eta @ rb.base_bias(p, eta))) < 1e-15
    # J̇_x η against automatic differentiation of J_x along θ̇ = ζ2
    Jdot = jax.jacfwd(lambda t: rb.joint_jacobian(p, t))(th) * eta[1]
    np.testing.assert_allclose(rb.joint_jacobian_dot_eta(p, th, eta), Jdot @ eta, atol=1e-14)
    np.testing.assert_allclose(rb.eta_from_wheel_rates(p, rb.wheel_rates(p, eta)), eta, atol=1e-14)
    # castor rate from the no-side-slip condition of the castor wheel
    q = jnp.array([0.1, 0.2, th, 0.4])
    qdot = jnp.array([*(eta[0] * rb.forward(th)), eta[1], float(rb.castor_rate(p, 0.4, eta))])
    _, cdot = jax.jvp(lambda qq: rb.castor_center(p, qq), (q,), (qdot,))
    rod_dir = -jnp.cos(0.4) * rb.forward(th) + jnp.sin(0.4) * rb.axle(th)
    assert abs(float((E2 @ rod_dir) @ cdot)) < 1e-14
