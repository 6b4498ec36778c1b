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
from pvfc.control.objectlevel import desired_orientation
from pvfc.linalg import mv, vdot
from pvfc.models import robot as rb
from pvfc.models.plant import PlantState
from pvfc.sensors.encoders import dead_reckoning, quantize
from pvfc.sensors.force import to_robot_frame, to_world_frame
from pvfc.sim.integrators import RK4
from pvfc.sim.setup import Setup

Array = jax.Array


class Params(NamedTuple):
    """The values a compiled run takes as arguments (all else is its structure)."""

    robots: object  # stacked RobotParams
    payload: object  # Payload
    controller: object  # the controller's static knowledge (a pytree)
    seed: Array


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
    env: Array  # (4,) environment: hold anchor (x, y), latched, start of this period
    work: Array  # (2,) ∫ wrench power dt (environment), ∫ wheel power dt (actuators)
    alive: Array  # bool
    k_dead: Array  # int: first period found diverged (or -1)
    why: Array  # int: 0 none, 1 non-finite, 2 speed, 3 force


#: control periods per scan iteration (2 and 3 measured no faster with XLA's workers on one core)
UNROLL = 1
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
        self._derive_fn = None  # jitted once per engine by derive()
        self._carry_fn = None  # jitted once per engine by initial_carry()

    def params(self) -> Params:
        st = self.setup
        return Params(st.plant.robots, st.plant.payload, st.controller, jnp.asarray(st.seed))

    def bind(self, p: Params) -> Engine:
        """This engine with the parameter values ``p`` (traced inside ``jit``/``vmap``)."""
        import dataclasses

        st = self.setup
        plant = st.plant.with_params(p.robots, p.payload)
        return Engine(dataclasses.replace(st, plant=plant, controller=p.controller, seed=p.seed))

    # -- helpers ----------------------------------------------------------------
    def wrench(self, t, s: PlantState, env):
        return None if self.setup.wrench is None else self.setup.wrench(t, s, env)

    def update_env(self, t, s: PlantState, env):
        return env if self.setup.env_update is None else self.setup.env_update(t, s, env)

    def work_rates(self, s: PlantState, d: PlantState, u, w):
        """``(wrench power, wheel power)``: ``F·ẋ_o + T φ̇`` and ``Σ τ_eff ϕ̇``."""
        env_p = jnp.zeros(()) if w is None else vdot(w, s.nu)
        return jnp.stack([env_p, jnp.sum(self.plant.effective_torques(u, d.wheels) * d.wheels)])

    def initial_carry(self, params: Params | None = None, s0: PlantState | None = None) -> Carry:
        """The carry at ``t = 0`` from the parameters and the initial plant state.

        Compiled once per engine: run eagerly it would dispatch (and compile) some forty
        small operations one by one, about 0.7 s on first use. A batch passes every
        variant's ``params`` and ``s0`` to the first variant's engine.
        """
        if self._carry_fn is None:
            self._carry_fn = jax.jit(lambda p, s: self.bind(p)._initial_carry(s))
        return self._carry_fn(
            self.params() if params is None else params,
            self.setup.initial if s0 is None else s0,
        )

    def _initial_carry(self, s0: PlantState) -> Carry:
        st = self.setup
        N = self.N
        poses = self.plant.robot_poses(s0)
        if st.sensors.observer is not None:
            # every robot's φ measurement starts at the true φ (θ̂ = θ at t = 0)
            z0 = st.sensors.observer.initial_state(s0.phi, s0.nu[2])
            z0 = jnp.tile(z0, (N, 1))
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
            env=jnp.zeros(4),
            work=jnp.zeros(2),
            alive=jnp.array(True),
            k_dead=jnp.array(-1),
            why=jnp.array(0),
        )

    def initial_flywheels(self, s0: PlantState) -> Array:
        if self.setup.controller_type == "decentralized":
            return initial_flywheel(self.setup.controller, s0.nu[:2])
        from pvfc.control import registry

        return registry.initial_flywheel(self.setup, s0)

    def _log(self, t, s: PlantState, u, lam, force_meas, out, qF, wrench, work) -> dict:
        """What the scan stores per sample; derived variables are added after the run
        (:meth:`derive`), vectorised, so the loop does no work for them."""
        return {
            "xo": s.xo,
            "phi": s.phi,
            "nu": s.nu,
            "theta": s.theta,
            "beta": s.beta,
            "u": u,
            "lam": lam,
            "force_meas": force_meas,
            "energy": out.energy,
            "flywheel_velocity": qF,
            "wrench": jnp.zeros(3) if wrench is None else wrench,
            "work": work,
        }

    def _log_layout(self) -> dict:
        """Name → shape of each logged quantity (the order of the flat log rows)."""
        N = self.N
        return {
            "xo": (2,), "phi": (), "nu": (3,), "theta": (N,), "beta": (N,), "u": (N, 2),
            "lam": (N, 2), "force_meas": (N, 2), "energy": (N,), "flywheel_velocity": (N,),
            "wrench": (3,), "work": (2,),
        }  # fmt: skip

    def unpack(self, rows: np.ndarray) -> dict:
        """Split flat log rows ``(K, width)`` back into named arrays."""
        out, i = {}, 0
        for name, shape in self._log_layout().items():
            n = int(np.prod(shape))
            out[name] = rows[:, i : i + n].reshape((rows.shape[0], *shape))
            i += n
        return out

    def _geometry(self, p: Params, xo, phi, nu, theta, beta):
        """Robot poses and velocities, ``φ_d`` and ``V(x_o)`` at one logged sample."""
        eng = self.bind(p)
        st, P = eng.setup, eng.plant
        s = PlantState(xo=xo, phi=phi, theta=theta, beta=beta, wheels=jnp.zeros((self.N, 2)), nu=nu)
        phi_d, _ = desired_orientation(
            xo, nu[:2], phi, jnp.asarray(st.center), st.controller.phi_off[0]
        )
        return P.robot_poses(s), P.velocities(s), phi_d, st.field(xo)

    def derive(self, raw: dict, params: Params | None = None) -> dict:
        """The public result variables (ARCHITECTURE.md) from the raw log.

        ``params``: the run's parameter values (default: this engine's), so one engine
        (and one compilation) serves every variant of a batch.
        """
        K = raw["xo"].shape[0]
        N = self.N
        if self._derive_fn is None:
            self._derive_fn = jax.jit(jax.vmap(self._geometry, in_axes=(None, 0, 0, 0, 0, 0)))
        if K:
            poses, eta, phi_d, V = self._derive_fn(
                self.params() if params is None else params,
                raw["xo"], raw["phi"], raw["nu"], raw["theta"], raw["beta"],
            )  # fmt: skip
        else:
            poses, eta, phi_d, V = (
                jnp.zeros((0, N, 3)),
                jnp.zeros((0, N, 2)),
                jnp.zeros(0),
                jnp.zeros((0, 2)),
            )
        poses, eta, V = np.asarray(poses), np.asarray(eta), np.asarray(V)
        xo, nu, u, lam, fm = raw["xo"], raw["nu"], raw["u"], raw["lam"], raw["force_meas"]
        return {
            "object_x": xo[:, 0],
            "object_y": xo[:, 1],
            "object_phi": raw["phi"],
            "object_vx": nu[:, 0],
            "object_vy": nu[:, 1],
            "object_omega": nu[:, 2],
            "robot_x": poses[:, :, 0],
            "robot_y": poses[:, :, 1],
            "robot_theta": poses[:, :, 2],
            "robot_beta": raw["beta"],
            "robot_zeta1": eta[:, :, 0],
            "robot_zeta2": eta[:, :, 1],
            "torque_right": u[:, :, 0],
            "torque_left": u[:, :, 1],
            "force_x": lam[:, :, 0],
            "force_y": lam[:, :, 1],
            "force_meas_x": fm[:, :, 0],
            "force_meas_y": fm[:, :, 1],
            "energy": raw["energy"],
            "flywheel_velocity": raw["flywheel_velocity"],
            "phi_desired": np.asarray(phi_d),
            "field_vx": V[:, 0],
            "field_vy": V[:, 1],
            "wrench_x": raw["wrench"][:, 0],
            "wrench_y": raw["wrench"][:, 1],
            "wrench_torque": raw["wrench"][:, 2],
            "env_work": raw["work"][:, 0],
            "actuator_work": raw["work"][:, 1],
        }

    def _check(self, c: Carry, new: Carry, k) -> Carry:
        """Record the first period whose state is non-finite or runs away.

        The state is not frozen: NaNs propagate harmlessly and every sample after the
        first bad one is discarded; the run stops at the end of the chunk.
        """
        st = self.setup
        # NaN and ±inf survive a sum
        total = sum(jnp.sum(x) for x in jax.tree.leaves((new.plant, new.qF, new.filt, new.obs)))
        finite = jnp.isfinite(total)
        fast = jnp.max(jnp.abs(new.plant.nu)) > st.runaway_speed
        strong = jnp.max(jnp.abs(new.lam_prev)) > st.runaway_force
        bad = (~finite) | fast | strong
        why = jnp.where(~finite, 1, jnp.where(fast, 2, 3))
        newly = c.alive & bad
        return new._replace(
            alive=c.alive & ~bad,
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
        if sens.noisy:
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
            z = mv(Phi, c.obs) + G0 * c.phi_prev[:, None] + G1 * (phi_m - c.phi_prev)[:, None]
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
        env = self.update_env(t, s, c.env)

        def f(tt, y, u, env):
            ss, filt, _ = y
            w = self.wrench(tt, ss, env)
            d, lam = P.dynamics(ss, u, w)
            dfilt = (
                jnp.zeros_like(filt)
                if bw is None
                else bw * (jax.vmap(to_robot_frame)(ss.theta, lam) - filt)
            )
            return d, dfilt, self.work_rates(ss, d, u, w)

        h = st.timing.physics_step
        w0 = self.wrench(t, s, env)
        d0, lam0 = P.dynamics(s, u, w0)

        def sub(i, y):
            # the held torques ride in the loop state rather than being a loop invariant
            # (XLA may sink invariants into the body; measured ~4 % faster this way)
            y, held = y[:3], y[3:]
            return (*RK4.step(lambda tt, yy: f(tt, yy, *held), t + i * h, y, h), *held)

        s1, filt1, work1, _, _ = jax.lax.fori_loop(
            0, st.timing.substeps, sub, (s, c.filt, c.work, u, env)
        )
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
            env=env,
            work=work1,
            alive=c.alive,
            k_dead=c.k_dead,
            why=c.why,
        )
        new = self._check(c, new, k)
        log = self._log(t, s, u, lam0, force_w, out, c.qF, w0, c.work) if with_log else None
        return new, log

    def _flywheel_inertia(self):
        return self.setup.controller.flywheel

    # -- continuous timing -----------------------------------------------------------
    def _continuous_control(self, t, s: PlantState, qF, env):
        """Controller outputs with the loop in ``(λ, φ̈)`` closed exactly."""
        st = self.setup
        P = self.plant
        N = self.N
        poses = P.robot_poses(s)
        eta = P.velocities(s)
        w = self.wrench(t, s, env)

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
        return out, d, lam, w

    def _continuous_period(self, c: Carry, k, with_log: bool):
        st = self.setup
        T = st.timing.period
        h = st.timing.physics_step
        t = k * T
        MF = self._flywheel_inertia()
        env = self.update_env(t, c.plant, c.env)

        def f(tt, y):
            ss, qF, _ = y
            out, d, _, w = self._continuous_control(tt, ss, qF, env)
            return d, out.tau_flywheel / MF, self.work_rates(ss, d, out.u, w)

        def sub(i, y):
            return RK4.step(f, t + i * h, y, h)

        s1, qF1, work1 = jax.lax.fori_loop(0, st.timing.substeps, sub, (c.plant, c.qF, c.work))
        out0, _, lam0, w0 = self._continuous_control(t, c.plant, c.qF, env)
        new = c._replace(plant=s1, qF=qF1, lam_prev=lam0, env=env, work=work1)
        new = self._check(c, new, k)
        log = None
        if with_log:
            log = self._log(t, c.plant, out0.u, lam0, lam0, out0, c.qF, w0, c.work)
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
        """``(params, carry, j0) -> (carry, log rows)`` over ``logs_per_chunk`` samples.

        Not yet jitted (``jax.jit`` it, or ``jax.vmap`` it for a batch): the parameter
        values are arguments, so every run of the same structure shares one compilation
        (and one entry of the persistent compilation cache).
        """
        st = self.setup
        every = st.timing.log_every
        n = self.n_logs if logs_per_chunk is None else logs_per_chunk

        def chunk(eng, c, j):
            period = eng._sampled_period if st.timing.mode == "sampled" else eng._continuous_period
            k0 = j * every
            c, log = period(c, k0, True)
            if every > 1:
                c = jax.lax.fori_loop(1, every, lambda i, cc: period(cc, k0 + i, False)[0], c)
            # one flat row per sample: one write per period instead of one per variable
            return c, jnp.concatenate([jnp.ravel(log[k]) for k in self._log_layout()])

        def run(params, c0, j0):
            eng = self.bind(params)
            return jax.lax.scan(
                lambda c, j: chunk(eng, c, j), c0, j0 + jnp.arange(n), unroll=UNROLL
            )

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

    def run_chunks(self, compiled, params: Params, c: Carry, on_chunk=None):
        """Run a compiled chunk of :meth:`build` over the whole run, from carry ``c``.

        Stops after the first chunk in which every run has diverged (one run, or every
        variant of a batch); the rows of the chunks not run are NaN, so sample indices
        stay aligned. ``on_chunk(i, carry)`` is called after chunk ``i``. Returns
        ``(final carry, rows)``, rows ``(…, samples, width)``.
        """
        n_chunks, per = self.chunking()
        parts = []
        for i in range(n_chunks):
            c, rows = compiled(params, c, jnp.asarray(i * per))
            parts.append(rows)
            if on_chunk:
                on_chunk(i, c)
            if not np.any(np.asarray(c.alive)):
                break
        jax.block_until_ready(c)
        rows = np.concatenate([np.asarray(p) for p in parts], axis=-2)
        if len(parts) < n_chunks:
            shape = list(rows.shape)
            shape[-2] = (n_chunks - len(parts)) * per
            rows = np.concatenate([rows, np.full(shape, np.nan)], axis=-2)
        return c, rows

    def run(self, progress=None):
        """Run to the end in chunks of one compiled scan.

        ``progress(stage, done, total)`` is called with ``("compile", 0, 1)``, then
        ``("run", simulated_s, total_s)`` after every chunk. Returns
        ``(times, logs, final_carry, status, timings)``.
        """
        import time as _time

        _, per = self.chunking()
        fn = jax.jit(self.build(per))
        c = self.initial_carry()
        params = self.params()
        t0 = _time.perf_counter()
        if progress:
            progress("compile", 0.0, 1.0)
        compiled = fn.lower(params, c, jnp.asarray(0)).compile()
        t1 = _time.perf_counter()
        sample_s = self.setup.timing.log_every * self.setup.timing.period

        def on_chunk(i, c):
            jax.block_until_ready(c)
            progress("run", (i + 1) * per * sample_s, self.n_logs * sample_s)

        c, rows = self.run_chunks(compiled, params, c, on_chunk if progress else None)
        t2 = _time.perf_counter()
        times, logs, status = self.finish(self.unpack(rows), c)
        logs = self.derive(logs)
        return times, logs, c, status, {"compile_s": t1 - t0, "run_s": t2 - t1}
