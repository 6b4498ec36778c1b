"""The force-feedback stability limit of the minor loop (MODEL.md §7).

Step 6 of the decentralized law cancels the robot's inertia by force feedback. Through
the rigid object the measured force feeds back with loop gain ``k = m_app/μ − 1``,
``m_app`` the robot's apparent mass at the joint: forward ``M_r[0,0]``, sideways
``M_r[1,1]/h²``. A first-order filter of bandwidth ``ω_f`` sampled at ``T_c`` gives
the discrete pole ``1 − α(1 + k)``, ``α = 1 − exp(−ω_f T_c)``; an unfiltered sampled
force (one period old) gives the pole ``−k``. Stable iff every pole is inside the unit
circle. The ``φ̈`` loop through the observer has gain ``μΣ|a|²/(I_o + μΣ|a|²) < 1``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from pvfc.models.payload import Payload
from pvfc.models.robot import RobotParams, apparent_masses


@dataclass(frozen=True)
class RobotMargin:
    """Margins of one robot's force loop."""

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
    """MODEL.md §7 for one configuration."""

    mode: str
    mu: float
    alpha: float | None
    robots: tuple[RobotMargin, ...]
    phi_loop_gain: float
    stable: bool
    mu_suggested: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["robots"] = [asdict(r) for r in self.robots]
        return d

    def message(self) -> str:
        """One line per unstable robot, naming the loop, the pole and a remedy."""
        if self.stable:
            return "force loops stable"
        lines = []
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
    return Margins(
        mode=mode,
        mu=float(mu),
        alpha=alpha,
        robots=tuple(out),
        phi_loop_gain=float(phi_gain),
        stable=all(r.stable for r in out),
        mu_suggested=suggested,
    )
