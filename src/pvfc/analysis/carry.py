"""The carry of the sampled loop as a flat state vector, and the symmetries that act on it.

The analysis linearises :meth:`pvfc.sim.loop.ClosedLoop.step` over every continuous
state the loop carries from one period to the next: the plant
(:class:`~pvfc.plants.minimal.MinimalState`: configuration, twist, wheel angles, the two
work integrals and the joint forces and acceleration last evaluated), the analog force
filters, the sensors (:class:`~pvfc.sensors.suite.SensorState`: dead-reckoned poses,
previous encoder readings, the φ observer's ``z`` and previous sample) and the
controller's flywheels. The discrete flags (the divergence check's health, the observer's
``started``) and the environment's state are held, not linearised: the analysis requires
a loop without disturbances, whose environment state is inert.

The circle field and everything in the loop are invariant under a rotation of the world
about the field's centre. :func:`rotate` is that action on the carry: positions and
world-frame vectors rotate, world-frame angles shift (object angle, headings, the
heading estimates, the observer's previous sample), the observer's ``z = ŵ − Lφ`` shifts
by ``−Lψ`` (its estimate ``ŵ`` is unchanged), and body-frame quantities (castor angles,
the force filters in the robot frame, flywheels) stay. The wheel angles and the work
integrals are cyclic: nothing depends on their values, only on the wheels' increments
since the last encoder reading, so shifting a wheel angle together with its previous
reading, or a work integral, is a symmetry too.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.linalg import rot
from pvfc.plants.minimal import MinimalState
from pvfc.sensors.suite import SensorState
from pvfc.sim.loop import Carry

Array = jax.Array

#: state groups in the order of the flat vector: (name, where it lives, what it is)
GROUPS = (
    ("object position", "plant.q.xo", "x_o (m)"),
    ("object angle", "plant.q.phi", "φ (rad)"),
    ("robot headings", "plant.q.theta", "θ_i (rad)"),
    ("castor angles", "plant.q.beta", "β_i (rad)"),
    ("wheel angles", "plant.q.wheels", "ϕ_R, ϕ_L (rad)"),
    ("object twist", "plant.q.nu", "ẋ_o, ẏ_o (m/s), φ̇ (rad/s)"),
    ("work integrals", "plant.work", "environment and actuator work (J)"),
    ("joint forces", "plant.force", "λ_i at the last step's start (N)"),
    ("object acceleration", "plant.accel", "ν̇ at the last step's start"),
    ("force filters", "analog", "filtered λ_i in the robot frame (N)"),
    ("pose estimates", "sensors.pose_hat", "dead-reckoned (x, y, θ)_i"),
    ("encoder readings", "sensors.enc_prev", "previous wheel readings (rad)"),
    ("observer", "sensors.observer", "z = ŵ − Lφ and the previous φ sample"),
    ("flywheels", "controller", "q̇_F,i"),
)


@dataclass(frozen=True)
class Layout:
    """Where each state group sits in the flat vector of one loop's carry.

    Attributes
    ----------
    slices : group name → ``slice`` into the flat vector
    size : length of the flat vector
    n : number of robots
    filters : whether the loop has analog force filters
    """

    slices: dict
    size: int
    n: int
    filters: bool

    def labels(self) -> list[str]:
        """The group of every entry of the flat vector."""
        out = [""] * self.size
        for name, sl in self.slices.items():
            for i in range(sl.start, sl.stop):
                out[i] = name
        return out

    def index(self, group: str, offset: int = 0) -> int:
        """The flat index of entry ``offset`` of ``group``.

        Parameters
        ----------
        group : str
            A state group's name (a key of :attr:`slices`; the names of :data:`GROUPS`).
        offset : int, default 0
            The entry's position within the group.

        Returns
        -------
        int
            Its index into the flat vector.
        """
        return self.slices[group].start + offset


def _pieces(c: Carry) -> list[tuple[str, Array]]:
    """The carry's continuous states, in :data:`GROUPS` order (one array per group)."""
    q = c.plant.q
    ob = c.sensors.observer
    pieces = [
        ("object position", q.xo), ("object angle", q.phi[None]), ("robot headings", q.theta),
        ("castor angles", q.beta), ("wheel angles", q.wheels.reshape(-1)),
        ("object twist", q.nu), ("work integrals", c.plant.work),
        ("joint forces", c.plant.force.reshape(-1)), ("object acceleration", c.plant.accel),
    ]  # fmt: skip
    if c.analog is not None:
        pieces.append(("force filters", c.analog.reshape(-1)))
    pieces += [
        ("pose estimates", c.sensors.pose_hat.reshape(-1)),
        ("encoder readings", c.sensors.enc_prev.reshape(-1)),
        ("observer", jnp.concatenate([ob.z.reshape(-1), ob.phi_prev])),
        ("flywheels", jnp.atleast_1d(c.controller)),
    ]
    return pieces


