"""A task that switches between fields with a smooth blend (issue 33; docs/missions.md).

:class:`BlendedReference` holds ``F`` fields, time-invariant ones ``V_j(x_o)`` and at
most one self-paced path ``V̄_p(x_o, s) = (V_p(x_o, s), ω)`` (MODEL.md §1
"Self-pacing"), and follows their blend on the augmented coordinates ``z = (x_o, s)``::

    V̄(z; w) = Σ_j w_j V̄_j(z),   V̄_j(z) = (V_j(x_o), 0) for a time-invariant field,

with robot ``i``'s weights ``w_i`` (``Σ_j w_j = 1``) set by its schedule
(:class:`pvfc.control.scheduled.ScheduledController`: ``set: {field: …}`` moves them
from one field to another over the change's ramp, C²). Every robot carries a
pseudo-time ``s_i`` (inertia ``m_s,i``); it rests while no self-paced path is active
(its rate ``Σ_j w_j ω_j`` is 0 there) and runs at ``ω`` while the path is.

Passivity: the PVFC coupling ``Ω`` built from ``V̄(z; w(t))`` is skew whatever the
field and its time dependence (paper eq. (6)), so ``E_i`` changes only by the
environment's work and the schedule's supply while the fields switch; what a
time-varying field costs is convergence (the robots follow ``β V̄`` only as fast as the
blend lets them), not energy. docs/missions.md compares this with Dang et al.'s energy
compensation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.reference import (
    Pace,
    _contour_distances,
    desired_orientation,
)
from pvfc.fields.selfpaced import SelfPacedPathField
from pvfc.linalg import mv, vdot, wrap
from pvfc.params import pytree_dataclass

Array = jax.Array


@pytree_dataclass
class BlendParams:
    """Robot ``i``'s values of a blended task (leaves stacked over robots).

    Attributes
    ----------
    inertia : scalar array
        ``m_s,i = c_i m_s,ref`` (kg m²/rad²).
    s0 : scalar array
        The pseudo-time at ``t = 0`` (rad).
    weight : (F,) array
        The fields' weights ``w_i`` (the schedule replaces them every evaluation).
    """

    inertia: Array
    s0: Array
    weight: Array


class BlendedReference:
    """:class:`pvfc.parts.Reference` of a blend of fields (module docstring).

    Parameters
    ----------
    fields : sequence
        The fields, index 0 the scenario's ``field`` (active at the start): time-invariant
        :class:`~pvfc.fields.base.VelocityField` s and at most one
        :class:`~pvfc.fields.selfpaced.SelfPacedPathField`.
    orientation : str
        ``constant`` (``φ_off``) or ``tangent`` (along the blended ``V``, needs ``V ≠ 0``).
    pacing_inertia : float
        ``m_s,ref > 0`` (m²/rad²).
    """

    dim = 1

    def __init__(self, fields, orientation: str = "constant", pacing_inertia: float = 1.0):
        if orientation not in ("constant", "tangent"):
            raise ValueError(
                f"controller.orientation = {orientation!r} with a field schedule: use constant "
                "or tangent"
            )
        paced = [f for f in fields if isinstance(f, SelfPacedPathField)]
        if len(paced) > 1:
            raise ValueError("a field schedule may hold at most one self-paced path")
        if isinstance(fields[0], SelfPacedPathField):
            raise ValueError("a field schedule starts from a time-invariant field (field:)")
        if not pacing_inertia > 0:
            raise ValueError(f"field.pacing_inertia must be > 0 m²/rad², got {pacing_inertia!r}")
        self.fields = tuple(fields)
        self.path = paced[0] if paced else None
        self.field = fields[0]
        self.kind = orientation
        self.pacing_inertia = float(pacing_inertia)
        self.center = np.asarray(getattr(fields[0], "center", (0.0, 0.0)), dtype=float)
        self.nominal_rate = None if self.path is None else self.path.rate
        self.s0 = 0.0 if self.path is None else self.path.s0

    # -- the blended field on z = (x_o, s) ------------------------------------------------
    def blended(self, z, weight):
        """``V̄(z; w) = Σ_j w_j V̄_j(z)`` (3,).

        Parameters
        ----------
        z : (3,) array
            ``(x_o, s)`` (m, m, rad).
        weight : (F,) array
            The weights.
        """
        out = jnp.zeros(3, dtype=z.dtype)
        for j, f in enumerate(self.fields):
            v = f(z) if isinstance(f, SelfPacedPathField) else jnp.concatenate(
                [f(z[:2]), jnp.zeros(1, dtype=z.dtype)]
            )  # fmt: skip
            out = out + weight[j] * v
        return out

    def params(self, c) -> BlendParams:
        """``m_s,i = c_i m_s,ref``, ``s(0)`` and the weights ``(1, 0, …)``.

        Parameters
        ----------
        c : (N,) array
            Every robot's ``c_i`` (kg).
        """
        w = np.zeros((int(np.shape(c)[0]), len(self.fields)))
        w[:, 0] = 1.0
        return BlendParams(
            inertia=c * self.pacing_inertia, s0=jnp.full(jnp.shape(c), self.s0),
            weight=jnp.asarray(w),
        )  # fmt: skip

    def init(self, params: BlendParams) -> Pace:
        """The pseudo-time at ``s0``, at rest.

        Parameters
        ----------
        params : BlendParams
            Its parameters.
        """
        return Pace(params.s0, jnp.zeros_like(params.s0))

    def virtual_mass(self, c, params: BlendParams):
        """``diag(c_i, c_i, m_s,i)``.

        Parameters
        ----------
        c : scalar array
            ``c_i`` (kg).
        params : BlendParams
            Robot ``i``'s values.
        """
        return jnp.stack([c, c, params.inertia])

    def augment(self, params, state: Pace, xo, xo_dot):
        """``((x_o, s_i), (ẋ_o, ṡ_i))``.

        Parameters
        ----------
        params, state
            Its parameters and state.
        xo, xo_dot : (2,) arrays
            The object's position and velocity.
        """
        return (
            jnp.concatenate([xo, state.s[None]]),
            jnp.concatenate([xo_dot, state.s_dot[None]]),
        )

    def velocity(self, params: BlendParams, state: Pace, xo):
        """``(V̄, ∂V̄/∂z)`` at ``(x_o, s_i)`` with robot ``i``'s weights.

        Parameters
        ----------
        params : BlendParams
            Robot ``i``'s values (its weights).
        state : Pace
            Its pseudo-time.
        xo : (2,) array
            The object's centre (m).
        """
        z = jnp.concatenate([xo, state.s[None]])
        w = params.weight
        V = self.blended(z, w)
        return V, jax.jacfwd(lambda zz: self.blended(zz, w))(z)

    def orientation(self, params, state: Pace, accel, xo, xo_dot, V, dV, phi, phi_off):
        """``(φ_d, φ̇_d, φ̈_d)``: ``constant``, ``φ_off``; ``tangent``,
        ``φ_d = atan2(V_y, V_x) + φ_off`` of the blended field, its rates along
        ``ż = (ẋ_o, ṡ_i)`` and ``z̈ = (β ∂V/∂x ẋ_o, s̈_i)`` (the converged motion).

        Parameters
        ----------
        params : BlendParams
            Robot ``i``'s values.
        state : Pace
            Its pseudo-time.
        accel : (1,) array
            ``s̈_i``.
        xo, xo_dot : (2,) arrays
            The object's position and velocity.
        V, dV : arrays
            :meth:`velocity`.
        phi, phi_off : scalar arrays
            The measured ``φ`` and ``φ_off`` (rad).
        """
        if self.kind == "constant":
            return phi + wrap(phi_off - phi), jnp.zeros_like(phi), jnp.zeros_like(phi)
        w = params.weight
        z, zd = self.augment(params, state, xo, xo_dot)
        b2 = vdot(xo_dot, xo_dot) / jnp.maximum(vdot(V[:2], V[:2]), 1e-12)
        beta = jnp.where(b2 > 0, jnp.sqrt(jnp.where(b2 > 0, b2, 1.0)), 0.0)
        zdd = jnp.concatenate([beta * mv(dV[:2, :2], xo_dot), accel[:1]])

        def angle(zz):
            v = self.blended(zz, w)
            return jnp.arctan2(v[1], v[0])

        def rate(zz, vv):
            return jax.jvp(angle, (zz,), (vv,))

        (raw, r), (_, acc) = jax.jvp(rate, (z, zd), (zd, zdd))
        return phi + wrap(raw + phi_off - phi), r, acc

    def kinetic(self, params: BlendParams, state: Pace):
        """``½ m_s,i ṡ_i²`` (J).

        Parameters
        ----------
        params, state
            Its parameters and state.
        """
        return 0.5 * params.inertia * state.s_dot**2

    def guard_velocity(self, params: BlendParams, state: Pace, c, xo_dot):
        """``(ẋ_o, sqrt(m_s,i/c_i) ṡ_i)``.

        Parameters
        ----------
        params, state
            Its parameters and state.
        c : scalar array
            ``c_i`` (kg).
        xo_dot : (2,) array
            The object's velocity.
        """
        return jnp.concatenate([xo_dot, (jnp.sqrt(params.inertia / c) * state.s_dot)[None]])

    def drive(self, params, state, xo, accel):
        """``s̈_i`` as the law gives it (no correction).

        Parameters
        ----------
        params, state
            Its parameters and state.
        xo : (2,) array
            Robot ``i``'s estimate of the object (unused).
        accel : (1,) array
            ``s̈_i``.
        """
        return accel

    def advance(self, state: Pace, accel, period) -> Pace:
        """``s ← s + T ṡ + ½ T² s̈``, ``ṡ ← ṡ + T s̈``.

        Parameters
        ----------
        state : Pace
            The pseudo-time.
        accel : array
            ``s̈`` on the last axis.
        period : float
            ``T_c`` (s).
        """
        a = accel[..., 0]
        return Pace(state.s + period * state.s_dot + 0.5 * period**2 * a,
                    state.s_dot + period * a)  # fmt: skip

    def rate(self, state: Pace, accel) -> Pace:
        """``(ṡ, s̈)``.

        Parameters
        ----------
        state : Pace
            The pseudo-time.
        accel : array
            ``s̈`` on the last axis.
        """
        return Pace(state.s_dot, accel[..., 0])

    def reserved_energy(self, params: BlendParams):
        """``½ m_s,i ω²`` (J) with a self-paced path among the fields, else 0.

        Parameters
        ----------
        params : BlendParams
            Every robot's values.
        """
        rate = 0.0 if self.path is None else self.path.rate
        return 0.5 * params.inertia * rate**2

    def log_layout(self, n: int) -> dict[str, tuple[int, ...]]:
        """Each robot's pseudo-time and its rate.

        Parameters
        ----------
        n : int
            Robots.
        """
        return {"pseudo_time": (n,), "pseudo_time_rate": (n,)}

    def log(self, state: Pace) -> dict:
        """``pseudo_time``, ``pseudo_time_rate``.

        Parameters
        ----------
        state : Pace
            Every robot's pseudo-time.
        """
        return {"pseudo_time": state.s, "pseudo_time_rate": state.s_dot}

    signal_inputs: tuple[str, ...] = ("pseudo_time", "field_weight")

    def signals(self, row: dict, phi_off) -> dict:
        """``phi_desired`` and ``field`` at robot 0's pseudo-time and weights.

        Parameters
        ----------
        row : dict
            The sample's entries (``xo``, ``phi``, ``pseudo_time``, ``field_weight``).
        phi_off : scalar array
            ``φ_off`` (rad).
        """
        z = jnp.concatenate([jnp.asarray(row["xo"]), row["pseudo_time"][:1]])
        v = self.blended(z, row["field_weight"][0])[:2]
        phi = row["phi"]
        raw = jnp.arctan2(v[1], v[0]) + phi_off if self.kind == "tangent" else phi_off
        return {"phi_desired": phi + wrap(raw - phi), "field": v}

    def speed_bound(self) -> float:
        """The largest of the fields' bounds of ``|V|`` (m/s; a time-invariant field's by
        its ``speed_bound`` where it has one, else its ``speed``)."""
        out = 0.0
        for f in self.fields:
            b = f.speed_bound() if hasattr(f, "speed_bound") else getattr(f, "speed", 0.0)
            out = max(out, float(b))
        return out

    def start_velocity(self, xo) -> np.ndarray:
        """``V_0(x_o)`` at the start (m/s).

        Parameters
        ----------
        xo : (2,) array_like
            The object's initial centre (m).
        """
        return np.asarray(self.fields[0](jnp.asarray(xo, dtype=float)))

    def start_orientation(self, xo, phi_off: float) -> float:
        """``φ_d`` at the start (rad).

        Parameters
        ----------
        xo : (2,) array_like
            The object's initial centre (m).
        phi_off : float
            ``φ_off`` (rad).
        """
        if self.kind == "constant":
            return float(phi_off)
        v = self.start_velocity(xo)
        return float(np.arctan2(v[1], v[0]) + phi_off)

    def orientation_along(self, xo, v, phi, phi_off):
        """``(φ_d, φ̇_d)`` of the first field along ``v`` (the log's radial fallback).

        Parameters
        ----------
        xo, v : (2,) arrays
            Position and velocity.
        phi, phi_off : scalar arrays
            ``φ`` and ``φ_off`` (rad).
        """
        return desired_orientation(xo, v, phi, jnp.asarray(self.center), phi_off)

    def contour_distances(self, points) -> np.ndarray:
        """Distances from the nearest of the fields' contours (m: the metrics, which do
        not know which field was active when); per field, :meth:`contour_distances_of`.

        Parameters
        ----------
        points : (K, 2) array_like
            Positions (m).
        """
        return np.min([_contour_distances(f, points) for f in self.fields], axis=0)

    def contour_distances_of(self, j: int, points) -> np.ndarray:
        """Distances from field ``j``'s contour (m; the tour's per-phase metric).

        Parameters
        ----------
        j : int
            The field's index.
        points : (K, 2) array_like
            Positions (m).
        """
        return _contour_distances(self.fields[j], points)

    def obstacle_clearances(self, points):
        """No obstacles in a blend (``None``).

        Parameters
        ----------
        points : (K, 2) array_like
            Positions (m).
        """
        return None
