"""The task as a part of the closed loop: a velocity field and an orientation reference,
with self-pacing's pseudo-time as the task's own state (:class:`pvfc.parts.Reference`).

Two references:

* :class:`FieldReference`: a time-invariant field ``V(x_o)`` (MODEL.md §2) and the
  orientation reference ``φ_d`` (``radial`` about a centre, the paper's eqs. 78–80 as
  corrected in MODEL.md §8; ``tangent`` along the field; ``constant``). It adds no
  coordinate to the virtual system and has no state.
* :class:`PacedReference`: a self-paced path (MODEL.md §1 "Self-pacing"; paper §2.1,
  refs. (4)(5)): the field ``V̄(x_o, s) = (V(x_o, s), ω)`` on the coordinates augmented
  by the pseudo-time ``s``, which each robot integrates itself (its state ``(s_i, ṡ_i)``,
  inertia ``m_s,i``); ``φ_d`` along the path's tangent at ``s_i`` or constant.

A controller evaluates its reference once per period: :meth:`~FieldReference.velocity`
(``V̄``, ``∂V̄`` on the augmented coordinates ``z``), its PVFC law on the augmented
virtual mass (:meth:`~FieldReference.virtual_mass`), then
:meth:`~FieldReference.orientation` with the reference coordinates' accelerations the
law produced. The state methods are elementwise, so they apply to one robot's state
and to the stack of every robot's alike.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.base import in_blocks
from pvfc.fields.obstacles import ObstacleField
from pvfc.fields.selfpaced import SelfPacedPathField
from pvfc.linalg import mv, vdot, wrap
from pvfc.params import pytree_dataclass
from pvfc.runtime import Cache

Array = jax.Array

#: the orientation references a scenario may select (``controller.orientation``)
ORIENTATIONS = ("radial", "tangent", "constant")


def desired_orientation(xo, xo_dot, phi, center, phi_off):
    """``φ_d`` and ``φ̇_d`` (eqs. 78–79 as corrected in MODEL.md §8).

    ``φ_d = atan2(y_c, x_c) + φ_off`` about the field's centre, made continuous by
    taking it within π of the measured ``φ``; ``φ̇_d`` along the actual velocity.

    Parameters
    ----------
    xo : (2,) array
        Object centre ``x_o`` (m).
    xo_dot : (2,) array
        Its actual velocity (m/s).
    phi : scalar array
        Measured ``φ`` (rad), the branch ``φ_d`` is taken near.
    center : (2,) array
        Centre about which the radial angle is measured (m).
    phi_off : scalar array
        ``φ_off`` (rad), added to the radial angle.

    Returns
    -------
    phi_d : scalar array
        ``φ_d`` (rad), within π of ``phi``.
    phi_d_dot : scalar array
        ``φ̇_d = (x_c ẏ_c − y_c ẋ_c)/(x_c² + y_c²)`` (rad/s) relative to ``center``.
    """
    r = xo - center
    raw = jnp.arctan2(r[1], r[0]) + phi_off
    phi_d = phi + wrap(raw - phi)
    phi_d_dot = (r[0] * xo_dot[1] - r[1] * xo_dot[0]) / vdot(r, r)
    return phi_d, phi_d_dot


def orientation_reference(kind: str, field, xo, xo_dot, phi, center, phi_off):
    """``φ_d`` and ``φ̇_d`` of the orientation reference ``kind``, in closed form.

    Parameters
    ----------
    kind : str
        ``radial``: :func:`desired_orientation` (the paper's, eqs. 78–79);
        ``tangent``: ``φ_d = atan2(V_y, V_x) + φ_off`` along the field's direction, with
        ``φ̇_d = ∇φ_d·ẋ = (V × (∂V/∂x) ẋ)/|V|²``; ``constant``: ``φ_d = φ_off``, ``φ̇_d = 0``.
    field
        The velocity field (used by ``tangent``).
    xo, xo_dot : (2,)
        The object's position and velocity.
    phi : scalar
        The measured ``φ``: ``φ_d`` is taken within π of it (continuous).
    center : (2,)
        The centre of the radial reference.
    phi_off : scalar
        ``φ_off`` (rad).

    Returns
    -------
    phi_d, phi_d_dot : scalar arrays
        ``φ_d`` (rad, within π of ``phi``) and ``φ̇_d`` (rad/s).

    Notes
    -----
    ``tangent`` needs ``V ≠ 0`` (a point attractor's goal is not); ``|V|²`` is floored
    at 1e-12 (m/s)² so that it stays finite there.
    """
    if kind == "radial":
        return desired_orientation(xo, xo_dot, phi, center, phi_off)
    if kind == "constant":
        return phi + wrap(phi_off - phi), jnp.zeros_like(phi)
    if kind == "tangent":
        # (∂V/∂x) ẋ as one forward-mode derivative along ẋ, not the whole Jacobian:
        # half the program, and a quarter once differentiated again for φ̈_d
        V, a = jax.jvp(field, (xo,), (xo_dot,))
        rate = (V[0] * a[1] - V[1] * a[0]) / jnp.maximum(vdot(V, V), 1e-12)
        return phi + wrap(jnp.arctan2(V[1], V[0]) + phi_off - phi), rate
    raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {kind!r}")


def orientation_rate_and_accel(kind: str, field, xo, xo_dot, xo_ddot, phi, center, phi_off):
    """``(φ_d, φ̇_d, φ̈_d)``: :func:`orientation_reference` and its time derivative along
    ``(ẋ, ẍ)`` by forward-mode differentiation (the feed-forward of non-radial
    references).

    Parameters
    ----------
    kind, field, xo, xo_dot, phi, center, phi_off
        As for :func:`orientation_reference`.
    xo_ddot : (2,)
        The object's acceleration (or its prediction).

    Returns
    -------
    phi_d, phi_d_dot, phi_d_ddot : scalar arrays
        rad, rad/s, rad/s².
    """

    # φ_d and φ̇_d are the primal of the one jvp: the field is not evaluated again
    (phi_d, phi_d_dot), (_, phi_d_ddot) = jax.jvp(
        lambda x, v: orientation_reference(kind, field, x, v, phi, center, phi_off),
        (xo, xo_dot), (xo_dot, xo_ddot),
    )  # fmt: skip
    return phi_d, phi_d_dot, phi_d_ddot


#: a field's method mapped over points and compiled, by (id of the field, method name);
#: each entry holds its field, so an id is not mistaken for a later object's
_MAPPED = Cache(16)
#: points a mapped method is compiled for: more are taken in blocks, the last padded,
#: so one program serves a run of any length (the metrics of every run of a field)
_BLOCK = 4096


def _mapped(field, name: str, points) -> np.ndarray:
    """``field.name`` at each of ``points`` ((K, 2), m): one compiled ``vmap`` of the
    method per field and process, run over blocks of :data:`_BLOCK` points. Evaluated
    op by op instead, a path modulated round two posts compiled 46 small programs for
    the metrics of each new run length (2.6 s of a corridor run's 31 s, session 19)."""
    hit = _MAPPED.get((id(field), name))
    if hit is None or hit[0] is not field:
        hit = (field, jax.jit(jax.vmap(getattr(field, name))))
        _MAPPED[(id(field), name)] = hit
    return in_blocks(hit[1], np.asarray(points, dtype=float).reshape(-1, 2), _BLOCK)


def _contour_distances(field, points) -> np.ndarray:
    """A field's distance from its contour at many points (NumPy): its own batch form
    where it has one, else its traceable ``contour_distance`` mapped (:func:`_mapped`)."""
    if hasattr(field, "contour_distances"):
        return np.asarray(field.contour_distances(points))
    return _mapped(field, "contour_distance", points)


class _Obstacles:
    """What :class:`FieldReference` and :class:`PacedReference` share about obstacles."""

    field: object

    def obstacle_clearances(self, points) -> np.ndarray | None:
        """Smallest distance from a real (uninflated) obstacle boundary at each point
        (m, negative inside), or ``None`` when the task has no obstacles.

        Parameters
        ----------
        points : (K, 2) array_like
            Positions (m).

        Returns
        -------
        (K,) ndarray or None
        """
        if not isinstance(self.field, ObstacleField):
            return None
        return _mapped(self.field, "clearance", points)


class FieldReference(_Obstacles):
    """:class:`pvfc.parts.Reference` of a time-invariant field ``V(x_o)`` (no state).

    Parameters
    ----------
    field : VelocityField
        ``V(x_o)`` (m/s) on the object's centre (m).
    orientation : str
        ``radial`` (about ``center``, the paper's), ``tangent`` (along ``V``) or
        ``constant`` (:func:`orientation_reference`): static.
    center : (2,) sequence
        Centre of the radial reference (m).
    """

    #: coordinates the task adds to each robot's virtual system
    dim = 0

    def __init__(self, field, orientation: str = "radial", center=(0.0, 0.0)):
        if orientation not in ORIENTATIONS:
            raise ValueError(f"orientation must be one of {ORIENTATIONS}, got {orientation!r}")
        self.field = field
        self.kind = orientation
        self.center = np.asarray(center, dtype=float)

    def params(self, c) -> tuple:
        """No values of its own (an empty pytree).

        Parameters
        ----------
        c : (N,) array
            Every robot's virtual mass ``c_i`` (unused).
        """
        return ()

    def init(self, params) -> tuple:
        """No state (an empty pytree).

        Parameters
        ----------
        params
            Its parameters (:meth:`params`).
        """
        return ()

    def virtual_mass(self, c, params):
        """The augmented virtual mass: ``c_i`` itself (``c_i I₂`` on ``x_o``).

        Parameters
        ----------
        c : scalar array
            ``c_i = μ + ρ_i m`` (kg).
        params
            Its parameters.
        """
        return c

    def augment(self, params, state, xo, xo_dot):
        """``(z, ż)``: the virtual system's coordinates, here ``(x_o, ẋ_o)``.

        Parameters
        ----------
        params, state
            Its parameters and state.
        xo, xo_dot : (2,) arrays
            The object's position (m) and velocity (m/s).
        """
        return xo, xo_dot

    def velocity(self, params, state, xo):
        """``(V(x_o), ∂V/∂x_o)`` (one evaluation a period).

        Parameters
        ----------
        params, state
            Its parameters and state.
        xo : (2,) array
            The object's centre (m).
        """
        return self.field.value_and_jacobian(xo)

    def orientation(self, params, state, accel, xo, xo_dot, V, dV, phi, phi_off):
        """``(φ_d, φ̇_d, φ̈_d)`` (MODEL.md §5 step 3).

        ``φ̈_d`` along the converged motion ``ẍ ≈ β (∂V/∂x) ẋ``, ``β = |ẋ|/|V|``.

        Parameters
        ----------
        params, state
            Its parameters and state.
        accel : tuple
            The accelerations of its own coordinates (none).
        xo, xo_dot : (2,) arrays
            The object's position and velocity.
        V, dV : arrays
            :meth:`velocity` at ``xo``.
        phi : scalar array
            The measured ``φ`` (rad).
        phi_off : scalar array
            ``φ_off`` (rad).
        """
        b2 = vdot(xo_dot, xo_dot) / jnp.maximum(vdot(V, V), 1e-12)
        # from rest ẋ = 0, where √'s derivative is infinite: the inner where keeps tangents
        # finite (zero) there and changes no value (differentiable runs, pvfc.analysis.tune)
        beta = jnp.where(b2 > 0, jnp.sqrt(jnp.where(b2 > 0, b2, 1.0)), 0.0)
        xo_ddot = beta * mv(dV, xo_dot)
        if self.kind != "radial":
            return orientation_rate_and_accel(
                self.kind, self.field, xo, xo_dot, xo_ddot, phi, jnp.asarray(self.center),
                phi_off,
            )  # fmt: skip
        # the paper's reference in closed form (kept as it was: bit-identical runs)
        center = jnp.asarray(self.center)
        phi_d, phi_d_dot = desired_orientation(xo, xo_dot, phi, center, phi_off)
        r = xo - center
        s = vdot(r, r)
        cross = r[0] * xo_dot[1] - r[1] * xo_dot[0]
        phi_d_ddot = (
            (r[0] * xo_ddot[1] - r[1] * xo_ddot[0]) / s - 2.0 * cross * vdot(r, xo_dot) / s**2
        )
        return phi_d, phi_d_dot, phi_d_ddot

    def orientation_along(self, xo, v, phi, phi_off):
        """``(φ_d, φ̇_d)`` along the velocity ``v`` in closed form
        (:func:`orientation_reference`: an object-level law's reduced field and the log).

        Parameters
        ----------
        xo, v : (2,) arrays
            Position (m) and velocity (m/s).
        phi : scalar array
            The measured ``φ`` (rad).
        phi_off : scalar array
            ``φ_off`` (rad).
        """
        return orientation_reference(
            self.kind, self.field, xo, v, phi, jnp.asarray(self.center), phi_off
        )

    def kinetic(self, params, state):
        """The kinetic energy of its own coordinates (none: 0 J).

        Parameters
        ----------
        params, state
            Its parameters and state.
        """
        return 0.0

    def guard_velocity(self, params, state, c, xo_dot):
        """The velocity ``v`` whose ``½ c |v|²`` is the augmented kinetic energy: ``ẋ_o``.

        Parameters
        ----------
        params, state
            Its parameters and state.
        c : scalar array
            ``c_i`` (kg).
        xo_dot : (2,) array
            The object's velocity (m/s).
        """
        return xo_dot

    def drive(self, params, state, xo, accel):
        """The task's coordinates' rates from the law's accelerations: none to add.

        Parameters
        ----------
        params, state
            Its parameters and state.
        xo : (2,) array
            The robot's own estimate of the object's centre (m; unused).
        accel : tuple or array
            The accelerations the law produced (returned as they are).
        """
        return accel

    def advance(self, state, accel, period):
        """The state one sampled period later (no state).

        Parameters
        ----------
        state, accel
            Its state and its coordinates' accelerations.
        period : float
            ``T_c`` (s).
        """
        return ()

    def rate(self, state, accel):
        """The state's time derivative (no state).

        Parameters
        ----------
        state, accel
            Its state and its coordinates' accelerations.
        """
        return ()

    def reserved_energy(self, params):
        """Energy the task's own coordinates hold at the nominal pace (none: 0 J).

        Parameters
        ----------
        params
            Its parameters (stacked over robots).
        """
        return 0.0

    def log_layout(self, n: int) -> dict[str, tuple[int, ...]]:
        """Its log entries: none.

        Parameters
        ----------
        n : int
            Robots.
        """
        return {}

    def log(self, state) -> dict:
        """Its log entries of the robots' stacked state: none.

        Parameters
        ----------
        state
            Every robot's state.
        """
        return {}

    #: the log entries :meth:`signals` reads besides the plant's
    signal_inputs: tuple[str, ...] = ()

    def signals(self, row: dict, phi_off) -> dict:
        """``phi_desired`` (at the true pose and velocity) and ``field`` ``V(x_o)`` at
        one logged sample (:data:`pvfc.sim.variables.DERIVED_SIGNALS`).

        Parameters
        ----------
        row : dict
            The sample's log entries (the plant's ``xo``, ``nu``, ``phi``).
        phi_off : scalar array
            ``φ_off`` (rad).
        """
        phi_d, _ = self.orientation_along(row["xo"], row["nu"][:2], row["phi"], phi_off)
        return {"phi_desired": phi_d, "field": self.field(row["xo"])}

    def start_velocity(self, xo) -> np.ndarray:
        """``V(x_o)`` at the start (m/s).

        Parameters
        ----------
        xo : (2,) array_like
            The object's initial centre (m).
        """
        return np.asarray(self.field(jnp.asarray(xo)))

    def start_orientation(self, xo, phi_off: float) -> float:
        """``φ_d`` at the start (rad): an initial condition ``phi: desired``.

        Parameters
        ----------
        xo : (2,) array_like
            The object's initial centre (m).
        phi_off : float
            ``φ_off`` (rad).
        """
        if self.kind == "tangent":
            v0 = self.start_velocity(xo)
            return float(np.arctan2(v0[1], v0[0]) + phi_off)
        if self.kind == "constant":
            return float(phi_off)
        r = np.asarray(xo, dtype=float) - self.center
        return float(np.arctan2(r[1], r[0]) + phi_off)

    def contour_distances(self, points) -> np.ndarray:
        """Distances of many object positions from the field's contour (m; the metrics).

        Parameters
        ----------
        points : (K, 2) array_like
            Positions (m).
        """
        return _contour_distances(self.field, points)

    #: the pseudo-time's nominal rate (rad/s): none
    nominal_rate = None


class Pace(NamedTuple):
    """Robot ``i``'s copy of the pseudo-time (leaves stacked over robots).

    Attributes
    ----------
    s : scalar array
        ``s_i`` (rad).
    s_dot : scalar array
        ``ṡ_i`` (rad/s).
    """

    s: Array
    s_dot: Array


class MatchedPace(NamedTuple):
    """Robot ``i``'s pseudo-time with its own estimate of its dead-reckoning offset
    (:class:`PacedReference` with ``localize > 0``; leaves stacked over robots).

    Attributes
    ----------
    s : scalar array
        ``s_i`` (rad).
    s_dot : scalar array
        ``ṡ_i`` (rad/s).
    offset : (2,) array
        ``b̂_i`` (m): robot ``i``'s estimate of ``x̂_o,i − x_o`` from the path it knows.
    """

    s: Array
    s_dot: Array
    offset: Array


class ClockedPace(NamedTuple):
    """Robot ``i``'s pseudo-time with its own clock (:class:`PacedReference` with
    ``clock > 0``; leaves stacked over robots).

    Attributes
    ----------
    s, s_dot : scalar arrays
        ``s_i`` (rad) and ``ṡ_i`` (rad/s).
    offset : (2,) array
        ``b̂_i`` (m) with ``localize > 0``; else zero.
    clock : scalar array
        Robot ``i``'s own clock ``t_i`` (s), rate 1.
    """

    s: Array
    s_dot: Array
    offset: Array
    clock: Array


@pytree_dataclass
class PaceParams:
    """Robot ``i``'s values of a self-paced reference (leaves stacked over robots).

    Attributes
    ----------
    inertia : scalar array
        ``m_s,i = c_i m_s,ref`` (kg m²/rad²), the pseudo-time's inertia in robot ``i``'s
        augmented virtual system (consistent scaling, as ``M_F,i`` and ``Ē_i``).
    s0 : scalar array
        The pseudo-time at ``t = 0`` (rad), the same for every robot.
    """

    inertia: Array
    s0: Array


class PacedReference(_Obstacles):
    """:class:`pvfc.parts.Reference` of a self-paced path: robot ``i`` holds its own
    pseudo-time ``(s_i, ṡ_i)`` (module docstring; docs/fields.md "Self-paced paths").

    No robot reads another's pseudo-time: they start equal (``s0``, at rest) and, with
    consistent scaling, obey the same equation driven by the same object motion
    (MODEL.md P5: robot ``i``'s ``τ̄_i`` is ``c_i`` times one law), so with exact signals
    the copies agree to rounding; with estimated signals each follows its own estimate
    of the object (the ``pseudo_time`` result variable shows by how much).

    Parameters
    ----------
    path : SelfPacedPathField
        The path ``q_d(s)`` with its rate ``ω`` (its tangent, contour and ``s0``).
    orientation : str
        ``tangent`` (``φ_d = atan2(q_d'(s_i)) + φ_off``) or ``constant`` (``φ_off``).
    pacing_inertia : float
        ``m_s,ref > 0`` (m²/rad²): the pseudo-time's inertia per kg of ``c_i``.
    field : VelocityField, optional
        The field on ``(x_o, s)`` the robots follow (default ``path``; e.g. the path
        modulated round obstacles, :class:`~pvfc.fields.obstacles.ObstacleField`).
    correction : float
        ``k_s ≥ 0`` (1/s): each robot's pull of its pseudo-time toward the parameter of
        its own object estimate's projection on the path (:meth:`drive`); 0, none.
    correction_steps : int
        Newton steps of that projection
        (:meth:`~pvfc.fields.selfpaced.SelfPacedPathField.project`), ≥ 1.
    localize : float
        ``k_b ≥ 0`` (1/s): with a correction, each robot also estimates its own
        dead-reckoning offset ``b̂_i`` from the path (map matching, :meth:`drive`) and
        projects ``x̂_o,i − b̂_i`` instead of ``x̂_o,i``; 0, none (the state is then
        :class:`Pace`, else :class:`MatchedPace`).
    force : float
        ``k_f ≥ 0`` (rad/(N s)): each robot also slows its pseudo-time by the tangential
        part of its own force sensor's excess over the force it expects, the consensus
        through the object (class Notes, :meth:`drive`); 0, none.
    clock : float
        ``k_c ≥ 0`` (1/s): each robot also pulls its pseudo-time toward its own clock's
        nominal pace, ``k_c (s0 + ω t_i − s_i)`` (class Notes; the state is then
        :class:`ClockedPace`); 0, none.

    Notes
    -----
    The correction (docs/fields.md "Self-paced copies kept together") moves the
    configuration ``s_i`` only: ``ds_i/dt = ṡ_i + k_s (s*_i − s_i)`` with
    ``s*_i = argmin_σ |x̂_o,i − q_d(σ)|`` (robot ``i``'s own estimate ``x̂_o,i``), while the
    velocity ``ṡ_i`` of the augmented virtual system still obeys ``m_s,i s̈_i = τ_s,i``.
    The storage ``E_i = ½ c_i |ẋ_o|² + ½ m_s,i ṡ_i² + ½ M_F,i q̇_F,i²`` of MODEL.md §5
    depends on the velocities alone, and the PVFC law ``τ̄ = Ω(z) q̄̇`` is skew
    (``q̄̇ᵀ Ω q̄̇ = 0``, paper eq. (6)) at whatever configuration ``z = (x_o, s_i)`` it is
    evaluated: ``dE_i/dt`` is the same expression with or without the correction, so the
    energy identity holds unchanged and needs no supply (exactly; tested in continuous
    timing). What changes is the field the object sees, ``V(x_o, s_i(t))``, whose path
    point is pulled toward the object: the convergence of §1 to ``β V̄`` still holds on
    ``(ẋ_o, ṡ_i)``, and on the path ``s* = s`` so the correction vanishes.

    Map matching (``localize = k_b > 0``): the robots' estimates drift apart by
    translation mostly (measured on ``figure_eight`` with the experiment's sensing, 100 s:
    each 0.3 m off, in opposite directions, while the heading errors stay within
    0.08 rad), and the projection of a translated estimate moves along the path by the
    offset's tangential part. Robot ``i`` integrates
    ``ḃ_i = k_b (I − t tᵀ)(x̂_o,i − b̂_i − q_d(s*_i))``, the normal part of its
    de-offset estimate's distance from the path (``t`` the unit tangent at ``s*_i``):
    every direction is normal somewhere on a curved path, so ``b̂_i`` converges to the
    offset while the object keeps to the path. It assumes that, on average, it does: a
    steady contour error is absorbed into ``b̂_i`` (the field still sees the raw
    estimate, so the object is still pulled to the path). ``b̂_i`` moves the correction's
    target only: the energy identity is as without it.

    Force consensus (``force = k_f > 0``): robot ``i`` expects, from its own law, the
    object acceleration ``â_i = τ_i/c_i`` (``τ_i`` its PVFC force on ``x_o``): with every
    robot on its copy, ``Σ_j ν'_j = (Nμ + m) â`` (consistent scaling; the orientation
    and internal-force parts ``ν'_I,j`` sum to zero), so it expects to feel
    ``λ_set,i = ν'_i − μ â_i`` (MODEL.md §5: ``λ_i = ν'_i − μ ẍ_o``). Its force sensor
    reads ``λ_i``; the excess ``r_i = λ_i − λ_set,i = μ (â_i − ẍ_o)`` is, for two robots
    with equal ``c``, ``μ (â_i − â_j)/2``: a copy ahead pushes the object forward more
    than the other, feels ``r_i`` along the tangent and slows, the other speeds up
    (equal and opposite). ``ds_i/dt = ṡ_i + k_s (s*_i − s_i) − k_f t(s_i)ᵀ r_i``,
    ``t`` the unit tangent at ``s_i``: the configuration only, so the energy identity is
    as without it. With offset estimates the robots' fields agree where
    ``q_d(s_i) − x̂_o,i`` does, so the copies then differ by the estimates' tangential
    disagreement, as with the projection pull (docs/missions.md).

    Clock pull (``clock = k_c > 0``): ``ds_i/dt`` gains ``k_c (s0 + ω t_i − s_i)``, ``t_i``
    robot ``i``'s own clock (a state of rate 1): a reference no estimate enters, so the
    copies agree to ``|ṡ_1 − ṡ_2|/k_c`` whatever the estimates do; the price is that on
    time scales beyond ``1/k_c`` the path point runs at ``ω`` on the clock, not at the
    object's pace (a time-parameterized path). The configuration only, as above.
    """

    dim = 1

    def __init__(
        self, path: SelfPacedPathField, orientation: str = "tangent",
        pacing_inertia: float = 1.0, field=None, correction: float = 0.0,
        correction_steps: int = 3, localize: float = 0.0, force: float = 0.0,
        clock: float = 0.0,
    ):  # fmt: skip
        if orientation not in ("tangent", "constant"):
            raise ValueError(
                f"controller.orientation = {orientation!r} on a self-paced path: use tangent or "
                "constant"
            )
        if not pacing_inertia > 0:
            raise ValueError(f"field.pacing_inertia must be > 0 m²/rad², got {pacing_inertia!r}")
        self.path = path
        self.field = path if field is None else field
        self.kind = orientation
        self.pacing_inertia = float(pacing_inertia)
        self.center = np.asarray(path.center, dtype=float)
        self.nominal_rate = path.rate
        if not correction >= 0:
            raise ValueError(f"field.correction.gain must be >= 0 1/s, got {correction!r}")
        if not (int(correction_steps) == correction_steps and correction_steps >= 1):
            raise ValueError(f"field.correction.steps must be >= 1, got {correction_steps!r}")
        self.correction = float(correction)
        self.correction_steps = int(correction_steps)
        if not localize >= 0:
            raise ValueError(f"field.correction.localize must be >= 0 1/s, got {localize!r}")
        if localize and not correction:
            raise ValueError("field.correction.localize needs field.correction.gain > 0")
        self.localize = float(localize)
        if not force >= 0:
            raise ValueError(f"field.correction.force must be >= 0 rad/(N s), got {force!r}")
        self.force_consensus = float(force)
        if not clock >= 0:
            raise ValueError(f"field.correction.clock must be >= 0 1/s, got {clock!r}")
        self.clock = float(clock)
        self.pulls = bool(self.correction or self.force_consensus or self.clock)

    def params(self, c) -> PaceParams:
        """Robot ``i``'s ``m_s,i = c_i m_s,ref`` and ``s(0)``, stacked like ``c``.

        Parameters
        ----------
        c : (N,) array
            Every robot's virtual mass ``c_i`` (kg).
        """
        return PaceParams(
            inertia=c * self.pacing_inertia, s0=jnp.full(jnp.shape(c), self.path.s0)
        )

    def init(self, params: PaceParams) -> Pace:
        """The pseudo-time at ``s0`` and at rest.

        Parameters
        ----------
        params : PaceParams
            Its parameters (one robot's or stacked).
        """
        zero = jnp.zeros_like(params.s0)
        if self.clock:
            return ClockedPace(params.s0, zero, jnp.stack([zero, zero], axis=-1), zero)
        if self.localize:
            return MatchedPace(params.s0, zero, jnp.stack([zero, zero], axis=-1))
        return Pace(params.s0, zero)

    def virtual_mass(self, c, params: PaceParams):
        """``diag(c_i, c_i, m_s,i)``: the mass of the augmented system ``(x_o, s)``.

        Parameters
        ----------
        c : scalar array
            ``c_i`` (kg).
        params : PaceParams
            Robot ``i``'s values.
        """
        return jnp.stack([c, c, params.inertia])

    def augment(self, params, state: Pace, xo, xo_dot):
        """``(z, ż) = ((x_o, s_i), (ẋ_o, ṡ_i))``.

        Parameters
        ----------
        params : PaceParams
            Robot ``i``'s values.
        state : Pace
            Its pseudo-time.
        xo, xo_dot : (2,) arrays
            The object's position (m) and velocity (m/s).
        """
        return (
            jnp.concatenate([xo, state.s[None]]),
            jnp.concatenate([xo_dot, state.s_dot[None]]),
        )

    def velocity(self, params, state: Pace, xo):
        """``(V̄, ∂V̄)`` at ``(x_o, s_i)``: (3,) and (3, 3).

        Parameters
        ----------
        params : PaceParams
            Robot ``i``'s values.
        state : Pace
            Its pseudo-time.
        xo : (2,) array
            The object's centre (m).
        """
        x = xo - state.offset if self.localize else xo  # map matching: its own offset
        return self.field.value_and_jacobian(jnp.concatenate([x, state.s[None]]))

    def orientation(self, params, state: Pace, accel, xo, xo_dot, V, dV, phi, phi_off):
        """``(φ_d, φ̇_d, φ̈_d)``: ``tangent``, ``φ_d = atan2(q_d'(s_i)) + φ_off`` with
        ``φ̇_d = (dφ_d/ds) ṡ_i`` and ``φ̈_d = (d²φ_d/ds²) ṡ_i² + (dφ_d/ds) s̈_i``;
        ``constant``, ``φ_off``.

        Parameters
        ----------
        params : PaceParams
            Robot ``i``'s values.
        state : Pace
            Its pseudo-time.
        accel : (1,) array
            ``s̈_i = τ_s / m_s,i`` from the law.
        xo, xo_dot, V, dV
            Unused (the path's direction depends on ``s`` alone).
        phi : scalar array
            The measured ``φ`` (rad).
        phi_off : scalar array
            ``φ_off`` (rad).
        """
        if self.kind == "constant":
            return phi + wrap(phi_off - phi), jnp.zeros_like(phi), jnp.zeros_like(phi)
        s, sdot = state.s, state.s_dot

        def angle_rate(s_, sd):
            return jax.jvp(self.path.tangent_angle, (s_,), (sd,))

        (raw, rate), (_, acc) = jax.jvp(angle_rate, (s, sdot), (sdot, accel[0]))
        return phi + wrap(raw + phi_off - phi), rate, acc

    def kinetic(self, params: PaceParams, state: Pace):
        """``½ m_s,i ṡ_i²`` (J).

        Parameters
        ----------
        params : PaceParams
            Robot ``i``'s values.
        state : Pace
            Its pseudo-time.
        """
        return 0.5 * params.inertia * state.s_dot**2

    def guard_velocity(self, params: PaceParams, state: Pace, c, xo_dot):
        """``(ẋ_o, sqrt(m_s,i/c_i) ṡ_i)``: its ``½ c_i |v|²`` is the augmented kinetic
        energy.

        Parameters
        ----------
        params : PaceParams
            Robot ``i``'s values.
        state : Pace
            Its pseudo-time.
        c : scalar array
            ``c_i`` (kg).
        xo_dot : (2,) array
            The object's velocity (m/s).
        """
        return jnp.concatenate([xo_dot, (jnp.sqrt(params.inertia / c) * state.s_dot)[None]])

    def drive(self, params, state: Pace, xo, accel, force=None):
        """``s̈_i`` and, with a correction, its pull ``k_s (s*_i − s_i)`` (rad/s) on
        ``ds_i/dt`` toward ``s*_i``, the parameter of robot ``i``'s own estimate's
        projection on the path (class Notes), less ``k_f t(s_i)ᵀ r_i`` with the force
        consensus: ``(2,)``, with ``localize`` also the offset's rate ``ḃ_i`` (class
        Notes): ``(4,)``; without, ``accel`` itself.

        Parameters
        ----------
        params : PaceParams
            Robot ``i``'s values.
        state : Pace
            Its pseudo-time.
        xo : (2,) array
            Robot ``i``'s estimate of the object's centre (m): no other robot's signal.
        accel : (1,) array
            ``s̈_i`` from the law.
        force : (2,) array, optional
            ``r_i = λ_i − λ_set,i`` (N, world frame): robot ``i``'s own force sensor's
            excess over the force it expects (class Notes); needed with ``k_f > 0``.
        """
        if not self.pulls:  # no correction: the law's accelerations, the same arrays
            return accel
        x = xo - state.offset if self.localize else xo
        rate = jnp.zeros_like(state.s)
        if self.correction:
            target = self.path.project(x, state.s, self.correction_steps)
            rate = self.correction * (target - state.s)
        if self.force_consensus:
            if force is None:
                raise ValueError("PacedReference.drive: the force consensus needs force=r_i")
            dq = jax.jvp(self.path.curve, (state.s,), (jnp.ones_like(state.s),))[1]
            rate = rate - self.force_consensus * vdot(dq, force) / jnp.sqrt(vdot(dq, dq))
        if self.clock:  # its own clock's nominal pace
            rate = rate + self.clock * (self.path.s0 + self.nominal_rate * state.clock - state.s)
        pull = jnp.concatenate([accel, rate[None]])
        if not self.localize:
            return pull
        q, dq = jax.jvp(self.path.curve, (target,), (jnp.ones_like(target),))
        t = dq / jnp.sqrt(vdot(dq, dq))
        e = x - q
        return jnp.concatenate([pull, self.localize * (e - vdot(e, t) * t)])

    def _ds(self, state: Pace, accel):
        """``ds/dt``: ``ṡ``, plus the correction's pull when it is on (:meth:`drive`)."""
        if not self.pulls:
            return state.s_dot
        return state.s_dot + accel[..., 1]

    def advance(self, state: Pace, accel, period) -> Pace:
        """One sampled period with ``s̈`` (and the correction's pull) held:
        ``s ← s + T (ṡ + k_s (s* − s)) + ½ T² s̈``, ``ṡ ← ṡ + T s̈``.

        Parameters
        ----------
        state : Pace
            The pseudo-time at the period's start.
        accel : array
            :meth:`drive`'s output: ``s̈`` (and the pull), on the last axis.
        period : float
            ``T_c`` (s).
        """
        acc = accel[..., 0]
        T = period
        s = state.s + T * self._ds(state, accel) + 0.5 * T * T * acc
        if self.clock:
            b = state.offset + T * accel[..., 2:] if self.localize else state.offset
            return ClockedPace(s, state.s_dot + T * acc, b, state.clock + T)
        if self.localize:
            return MatchedPace(s, state.s_dot + T * acc, state.offset + T * accel[..., 2:])
        return Pace(s, state.s_dot + T * acc)

    def rate(self, state: Pace, accel) -> Pace:
        """``(ds/dt, s̈)``: ``ds/dt = ṡ`` (plus the correction's pull, :meth:`drive`).

        Parameters
        ----------
        state : Pace
            The pseudo-time.
        accel : array
            :meth:`drive`'s output: ``s̈`` (and the pull), on the last axis.
        """
        if self.clock:
            b = accel[..., 2:] if self.localize else jnp.zeros_like(state.offset)
            return ClockedPace(self._ds(state, accel), accel[..., 0], b, jnp.ones_like(state.s))
        if self.localize:
            return MatchedPace(self._ds(state, accel), accel[..., 0], accel[..., 2:])
        return Pace(self._ds(state, accel), accel[..., 0])

    def reserved_energy(self, params: PaceParams):
        """``½ m_s,i ω²`` (J): what the pseudo-time holds at the nominal pace.

        Parameters
        ----------
        params : PaceParams
            Every robot's values (stacked).
        """
        return 0.5 * params.inertia * self.nominal_rate**2

    def log_layout(self, n: int) -> dict[str, tuple[int, ...]]:
        """Each robot's pseudo-time and its rate.

        Parameters
        ----------
        n : int
            Robots.
        """
        return {"pseudo_time": (n,), "pseudo_time_rate": (n,)}

    def log(self, state: Pace) -> dict:
        """``pseudo_time``, ``pseudo_time_rate`` of the stacked state.

        Parameters
        ----------
        state : Pace
            Every robot's pseudo-time.
        """
        return {"pseudo_time": state.s, "pseudo_time_rate": state.s_dot}

    signal_inputs: tuple[str, ...] = ("pseudo_time",)

    def signals(self, row: dict, phi_off) -> dict:
        """``phi_desired`` and ``field`` at robot 0's pseudo-time (the logged
        ``pseudo_time``): ``φ_d = atan2(q_d'(s)) + φ_off`` (``tangent``) or ``φ_off``,
        and ``V(x_o, s)``.

        Parameters
        ----------
        row : dict
            The sample's log entries (``xo``, ``phi``, ``pseudo_time``).
        phi_off : scalar array
            ``φ_off`` (rad).
        """
        s = row["pseudo_time"][0]
        raw = self.path.tangent_angle(s) + phi_off if self.kind == "tangent" else phi_off
        phi = row["phi"]
        return {"phi_desired": phi + wrap(raw - phi), "field": self._velocity(row["xo"], s)}

    def _velocity(self, xo, s):
        if self.field is self.path:
            return self.path.velocity(xo, s)
        return self.field(jnp.concatenate([jnp.asarray(xo), jnp.asarray(s)[None]]))[:2]

    def speed_bound(self) -> float:
        """A bound of ``|V(x_o, s)|`` everywhere (m/s): the path's ``ω sup|q_d'| + K ℓ``,
        times ``1 + k_t`` round obstacles (their tangential speed-up).
        """
        bound = self.path.speed_bound()
        if isinstance(self.field, ObstacleField):
            bound *= 1.0 + self.field.tangent_gain
        return bound

    def start_velocity(self, xo) -> np.ndarray:
        """``V(x_o, s0)`` at the start (m/s).

        Parameters
        ----------
        xo : (2,) array_like
            The object's initial centre (m).
        """
        return np.asarray(self._velocity(jnp.asarray(xo, dtype=float), self.path.s0))

    def start_orientation(self, xo, phi_off: float) -> float:
        """``φ_d`` at the start (rad): the path's tangent at ``s0`` (or ``φ_off``).

        Parameters
        ----------
        xo : (2,) array_like
            The object's initial centre (unused).
        phi_off : float
            ``φ_off`` (rad).
        """
        if self.kind == "constant":
            return float(phi_off)
        return float(self.path.tangent_angle(self.path.s0) + phi_off)

    def contour_distances(self, points) -> np.ndarray:
        """Distances of many object positions from the path curve (m; the metrics).

        Parameters
        ----------
        points : (K, 2) array_like
            Positions (m).
        """
        return _contour_distances(self.path, points)
