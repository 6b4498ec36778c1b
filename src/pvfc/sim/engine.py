"""The compiled run loop: one ``jax.lax.scan`` over control periods (ARCHITECTURE.md).

Physics (:class:`pvfc.models.Plant`), controllers (:mod:`pvfc.control`) and the time
loop are separate roles. In ``sampled`` timing the controllers see sampled, filtered
signals and their torques are held over the period, during which the plant and the
analog force filters are integrated by RK4 substeps (MODEL.md §6). In ``continuous``
timing the controllers run at every RK4 stage with exact signals; their torques are
affine in the joint forces ``λ`` and in ``φ̈``, and so are the plant's outputs in the
torques, so the algebraic loop closes exactly with one small linear solve.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.control.decentralized import Measurement, control_all, initial_flywheel
from pvfc.linalg import wrap
from pvfc.models import robot as rb
from pvfc.models.plant import PlantState
from pvfc.sensors.encoders import dead_reckoning, quantize
from pvfc.sensors.force import to_robot_frame, to_world_frame
from pvfc.sim.integrators import RK4
from pvfc.sim.setup import Setup

Array = jax.Array


class Carry(NamedTuple):
    """Everything the scan carries from one control period to the next."""

    plant: PlantState
    filt: Array  # (N, 2) force-filter outputs, robot frame
    obs: Array  # (N, 2) observer states z
    phi_prev: Array  # (N,) previous φ measurements
    pose_hat: Array  # (N, 3) dead-reckoned poses
    enc_prev: Array  # (N, 2) previous encoder readings
    qF: Array  # (N,) flywheel velocities
    lam_prev: Array  # (N, 2) true joint forces of the previous sample
    phidd_prev: Array  # () φ̈ of the previous sample
    alive: Array  # bool
    k_dead: Array  # int: first period found diverged (or -1)
    why: Array  # int: 0 none, 1 non-finite, 2 speed, 3 force


REASONS = {0: "", 1: "non-finite state", 2: "runaway speed", 3: "runaway joint force"}


def _controllers(setup: Setup):
    if setup.controller_type != "decentralized":
        from pvfc.control import registry

        return registry.control_fn(setup)
    return lambda meas, qF, t, state: control_all(
        setup.field, jnp.asarray(setup.center), setup.controller, meas, qF
    )


class Engine:
    """Builds and runs the compiled simulation of a :class:`Setup`."""

    def __init__(self, setup: Setup):
        self.setup = setup
        self.plant = setup.plant
        self.N = setup.plant.n
        self.control = _controllers(setup)
        obs = setup.sensors.observer
        self._obs = (
            None
            if obs is None
            else (
                jnp.asarray(obs.gains),
                *(jnp.asarray(m) for m in obs.discretisation),
            )
        )

    # -- helpers ----------------------------------------------------------------
    def wrench(self, t, s: PlantState):
        return None if self.setup.wrench is None else self.setup.wrench(t, s)

    def initial_carry(self) -> Carry:
        st = self.setup
        s0 = st.initial
        N = self.N
        poses = self.plant.robot_poses(s0)
        if st.sensors.observer is not None:
            # every robot's φ measurement starts at the true φ (θ̂ = θ at t = 0)
            z0 = st.sensors.observer.initial_state(float(s0.phi), float(s0.nu[2]))
            z0 = jnp.tile(jnp.asarray(z0), (N, 1))
        else:
            z0 = jnp.zeros((N, 2))
        qF0 = self.initial_flywheels(s0)
        return Carry(
            plant=s0,
            filt=jnp.zeros((N, 2)),
            obs=z0,
            phi_prev=jnp.full(N, s0.phi),
            pose_hat=poses,
            enc_prev=quantize(s0.wheels, st.sensors.counts_per_rev),
            qF=qF0,
            lam_prev=jnp.zeros((N, 2)),
            phidd_prev=jnp.zeros(()),
            alive=jnp.array(True),
            k_dead=jnp.array(-1),
            why=jnp.array(0),
        )

    def initial_flywheels(self, s0: PlantState) -> Array:
        if self.setup.controller_type == "decentralized":
            return initial_flywheel(self.setup.controller, s0.nu[:2])
        from pvfc.control import registry

        return registry.initial_flywheel(self.setup, s0)

    def _log(self, t, s: PlantState, u, lam, force_meas, out, qF) -> dict:
        st = self.setup
        poses = self.plant.robot_poses(s)
        eta = self.plant.velocities(s)
        r = s.xo - jnp.asarray(st.center)
        phi_off = st.controller.phi_off[0] if hasattr(st.controller, "phi_off") else 0.0
        raw = jnp.arctan2(r[1], r[0]) + jnp.reshape(phi_off, ())
        V = st.field(s.xo)
        return {
            "object_x": s.xo[0],
            "object_y": s.xo[1],
            "object_phi": s.phi,
            "object_vx": s.nu[0],
            "object_vy": s.nu[1],
            "object_omega": s.nu[2],
            "robot_x": poses[:, 0],
            "robot_y": poses[:, 1],
            "robot_theta": poses[:, 2],
            "robot_beta": s.beta,
            "robot_zeta1": eta[:, 0],
            "robot_zeta2": eta[:, 1],
            "torque_right": u[:, 0],
            "torque_left": u[:, 1],
            "force_x": lam[:, 0],
            "force_y": lam[:, 1],
            "force_meas_x": force_meas[:, 0],
            "force_meas_y": force_meas[:, 1],
            "energy": out.energy,
            "flywheel_velocity": qF,
            "phi_desired": s.phi + wrap(raw - s.phi),
            "field_vx": V[0],
            "field_vy": V[1],
        }

    def _check(self, c: Carry, new: Carry, k) -> Carry:
        """Freeze the carry at the first non-finite or runaway state."""
        st = self.setup
        leaves = jax.tree.leaves((new.plant, new.qF, new.filt, new.obs))
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))
        eta = self.plant.velocities(new.plant)
        speed = jnp.maximum(jnp.max(jnp.abs(new.plant.nu)), jnp.max(jnp.abs(eta[:, 0])))
        fast = speed > st.runaway_speed
        strong = jnp.max(jnp.abs(new.lam_prev)) > st.runaway_force
        bad = (~finite) | fast | strong
        why = jnp.where(~finite, 1, jnp.where(fast, 2, jnp.where(strong, 3, 0)))
        keep = c.alive & ~bad
        out = jax.tree.map(lambda a, b: jnp.where(keep, a, b), new, c)
        newly = c.alive & bad
        return out._replace(
            alive=keep,
            k_dead=jnp.where(newly, k, c.k_dead),
            why=jnp.where(newly, why, c.why),
        )

    # -- sampled timing ---------------------------------------------------------------
    def _sampled_period(self, c: Carry, k, with_log: bool):
        st = self.setup
        sens = st.sensors
        P = self.plant
        N = self.N
        T = st.timing.period
        t = k * T
        s = c.plant
        key = jax.random.fold_in(jax.random.PRNGKey(st.seed), k)
        kf, kp, kr = jax.random.split(key, 3)
        robots = P.robots
        # encoders and dead reckoning
        enc = quantize(s.wheels, sens.counts_per_rev)
        if sens.dead_reckoning:
            pose_hat = jax.vmap(dead_reckoning)(robots, c.pose_hat, enc - c.enc_prev)
        else:
            pose_hat = P.robot_poses(s)
        if sens.wheel_velocity == "difference":
            rates = (enc - c.enc_prev) / T
        else:
            rates = jax.vmap(rb.wheel_rates)(robots, P.velocities(s))
        if sens.rate_noise:
            rates = rates + sens.rate_noise * jax.random.normal(kr, rates.shape)
        eta_m = jax.vmap(rb.eta_from_wheel_rates)(robots, rates)
        # force sensors (robot frame), reported in the world frame by the robot's heading
        if sens.force_bandwidth is not None:
            f_body = c.filt
        else:
            f_body = jax.vmap(to_robot_frame)(s.theta, c.lam_prev)
        f_body = f_body + jnp.asarray(sens.force_bias)
        if sens.force_noise:
            f_body = f_body + sens.force_noise * jax.random.normal(kf, f_body.shape)
        force_w = jax.vmap(to_world_frame)(pose_hat[:, 2], f_body)
        # joint encoder + own heading, then the observer
        phi_m = (s.phi - s.theta) + pose_hat[:, 2]
        if sens.phi_noise:
            phi_m = phi_m + sens.phi_noise * jax.random.normal(kp, phi_m.shape)
        if self._obs is not None:
            Lg, Phi, G0, G1 = self._obs
            z = c.obs @ Phi.T + G0 * c.phi_prev[:, None] + G1 * (phi_m - c.phi_prev)[:, None]
            z = jnp.where(k == 0, c.obs, z)  # z(0) already matches φ(0)
            w_hat = z + Lg * phi_m[:, None]
            obs_next = z
        else:
            w_hat = jnp.stack([jnp.full(N, s.nu[2]), jnp.full(N, c.phidd_prev)], axis=1)
            obs_next = c.obs
        meas = Measurement(
            pose=pose_hat,
            eta=eta_m,
            force=force_w,
            phi=phi_m,
            phi_dot=w_hat[:, 0],
            phi_ddot=w_hat[:, 1],
            v_I=jnp.full(N, st.v_I(t)),
        )
        out = self.control(meas, c.qF, t, s)
        u = out.u
        bw = sens.force_bandwidth

        def f(tt, y):
            ss, filt = y
            d, lam = P.dynamics(ss, u, self.wrench(tt, ss))
            if bw is None:
                return d, jnp.zeros_like(filt)
            return d, bw * (jax.vmap(to_robot_frame)(ss.theta, lam) - filt)

        h = st.timing.physics_step
        d0, lam0 = P.dynamics(s, u, self.wrench(t, s))

        def sub(i, y):
            return RK4.step(f, t + i * h, y, h)

        s1, filt1 = jax.lax.fori_loop(0, st.timing.substeps, sub, (s, c.filt))
        new = Carry(
            plant=s1,
            filt=filt1,
            obs=obs_next,
            phi_prev=phi_m,
            pose_hat=pose_hat,
            enc_prev=enc,
            qF=c.qF + T * out.tau_flywheel / self._flywheel_inertia(),
            lam_prev=lam0,
            phidd_prev=d0.nu[2],
            alive=c.alive,
            k_dead=c.k_dead,
            why=c.why,
        )
        new = self._check(c, new, k)
        log = self._log(t, s, u, lam0, force_w, out, c.qF) if with_log else None
        return new, log

    def _flywheel_inertia(self):
        return self.setup.controller.flywheel

    # -- continuous timing -----------------------------------------------------------
    def _continuous_control(self, t, s: PlantState, qF):
        """Controller outputs with the loop in ``(λ, φ̈)`` closed exactly."""
        st = self.setup
        P = self.plant
        N = self.N
        poses = P.robot_poses(s)
        eta = P.velocities(s)
        w = self.wrench(t, s)

        def ctrl(z):
            meas = Measurement(
                pose=poses,
                eta=eta,
                force=z[: 2 * N].reshape(N, 2),
                phi=jnp.full(N, s.phi),
                phi_dot=jnp.full(N, s.nu[2]),
                phi_ddot=jnp.full(N, z[2 * N]),
                v_I=jnp.full(N, st.v_I(t)),
            )
            return self.control(meas, qF, t, s)

        def residual(z):
            d, lam = P.dynamics(s, ctrl(z).u, w)
            return jnp.concatenate([lam.reshape(-1), d.nu[2:]]) - z

        z0 = jnp.zeros(2 * N + 1)
        r0, J = jax.linearize(residual, z0)
        Jm = jax.vmap(J)(jnp.eye(2 * N + 1)).T
        z = jnp.linalg.solve(Jm, -r0)
        out = ctrl(z)
        d, lam = P.dynamics(s, out.u, w)
        return out, d, lam

    def _continuous_period(self, c: Carry, k, with_log: bool):
        st = self.setup
        T = st.timing.period
        h = st.timing.physics_step
        t = k * T
        MF = self._flywheel_inertia()

        def f(tt, y):
            ss, qF = y
            out, d, _ = self._continuous_control(tt, ss, qF)
            return d, out.tau_flywheel / MF

        def sub(i, y):
            return RK4.step(f, t + i * h, y, h)

        s1, qF1 = jax.lax.fori_loop(0, st.timing.substeps, sub, (c.plant, c.qF))
        out0, _, lam0 = self._continuous_control(t, c.plant, c.qF)
        new = c._replace(plant=s1, qF=qF1, lam_prev=lam0)
        new = self._check(c, new, k)
        log = None
        if with_log:
            log = self._log(t, c.plant, out0.u, lam0, lam0, out0, c.qF)
        return new, log

    # -- the run --------------------------------------------------------------------
    @property
    def n_logs(self) -> int:
        return self.setup.timing.n_periods // self.setup.timing.log_every

    def chunking(self, target: int = 10) -> tuple[int, int]:
        """``(n_chunks, logs_per_chunk)``: a divisor of the log count near ``target``
        chunks, so one compiled chunk serves the whole run (progress, bounded memory)."""
        n = self.n_logs
        for d in sorted(range(1, min(n, 4 * target) + 1), key=lambda d: abs(d - target)):
            if n % d == 0:
                return d, n // d
        return 1, n

    def build(self, logs_per_chunk: int | None = None):
        """The jitted ``(carry, j0) -> (carry, logs)`` over ``logs_per_chunk`` samples."""
        st = self.setup
        period = self._sampled_period if st.timing.mode == "sampled" else self._continuous_period
        every = st.timing.log_every
        n = self.n_logs if logs_per_chunk is None else logs_per_chunk

        def chunk(c, j):
            k0 = j * every
            c, log = period(c, k0, True)
            if every > 1:
                c = jax.lax.fori_loop(1, every, lambda i, cc: period(cc, k0 + i, False)[0], c)
            return c, log

        @jax.jit
        def run(c0, j0):
            return jax.lax.scan(chunk, c0, j0 + jnp.arange(n))

        return run

    def finish(self, logs: dict, cK: Carry):
        """Truncate at divergence; ``(times, logs, status)``."""
        k_dead = int(cK.k_dead)
        T = self.setup.timing.period
        every = self.setup.timing.log_every
        times = np.arange(self.n_logs) * every * T
        status = {"status": "ok", "diverged_at": None, "reason": None}
        if k_dead >= 0:
            keep = k_dead // every + 1
            logs = {k: v[:keep] for k, v in logs.items()}
            times = times[:keep]
            status = {
                "status": "diverged",
                "diverged_at": float((k_dead + 1) * T),
                "reason": REASONS[int(cK.why)],
            }
        return times, logs, status

    def run(self, progress=None):
        """Run to the end in chunks of one compiled scan.

        ``progress(stage, done, total)`` is called with ``("compile", 0, 1)``, then
        ``("run", simulated_s, total_s)`` after every chunk. Returns
        ``(times, logs, final_carry, status, timings)``.
        """
        import time as _time

        n_chunks, per = self.chunking()
        fn = self.build(per)
        c = self.initial_carry()
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        compiled = fn.lower(c, jnp.asarray(0)).compile()
        t1 = _time.perf_counter()
        parts = []
        total = self.n_logs * self.setup.timing.log_every * self.setup.timing.period
        for i in range(n_chunks):
            c, logs = compiled(c, jnp.asarray(i * per))
            parts.append(logs)
            if progress:
                jax.block_until_ready(c)
                progress(
                    "run",
                    (i + 1) * per * self.setup.timing.log_every * self.setup.timing.period,
                    total,
                )
            if not bool(c.alive):
                break
        jax.block_until_ready(c)
        t2 = _time.perf_counter()
        logs = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in parts[0]}
        if len(parts) < n_chunks:  # stopped early: pad so indices stay aligned
            missing = (n_chunks - len(parts)) * per
            logs = {
                k: np.concatenate([v, np.full((missing, *v.shape[1:]), np.nan)])
                for k, v in logs.items()
            }
        times, logs, status = self.finish(logs, c)
        return times, logs, c, status, {"compile_s": t1 - t0, "run_s": t2 - t1}
