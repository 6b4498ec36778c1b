"""Pre-run checks of a scenario (issue: `pvfc check`), with precise messages."""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from pvfc.control.margins import Margins, compute_margins
from pvfc.fields.check import check_field
from pvfc.fields.reference import PacedReference
from pvfc.models import robot as rb
from pvfc.runtime import Cache
from pvfc.scenarios.build import Built

#: the field's top speed over a region, by (field section, region): the check samples a
#: grid eagerly (~0.2 s a call), and a field is a pure function of its section
_FIELD_SPEED = Cache(64)


def _field_speed(built: Built, region) -> float:
    """:func:`check_field`'s ``max_speed`` for the scenario's field, once per process
    and field (its ``ValueError`` is raised again on every call: nothing failed is kept)."""
    key = (
        json.dumps(built.scenario.field.model_dump(mode="json"), sort_keys=True),
        tuple(tuple(float(v) for v in r) for r in region),
    )
    if key not in _FIELD_SPEED:
        f, ref = built.field, built.reference
        if isinstance(ref, PacedReference):
            # a field on (x_o, s): checked over the region × one lap of s (finite,
            # smooth, Jacobian); its spatial speed has the closed-form bound
            s0 = ref.path.s0
            check_field(f, [*region, (s0, s0 + 2.0 * np.pi)], n=25)
            _FIELD_SPEED[key] = ref.speed_bound()
        else:
            _FIELD_SPEED[key] = check_field(f, region, n=25).max_speed
    return _FIELD_SPEED[key]


def field_speed(built: Built) -> float:
    """``sup |V|`` (m/s) of the scenario's field over :func:`field_region` (checked by
    :func:`pvfc.fields.check_field`; for a self-paced path the bound ``ω sup|q_d'| + Kℓ``
    of the object's part, after checking the field on ``(x_o, s)``).

    Parameters
    ----------
    built : Built
        The built scenario.

    Returns
    -------
    float

    Raises
    ------
    ValueError
        From :func:`~pvfc.fields.check_field`, naming the failed check.
    """
    return _field_speed(built, field_region(built))


@dataclass(frozen=True)
class Finding:
    """One result of a pre-run check.

    Attributes
    ----------
    level : str
        ``"error"`` (the run must not start) or ``"warning"``.
    check : str
        Which check: ``"field"``, ``"energy"``, ``"margins"`` or ``"heading"``.
    message : str
        What was found, naming the scenario key and a remedy.
    """

    level: str  # "error" or "warning"
    check: str
    message: str


def field_region(built: Built, pad: float = 0.5) -> list[tuple[float, float]]:
    """A box holding the target contour and the start, padded: where the payload goes.

    Parameters
    ----------
    built : Built
        The built scenario (field, centre, initial object position).
    pad : float
        Margin added on every side (m).

    Returns
    -------
    list of (float, float)
        ``[(x_low, x_high), (y_low, y_high)]`` (m), as :func:`pvfc.fields.check_field`
        takes it.
    """
    f = built.field
    c = np.asarray(built.center)
    x0 = np.asarray(built.loop.initial.plant.xo)
    if hasattr(f, "bounds"):
        # paths, lines, points and obstacle compositions know their own extent
        blo, bhi = (np.asarray(b, dtype=float) for b in f.bounds())
        lo = np.minimum(blo, x0) - pad
        hi = np.maximum(bhi, x0) + pad
        return [(float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))]
    if hasattr(f, "radius"):
        ext = np.array([f.radius, f.radius])
    else:
        ext = np.array([max(f.semi_axes)] * 2)
    lo = np.minimum(c - ext, x0) - pad
    hi = np.maximum(c + ext, x0) + pad
    return [(float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))]


def margins_of(built: Built) -> Margins:
    """MODEL.md §7's margins from what the controller and the sensors report.

    Parameters
    ----------
    built : Built
        The built scenario.

    Returns
    -------
    Margins
        From the plant's true robots and payload, the controller's ``μ``, ``Kp``,
        ``Kd``, the force filter's bandwidth and the observer's poles.
    """
    loop = built.loop
    k = loop.controller.margin_inputs(loop.params().controller)
    sens = loop.sensors.margin_inputs(loop.params().sensors)
    # the designer's margins: what the controller believes of the robots and payload
    return compute_margins(
        built.believed_robots,
        built.believed_payload,
        k["mu"],
        sens["force_bandwidth"],
        loop.timing.period,
        loop.timing.mode,
        Kp=k["Kp"],
        Kd=k["Kd"],
        observer_poles=sens["observer_poles"],
        rotation_compensation=k.get("rotation_compensation", 1.0),
    )


