"""MuJoCo as a second, independent plant: contact physics, real wheel slip.

The model is generated from the parameters by :mod:`pvfc.plants.mjcf` (a kinematic
tree: object on a free joint, each robot on a ball joint at its passive joint, wheels
on hinges rolling on spheres). MuJoCo cannot be traced by JAX, so this plant *steps
itself*: :class:`pvfc.sim.driver.Driver` calls, once per control period,

1. :meth:`MujocoPlant.advance` (Python): the period's torques and external wrench are
   applied (held), ``mj_step2`` finishes the step begun at the period's start, the
   remaining ``mj_step`` substeps run, and ``mj_step1`` computes the position and
   velocity stages at the next period's start. It returns that observation (the raw
   ``sensordata``) and the records of the period's substeps (``sensordata`` after each
   step: the values at the step's start, the force sensors under the torques held);
2. the compiled period map, in which :meth:`MujocoPlant.absorb` turns those records
   into the plant's traced state and the :class:`~pvfc.parts.Truth`, and integrates the
   analog sensor filters over the substeps.

Conventions as in :class:`pvfc.plants.MinimalPlant`: ``truth.joint_force`` is ``λ_i``,
the force robot ``i`` applies to the object (world frame), at the start of the last
period under the torques then applied (the MuJoCo force sensor at the passive joint
reads the force of the object on the robot's subtree, in the robot's frame: ``λ_i`` is
minus that, rotated by the heading); ``object_accel`` likewise.

Where the JAX side integrates over a period's substeps (MuJoCo steps of length ``h``):

* the analog filters ``ẏ = rate(y, truth)``: one RK4 step per MuJoCo step with the
  truth (the force) held at its value at that step's start. For the first-order force
  filter this is the exact zero-order-hold solution up to ``(ω_f h)⁵/120`` (≈ 1e-12 at
  ``ω_f = 10``, ``h = 1 ms``);
* the sphere castor's angle ``β`` (the minimal model's massless castor, eq. 12) by RK4
  with the robot's twist held per step (the swivel castor's ``β`` is measured);
* the work integrals (environment, actuators) by the trapezoidal rule over the steps.

The external wrench (disturbances) is evaluated at the period's start and held over the
period (MuJoCo's ``xfrc_applied``), where the minimal plant evaluates it at every RK
stage.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.integrators import RK4
from pvfc.linalg import cos, sin
from pvfc.models import robot as rb
from pvfc.models.payload import Payload
from pvfc.models.plant import Plant, PlantOptions, PlantState
from pvfc.params import is_concrete
from pvfc.parts import Truth
from pvfc.plants import native
from pvfc.plants.minimal import PlantParams
from pvfc.plants.mjcf import MjcfOptions, generate_mjcf, yaw_quat

Array = jax.Array

#: the divergence reason's note when MuJoCo reset an unstable step
_UNSTABLE = "MuJoCo reported an unstable simulation (bad qacc/qpos/qvel)"


def _wrap(a):
    return jnp.mod(a + jnp.pi, 2.0 * jnp.pi) - jnp.pi


class SensorIndex(NamedTuple):
    """Where each signal sits in ``sensordata`` (integer index arrays, static).

    Per robot (leading axis N): ``Q_pos`` (3), ``xaxis`` (3), ``Q_vel`` (3), ``angvel``
    (3), ``wheel_pos`` (2), ``wheel_vel`` (2), ``castor_pos``/``castor_vel`` (1, or
    empty without a swivel castor), ``force`` (3). The object: ``o_pos``, ``o_xaxis``,
    ``o_vel``, ``o_angvel``, ``o_acc``, ``o_angacc`` (3 each).

    Attributes
    ----------
    Q_pos, xaxis, Q_vel, angvel : (N, 3) ndarray of int
        Each robot's point ``Q`` position (m), body x axis (unit), velocity of ``Q``
        (m/s) and angular velocity (rad/s), world frame.
    wheel_pos, wheel_vel : (N, 2) ndarray of int
        Right and left wheel angles (rad) and rates (rad/s).
    castor_pos, castor_vel : (N, 1) or (N, 0) ndarray of int
        Swivel castor angle (rad) and rate (rad/s); empty for a sphere castor.
    force : (N, 3) ndarray of int
        Force of the robot's attachment (N), robot frame.
    o_pos, o_xaxis, o_vel, o_angvel, o_acc, o_angacc : (3,) ndarray of int
        The object's position (m), x axis (unit), velocity (m/s), angular velocity
        (rad/s), linear acceleration (m/s²) and angular acceleration (rad/s²).
    """

    Q_pos: np.ndarray
    xaxis: np.ndarray
    Q_vel: np.ndarray
    angvel: np.ndarray
    wheel_pos: np.ndarray
    wheel_vel: np.ndarray
    castor_pos: np.ndarray
    castor_vel: np.ndarray
    force: np.ndarray
    o_pos: np.ndarray
    o_xaxis: np.ndarray
    o_vel: np.ndarray
    o_angvel: np.ndarray
    o_acc: np.ndarray
    o_angacc: np.ndarray


def sensor_index(model, n: int, swivel: bool) -> SensorIndex:
    """The :class:`SensorIndex` of a compiled model.

    Parameters
    ----------
    model
        The ``mujoco.MjModel`` of :func:`pvfc.plants.mjcf.generate_mjcf`.
    n
        Its number of robots.
    swivel
        Whether its castors are swivel castors (with angle sensors).
    """

    def rng(name):
        s = model.sensor(name)
        a = int(model.sensor_adr[s.id])
        return np.arange(a, a + int(model.sensor_dim[s.id]))

    def per(fmt):
        return np.stack([rng(fmt.format(r=f"robot{i + 1}")) for i in range(n)])

    def pair(fmt):
        return np.stack(
            [
                np.concatenate([rng(fmt.format(r=f"robot{i + 1}", s=s)) for s in "RL"])
                for i in range(n)
            ]
        )

    empty = np.zeros((n, 0), dtype=int)
    return SensorIndex(
        Q_pos=per("{r}_Q_pos"),
        xaxis=per("{r}_xaxis"),
        Q_vel=per("{r}_Q_vel"),
        angvel=per("{r}_angvel"),
        wheel_pos=pair("{r}_wheel_{s}_pos"),
        wheel_vel=pair("{r}_wheel_{s}_vel"),
        castor_pos=per("{r}_castor_pos") if swivel else empty,
        castor_vel=per("{r}_castor_vel") if swivel else empty,
        force=per("{r}_force"),
        o_pos=rng("object_pos"),
        o_xaxis=rng("object_xaxis"),
        o_vel=rng("object_vel"),
        o_angvel=rng("object_angvel"),
        o_acc=rng("object_acc"),
        o_angacc=rng("object_angacc"),
    )


class Kinematics(NamedTuple):
    """The signals read from one ``sensordata`` row (world frame, angles wrapped).

    Attributes
    ----------
    Q : (N, 2) array
        Each robot's point ``Q`` (m).
    theta : (N,) array
        Robot headings ``θ_i`` (rad, wrapped).
    eta : (N, 2) array
        Robot velocities ``η_i = (v_i, ω_i)``: forward speed of ``Q`` (m/s), yaw rate
        (rad/s).
    wheels, rates : (N, 2) array
        Right and left wheel angles (rad) and rates (rad/s).
    castor, castor_rate : (N,) array
        Swivel castor angle ``β_i`` (rad) and rate (rad/s); zeros for a sphere castor.
    force_body : (N, 2) array
        The attachment force sensor's reading (N), robot frame.
    xo : (2,) array
        The object's centre ``x_o`` (m).
    phi : array
        The object's angle ``φ`` (rad, wrapped).
    nu : (3,) array
        The object's twist ``ν = (ẋ_o, φ̇)`` (m/s, rad/s).
    accel : (3,) array
        The object's acceleration ``ν̇`` (m/s², rad/s²).
    side_slip : (N,) array
        Lateral velocity of each ``Q`` along the axle (m/s); 0 without slip.
    """

    Q: Array
    theta: Array
    eta: Array
    wheels: Array
    rates: Array
    castor: Array
    castor_rate: Array
    force_body: Array
    xo: Array
    phi: Array
    nu: Array
    accel: Array
    side_slip: Array


class MujocoState(NamedTuple):
    """The traced side of the MuJoCo plant at a period's start ``t_k``.

    ``kin``: the :class:`Kinematics` read from ``sensordata`` at ``t_k`` (position and
    velocity stages);
    ``theta`` (N,), ``phi``: the headings and the object's angle, continuous (unwrapped
    against the previous period); ``beta`` (N,) castor angles; ``work`` (2,):
    (environment, actuators) work since ``t = 0`` (J); ``force`` (N, 2), ``accel`` (3,):
    ``λ`` and ``ν̇`` at the start of the last period; ``u`` (N, 2), ``wrench`` (3,): the
    torques (after saturation) and the external wrench held over the current period.

    Attributes
    ----------
    kin : Kinematics
        The signals at ``t_k``.
    theta : (N,) array
        Robot headings (rad), continuous.
    phi : array
        The object's angle (rad), continuous.
    beta : (N,) array
        Castor angles (rad).
    work : (2,) array
        Work of the environment and of the actuators since ``t = 0`` (J).
    force : (N, 2) array
        Attachment forces ``λ`` (N) at the start of the last period.
    accel : (3,) array
        The object's ``ν̇`` (m/s², rad/s²) at the start of the last period.
    u : (N, 2) array
        Wheel torques (N·m), after saturation, held over the current period.
    wrench : (3,) array
        External wrench on the object (N, N, N·m) held over the current period.
    """

    kin: Kinematics
    theta: Array
    phi: Array
    beta: Array
    work: Array
    force: Array
    accel: Array
    u: Array
    wrench: Array


class MujocoPlant:
    """:class:`pvfc.parts.Plant`-like part backed by MuJoCo (a plant that steps itself).

    Parameters
    ----------
    robots
        One :class:`~pvfc.models.RobotParams` per attachment point.
    payload
        The carried :class:`~pvfc.models.Payload`.
    options
        :class:`~pvfc.plants.mjcf.MjcfOptions` (``plant.mujoco``).
    plant_options
        Wheel friction and the torque limit (:class:`~pvfc.models.PlantOptions`).
    period
        The control period (s): a whole number of ``options.timestep``.
    shape
        The payload's drawing (``"rod"`` or a plate outline), visual only.

    Attributes
    ----------
    n : number of robots
    steps_itself : True (the loop runs it through :class:`pvfc.sim.driver.Driver`)
    model : the minimal-coordinate :class:`~pvfc.models.Plant` of the same parameters
        (its kinematics place the initial state and give the twists)
    xml : the generated MJCF
    mj_model : the compiled ``mujoco.MjModel``
    substeps : MuJoCo steps per control period
    """

    steps_itself = True
    #: log entries known only after the period's first MuJoCo step (the driver fills
    #: them into the period's row from the next :meth:`absorb`)
    late_entries = ("lam",)

    def __init__(
        self,
        robots,
        payload: Payload,
        options: MjcfOptions | None = None,
        plant_options: PlantOptions | None = None,
        period: float = 0.002,
        shape: str = "rigid_body",
    ):
        import mujoco  # start-up: loaded only when a MuJoCo plant is built

        self._mj = mujoco
        self.options = options or MjcfOptions()
        self.plant_options = plant_options or PlantOptions()
        if is_concrete(self.plant_options.castor_rolling) and self.plant_options.castor_rolling:
            raise ValueError(
                "plant.castor_rolling is the minimal plant's castor model; MuJoCo's castor "
                "rolls on its own contact (plant.mujoco.castor, friction)"
            )
        self.model = Plant(robots, payload, self.plant_options)
        self.n = self.model.n
        ratio = period / self.options.timestep
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"timing.period = {period:g} s must be a whole number of "
                f"plant.mujoco.timestep = {self.options.timestep:g} s"
            )
        self.substeps = round(ratio)
        self.period = float(period)
        self.swivel = self.options.castor == "swivel"
        self.xml = generate_mjcf(
            list(self.model.robot_list), payload, options=self.options,
            plant_options=self.plant_options, shape=shape,
        )  # fmt: skip
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        self.mj_data = mujoco.MjData(self.mj_model)
        self.index = sensor_index(self.mj_model, self.n, self.swivel)
        m = self.mj_model
        self._object_body = m.body("object").id
        self._qadr = {
            name: (int(m.jnt_qposadr[m.joint(name).id]), int(m.jnt_dofadr[m.joint(name).id]))
            for name in [m.joint(j).name for j in range(m.njnt)]
        }
        self.reason: str | None = None
        #: MuJoCo steps of settling onto the contacts before t = 0 (0.1 s)
        self.settle_steps = round(0.1 / self.options.timestep)
        #: how far the object's centre moved while settling (m), put back after it
        self.settle_drift = 0.0

    # -- parameters ------------------------------------------------------------------
    def params(self) -> PlantParams:
        """The robots' and the payload's values (compiled into the MuJoCo model; the
        traced side uses them for the castor's kinematics and the wheel work)."""
        return PlantParams(self.model.robots, self.model.payload)

    # -- the Python side: MuJoCo itself ------------------------------------------------
    def reset(self, initial: PlantState) -> np.ndarray:
        """Put MuJoCo in the initial state; returns the observation at ``t = 0``.

        Parameters
        ----------
        initial
            The initial condition in the minimal plant's coordinates (object pose and
            twist, headings, castor angles, wheel angles); the robots' twists follow
            from the no-slip kinematics.
        """
        mj, m, d = self._mj, self.mj_model, self.mj_data
        mj.mj_resetData(m, d)
        P = self.model
        s = jax.tree.map(np.asarray, initial)
        eta = np.asarray(P.velocities(initial))
        rates = np.asarray(jax.vmap(rb.wheel_rates)(P.robots, jnp.asarray(eta)))
        z0 = float(m.body_pos[self._object_body][2])

        q, v = self._qadr["object"]
        d.qpos[q : q + 7] = [*s.xo, z0, *yaw_quat(float(s.phi))]
        d.qvel[v : v + 6] = [s.nu[0], s.nu[1], 0.0, 0.0, 0.0, s.nu[2]]
        for i in range(self.n):
            r = f"robot{i + 1}"
            q, v = self._qadr[f"{r}_pin"]
            d.qpos[q : q + 4] = yaw_quat(float(s.theta[i] - s.phi))
            d.qvel[v : v + 3] = [0.0, 0.0, eta[i, 1] - s.nu[2]]
            for j, side in enumerate("RL"):
                q, v = self._qadr[f"{r}_wheel_{side}"]
                d.qpos[q] = s.wheels[i, j]
                d.qvel[v] = rates[i, j]
            if self.swivel:
                q, v = self._qadr[f"{r}_castor"]
                d.qpos[q] = s.beta[i]
                d.qvel[v] = float(rb.castor_rate(P.robot_list[i], s.beta[i], eta[i]))
        # settle onto the contacts at rest with the torques off (the model starts with
        # the wheels just touching: without this the first steps are a free fall and a
        # bounce), then put back the horizontal pose and set the initial velocities
        vel = d.qvel.copy()
        d.qvel[:] = 0.0
        d.ctrl[:] = 0.0
        for _ in range(self.settle_steps):
            mj.mj_step(m, d)
        q, v = self._qadr["object"]
        self.settle_drift = float(np.hypot(*(d.qpos[q : q + 2] - s.xo)))
        d.qpos[q : q + 2] = s.xo
        d.qvel[:] = vel
        d.time = 0.0
        self._clock = 0
        self.reason = None
        mj.mj_step1(m, d)
        return d.sensordata.copy()

    def advance(self, u: np.ndarray, wrench: np.ndarray | None, out: np.ndarray | None = None):
        """One control period with the torques ``u`` (2N,) and ``wrench`` (3,) held.

        Parameters
        ----------
        u
            The wheel torques ``(τ_R, τ_L)`` of every robot, flat (robot-major).
        wrench
            ``(F_x, F_y, T)`` on the object's centre (world), or ``None``.
        out
            Where to write, ``(S + 1, nsensordata)`` (default: a new array).

        Returns
        -------
        np.ndarray
            Rows ``0..S−1``: ``sensordata`` of each substep (values at the step's start,
            the force sensors under ``u``); row ``S``: the observation at the next
            period's start (position and velocity stages). A MuJoCo instability (MuJoCo
            then resets its state) makes the observation non-finite.
        """
        mj, m, d = self._mj, self.mj_model, self.mj_data
        S = self.substeps
        if out is None:
            out = np.zeros((S + 1, m.nsensordata))
        d.ctrl[:] = u
        if wrench is not None:
            xf = d.xfrc_applied[self._object_body]
            xf[0], xf[1], xf[5] = wrench[0], wrench[1], wrench[2]
        mj.mj_step2(m, d)
        out[0] = d.sensordata
        for j in range(1, S):
            mj.mj_step(m, d)
            out[j] = d.sensordata
        mj.mj_step1(m, d)
        out[S] = d.sensordata
        self._clock += S
        # an unstable step makes MuJoCo warn and reset its state, and with it the clock
        # (one float to compare: cheaper per period than reading its warning counters)
        if d.time < (self._clock - 0.5) * m.opt.timestep:
            out[S] = np.nan
            self.reason = _UNSTABLE
        return out

    def ffi_target(self) -> str | None:
        """The name of the compiled period call (:mod:`pvfc.plants.native`, built on
        first use), or ``None`` where it cannot be built (:meth:`ffi_unavailable`)."""
        return native.TARGET if native.load() else None

    def ffi_unavailable(self) -> str | None:
        """Why :meth:`ffi_target` is ``None`` (``None`` if it is not)."""
        return None if native.load() else native.unavailable_reason()

    def ffi_handle(self) -> np.ndarray:
        """``(mjModel*, mjData*)`` of this plant as ``uint64[2]``, for the compiled period
        (:mod:`pvfc.plants.native`): an argument of the compiled run, not a constant in it,
        so that the compiled program does not depend on where the model lives."""
        return np.array([self.mj_model._address, self.mj_data._address], dtype=np.uint64)

    def ffi_attrs(self, wrench: bool) -> dict:
        """The static attributes of the compiled period call.

        Parameters
        ----------
        wrench
            Whether the period's external wrench is applied (the loop has an
            environment), as ``advance`` with a wrench or ``None``.
        """
        return {
            "substeps": np.int64(self.substeps),
            "object_body": np.int64(self._object_body),
            "has_wrench": bool(wrench),
        }

    def check_stability(self) -> None:
        """After a compiled run: set :attr:`reason` if MuJoCo reported an unstable step
        (its bad-qacc/qpos/qvel warning counters, which survive its reset)."""
        w = self.mj_data.warning
        bad = [self._mj.mjtWarning.mjWARN_BADQACC, self._mj.mjtWarning.mjWARN_BADQPOS,
               self._mj.mjtWarning.mjWARN_BADQVEL]  # fmt: skip
        if any(int(w[int(i)].number) > 0 for i in bad):
            self.reason = _UNSTABLE

    def open_loop(self, initial: PlantState, torques: np.ndarray) -> dict[str, np.ndarray]:
        """Play a torque sequence open loop from ``initial`` (no sensors, no controller).

        Parameters
        ----------
        initial
            The initial condition (as for :meth:`reset`).
        torques
            ``(K, N, 2)`` wheel torques, one row per control period (held).

        Returns
        -------
        dict
            At each period's start (K samples): ``xo`` (K, 2), ``phi`` (K,) and
            ``theta`` (K, N), continuous, and ``lam`` (K, N, 2), the joint forces at the
            period's start under its torques (the minimal plant's logged ``lam``).
        """
        ix = self.index
        torques = np.asarray(torques, dtype=float)
        K, S = torques.shape[0], self.substeps
        buf = np.zeros((S + 1, self.mj_model.nsensordata))
        buf[S] = self.reset(initial)
        out = {k: [] for k in ("xo", "phi", "theta", "lam")}
        for k in range(K):
            row = buf[S]
            out["xo"].append(row[ix.o_pos][:2].copy())
            out["phi"].append(np.arctan2(row[ix.o_xaxis][1], row[ix.o_xaxis][0]))
            th = np.arctan2(row[ix.xaxis][:, 1], row[ix.xaxis][:, 0])
            out["theta"].append(th)
            self.advance(torques[k].reshape(-1), None, out=buf)
            fb = -buf[0][ix.force][:, :2]  # the object's force on the robot, robot frame
            c, s_ = np.cos(th), np.sin(th)
            out["lam"].append(
                np.stack([c * fb[:, 0] - s_ * fb[:, 1], s_ * fb[:, 0] + c * fb[:, 1]], 1)
            )
        res = {k: np.asarray(v) for k, v in out.items()}
        # continuous angles, on the branch of the initial condition's
        for key, a0 in (("phi", float(initial.phi)), ("theta", np.asarray(initial.theta, float))):
            a = np.unwrap(res[key], axis=0)
            res[key] = a + 2 * np.pi * np.round((a0 - a[0]) / (2 * np.pi))
        return res

    def state_vector(self) -> np.ndarray:
        """MuJoCo's full physics state (``mjSTATE_PHYSICS``) now, for checks (no
        parameters)."""
        mj, m, d = self._mj, self.mj_model, self.mj_data
        spec = mj.mjtState.mjSTATE_PHYSICS
        out = np.zeros(mj.mj_stateSize(m, spec))
        mj.mj_getState(m, d, out, spec)
        return out

    # -- the traced side ----------------------------------------------------------------
    def kinematics(self, raw) -> Kinematics:
        """The signals of one ``sensordata`` row (see :class:`SensorIndex`).

        Parameters
        ----------
        raw
            The row, or anything indexed like it by the static index arrays of
            :class:`SensorIndex` (the driver passes a view over small pieces of it).
        """
        ix = self.index
        xa = raw[ix.xaxis]
        theta = jnp.arctan2(xa[:, 1], xa[:, 0])
        f = jax.vmap(rb.forward)(theta)
        g = jax.vmap(rb.axle)(theta)
        vQ = raw[ix.Q_vel][:, :2]
        w = raw[ix.angvel][:, 2]
        eta = jnp.stack([jnp.sum(vQ * f, axis=1), w], axis=1)
        oxa = raw[ix.o_xaxis]
        castor = raw[ix.castor_pos][:, 0] if self.swivel else jnp.zeros(self.n)
        crate = raw[ix.castor_vel][:, 0] if self.swivel else jnp.zeros(self.n)
        return Kinematics(
            Q=raw[ix.Q_pos][:, :2],
            theta=theta,
            eta=eta,
            wheels=raw[ix.wheel_pos],
            rates=raw[ix.wheel_vel],
            castor=castor,
            castor_rate=crate,
            force_body=raw[ix.force][:, :2],
            xo=raw[ix.o_pos][:2],
            phi=jnp.arctan2(oxa[1], oxa[0]),
            nu=jnp.concatenate([raw[ix.o_vel][:2], raw[ix.o_angvel][2:]]),
            accel=jnp.concatenate([raw[ix.o_acc][:2], raw[ix.o_angacc][2:]]),
            side_slip=jnp.sum(vQ * g, axis=1),
        )

    def _lam(self, kin: Kinematics) -> Array:
        """``λ_i`` (world): minus the force of the object on robot ``i``, rotated by θ_i."""
        c, s = cos(kin.theta), sin(kin.theta)
        fb = -kin.force_body
        return jnp.stack([c * fb[:, 0] - s * fb[:, 1], s * fb[:, 0] + c * fb[:, 1]], axis=1)

    def _truth(self, kin: Kinematics, theta, phi, beta, force, accel) -> Truth:
        return Truth(
            wheel_angles=kin.wheels,
            wheel_rates=kin.rates,
            robot_pose=jnp.concatenate([kin.Q, theta[:, None]], axis=1),
            robot_twist=kin.eta,
            castor=beta,
            joint_angle=phi - theta,
            object_pose=jnp.concatenate([kin.xo, phi[None]]),
            object_twist=kin.nu,
            joint_force=force,
            object_accel=accel,
        )

    def start(self, params: PlantParams, initial: PlantState, obs: Array) -> MujocoState:
        """The traced state at ``t = 0`` from the observation of :meth:`reset`.

        The continuous angles start from the initial condition's (so that a heading of
        ``−π`` stays ``−π``); ``λ`` and ``ν̇`` start at zero, as the minimal plant's.

        Parameters
        ----------
        params
            The plant's parameters (unused: MuJoCo has its own model).
        initial
            The initial condition given to :meth:`reset`.
        obs
            :meth:`reset`'s observation (a ``sensordata`` row, or a view of one).
        """
        N = self.n
        kin = self.kinematics(obs)
        theta = initial.theta + _wrap(kin.theta - initial.theta)
        phi = initial.phi + _wrap(kin.phi - initial.phi)
        beta = kin.castor if self.swivel else jnp.asarray(initial.beta, dtype=float)
        z = jnp.zeros((N, 2))
        return MujocoState(kin, theta, phi, beta, jnp.zeros(2), z, jnp.zeros(3), z, jnp.zeros(3))

    def truth(self, params: PlantParams, state: MujocoState) -> Truth:
        """The true signals at the state's instant (what the sensors may read).

        Parameters
        ----------
        params
            The plant's parameters.
        state
            The traced :class:`MujocoState`.
        """
        kin = state.kin
        return self._truth(kin, state.theta, state.phi, state.beta, state.force, state.accel)

    def _torques(self, u, rates):
        """The wheels' net torques: saturation and friction as MuJoCo applies them."""
        o = self.plant_options
        u = jnp.clip(u, -o.torque_limit, o.torque_limit)
        if o.viscous:
            u = u - o.viscous * rates
        if o.coulomb:
            u = u - o.coulomb * jnp.sign(rates)
        return u

    def absorb(self, params: PlantParams, state: MujocoState, obs, rec, h, analog=None):
        """The state at the next period's start from MuJoCo's records of the period.

        Parameters
        ----------
        params
            The plant's parameters (the robots' castor geometry).
        state
            The state at the period's start (with the torques and wrench held).
        obs
            ``sensordata`` at the next period's start.
        rec
            ``sensordata`` at each substep's start (a sequence of S rows).
        h
            The substep (s); 0 for "no period yet" (the first call), which leaves the
            integrals as they are.
        analog
            The sensors' :class:`~pvfc.parts.Analog` filters, or ``None``.

        Returns
        -------
        (MujocoState, analog_y, dict)
            The new state, the filters' state at the next period's start, and the
            entries of :attr:`late_entries` for the period just run.
        """
        robots = params.robots
        # the substeps as a Python loop over rows (S is small and static): no stacked
        # (S, nsensordata) array, so that every buffer of the compiled period stays small
        kins = [self.kinematics(r) for r in rec]
        kin = self.kinematics(obs)
        theta = state.theta + _wrap(kin.theta - state.theta)
        phi = state.phi + _wrap(kin.phi - state.phi)
        lam = self._lam(kins[0])
        accel = kins[0].accel
        y = None if analog is None else analog.y
        beta = state.beta
        for kj in kins:
            if analog is not None:
                th = state.theta + _wrap(kj.theta - state.theta)
                ph = state.phi + _wrap(kj.phi - state.phi)
                tr = self._truth(kj, th, ph, beta, self._lam(kj), kj.accel)
                y = RK4.step(lambda t, yy, tr=tr: analog.rate(yy, tr), 0.0, y, h)
            if not self.swivel:

                def brate(t, b, eta=kj.eta):
                    return jax.vmap(rb.castor_rate)(robots, b, eta)

                beta = RK4.step(brate, 0.0, beta, h)
        if self.swivel:
            beta = state.beta + _wrap(kin.castor - state.beta)

        # trapezoidal work over the substeps' boundaries (the last is the next start)
        def power(k):
            p_act = jnp.sum(self._torques(state.u, k.rates) * k.rates)
            return jnp.stack([k.nu @ state.wrench, p_act])

        pw = [power(k) for k in [*kins, kin]]
        inner = sum(pw[1:-1], jnp.zeros(2))
        work = state.work + h * (0.5 * pw[0] + inner + 0.5 * pw[-1])
        new = MujocoState(kin, theta, phi, beta, work, lam, accel, state.u, state.wrench)
        return new, y, {"lam": lam}

    def hold(self, params: PlantParams, state: MujocoState, u, wrench) -> MujocoState:
        """The state with this period's torques and external wrench (held).

        Parameters
        ----------
        params
            The plant's parameters.
        state
            The state at the period's start.
        u
            The torques (N, 2) the controller commands.
        wrench
            The external ``(F_x, F_y, T)`` at the object's centre, or ``None``.
        """
        w = jnp.zeros(3) if wrench is None else wrench
        return state._replace(u=u, wrench=w)

    def log_layout(self) -> dict[str, tuple[int, ...]]:
        """The plant's log: every plant's entries (:class:`pvfc.parts.Plant`), the robots'
        measured poses and twists (``mj_pose``, ``mj_twist``: MuJoCo's robots are not
        placed by the object's pose as the minimal plant's are) and the wheel ``slip``
        (N, 3): longitudinal ``r_w ϕ̇ − (ζ1 ± b ζ2)`` of each wheel and the axle's side
        velocity ``v_Q·g`` (m/s; all zero without slip)."""
        N = self.n
        return {
            "xo": (2,), "phi": (), "nu": (3,), "theta": (N,), "beta": (N,),
            "lam": (N, 2), "wrench": (3,), "work": (2,),
            "mj_pose": (N, 3), "mj_twist": (N, 2), "slip": (N, 3),
        }  # fmt: skip

    def log(self, params: PlantParams, state: MujocoState) -> dict:
        """The log entries at the state's instant (``lam`` is filled in later).

        Parameters
        ----------
        params
            The plant's parameters (the wheels' radius and track, for the slip).
        state
            The state at the period's start, holding its torques and wrench.
        """
        kin = state.kin
        r = params.robots
        roll = r.r_w[:, None] * kin.rates
        ideal = jnp.stack(
            [kin.eta[:, 0] + r.b * kin.eta[:, 1], kin.eta[:, 0] - r.b * kin.eta[:, 1]], 1
        )
        slip = jnp.concatenate([roll - ideal, kin.side_slip[:, None]], axis=1)
        return {
            "xo": kin.xo, "phi": state.phi, "nu": kin.nu, "theta": state.theta,
            "beta": state.beta, "lam": jnp.zeros((self.n, 2)), "wrench": state.wrench,
            "work": state.work,
            "mj_pose": jnp.concatenate([kin.Q, state.theta[:, None]], axis=1),
            "mj_twist": kin.eta, "slip": slip,
        }  # fmt: skip

    def signals(self, params: PlantParams, row: dict) -> dict:
        """Robot poses and twists at one logged sample: MuJoCo's, as logged.

        Parameters
        ----------
        params
            The plant's parameters (unused).
        row
            That sample's entries of :meth:`log_layout`.
        """
        return {"robot_pose": row["mj_pose"], "robot_twist": row["mj_twist"]}

    # -- what a traced loop would need (refused) ------------------------------------------
    def init(self, params, initial):
        """Not available: MuJoCo cannot be traced (use :class:`pvfc.sim.driver.Driver`).

        Parameters
        ----------
        params, initial
            As :meth:`pvfc.parts.Plant.init`'s.
        """
        raise TypeError(_REFUSED)

    def step(self, params, state, u, t, period, wrench=None, analog=None):
        """Not available: MuJoCo cannot be traced (use :class:`pvfc.sim.driver.Driver`).

        Parameters
        ----------
        params, state, u, t, period, wrench, analog
            As :meth:`pvfc.parts.Plant.step`'s.
        """
        raise TypeError(_REFUSED)


_REFUSED = (
    "the MuJoCo plant steps itself and cannot run inside a compiled scan "
    "(batches and pvfc.sim.loop.ClosedLoop.run need plant.type = minimal); "
    "run it with pvfc.sim.driver.Driver (simulate_scenario does)"
)
