"""The force-feedback stability limit of the minor loop (MODEL.md §7).

Step 6 of the decentralized law cancels the robot's inertia by force feedback. Through
the rigid object the measured force feeds back with loop gain ``k = m_app/μ − 1``,
``m_app`` the robot's apparent mass at the joint: forward ``M_r[0,0]``, sideways
``M_r[1,1]/h²``. A first-order filter of bandwidth ``ω_f`` sampled at ``T_c`` gives
the discrete pole ``1 − α(1 + k)``, ``α = 1 − exp(−ω_f T_c)``; an unfiltered sampled
force (one period old) gives the pole ``−k``. Stable iff every pole is inside the unit
circle. The ``φ̈`` loop through the observer has gain ``g = μΣ|a|²/(I_o + μΣ|a|²) < 1``.

That gain below 1 is not enough when the loop is closed with the orientation PD: the
observer's ``φ̈`` estimate is ``φ̈`` through ``H(s) = p1 p2/((s + p1)(s + p2))``, so
``I_o φ̈ = T_φ + μΣ|a|² (H − 1) φ̈`` and the orientation loop has the characteristic
polynomial ``[(I_o + μΣ|a|²)(s + p1)(s + p2) − μΣ|a|² p1 p2] s² + (K_d s + K_p)(s + p1)(s + p2)``.
For ``g → 1`` (large ``μ``) its low-frequency part is ``μΣ|a|²(2/p) s³ + I_o s² + K_d s + K_p``,
which needs ``I_o K_d > μΣ|a|² (2/p) K_p``: with ``μ = 60``, ``K_p = 2``, ``K_d = 1`` and
poles at ``−50`` the object spins. A one-period-old ``φ̈`` (no observer) is modelled as
``H = (1 + sT_c/2)⁻²``. This extends MODEL.md §7; it is checked here and reported.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from pvfc.models.payload import Payload
from pvfc.models.robot import RobotParams, apparent_masses


@dataclass(frozen=True)
class RobotMargin:
    """Margins of one robot's force loop.

    Attributes
    ----------
    robot : int
        Robot index ``i``.
    apparent_mass_forward, apparent_mass_sideways : float
        ``M_r[0,0]`` and ``M_r[1,1]/h²`` (kg), the apparent masses at the joint.
    k_forward, k_sideways : float
        Loop gains ``k = m_app/μ − 1``.
    pole_forward, pole_sideways : float
        Discrete poles ``1 − α(1 + k)`` (filtered), ``−k`` (unfiltered) or 0
        (continuous timing).
    stable : bool
        Both poles inside the unit circle.
    """

    robot: int
    apparent_mass_forward: float
    apparent_mass_sideways: float
    k_forward: float
    k_sideways: float
    pole_forward: float
    pole_sideways: float
    stable: bool


@dataclass(frozen=True)
class Margins:
    """MODEL.md §7 for one configuration.

    Attributes
    ----------
    mode : str
        Timing mode, ``"sampled"`` or ``"continuous"``.
    mu : float
        Virtual joint mass ``μ`` (kg).
    alpha : float or None
        ``α = 1 − exp(−ω_f T_c)``; ``None`` for an unfiltered force.
    robots : tuple of RobotMargin
        Each robot's force loop.
    phi_loop_gain : float
        ``g = μΣ|a|²/(I_o + μΣ|a|²)``, the ``φ̈`` loop gain.
    phi_loop_max_real_pole : float or None
        Largest real part of the orientation loop's poles (1/s); ``None`` when not
        computed (no ``Kp``, or continuous timing).
    stable : bool
        Every force loop stable and the orientation pole (if computed) negative.
    mu_suggested : float
        A ``μ`` between the apparent masses (kg): the geometric mean of the smallest
        and largest.
    """

    mode: str
    mu: float
    alpha: float | None
    robots: tuple[RobotMargin, ...]
    phi_loop_gain: float
    phi_loop_max_real_pole: float | None
    stable: bool
    mu_suggested: float

    def to_dict(self) -> dict:
        """The margins as plain dicts and lists (for JSON and result attributes).

        Returns
        -------
        dict
        """
        d = asdict(self)
        d["robots"] = [asdict(r) for r in self.robots]
        return d

    def message(self) -> str:
        """One line per unstable robot, naming the loop, the pole and a remedy."""
        if self.stable:
            return "force and orientation loops stable"
        lines = []
        if self.phi_loop_max_real_pole is not None and self.phi_loop_max_real_pole >= 0:
            lines.append(
                "orientation loop predicted unstable: the φ̈ estimate's lag with the PD gives a pole "
                f"at Re s = {self.phi_loop_max_real_pole:+.3g} 1/s; raise Kd, lower Kp, use faster "
                "observer poles, or set controller.rotation_compensation below 1"
            )
        for r in self.robots:
            if r.stable:
                continue
            lines.append(
                f"robot {r.robot}: force-feedback loop predicted unstable (MODEL.md §7): "
                f"pole forward {r.pole_forward:+.3f}, sideways {r.pole_sideways:+.3f} "
                f"(|pole| must be < 1; k = {r.k_forward:.1f}, {r.k_sideways:.1f} for μ = {self.mu:g})"
            )
        lines.append(
            f"set controller.mu between the apparent masses, e.g. mu = {self.mu_suggested:.3g}"
        )
        return "\n".join(lines)


def compute_margins(
    robots,
    payload: Payload,
    mu: float,
    force_bandwidth: float | None,
    period: float,
    mode: str = "sampled",
    Kp: float | None = None,
    Kd: float | None = None,
    observer_poles: tuple[float, float] | None = None,
    rotation_compensation: float = 1.0,
) -> Margins:
    """Poles of each robot's force loop and the ``φ̈`` loop gain (MODEL.md §7).

    Parameters
    ----------
    robots
        One :class:`RobotParams` or one per robot.
    payload
        The payload (for the ``φ̈`` loop).
    mu
        Virtual joint mass ``μ``.
    force_bandwidth
        ``ω_f`` (rad/s) of the force filter, or ``None`` for an unfiltered sampled force.
    period
        Control period ``T_c`` (s).
    mode
        ``"continuous"`` timing has exact force feedback: always stable.
    Kp, Kd, observer_poles
        Orientation PD gains and the φ observer's poles (``None``: a one-period-old
        ``φ̈``); with ``Kp`` given, the orientation loop's poles are computed too.
    rotation_compensation
        ``β``, the fraction of ``μΣ|a|²`` step 5 cancels
        (``controller.rotation_compensation``; 1: the paper's).

    Returns
    -------
    Margins
    """
    N = payload.n_robots
    if isinstance(robots, RobotParams):
        robots = [robots] * N
    alpha = None if force_bandwidth is None else 1.0 - float(np.exp(-force_bandwidth * period))
    out = []
    for i, p in enumerate(robots):
        mf, ms = (float(v) for v in apparent_masses(p))
        kf, ks = mf / mu - 1.0, ms / mu - 1.0
        if mode == "continuous":
            pf = ps = 0.0
        elif alpha is None:
            pf, ps = -kf, -ks
        else:
            pf, ps = 1.0 - alpha * (1.0 + kf), 1.0 - alpha * (1.0 + ks)
        out.append(RobotMargin(i, mf, ms, kf, ks, pf, ps, bool(abs(pf) < 1 and abs(ps) < 1)))
    a = np.asarray(payload.attachments)
    s2 = float(np.sum(a**2))
    phi_gain = mu * s2 / (payload.inertia + mu * s2)
    # between the apparent masses: the geometric mean of the extreme ones, which equalises
    # |k| for the unfiltered case and lies inside both bands for the filtered one
    lo = min(min(r.apparent_mass_forward, r.apparent_mass_sideways) for r in out)
    hi = max(max(r.apparent_mass_forward, r.apparent_mass_sideways) for r in out)
    suggested = float(np.sqrt(lo * hi))
    phi_pole = None
    if Kp is not None and mode != "continuous":
        phi_pole = orientation_loop_max_real_pole(
            payload.inertia, mu * s2, Kp, Kd or 0.0, observer_poles, period,
            rotation_compensation,
        )  # fmt: skip
    return Margins(
        mode=mode,
        mu=float(mu),
        alpha=alpha,
        robots=tuple(out),
        phi_loop_gain=float(phi_gain),
        phi_loop_max_real_pole=phi_pole,
        stable=all(r.stable for r in out) and (phi_pole is None or phi_pole < 0),
        mu_suggested=suggested,
    )


def orientation_loop_max_real_pole(
    inertia: float,
    mu_s2: float,
    Kp: float,
    Kd: float,
    observer_poles: tuple[float, float] | None,
    period: float,
    compensation: float = 1.0,
) -> float:
    """Largest real part of the orientation loop's poles (see the module notes).

    Roots of ``[(I_o + μΣ|a|²)(s + p1)(s + p2) − β μΣ|a|² p1 p2] s² +
    (K_d s + K_p)(s + p1)(s + p2)`` (``β``: ``compensation``; the loop behind a
    command delay: :func:`pvfc.sim.channel.orientation_loop_poles`).

    Parameters
    ----------
    inertia : float
        The object's yaw inertia ``I_o`` (kg m²).
    mu_s2 : float
        ``μ Σ|a_j|²`` (kg m²).
    Kp : float
        Orientation proportional gain (N m/rad).
    Kd : float
        Orientation derivative gain (N m s/rad).
    observer_poles : (2,) tuple of float or None
        The φ observer's poles (1/s, negative); ``None`` models a one-period-old
        ``φ̈`` as ``(1 + sT_c/2)⁻²``.
    period : float
        Control period ``T_c`` (s).
    compensation : float
        ``β``, the fraction of ``μΣ|a|²`` step 5 cancels (1: the paper's step 5).

    Returns
    -------
    float
        ``max Re s`` (1/s); negative when the loop is stable.
    """
    if observer_poles is None:
        p1 = p2 = 2.0 / period
    else:
        p1, p2 = (-float(p) for p in observer_poles)
    obs = np.polymul([1.0, p1], [1.0, p2])
    a = np.polysub((inertia + mu_s2) * obs, [compensation * mu_s2 * p1 * p2])
    poly = np.polyadd(np.polymul(a, [1.0, 0.0, 0.0]), np.polymul([Kd, Kp], obs))
    return float(np.max(np.roots(poly).real))


def robot_parameter_limit(
    robots,
    payload: Payload,
    name: str,
    lo: float,
    hi: float,
    *,
    mu: float,
    force_bandwidth: float | None,
    period: float,
    mode: str = "sampled",
    Kp: float | None = None,
    Kd: float | None = None,
    observer_poles: tuple[float, float] | None = None,
    tol: float = 1e-6,
) -> float:
    """Where :func:`compute_margins` changes its verdict as the robot field ``name``
    (set on every robot) goes from ``lo`` to ``hi``: the stability limit by bisection.

    For the joint offset ``h`` the sideways pole ``1 − α M_r[1,1]/(μ h²)`` leaves the
    unit circle at ``h* = sqrt(α M_r[1,1]/(2μ))`` (MODEL.md §7): the paper's robots
    (``M_r[1,1] = 0.6156 kg m²``), ``μ = 1 kg``, ``ω_f = 10 rad/s``, ``T_c = 2 ms`` give
    ``h* = 0.0781 m``; tests/test_realism.py checks the bisection against it
    (docs/hardware.md quotes it).

    Parameters
    ----------
    robots
        One :class:`RobotParams` or one per robot (the value of ``name`` replaced in
        each).
    payload
        The payload.
    name
        A :class:`RobotParams` field (``h``, ``I_b``, ``I_w``, ``m_b``, …).
    lo, hi
        The bracket: the margins' verdict must differ at its ends.
    mu, force_bandwidth, period, mode, Kp, Kd, observer_poles
        As :func:`compute_margins`.
    tol
        Width of the final bracket (the field's unit).

    Returns
    -------
    float
        The bracket's midpoint once narrower than ``tol``.

    Raises
    ------
    ValueError
        The verdict is the same at both ends.
    """
    N = payload.n_robots
    base = [robots] * N if isinstance(robots, RobotParams) else list(robots)

    def stable(x: float) -> bool:
        rs = [r.replace(**{name: float(x)}) for r in base]
        return compute_margins(rs, payload, mu, force_bandwidth, period, mode, Kp, Kd,
                               observer_poles).stable  # fmt: skip

    s_lo = stable(lo)
    if stable(hi) == s_lo:
        raise ValueError(
            f"{name}: the margins say {'stable' if s_lo else 'unstable'} at both {lo:g} and "
            f"{hi:g}: no limit between them"
        )
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if stable(mid) == s_lo:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