def run_checks(built: Built, field_speed: float | None = None) -> tuple[list[Finding], Margins]:
    """All pre-run checks; errors mean the run must not start.

    ``field_speed``: the field's maximum speed over the region when already known (a
    batch checks its shared field once).

    Checks: the field (finite, Jacobian) over :func:`field_region`; every robot's
    energy level ``Ē_i > ½ c_i sup|V|²`` (MODEL.md §1) with a 50 % margin, and above
    the initial kinetic energy; the force and orientation loop margins (MODEL.md §7);
    the initial heading branch (MODEL.md §3).

    Parameters
    ----------
    built : Built
        The built scenario.
    field_speed : float, optional
        ``sup |V|`` over the region (m/s), if known.

    Returns
    -------
    findings : list of Finding
    margins : Margins
    """
    out: list[Finding] = []
    region = field_region(built)
    vmax = field_speed
    if vmax is None:
        try:
            vmax = _field_speed(built, region)
        except ValueError as e:
            out.append(Finding("error", "field", str(e)))
    loop = built.loop
    levels = loop.controller.energy_levels(loop.params().controller)
    if vmax is not None and levels is not None:
        have, c = (np.asarray(x) for x in levels)
        need = 0.5 * c * vmax**2
        # a self-paced path: energy_levels gives Ē_i less the pseudo-time's ½ m_s,i ω²
        paced = " (less the pseudo-time's ½ m_s,i ω²)" if built.reference.dim else ""
        for i, (h_, n_) in enumerate(zip(have, need, strict=True)):
            if not h_ > n_:
                out.append(
                    Finding(
                        "error",
                        "energy",
                        f"controller.energy_ref: robot {i} has Ē_i = {h_:.4g} J{paced} but the field needs "
                        f"½ c_i sup|V|² = {n_:.4g} J over x ∈ {region[0]}, y ∈ {region[1]}; "
                        f"raise energy_ref above {n_ / c[i]:.4g} J/kg (with a margin)",
                    )
                )
            elif h_ < 1.5 * n_:
                out.append(
                    Finding(
                        "warning",
                        "energy",
                        f"controller.energy_ref: robot {i}'s Ē_i = {h_:.4g} J{paced} is within 50 % of "
                        f"½ c_i sup|V|² = {n_:.4g} J: V_F → 0 makes ∂V_F/∂x large",
                    )
                )
        v0 = np.asarray(loop.initial.twist[:2])
        ke0 = 0.5 * c * float(v0 @ v0)
        if np.any(ke0 >= have):
            out.append(
                Finding(
                    "error",
                    "energy",
                    "initial.velocity: the object's initial kinetic energy exceeds Ē_i",
                )
            )
    m = margins_of(built)
    if not m.stable:
        out.append(Finding("warning", "margins", m.message()))
    out.extend(_current_loop_findings(built.scenario))
    # heading zero dynamics: stable only when the joint leads the axle (h ζ1 < 0)
    s0 = loop.initial.plant
    v = built.reference.start_velocity(s0.xo)
    if np.linalg.norm(np.asarray(s0.nu[:2])) > 1e-9:
        v = np.asarray(s0.nu[:2])
    vhat = v / max(np.linalg.norm(v), 1e-12)
    for i, p in enumerate(built.robots):
        fwd = float(np.asarray(rb.forward(s0.theta[i])) @ vhat)
        if p.h * fwd > 0.1:
            out.append(
                Finding(
                    "warning",
                    "heading",
                    f"initial.heading: robot {i} starts on the unstable heading branch "
                    f"(h ζ1 > 0: its joint trails the axle, MODEL.md §3); it will turn around. "
                    "Use heading: against_travel for h > 0",
                )
            )
    return out, m


def _current_loop_findings(s) -> list[Finding]:
    """The drive's current loop against the physics step ``h = T_c / substeps``: sampled,
    a lag shorter than ``h`` is not resolved (the run differs from the unlagged one by
    the stages' sampling of the step, not by ``O(T_i)``: tests/test_plant_lag.py);
    continuous, RK4 on ``τ̇_a = (u − τ_a)/T_i`` is unstable for ``h > 2.785 T_i``."""
    lag = getattr(s.plant, "current_loop", None)
    if lag is None:
        return []
    t_i = float(lag.time_constant)
    h = float(s.timing.period) / int(s.timing.substeps)
    key = f"plant.current_loop.time_constant = {t_i:g} s"
    if s.timing.mode == "continuous" and h > 2.785 * t_i:
        return [Finding("error", "current loop", f"{key} with the RK4 step h = {h:g} s: "
                        f"h > 2.785 T_i is unstable; raise timing.substeps to at least "
                        f"{int(np.ceil(s.timing.period / t_i))}")]  # fmt: skip
    if h > t_i:
        return [Finding("warning", "current loop", f"{key} is below the physics step h = "
                        f"{h:g} s: the lag is not resolved; raise timing.substeps to at "
                        f"least {int(np.ceil(s.timing.period / t_i))}")]  # fmt: skip
    return []
