"""An MJCF model of the cooperative robots and their payload, generated from the parameters.

The topology is the paper's (MODEL.md §3–4) as a kinematic *tree*, so that nothing
needs a loop-closing equality and every passive joint is a real joint with a real
force sensor::

    world ── object (free joint, frame at its centre of mass)
               ├── robot 1 (ball joint at the attachment point a_1 = the passive joint)
               │     ├── right wheel (hinge, axis −g, torque motor)    sphere r_w at Q + b g
               │     ├── left wheel  (hinge, axis −g, torque motor)    sphere r_w at Q − b g
               │     ├── castor: frictionless sphere at L behind Q, or a swivel castor
               │     │   (steering hinge at L behind Q, wheel at offset d on its own axle)
               │     └── skid: frictionless sphere at L ahead of Q (pitch support)
               ├── robot 2 …
               └── …

Each robot's body frame has its origin at the passive joint ``p = Q − h f`` with
``x = g`` (the right-hand axle direction), ``y = f`` (forward) and ``z`` up (MODEL.md §3:
``f(θ) = (−sin θ, cos θ)``, ``g(θ) = (cos θ, sin θ)``), so the body's yaw is ``θ``.
The ball joint leaves the robot free in yaw about the object, as the paper's passive
joint, and in roll and pitch, which the wheels and the ground hold.

Mass properties are explicit (``inertiafromgeom="false"``): the body's inertial is
chosen so that the body *with its two wheels* has mass ``m_b``, centre of mass at
``Q + a f`` and yaw inertia ``I_b`` about it; each wheel's spin inertia about its axle
(body inertia plus the hinge's ``armature``, the reflected rotor) is ``I_w``. The
castor of the minimal model is massless and frictionless, so is the default castor
here; the skid ahead of the axle exists because the paper's robot (centre of mass on
the axle, ``a = 0``) would otherwise pitch over its wheels under a braking torque, a
3-D effect the planar model does not have. Wheels are spheres (MUJOCO.md: cylinders
chatter on a plane), with an elliptic friction cone and the ground's friction.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

from pvfc.models.payload import Payload
from pvfc.models.plant import PlantOptions, PlantState
from pvfc.models.robot import RobotParams

#: MuJoCo's integrators that :func:`mujoco.mj_step1`/``mj_step2`` support (RK4 is not)
INTEGRATORS = ("Euler", "implicit", "implicitfast")


@dataclass(frozen=True)
class MjcfOptions:
    """The MuJoCo-specific settings of the generated model (``plant.mujoco``).

    Attributes
    ----------
    timestep : MuJoCo step (s); the control period must be a whole number of them
    integrator : one of :data:`INTEGRATORS`
    iterations : constraint-solver iterations (Newton)
    tolerance : the solver's tolerance
    friction : the ground's sliding friction coefficient μ (wheel–ground contacts)
    solref : contact ``(timeconst, dampratio)`` of the wheel–ground contacts
    solimp : contact impedance ``(dmin, dmax, width, midpoint, power)``
    condim : contact dimensionality of the wheel–ground contacts (3: sliding friction)
    impratio : the friction-to-normal impedance ratio (elliptic cone)
    noslip_iterations : MuJoCo's no-slip post-solver iterations (0: off)
    castor : ``"sphere"`` (frictionless ball, the massless castor's β integrated from
        the robot's twist) or ``"swivel"`` (a steering hinge with a wheel on its axle,
        β measured)
    castor_radius : castor and skid sphere radius (m); ``None``: half the wheel radius
    joint_height : height of the passive joints and the object above the ground (m);
        ``None``: the largest wheel radius (the axle height)
    """

    timestep: float = 0.001
    integrator: str = "implicitfast"
    iterations: int = 50
    tolerance: float = 1e-10
    friction: float = 1.0
    solref: tuple[float, float] = (0.004, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.99, 0.999, 0.0005, 0.5, 2.0)
    condim: int = 3
    impratio: float = 10.0
    noslip_iterations: int = 0
    castor: str = "sphere"
    castor_radius: float | None = None
    joint_height: float | None = None

    def __post_init__(self):
        if self.integrator not in INTEGRATORS:
            raise ValueError(
                f"plant.mujoco.integrator must be one of {INTEGRATORS}, got {self.integrator!r} "
                "(the driver splits each step with mj_step1/mj_step2, which RK4 does not support)"
            )
        if self.castor not in ("sphere", "swivel"):
            raise ValueError(
                f"plant.mujoco.castor must be 'sphere' or 'swivel', got {self.castor!r}"
            )
        if self.condim not in (1, 3, 4, 6):
            raise ValueError(f"plant.mujoco.condim must be 1, 3, 4 or 6, got {self.condim!r}")
        if not self.timestep > 0:
            raise ValueError(f"plant.mujoco.timestep must be > 0 s, got {self.timestep!r}")


@dataclass(frozen=True)
class RobotInertials:
    """The explicit mass properties of one robot's bodies (robot frame, origin at the pin).

    Attributes
    ----------
    body_mass, body_pos, body_inertia : the chassis (kg; m; diagonal kg m² about its CoM)
    wheel_mass, wheel_inertia : each wheel body (kg; diagonal kg m², spin axis first)
    armature : added spin inertia of each wheel hinge (kg m²)
    """

    body_mass: float
    body_pos: tuple[float, float, float]
    body_inertia: tuple[float, float, float]
    wheel_mass: float
    wheel_inertia: tuple[float, float, float]
    armature: float


def robot_inertials(p: RobotParams, z_axle: float = 0.0) -> RobotInertials:
    """Chassis and wheel inertials such that chassis + wheels have ``m_b``, the centre of
    mass at ``Q + a f`` and yaw inertia ``I_b`` about it, and each wheel spins with ``I_w``.

    The wheels get a small mass (1 % of ``m_b``, less if the yaw inertia would not
    allow it) because MuJoCo needs one on a moving body; the chassis is compensated
    exactly, so the totals are those of :class:`RobotParams`.

    Parameters
    ----------
    p
        The robot's parameters (concrete floats).
    z_axle
        The axle's height in the robot frame (m), where the wheels' centres are.
    """
    m_b, I_b, a, b, h, r = (float(p.m_b), float(p.I_b), float(p.a), float(p.b), float(p.h),
                            float(p.r_w))  # fmt: skip
    I_w = float(p.I_w)
    m_w = min(0.01 * m_b, 0.05 * I_b / (b**2 + a**2 + r**2))
    # a disc-like wheel: spin ≤ I_w (the rest is armature), transverse 0.3 m r²
    spin = max(min(I_w, 0.5 * m_w * r**2), 1e-7)
    trans = 0.3 * m_w * r**2
    m_c = m_b - 2.0 * m_w
    y_com = h + a  # the robot's centre of mass Q + a f, Q = (0, h)
    y_body = (m_b * y_com - 2.0 * m_w * h) / m_c
    I_zz = I_b - m_c * (y_body - y_com) ** 2 - 2.0 * (trans + m_w * (b**2 + a**2))
    if not I_zz > 0:
        raise ValueError(f"robot: I_b = {I_b:g} kg m² is too small for the wheel layout")
    return RobotInertials(
        body_mass=m_c,
        body_pos=(0.0, y_body, z_axle),
        body_inertia=(I_b, I_b, I_zz),
        wheel_mass=m_w,
        wheel_inertia=(spin, trans, trans),
        armature=max(I_w - spin, 0.0),
    )


def _f(x: float) -> str:
    return f"{float(x):.12g}"


def _v(*xs) -> str:
    return " ".join(_f(x) for x in xs)


def _yaw_quat(angle: float) -> str:
    return _v(np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2))


def _payload_geom(payload: Payload, shape: str) -> list[str]:
    """Visual geoms of the payload (no collisions, no mass: the inertial is explicit)."""
    a = np.asarray(payload.attachments, dtype=float)
    vis = 'contype="0" conaffinity="0" group="1" rgba="0.85 0.6 0.2 1"'
    if shape == "rod" and a.shape[0] == 2:
        p, q = a
        return [
            f'<geom type="capsule" size="0.012" fromto="{_v(p[0], p[1], 0, q[0], q[1], 0)}" {vis}/>'
        ]
    out = []
    for i in range(a.shape[0]):
        p, q = a[i], a[(i + 1) % a.shape[0]]
        if a.shape[0] == 2 and i == 1:
            break
        out.append(
            f'<geom type="capsule" size="0.012" fromto="{_v(p[0], p[1], 0, q[0], q[1], 0)}" {vis}/>'
        )
    out.append(f'<geom type="sphere" size="0.02" {vis}/>')
    return out


def yaw_quat(a: float) -> np.ndarray:
    """MuJoCo's quaternion ``(w, x, y, z)`` of a rotation by ``a`` (rad) about ``z``.

    Parameters
    ----------
    a : float
        The yaw angle.

    Returns
    -------
    (4,) ndarray
    """
    return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)])


def generate_mjcf(
    robots: list[RobotParams],
    payload: Payload,
    *,
    options: MjcfOptions | None = None,
    plant_options: PlantOptions | None = None,
    initial: PlantState | None = None,
    shape: str = "rigid_body",
    name: str = "pvfc",
) -> str:
    """The MJCF (XML) of ``robots`` carrying ``payload``, placed at ``initial``.

    Parameters
    ----------
    robots
        One :class:`RobotParams` per attachment point (concrete values).
    payload
        The payload: mass, yaw inertia, attachment points (object frame, about its CoM).
    options
        :class:`MjcfOptions` (default values if ``None``).
    plant_options
        The wheels' viscous friction (hinge ``damping``), Coulomb friction
        (``frictionloss``, MuJoCo's exact Coulomb law, not the minimal plant's tanh
        smoothing) and the torque limit (the motors' ``ctrlrange``).
    initial
        Where the model's reference configuration puts everything (object pose, headings,
        castor angles); default: the object at the origin, every ``θ_i = φ``.
    shape
        ``"rod"`` draws a rod, anything else a plate outline (visual only).
    name
        The model's name.

    Returns
    -------
    str
        The XML text; :func:`mujoco.MjModel.from_xml_string` compiles it.
    """
    opt = options or MjcfOptions()
    po = plant_options or PlantOptions()
    N = payload.n_robots
    if len(robots) != N:
        raise ValueError(f"robots: {len(robots)} given for {N} attachment points")
    swivel = opt.castor == "swivel"
    for i, p in enumerate(robots):
        if not swivel and (float(p.castor_mass) > 0 or float(p.castor_inertia) > 0):
            raise ValueError(
                f"robots (robot {i}): a castor with mass needs plant.mujoco.castor = swivel"
            )
    z0 = opt.joint_height if opt.joint_height is not None else max(float(p.r_w) for p in robots)
    a = np.asarray(payload.attachments, dtype=float)
    if initial is None:
        xo, phi, theta, beta = np.zeros(2), 0.0, np.zeros(N), np.zeros(N)
    else:
        xo = np.asarray(initial.xo, dtype=float)
        phi = float(initial.phi)
        theta = np.asarray(initial.theta, dtype=float)
        beta = np.asarray(initial.beta, dtype=float)
    mu = opt.friction
    contact = (
        f'condim="{opt.condim}" friction="{_v(mu, 0.005, 0.0001)}" '
        f'solref="{_v(*opt.solref)}" solimp="{_v(*opt.solimp)}"'
    )
    # frictionless supports: priority 1 so that their condim = 1 wins over the ground's
    support = (
        'condim="1" friction="0 0 0" priority="1" '
        f'solref="{_v(*opt.solref)}" solimp="{_v(*opt.solimp)}"'
    )
    limited = np.isfinite(float(po.torque_limit))
    lim = float(po.torque_limit) if limited else 0.0

    L: list[str] = []
    L.append(f"<mujoco model={quoteattr(name)}>")
    L.append('  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>')
    L.append(
        f'  <option timestep="{_f(opt.timestep)}" integrator="{opt.integrator}" solver="Newton" '
        f'iterations="{opt.iterations}" tolerance="{_f(opt.tolerance)}" cone="elliptic" '
        f'impratio="{_f(opt.impratio)}" noslip_iterations="{opt.noslip_iterations}" '
        'gravity="0 0 -9.81"/>'
    )
    L.append('  <visual><global offwidth="1280" offheight="720"/></visual>')
    L.append("  <asset>")
    L.append(
        '    <texture name="grid" type="2d" builtin="checker" rgb1=".92 .92 .92" '
        'rgb2=".82 .82 .82" width="512" height="512"/>'
    )
    L.append('    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0"/>')
    L.append("  </asset>")
    L.append("  <worldbody>")
    L.append('    <light pos="0 0 6" dir="0 0 -1" directional="true"/>')
    L.append(
        f'    <geom name="ground" type="plane" size="0 0 1" material="grid" contype="0" '
        f'conaffinity="1" {contact}/>'
    )
    L.append(f'    <body name="object" pos="{_v(xo[0], xo[1], z0)}" quat="{_yaw_quat(phi)}">')
    L.append('      <freejoint name="object"/>')
    m, Io = float(payload.mass), float(payload.inertia)
    L.append(
        f'      <inertial pos="0 0 0" mass="{_f(m)}" diaginertia="{_v(0.6 * Io, 0.6 * Io, Io)}"/>'
    )
    L.append('      <site name="object_com" pos="0 0 0" size="0.01"/>')
    for g in _payload_geom(payload, shape):
        L.append("      " + g)
    for i, p in enumerate(robots):
        r = f"robot{i + 1}"
        r_w, b, h, Lc, d = (float(p.r_w), float(p.b), float(p.h), float(p.L), float(p.d))
        z_ax = r_w - z0  # axle height in the robot frame
        rc = opt.castor_radius if opt.castor_radius is not None else 0.5 * r_w
        zc = -z0 + rc
        inn = robot_inertials(p, z_ax)
        L.append(
            f'      <body name="{r}" pos="{_v(a[i, 0], a[i, 1], 0)}" '
            f'quat="{_yaw_quat(float(theta[i]) - phi)}">'
        )
        L.append(f'        <joint name="{r}_pin" type="ball"/>')
        L.append(
            f'        <inertial pos="{_v(*inn.body_pos)}" mass="{_f(inn.body_mass)}" '
            f'diaginertia="{_v(*inn.body_inertia)}"/>'
        )
        L.append(f'        <site name="{r}_pin" pos="0 0 0" size="0.015"/>')
        L.append(f'        <site name="{r}_Q" pos="{_v(0, h, z_ax)}" size="0.01"/>')
        L.append(
            f'        <geom type="box" size="{_v(b - 0.02, 0.8 * Lc + 0.03, 0.03)}" '
            f'pos="{_v(0, h, z_ax + 0.05)}" contype="0" conaffinity="0" group="1" '
            'rgba="0.3 0.4 0.7 1"/>'
        )
        for side, sx in (("R", b), ("L", -b)):
            L.append(f'        <body name="{r}_wheel_{side}" pos="{_v(sx, h, z_ax)}">')
            # axis −g: a positive angle rolls the robot forward (MODEL.md §3)
            extra = ""
            if float(po.viscous) > 0:
                extra += f' damping="{_f(po.viscous)}"'
            if float(po.coulomb) > 0:
                extra += f' frictionloss="{_f(po.coulomb)}"'
            L.append(
                f'          <joint name="{r}_wheel_{side}" type="hinge" axis="-1 0 0" '
                f'armature="{_f(inn.armature)}"{extra}/>'
            )
            L.append(
                f'          <inertial pos="0 0 0" mass="{_f(inn.wheel_mass)}" '
                f'diaginertia="{_v(*inn.wheel_inertia)}"/>'
            )
            L.append(
                f'          <geom name="{r}_wheel_{side}" type="sphere" size="{_f(r_w)}" '
                f'contype="1" conaffinity="0" {contact} rgba="0.15 0.15 0.15 1"/>'
            )
            L.append("        </body>")
        L.append(
            f'        <geom name="{r}_skid" type="sphere" size="{_f(rc)}" '
            f'pos="{_v(0, h + Lc, zc)}" contype="1" conaffinity="0" {support} rgba=".5 .5 .5 1"/>'
        )
        if swivel:
            mc = max(float(p.castor_mass), 1e-3 * float(p.m_b))
            Ic = max(float(p.castor_inertia), 0.5 * mc * rc**2)
            L.append(
                f'        <body name="{r}_castor" pos="{_v(0, h - Lc, zc)}" '
                f'quat="{_yaw_quat(float(beta[i]))}">'
            )
            L.append(f'          <joint name="{r}_castor" type="hinge" axis="0 0 1"/>')
            L.append(
                f'          <inertial pos="{_v(0, -d, 0)}" mass="{_f(mc)}" '
                f'diaginertia="{_v(Ic, Ic, Ic)}"/>'
            )
            L.append(f'          <body name="{r}_castor_wheel" pos="{_v(0, -d, 0)}">')
            L.append(f'            <joint name="{r}_castor_wheel" type="hinge" axis="-1 0 0"/>')
            L.append(
                f'            <inertial pos="0 0 0" mass="{_f(1e-3 * float(p.m_b))}" '
                f'diaginertia="{_v(*(1e-3 * float(p.m_b) * rc**2 * np.array([0.5, 0.3, 0.3])))}"/>'
            )
            L.append(
                f'            <geom name="{r}_castor_wheel" type="sphere" size="{_f(rc)}" '
                f'contype="1" conaffinity="0" {contact} rgba=".5 .5 .5 1"/>'
            )
            L.append("          </body>")
            L.append("        </body>")
        else:
            L.append(
                f'        <geom name="{r}_castor" type="sphere" size="{_f(rc)}" '
                f'pos="{_v(0, h - Lc, zc)}" contype="1" conaffinity="0" {support} '
                'rgba=".5 .5 .5 1"/>'
            )
        L.append("      </body>")
    L.append("    </body>")
    L.append("  </worldbody>")
    L.append("  <actuator>")
    for i in range(N):
        r = f"robot{i + 1}"
        for side in ("R", "L"):
            rng = (
                f' ctrlrange="{_v(-lim, lim)}" ctrllimited="true"'
                if limited
                else ' ctrllimited="false"'
            )
            L.append(f'    <motor name="{r}_wheel_{side}" joint="{r}_wheel_{side}" gear="1"{rng}/>')
    L.append("  </actuator>")
    L.append("  <sensor>")
    L.extend("    " + s for s in sensor_elements(N, swivel))
    L.append("  </sensor>")
    L.append("</mujoco>")
    return "\n".join(L) + "\n"


def sensor_elements(n: int, swivel: bool) -> list[str]:
    """The sensors, in the order of ``sensordata`` (what ``pvfc.plants.mujoco.SensorIndex``
    reads).

    Per robot: the axle midpoint ``Q`` (position, linear velocity, world), the body's
    x axis ``g`` (its heading), its angular velocity (world), the wheel angles and
    rates, the castor angle and rate (swivel castor), and the force sensor at the
    passive joint (site frame = robot frame). The object: position, x axis, linear and
    angular velocity and acceleration of its centre of mass (world).

    Parameters
    ----------
    n
        Number of robots.
    swivel
        Swivel castors (their angle and rate are sensed too).
    """
    out = []
    for i in range(n):
        r = f"robot{i + 1}"
        out += [
            f'<framepos name="{r}_Q_pos" objtype="site" objname="{r}_Q"/>',
            f'<framexaxis name="{r}_xaxis" objtype="body" objname="{r}"/>',
            f'<framelinvel name="{r}_Q_vel" objtype="site" objname="{r}_Q"/>',
            f'<frameangvel name="{r}_angvel" objtype="body" objname="{r}"/>',
            f'<jointpos name="{r}_wheel_R_pos" joint="{r}_wheel_R"/>',
            f'<jointpos name="{r}_wheel_L_pos" joint="{r}_wheel_L"/>',
            f'<jointvel name="{r}_wheel_R_vel" joint="{r}_wheel_R"/>',
            f'<jointvel name="{r}_wheel_L_vel" joint="{r}_wheel_L"/>',
        ]
        if swivel:
            out += [
                f'<jointpos name="{r}_castor_pos" joint="{r}_castor"/>',
                f'<jointvel name="{r}_castor_vel" joint="{r}_castor"/>',
            ]
        out.append(f'<force name="{r}_force" site="{r}_pin"/>')
    out += [
        '<framepos name="object_pos" objtype="site" objname="object_com"/>',
        '<framexaxis name="object_xaxis" objtype="body" objname="object"/>',
        '<framelinvel name="object_vel" objtype="site" objname="object_com"/>',
        '<frameangvel name="object_angvel" objtype="body" objname="object"/>',
        '<framelinacc name="object_acc" objtype="site" objname="object_com"/>',
        '<frameangacc name="object_angacc" objtype="body" objname="object"/>',
    ]
    return out