def check_supported(c: Carry) -> None:
    """Raise ``TypeError`` unless the carry's parts are those this module knows.

    The symmetry actions below are written for :class:`MinimalState`,
    :class:`SensorState` and a controller whose state is its flywheel velocities.

    Parameters
    ----------
    c
        The carry.
    """
    if not isinstance(c.plant, MinimalState):
        raise TypeError(
            f"the analysis knows the MinimalPlant's state, got {type(c.plant).__name__}"
        )
    if not isinstance(c.sensors, SensorState):
        raise TypeError(
            f"the analysis knows the SensorSuite's state, got {type(c.sensors).__name__}"
        )
    if not isinstance(c.controller, jax.Array | np.ndarray):
        raise TypeError(
            "the analysis needs a controller whose state is its flywheel velocities "
            f"(an array), got {type(c.controller).__name__}"
        )


def layout_of(c: Carry) -> Layout:
    """The :class:`Layout` of a carry (concrete or abstract).

    Parameters
    ----------
    c
        The carry.
    """
    check_supported(c)
    slices, i = {}, 0
    for name, a in _pieces(c):
        n = int(np.prod(np.shape(a)))
        slices[name] = slice(i, i + n)
        i += n
    return Layout(slices, i, int(np.shape(c.plant.q.theta)[0]), c.analog is not None)


def flatten(c: Carry) -> Array:
    """The carry's continuous states as one vector (:data:`GROUPS` order).

    Parameters
    ----------
    c
        The carry.
    """
    return jnp.concatenate([jnp.ravel(a) for _, a in _pieces(c)])


def unflatten(v: Array, template: Carry) -> Carry:
    """The carry with the continuous states of ``v``; the discrete ones (health,
    the observer's ``started``) and the environment's state from ``template``.

    Parameters
    ----------
    v
        The flat vector (:func:`flatten`).
    template
        A carry of the same loop.
    """
    lay = layout_of(template)
    N = lay.n

    def get(name):
        return v[lay.slices[name]]

    q = template.plant.q._replace(
        xo=get("object position"),
        phi=get("object angle")[0],
        theta=get("robot headings"),
        beta=get("castor angles"),
        wheels=get("wheel angles").reshape(N, 2),
        nu=get("object twist"),
    )
    plant = template.plant._replace(
        q=q,
        work=get("work integrals"),
        force=get("joint forces").reshape(N, 2),
        accel=get("object acceleration"),
    )
    analog = get("force filters").reshape(N, 2) if lay.filters else None
    obs = get("observer")
    sensors = template.sensors._replace(
        pose_hat=get("pose estimates").reshape(N, 3),
        enc_prev=get("encoder readings").reshape(N, 2),
        observer=template.sensors.observer._replace(
            z=obs[: 2 * N].reshape(N, 2), phi_prev=obs[2 * N :]
        ),
    )
    fly = get("flywheels").reshape(np.shape(template.controller))
    return template._replace(plant=plant, analog=analog, sensors=sensors, controller=fly)


def rotate(c: Carry, psi, center, gains) -> Carry:
    """The carry of the world rotated by ``psi`` about ``center`` (module notes).

    Parameters
    ----------
    c
        The carry.
    psi
        The angle (rad).
    center
        (2,) the field's centre.
    gains
        (2,) the observer's ``L`` (zeros without an observer: its ``z`` is unused).
    """
    center = jnp.asarray(center)
    R = rot(psi)
    q = c.plant.q

    def about(p):  # positions (…, 2) about the centre
        return center + (p - center) @ R.T

    q = q._replace(
        xo=about(q.xo),
        phi=q.phi + psi,
        theta=q.theta + psi,
        nu=jnp.concatenate([R @ q.nu[:2], q.nu[2:]]),
    )
    plant = c.plant._replace(
        q=q,
        force=c.plant.force @ R.T,
        accel=jnp.concatenate([R @ c.plant.accel[:2], c.plant.accel[2:]]),
    )
    ph = c.sensors.pose_hat
    ob = c.sensors.observer
    sensors = c.sensors._replace(
        pose_hat=jnp.concatenate([about(ph[:, :2]), ph[:, 2:] + psi], axis=1),
        observer=ob._replace(z=ob.z - jnp.asarray(gains) * psi, phi_prev=ob.phi_prev + psi),
    )
    return c._replace(plant=plant, sensors=sensors)


