"""The exact energy budget of the robots' virtual energies (MODEL.md §9, docs/passivity.md).

Robot ``i``'s virtual energy ``E_i = ½ c_i |v̂_i|² + ½ M_F,i q̇_F,i²`` (MODEL.md §5, paper
eqs. 69–71; ``v̂_i`` its estimate of ``ẋ_o``, ``c_i = μ + ρ_i m``) is constant with exact
signals in continuous time (P1, P2). :class:`BudgetLoop` runs a scenario's closed loop
unchanged and integrates, with the plant's own Runge–Kutta stages, the powers into which
the change of ``Σ_i E_i`` splits, each a physical quantity computed from the true and the
believed signals, none a remainder. Their sum is ``Σ E_i(t) − Σ E_i(0)`` up to the
integrator's error (``O(h⁴)`` over a run, ``h`` the physics step).

The split. With ``v``, ``a`` the true velocity and acceleration of ``x_o``, ``M_c = Σ c_i``
and ``M = N μ + m`` (the true payload), the lossless PVFC (``q̇_F τ_F = −v̂ᵀ τ``, P1) gives
``d Σ E/dt = Σ c_i v̂_iᵀ v̂̇_i − Σ v̂_iᵀ τ_i``, and the object's and the joints' equations

``M a = Σ τ_i + Σ ν'_I,i + μ Σ (ρ̂_i − ρ_i) − Σ δ_i + F_ext``

(``m a = Σ λ_i + F_ext``; ``ν_i = τ_i + ν'_I,i + μ ρ̂_i``, eqs. 65–66 and 74, with
``ρ̂_i = φ̂̈ E R̂ a_i − φ̂̇² R̂ a_i`` from robot ``i``'s estimates and ``ρ_i`` the true value;
``δ_i = ν_i − μ p̈_i − λ_i`` the force at joint ``i`` that the minor loop (MODEL.md §5
step 6) fails to realise). ``δ_i = μ J_x M_r⁻¹ (g°_i − g_i)``: ``g_i`` the generalized
force the wheels and the castor actually apply (``G`` times the torques after saturation
and friction, plus the castor's rolling resistance), ``g°_i = M_r η̇° + f_r + J_xᵀ λ_i``,
``η̇° = J_x⁻¹((ν_i − λ_i)/μ − J̇_x η_i)``, the one that would make the joint the point
mass ``μ`` exactly (true robot, true state, true ``λ``). ``g°_i − g_i`` is a telescoping sum
of the minor loop evaluated with one input at a time taken from truth to belief: the
sample instant, the force sensor, the robot's own estimates ``(θ̂, η̂)``, the believed
model, the saturation and the friction. Each difference's power at the object's
translation, ``−vᵀ μ J_x M_r⁻¹ (·)``, is one term.

Terms (:data:`TERMS`; result variables ``budget_<term>``, J since ``t = 0``):

``environment``
    ``∫ vᵀ F_ext dt``: the environment's work on the object's translation (paper eq. 4).
``friction``
    ``−∫ vᵀ μ J_x M_r⁻¹ (G (f(ϕ̇) − f̂(η̂)) − g_castor) dt``: the wheel friction the
    compensation leaves (true ``f`` at the true wheel rates against the believed ``f̂``
    at the measured ones) and the castor's rolling resistance.
``estimate_tau``
    ``∫ Σ (v − v̂_i)ᵀ τ_i dt``: MODEL.md §9's second term, the flywheel pays ``v̂ᵀτ``,
    the plant receives ``vᵀτ`` (sampled: ``v``, ``v̂``, ``τ`` at the sample).
``estimate_loop``
    The other estimates: ``∫ vᵀ Σ ν'_I,i`` (the robots' orientation and squeeze commands,
    which cancel when their estimates agree), ``∫ μ vᵀ Σ (ρ̂_i − ρ_i)`` (the observer's
    ``φ̂̇``, ``φ̂̈``) and the minor loop's ``(θ̂, η̂)`` against the true ``(θ, η)``.
``estimate_offset``
    ``Σ ½ c_i (|v̂_i|² − |v|²)`` now minus at ``t = 0``: the estimate's kinetic energy
    against the true one (a state, bounded).
``force_sensing``
    The minor loop's measured force (the filter ``10/(s+10)``'s lag, noise) against the
    true ``λ_i``.
``model``
    ``∫ (M_c − M) vᵀ a dt`` (the believed payload mass) and the minor loop's believed
    robots (``M_r``, ``G``, ``h``, a castor's mass) against the true ones.
``saturation``
    The torques the limit cut.
``drive_lag``
    ``−∫ vᵀ μ J_x M_r⁻¹ G (τ_cmd − τ_a) dt``: the torque the drives' current loop
    (``plant.current_loop``) has not yet applied; zero without one.
``sampling``
    The zero-order hold: the minor loop's ``g°`` at the sample against at the instant,
    ``∫ (v − v_k)ᵀ Σ τ_i`` and ``μ ∫ vᵀ Σ (ρ_i(t_k) − ρ_i(t))`` (the PVFC force and the
    object terms held over the period), and the flywheel's explicit update
    ``½ M_F (T τ_F / M_F)²`` (MODEL.md §9's ``½ c|Δv|²`` kind). Zero in continuous timing.
``guard``
    ``½ M_F (q̇_F⁺² − q̇_F²)`` of every clip of the energy guard (docs/passivity.md), at
    every period's start in both timings (:class:`pvfc.parts.Guarding`).

Sampled timing evaluates the law's side (``τ_i``, ``ν_i``, the minor loop's variants) at the
sample and the plant's side (``v``, ``λ``, ``M_r``, friction) at every stage; continuous
timing evaluates both at every stage. Supported: the minimal-coordinate plant, the
decentralized controller on a plain field (a self-paced path's pseudo-time energy and a
schedule are not split), no command channel.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from pvfc.control.decentralized import (
    DecentralizedController,
    friction_compensation,
    minor_loop,
    object_from_robot,
)
from pvfc.control.objectlevel import point_mass_pvfc
from pvfc.fields.reference import FieldReference
from pvfc.integrators import RK4, keep_first
from pvfc.linalg import mtv, mv, perp, rot, vdot
from pvfc.models import robot as rb
from pvfc.params import is_concrete
from pvfc.parts import Analog
from pvfc.plants.minimal import MinimalPlant
from pvfc.sim import variables
from pvfc.sim.loop import ClosedLoop, at_start, start_zeros

Array = jax.Array

#: the budget's terms, in the order of the logged ``budget`` signal (module docstring):
#: the result variables ``budget_<term>`` of :data:`pvfc.sim.variables.REGISTRY`
TERMS = tuple(v.name.removeprefix("budget_") for v in variables.REGISTRY if v.source == "budget")
_I = {name: i for i, name in enumerate(TERMS)}
NB = len(TERMS)


class BudgetState(NamedTuple):
    """The budget's accumulators.

    Attributes
    ----------
    total : (len(TERMS),) array
        Each term summed since ``t = 0`` (J); ``estimate_offset`` is a state, not summed.
    offset0 : () array
        ``Σ ½ c_i (|v̂_i|² − |v|²)`` at ``t = 0`` (J).
    """

    total: Array
    offset0: Array


class BudgetCarry(NamedTuple):
    """:class:`pvfc.sim.loop.Carry` with the budget's accumulators.

    Attributes
    ----------
    plant, analog, sensors, controller, env, health, net
        As :class:`pvfc.sim.loop.Carry`.
    budget : BudgetState
        The budget's accumulators.
    """

    plant: Any
    analog: Any
    sensors: Any
    controller: Any
    env: Array
    health: Any
    net: Any
    budget: BudgetState


class Held(NamedTuple):
    """The law's side of the budget at one instant (the sample, or a stage in
    continuous timing); leaves stacked over robots but ``v_s``.

    Attributes
    ----------
    v_s : (2,) array
        The true ``ẋ_o`` at that instant.
    rho_s : (N, 2) array
        The true ``ρ_i = φ̈ E R a_i − φ̇² R a_i`` there.
    vhat, tau, nu_I, rho_hat, nu : (N, 2) arrays
        ``v̂_i``, the PVFC force ``τ_i``, ``ν'_I,i``, ``ρ̂_i`` and ``ν_i`` of the law.
    g1, g1p, g2, g3, g4 : (N, 2) arrays
        The minor loop's generalized force with: the true robot (castor terms
        included), true ``θ, η, λ``; the true robot's nominal model (the law's form);
        then the measured force; then the robot's own ``θ̂, η̂``; then the believed
        robot (``G (u − f̂)``).
    comp : (N, 2) array
        The friction compensation ``f̂(η̂)`` added to the torques (N m).
    cmd : (N, 2) array
        The commanded torques (N m); with a current-loop lag the plant applies others.
    """

    v_s: Array
    rho_s: Array
    vhat: Array
    tau: Array
    nu_I: Array
    rho_hat: Array
    nu: Array
    g1: Array
    g1p: Array
    g2: Array
    g3: Array
    g4: Array
    comp: Array
    cmd: Array


def _solve2(M, x):
    """``M⁻¹ x`` for a 2×2 ``M``."""
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    return jnp.stack([M[1, 1] * x[0] - M[0, 1] * x[1], M[0, 0] * x[1] - M[1, 0] * x[0]]) / det


def _is(value, number) -> bool:
    return is_concrete(value) and float(value) == number


def _clipped_and_castor(P, s, eta, u):
    """The torques after the plant's saturation and the castors' rolling resistance as
    generalized forces (N, 2), as :meth:`pvfc.models.Plant.dynamics` applies them."""
    o = P.options
    lim = o.torque_limit
    clipped = u if _is(lim, float("inf")) else jnp.clip(u, -lim, lim)
    if _is(o.castor_rolling, 0.0):
        return clipped, jnp.zeros_like(u)
    castor = jax.vmap(rb.castor_rolling_force, in_axes=(0, 0, 0, 0, None, None))(
        P.robots, s.theta, s.beta, eta, o.castor_rolling, o.castor_smoothing
    )
    return clipped, castor


class BudgetLoop(ClosedLoop):
    """A :class:`~pvfc.sim.loop.ClosedLoop` that also logs the energy budget
    (module docstring) as the signal ``budget`` (``len(TERMS)`` values a sample).

    The budget's integrals ride along as extra states of the same Runge–Kutta steps, so
    every other logged array is the plain loop's, to rounding (the compiled program
    differs: measured ≤ 3e-11 relative over 2 s of ``push``, tests/test_budget.py).

    Parameters
    ----------
    loop : ClosedLoop
        The scenario's loop (:func:`pvfc.scenarios.build.build`).

    Raises
    ------
    ValueError
        Naming the scenario key, for a loop the budget does not split.
    """

    def __init__(self, loop: ClosedLoop):
        if not isinstance(loop.plant, MinimalPlant):
            raise ValueError(
                f"the energy budget needs plant.type = minimal (its Runge-Kutta stages), "
                f"got a {type(loop.plant).__name__}"
            )
        if type(loop.controller) is not DecentralizedController:
            raise ValueError(
                "the energy budget splits the decentralized PVFC's virtual energies: it "
                f"needs controller.type = decentralized without a schedule, got a "
                f"{type(loop.controller).__name__}"
            )
        if not isinstance(loop.controller.reference, FieldReference):
            raise ValueError(
                "the energy budget needs a plain field (field.type without self-pacing): "
                f"the task {type(loop.controller.reference).__name__} holds energy of its own"
            )
        if loop.network is not None:
            raise ValueError(
                "the energy budget needs the torques applied in the period they are "
                "computed: remove the network section (a command channel delays them)"
            )
        structure = None if loop.structure is None else loop.structure + " | energy budget"
        super().__init__(
            loop.plant, loop.sensors, loop.controller, loop.timing, loop.initial,
            environment=loop.environment, divergence=loop.divergence, params=loop.params(),
            structure=structure,
        )  # fmt: skip

    def _merge_layouts(self):
        out = super()._merge_layouts()
        out["budget"] = (NB,)
        return out

    def _initial_carry(self, p, initial):
        c = super()._initial_carry(p, initial)
        return BudgetCarry(*c, BudgetState(jnp.zeros(NB), jnp.zeros(())))

    def step(self, params, carry, k, with_log: bool = True):
        """One control period with the budget (:meth:`pvfc.sim.loop.ClosedLoop.step`).

        Parameters
        ----------
        params : LoopParams
            The parameter values.
        carry : BudgetCarry
            The carry at the period's start.
        k : int array
            The period's index.
        with_log : bool
            Build the log.

        Returns
        -------
        carry : BudgetCarry
        log : dict or None
            The plain loop's log and ``budget`` (at the period's start).
        """
        if self.timing.mode == "sampled":
            return self._sampled_budget(params, carry, k, with_log)
        return self._continuous_budget(params, carry, k, with_log)

    # -- the law's side -----------------------------------------------------------------
    def _law_side(self, p, P, s, lam, nudot, meas, qF, nu_prime, u) -> Held:
        """:class:`Held` at one instant: plant state ``s`` with the joint forces ``lam``
        and ``ν̇ = nudot`` under the torques ``u``; the law's measurement, its flywheel
        ``qF`` (after the guard) and its ``ν'_i``."""
        kc, ref = p.controller, self.controller.reference
        mu = kc.mu

        def law(k, m, q):
            xo, v = object_from_robot(k.robot, k.attachment, m)
            _, zdot = ref.augment(k.reference, (), xo, v)
            V, dV = ref.velocity(k.reference, (), xo)
            mass = ref.virtual_mass(k.c, k.reference)
            tau_z, _, _ = point_mass_pvfc(mass, zdot, q, V, dV, k.energy, k.flywheel, k.gamma)
            Ra = mv(rot(m.phi), k.attachment)
            return v, tau_z[:2], m.phi_ddot * perp(Ra) - m.phi_dot**2 * Ra

        vhat, tau, rho_hat = jax.vmap(law)(kc, meas, qF)
        nu = nu_prime + mu[:, None] * rho_hat
        if self.controller.compensate:
            comp = jax.vmap(friction_compensation)(
                kc.robot, meas.eta, kc.comp_viscous, kc.comp_coulomb, kc.comp_smoothing
            )
        else:
            comp = jnp.zeros_like(u)

        def truth(pt, a_i, th, be, lam_i, nu_i, m, mu_i, u_i, comp_i):
            _, eta, _, Mr, fr, Jinv = P._robot_terms(pt, a_i, th, be, s.phi, s.nu)
            Jx = rb.joint_jacobian(pt, th)
            G = rb.input_matrix(pt)
            Ra = mv(rot(s.phi), a_i)
            rho = nudot[2] * perp(Ra) - s.nu[2] ** 2 * Ra
            eta_dot = mv(Jinv, (nu_i - lam_i) / mu_i - rb.joint_jacobian_dot_eta(pt, th, eta))
            g1 = mv(Mr, eta_dot) + fr + mtv(Jx, lam_i)
            g1p = mv(G, minor_loop(pt, mu_i, th, eta, lam_i, nu_i))
            g2 = mv(G, minor_loop(pt, mu_i, th, eta, m.force, nu_i))
            g3 = mv(G, minor_loop(pt, mu_i, m.pose[2], m.eta, m.force, nu_i))
            return rho, g1, g1p, g2, g3, mv(G, u_i - comp_i)

        rho, g1, g1p, g2, g3, g4 = jax.vmap(truth)(
            P.robots, P.attachments, s.theta, s.beta, lam, nu, meas, mu, u, comp
        )
        return Held(s.nu[:2], rho, vhat, tau, nu_prime - tau, rho_hat, nu, g1, g1p, g2, g3, g4,
                    comp, u)  # fmt: skip

    def _offset(self, p, s, vhat):
        """``Σ ½ c_i (|v̂_i|² − |v|²)`` (J)."""
        v = s.nu[:2]
        return jnp.sum(0.5 * p.controller.c * (vdot(vhat, vhat) - vdot(v, v)))

    # -- the plant's side: the powers at a stage --------------------------------------------
    def _powers(self, p, H: Held, P, s, d, lam, u, w) -> Array:
        """The budget's powers (W, in :data:`TERMS`' order) at a stage: plant state ``s``,
        derivative ``d``, joint forces ``lam``, torques ``u`` as the drives apply them
        (the command ``H.cmd`` without a current-loop lag), wrench ``w``."""
        kc = p.controller
        mu = kc.mu
        v, a = s.nu[:2], d.nu[:2]

        def robot(pt, a_i, th, be, lam_i, nu_i, mu_i):
            _, eta, _, Mr, fr, Jinv = P._robot_terms(pt, a_i, th, be, s.phi, s.nu)
            Jx = rb.joint_jacobian(pt, th)
            Ra = mv(rot(s.phi), a_i)
            rho = d.nu[2] * perp(Ra) - s.nu[2] ** 2 * Ra
            eta_dot = mv(Jinv, (nu_i - lam_i) / mu_i - rb.joint_jacobian_dot_eta(pt, th, eta))
            g0 = mv(Mr, eta_dot) + fr + mtv(Jx, lam_i)
            return rho, g0, eta, Mr, Jx, rb.input_matrix(pt)

        rho, g0, eta, Mr, Jx, G = jax.vmap(robot)(
            P.robots, P.attachments, s.theta, s.beta, lam, H.nu, mu
        )
        eff = P.effective_torques(u, jax.vmap(rb.wheel_rates)(P.robots, eta))
        clipped, castor = _clipped_and_castor(P, s, eta, u)

        def pw(x):
            # a generalized force x_i missing at robot i's wheels takes μ J_x M_r⁻¹ x_i
            # from its joint's realised force: the power of that at the object's translation
            def one(mu_i, J, M, x_i):
                return -vdot(v, mu_i * mv(J, _solve2(M, x_i)))

            return jnp.sum(jax.vmap(one)(mu, Jx, Mr, x))

        def gm(x):  # G_i x_i
            return jnp.einsum("nij,nj->ni", G, x)

        tau_sum = jnp.sum(H.tau, axis=0)
        env = jnp.zeros(()) if w is None else vdot(v, w[:2])
        M_true = jnp.sum(mu) + P.payload.mass
        terms = {
            "environment": env,
            "friction": pw(gm(clipped - eff - H.comp) - castor),
            "estimate_tau": jnp.sum(vdot(H.v_s - H.vhat, H.tau)),
            "estimate_loop": vdot(v, jnp.sum(H.nu_I, axis=0))
            + jnp.sum(mu * vdot(v, H.rho_hat - H.rho_s)) + pw(H.g2 - H.g3),
            "estimate_offset": jnp.zeros(()),
            "force_sensing": pw(H.g1p - H.g2),
            "model": (jnp.sum(kc.c) - M_true) * vdot(v, a) + pw(H.g1 - H.g1p)
            + pw(H.g3 - H.g4),
            "saturation": pw(gm(u - clipped)),
            "drive_lag": pw(gm(H.cmd - u)),
            "sampling": vdot(v - H.v_s, tau_sum) + jnp.sum(mu * vdot(v, H.rho_s - rho))
            + pw(g0 - H.g1),
            "guard": jnp.zeros(()),
        }
        return jnp.stack([terms[name] for name in TERMS])

    # -- the two timings ------------------------------------------------------------------
    def _sampled_budget(self, p, c: BudgetCarry, k, with_log: bool):
        T = self.timing.period
        ctl, plant = self.controller, self.plant
        t = k * T
        truth = plant.truth(p.plant, c.plant)
        key = jax.random.fold_in(jax.random.PRNGKey(p.seed), k) if self.sensors.noisy else None
        sens, meas, slog = self.sensors.step(p.sensors, c.sensors, truth, c.analog, key)
        ctrl, u, clog = ctl.step(p.controller, c.controller, meas, t)
        env = self.environment.step(c.env, t, truth.object_pose[:2])
        wrench = self.environment.wrench(env)
        rate = self.sensors.analog(p.sensors)
        analog = None if rate is None else Analog(rate, c.analog)
        # the sample: the true joint forces and accelerations under the held torques
        P = plant._bind(p.plant)
        s = c.plant.q
        w0 = plant._wrench(wrench, t, s, None if wrench is None else wrench.state)
        # the torques the drives apply at the sample (the command without a current loop)
        a0 = u if c.plant.applied is None else c.plant.applied
        d0, lam0 = P.dynamics(s, a0, w0)
        q_guarded = clog["flywheel_velocity"]
        H = self._law_side(p, P, s, lam0, d0.nu, meas, q_guarded, clog["nu_prime"], u)
        MF = p.controller.flywheel
        guard = jnp.sum(0.5 * MF * (q_guarded**2 - c.controller.flywheel**2))
        flywheel_2nd = jnp.sum(0.5 * MF * (ctrl.flywheel - q_guarded) ** 2)
        X = self._offset(p, s, H.vhat)
        b = c.budget
        offset0 = jnp.where(k == 0, X, b.offset0)
        # the guard at t = 0 acts before the logged E(0)
        total = b.total.at[_I["guard"]].add(jnp.where(k > 0, guard, 0.0))
        row = total.at[_I["estimate_offset"]].set(X - offset0)

        def integrand(P_, ss, d, lam, uu, w):
            return self._powers(p, H, P_, ss, d, lam, uu, w)

        ps, y, plog, acc = plant.step_integrating(
            p.plant, c.plant, u, t, T, integrand, wrench, analog
        )  # fmt: skip
        total = (total + acc).at[_I["sampling"]].add(flywheel_2nd)
        health = self.divergence.step(
            c.health, k, self.watched(ps, ctrl, y, sens), plant.truth(p.plant, ps)
        )
        log = {**plog, **slog, **clog, "u": u, "budget": row} if with_log else None
        return BudgetCarry(ps, y, sens, ctrl, env, health, c.net, BudgetState(total, offset0)), log

    def _continuous_budget(self, p, c: BudgetCarry, k, with_log: bool):
        T = self.timing.period
        h = self.timing.physics_step
        t = k * T
        plant = self.plant
        env = self.environment.step(c.env, t, plant.truth(p.plant, c.plant).object_pose[:2])
        wrench = self.environment.wrench(env)
        P = plant._bind(p.plant)

        def held(ps, cs, out):
            return self._law_side(
                p, P, ps.q, out.truth.joint_force, out.derivative.q.nu, out.meas,
                cs.flywheel, out.log["nu_prime"], out.u,
            )  # fmt: skip

        def f(tt, y):
            ps, cs, _ = y
            out = self.continuous_control(p, tt, ps, cs, wrench)
            H = held(ps, cs, out)
            applied = out.u if ps.applied is None else ps.applied
            pw = self._powers(
                p, H, P, ps.q, out.derivative.q, out.truth.joint_force, applied, out.wrench
            )  # fmt: skip
            return (out.derivative, out.rate, pw), at_start(out)

        def sub(i, y):
            y, first = y[:3], y[3]
            y, at = RK4.step(f, t + i * h, y, h, has_aux=True)
            return (*y, keep_first(i, first, at))

        cs0 = self.guarded(p, t, c.plant, c.controller)
        ps1, cs1, acc, (u0, clog, tr0, w0, meas0) = jax.lax.fori_loop(
            0, self.timing.substeps, sub,
            (c.plant, cs0, jnp.zeros(NB),
             start_zeros(self.continuous_control, p, t, c.plant, cs0, wrench)),
        )  # fmt: skip
        X = self._offset(p, c.plant.q, clog["xo_dot_hat"])
        b = c.budget
        offset0 = jnp.where(k == 0, X, b.offset0)
        MF = p.controller.flywheel
        guard = jnp.sum(0.5 * MF * (cs0.flywheel**2 - c.controller.flywheel**2))
        # the guard at t = 0 acts before the logged E(0)
        total = b.total.at[_I["guard"]].add(jnp.where(k > 0, guard, 0.0))
        row = total.at[_I["estimate_offset"]].set(X - offset0)
        ps1 = plant.with_outputs(ps1, tr0)
        health = self.divergence.step(
            c.health, k, self.watched(ps1, cs1, c.analog, c.sensors), plant.truth(p.plant, ps1)
        )
        new = c._replace(
            plant=ps1, controller=cs1, env=env, health=health,
            budget=BudgetState(total + acc, offset0),
        )  # fmt: skip
        log = None
        if with_log:
            plog = plant.continuous_log(c.plant, tr0, w0)
            log = {**plog, **self.sensors.continuous_log(tr0, meas0), **clog, "u": u0,
                   "budget": row}  # fmt: skip
        return new, log