def rotate_estimates(c: Carry, psi, center, gains) -> Carry:
    """Only the robots' estimates rotated by ``psi`` (the dead-reckoned poses and what
    the heading estimate feeds: the observer); the true state unchanged.

    Parameters
    ----------
    c, psi, center, gains
        As for :func:`rotate`.
    """
    full = rotate(c, psi, center, gains)
    return c._replace(sensors=full.sensors)


def polar_angle(c: Carry, center) -> Array:
    """The object's polar angle about ``center`` (rad).

    Parameters
    ----------
    c
        The carry.
    center
        (2,) the field's centre.
    """
    r = c.plant.q.xo - jnp.asarray(center)
    return jnp.arctan2(r[1], r[0])


def to_slice(c: Carry, center, gains) -> Carry:
    """The carry on the slice: rotated so that the object lies on the ray ``ψ = 0`` from
    the centre, wheel angles zero (their previous readings shifted with them), work zero.

    Parameters
    ----------
    c
        The carry.
    center
        (2,) the field's centre.
    gains
        (2,) the observer's ``L``.
    """
    c = rotate(c, -polar_angle(c, center), center, gains)
    w = c.plant.q.wheels
    plant = c.plant._replace(
        q=c.plant.q._replace(wheels=jnp.zeros_like(w)), work=jnp.zeros_like(c.plant.work)
    )
    sensors = c.sensors._replace(enc_prev=c.sensors.enc_prev - w)
    return c._replace(plant=plant, sensors=sensors)


def reduced_indices(lay: Layout) -> np.ndarray:
    """Flat indices kept in the reduced vector: all but the object's ``y`` (zero on the
    slice), the wheel angles and the work integrals (zero after the cyclic shift).

    Parameters
    ----------
    lay
        The carry's :class:`Layout`.
    """
    drop = {lay.index("object position", 1)}
    for g in ("wheel angles", "work integrals"):
        drop |= set(range(lay.slices[g].start, lay.slices[g].stop))
    return np.array([i for i in range(lay.size) if i not in drop])


def generators(c: Carry, center, gains) -> dict[str, np.ndarray]:
    """Tangent vectors of the exact symmetries at the carry ``c`` (flat coordinates):
    the rotation about the centre, each wheel-angle shift (with its previous reading)
    and each work integral.

    Parameters
    ----------
    c
        The carry (the point the tangents are taken at).
    center
        (2,) the field's centre.
    gains
        (2,) the observer's ``L``.
    """
    lay = layout_of(c)
    _, g = jax.jvp(lambda s: flatten(rotate(c, s, center, gains)), (0.0,), (1.0,))
    out = {"rotation along the circle": np.asarray(g)[:, None]}
    wheels = np.zeros((lay.size, 2 * lay.n))
    for j in range(2 * lay.n):
        wheels[lay.index("wheel angles", j), j] = 1.0
        wheels[lay.index("encoder readings", j), j] = 1.0
    out["wheel angles"] = wheels
    work = np.zeros((lay.size, 2))
    for j in range(2):
        work[lay.index("work integrals", j), j] = 1.0
    out["work integrals"] = work
    return out


#: the groups renamed in :func:`error_coordinates`
ERROR_NAMES = {
    "pose estimates": "pose-estimate errors",
    "encoder readings": "encoder increments",
    "observer": "observer (at the true φ)",
}


def error_coordinates(c: Carry, truth_fn, gains) -> Array:
    """The flat state with the estimates expressed against the truth (for participation).

    A perturbation of the true pose moves the dead-reckoned estimate with it on the next
    samples, so in raw coordinates every mode of the object shows up in the estimates
    too. In these coordinates the dead-reckoned poses are replaced by their errors
    ``p̂_i − p_i``, the previous encoder readings by ``ϕ_prev − ϕ`` (minus the last
    increment), and the observer's ``z`` by ``z + Lφ`` (its estimate at the true φ) and
    its previous sample by ``φ_prev − φ``. The map is triangular with unit diagonal, so
    it is invertible and the eigenvalues are unchanged.

    Parameters
    ----------
    c
        The carry.
    truth_fn
        ``state -> Truth`` of the plant (its true robot poses).
    gains
        (2,) the observer's ``L``.
    """
    q = c.plant.q
    poses = truth_fn(c.plant).robot_pose
    ob = c.sensors.observer
    sensors = c.sensors._replace(
        pose_hat=c.sensors.pose_hat - poses,
        enc_prev=c.sensors.enc_prev - q.wheels,
        observer=ob._replace(z=ob.z + jnp.asarray(gains) * q.phi, phi_prev=ob.phi_prev - q.phi),
    )
    return flatten(c._replace(sensors=sensors))
