"""The multipliers of the sampled loop about its steady motion.

The one-period map composed with the rotation back by the steady ``Δψ`` has the steady
motion as a fixed point (up to the cyclic coordinates, whose shifts do not change its
Jacobian). Its Jacobian ``J`` over the full carry (:mod:`pvfc.analysis.carry`), by
``jax.jacfwd``, has the multipliers of the sampled loop as eigenvalues: the discrete
Floquet multipliers of the digital controller, plant, filters, observer, dead
reckoning and flywheels together.

The symmetries put some of them on the unit circle, by structure and not by stability:

=============================== ===== ============================================
direction                       count multiplier
=============================== ===== ============================================
rotation along the circle       1     1 (exact eigenvector: the rotation generator)
flywheel energy                 1     1 (the steady speed depends on the energy: a
                                        Jordan block with the rotation)
wheel angles                    2N    1 (each wheel with its previous reading)
work integrals                  2     1
dead-reckoning heading offsets  N     1 (nothing corrects a heading estimate)
dead-reckoning position offsets N×2   e^{±iΔψ} (a constant offset of the estimates in
                                        the world frame turns with the rotating frame)
=============================== ===== ============================================

They are identified by that count and location: the ``k`` eigenvalues nearest each
predicted location, with the gap to the next one reported. Each group's multipliers are
then computed in its own invariant subspace (an ordered real Schur basis, and within it
the null space of ``J − I`` and the exact generators), so the Jordan block of the
rotation and the energy does not blur them (its eigenvalues computed plainly split by
the square root of rounding). Every other eigenvalue is a mode of the loop; its
participation factors ``|l_k r_k| / Σ|l r|`` (left and right eigenvectors: independent of
the states' units) summed by state group tell where it lives.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import jax.numpy as jnp
import numpy as np
import scipy.linalg

from pvfc.analysis import carry as cy
from pvfc.analysis.steady import PeriodMaps, SteadyState
from pvfc.parts import EstimatingSensors
from pvfc.sim.loop import LoopParams


@dataclass
class Mode:
    """One mode of the loop (a complex pair counted once, ``Im λ >= 0``).

    Attributes
    ----------
    multiplier : the eigenvalue ``λ`` of the period map
    modulus : ``|λ|`` (< 1: decays)
    time_constant_s : ``−T / ln|λ|`` (s): e-folding time of decay (negative: of growth)
    frequency_hz : ``|arg λ| / (2π T)``
    participation : state group → share of the mode (sums to 1)
    """

    multiplier: complex
    modulus: float
    time_constant_s: float
    frequency_hz: float
    participation: dict

    def to_dict(self) -> dict:
        """The mode as plain JSON types (``multiplier`` as ``[re, im]``)."""
        d = asdict(self)
        d["multiplier"] = [float(self.multiplier.real), float(self.multiplier.imag)]
        return d

    def lives_in(self, share: float = 0.1) -> list[str]:
        """The state groups holding at least ``share`` of the mode, largest first.

        Parameters
        ----------
        share : float, default 0.1
            The smallest participation (a fraction of 1) a group must hold.

        Returns
        -------
        list of str
            The groups' names, by decreasing participation.
        """
        items = sorted(self.participation.items(), key=lambda kv: -kv[1])
        return [k for k, v in items if v >= share]


@dataclass
class SymmetryGroup:
    """The multipliers of one symmetry direction (see the module table).

    Attributes
    ----------
    label : the direction
    expected : where the structure puts them
    multipliers : computed in the group's invariant subspace
    deviation : ``max |λ − expected|``
    """

    label: str
    expected: list
    multipliers: list
    deviation: float

    def to_dict(self) -> dict:
        """The group as plain JSON types (complex numbers as ``[re, im]``, with
        ``count`` and ``moduli``)."""
        return {
            "label": self.label,
            "count": len(self.multipliers),
            "expected": [[float(z.real), float(z.imag)] for z in self.expected],
            "multipliers": [[float(z.real), float(z.imag)] for z in self.multipliers],
            "moduli": [float(abs(z)) for z in self.multipliers],
            "deviation": float(self.deviation),
        }


@dataclass
class Multipliers:
    """Every multiplier, split into the symmetry groups and the loop's modes.

    Attributes
    ----------
    eigenvalues : every eigenvalue of ``J`` (complex, by decreasing modulus)
    modes : the loop's modes (non-symmetry), by decreasing modulus
    symmetry : the :class:`SymmetryGroup` s
    gaps : for each predicted location, ``(farthest selected, nearest not selected)``
        distance of the eigenvalues from it: the identification's margin
    period : the control period ``T`` (s)
    size : the dimension of the linearised state
    extras : further entries merged into :meth:`to_dict`'s output (default none)
    """

    eigenvalues: np.ndarray
    modes: list
    symmetry: list
    gaps: dict
    period: float
    size: int = 0
    extras: dict = field(default_factory=dict)

    @property
    def spectral_radius(self) -> float:
        """The largest modulus among the modes (symmetry directions excluded)."""
        return max(m.modulus for m in self.modes)

    @property
    def stable(self) -> bool:
        """All modes inside the unit circle."""
        return self.spectral_radius < 1.0

    @property
    def dominant(self) -> Mode:
        """The mode of largest modulus."""
        return self.modes[0]

    @property
    def slowest_time_constant_s(self) -> float:
        """``−T / ln ρ``: the slowest mode's e-folding time (negative when it grows)."""
        return -self.period / float(np.log(self.spectral_radius))

    def to_dict(self, n_modes: int | None = 12) -> dict:
        """Everything as plain JSON types (complex numbers as ``[re, im]``).

        Parameters
        ----------
        n_modes : int or None, default 12
            How many modes (largest modulus first) to list; ``None``: all.

        Returns
        -------
        dict
            Size, spectral radius, stability, slowest time constant (s), the listed
            modes, the symmetry groups, the identification gaps, every eigenvalue and
            :attr:`extras`.
        """
        modes = self.modes if n_modes is None else self.modes[:n_modes]
        return {
            "size": self.size,
            "spectral_radius": self.spectral_radius,
            "stable": self.stable,
            "slowest_time_constant_s": self.slowest_time_constant_s,
            "modes": [m.to_dict() for m in modes],
            "n_modes": len(self.modes),
            "symmetry": [g.to_dict() for g in self.symmetry],
            "identification_gaps": {k: [float(a), float(b)] for k, (a, b) in self.gaps.items()},
            "eigenvalues": [[float(z.real), float(z.imag)] for z in self.eigenvalues],
            **self.extras,
        }


def symmetry_counts(loop) -> tuple[list[tuple[str, int]], int]:
    """``([(label, count) at 1], pairs at e^{±iΔψ})`` predicted by the loop's structure.

    Parameters
    ----------
    loop
        The :class:`~pvfc.sim.loop.ClosedLoop`.
    """
    N = loop.n
    at_one = [("rotation along the circle", 1)]
    if loop.controller.energy_levels(loop.params().controller) is not None:
        at_one.append(("flywheel energy", 1))
    at_one += [("wheel angles", 2 * N), ("work integrals", 2)]
    pairs = 0
    free = loop.sensors.free_headings() if isinstance(loop.sensors, EstimatingSensors) else 0
    if free:
        at_one.append(("dead-reckoning heading offsets", free))
        pairs = free
    return at_one, pairs


def _nearest(
    w: np.ndarray, pool: np.ndarray, z: complex, k: int
) -> tuple[np.ndarray, float, float]:
    """The ``k`` indices of ``pool`` with ``w`` nearest ``z`` and the gap around them."""
    d = np.abs(w[pool] - z)
    order = np.argsort(d, kind="stable")
    sel = pool[order[:k]]
    d_in = float(d[order[k - 1]]) if k else 0.0
    d_out = float(d[order[k]]) if k < len(pool) else np.inf
    return sel, d_in, d_out


def _schur_basis(J: np.ndarray, select) -> np.ndarray:
    """An orthonormal basis of the invariant subspace of the selected eigenvalues."""
    _, Z, sdim = scipy.linalg.schur(J, output="real", sort=lambda re, im: select(re + 1j * im))
    return Z[:, :sdim]


def _orth(A: np.ndarray, tol: float = 1e-10) -> np.ndarray:
    U, S, _ = np.linalg.svd(A, full_matrices=False)
    keep = S / S[0] > tol if S.size else S.astype(bool)
    return U[:, keep]


def participation(vl: np.ndarray, vr: np.ndarray, labels: list[str]) -> dict:
    """Participation factors of one mode summed by state group (sum 1).

    Parameters
    ----------
    vl, vr
        The mode's left and right eigenvectors.
    labels
        The state group of each entry.
    """
    p = np.abs(np.conj(vl) * vr)
    p = p / max(p.sum(), 1e-300)
    out: dict = {}
    for lab, x in zip(labels, p, strict=True):
        out[lab] = out.get(lab, 0.0) + float(x)
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def multipliers(maps: PeriodMaps, p: LoopParams, ss: SteadyState) -> Multipliers:
    """The multipliers of the loop ``maps`` with parameters ``p`` about ``ss``.

    Parameters
    ----------
    maps
        The compiled maps of the loop's structure.
    p
        The parameters the steady state was found for.
    ss
        The :class:`SteadyState`.
    """
    T = maps.loop.timing.period
    v = cy.flatten(ss.carry)
    J = np.asarray(maps.full_jacobian(p, v, jnp.asarray(ss.rotation)))
    n = J.shape[0]
    w, vl, vr = scipy.linalg.eig(J, left=True, right=True)
    at_one, pairs = symmetry_counts(maps.loop)
    k1 = sum(k for _, k in at_one)
    pool = np.arange(n)
    sel1, a1, b1 = _nearest(w, pool, 1.0, k1)
    gaps = {"1": (a1, b1)}
    rest = np.setdiff1d(pool, sel1)
    zr = np.exp(1j * ss.rotation)
    selp = np.array([], dtype=int)
    if pairs:
        sp, a2, b2 = _nearest(w, rest, zr, pairs)
        sm, a3, b3 = _nearest(w, np.setdiff1d(rest, sp), np.conj(zr), pairs)
        selp = np.concatenate([sp, sm])
        gaps["exp(±iΔψ)"] = (max(a2, a3), min(b2, b3))
        rest = np.setdiff1d(rest, selp)
    groups = _symmetry_groups(J, maps, ss, at_one, pairs, gaps)
    # participation in error coordinates (carry.error_coordinates): r' = X r, l' = X⁻ᵀ l
    X = np.asarray(maps.error_jacobian(p, v))
    vr_e = X @ vr
    vl_e = np.linalg.solve(X.T, vl)
    labels = [cy.ERROR_NAMES.get(g, g) for g in maps.layout.labels()]
    modes = []
    for i in rest:
        lam = complex(w[i])
        if lam.imag < -1e-14 * max(abs(lam), 1.0):
            continue  # the conjugate of a pair is reported once
        mod = abs(lam)
        tc = -T / np.log(mod) if mod > 0 and mod != 1.0 else (np.inf if mod == 1.0 else 0.0)
        modes.append(
            Mode(
                multiplier=lam,
                modulus=float(mod),
                time_constant_s=float(tc),
                frequency_hz=float(abs(np.angle(lam)) / (2 * np.pi * T)),
                participation=participation(vl_e[:, i], vr_e[:, i], labels),
            )
        )
    modes.sort(key=lambda m: -m.modulus)
    order = np.argsort(-np.abs(w), kind="stable")
    return Multipliers(
        eigenvalues=w[order], modes=modes, symmetry=groups, gaps=gaps, period=T, size=n
    )


def _symmetry_groups(J, maps: PeriodMaps, ss: SteadyState, at_one, pairs, gaps) -> list:
    """Each symmetry group's multipliers in its own invariant subspace (module notes)."""
    out = []
    gens = cy.generators(ss.carry, maps.center, maps.gains)
    exact = np.concatenate([gens[k] for k in gens], axis=1)
    for label, G in gens.items():
        lam = [complex(g @ J @ g / (g @ g)) for g in G.T]
        out.append(SymmetryGroup(label, [1.0 + 0j] * len(lam), lam,
                                 max(abs(z - 1.0) for z in lam)))  # fmt: skip
    k1 = sum(k for _, k in at_one)
    a1, b1 = gaps["1"]
    thr = np.sqrt(max(a1, 1e-300) * b1) if np.isfinite(b1) else 2.0 * a1 + 1e-12
    Q1 = _schur_basis(J, lambda z: abs(z - 1.0) <= thr)
    rest = [(lab, k) for lab, k in at_one if lab not in gens]
    if Q1.shape[1] == k1 and rest:
        A1 = Q1.T @ J @ Q1
        _, _, Vt = np.linalg.svd(A1 - np.eye(k1))
        n_energy = sum(k for lab, k in rest if lab == "flywheel energy")
        S2 = Vt[n_energy:].T  # null space of A1 − I (k1 − n_energy directions)
        if n_energy:
            qE = Vt[:n_energy].T
            lamE = np.linalg.eigvals(qE.T @ A1 @ qE)
            out.insert(1, SymmetryGroup("flywheel energy", [1.0 + 0j] * n_energy,
                                        [complex(z) for z in lamE],
                                        float(np.max(np.abs(lamE - 1.0)))))  # fmt: skip
        heading = [k for lab, k in rest if lab == "dead-reckoning heading offsets"]
        if heading:
            CG = _orth(Q1.T @ exact)
            H = S2 - CG @ (CG.T @ S2)
            H = _orth(H, 1e-6)[:, : heading[0]]
            lamH = np.linalg.eigvals(H.T @ A1 @ H)
            out.append(SymmetryGroup("dead-reckoning heading offsets", [1.0 + 0j] * heading[0],
                                     [complex(z) for z in lamH],
                                     float(np.max(np.abs(lamH - 1.0)))))  # fmt: skip
    if pairs:
        zr = np.exp(1j * ss.rotation)
        a2, b2 = gaps["exp(±iΔψ)"]
        thr2 = np.sqrt(max(a2, 1e-300) * b2)
        Q2 = _schur_basis(J, lambda z: min(abs(z - zr), abs(z - np.conj(zr))) <= thr2)
        lamP = np.linalg.eigvals(Q2.T @ J @ Q2) if Q2.shape[1] else np.array([])
        lamP = sorted((complex(z) for z in lamP), key=lambda z: -z.imag)
        expected = [zr] * pairs + [np.conj(zr)] * pairs
        dev = max((min(abs(z - zr), abs(z - np.conj(zr))) for z in lamP), default=float("nan"))
        out.append(SymmetryGroup("dead-reckoning position offsets", expected, lamP, float(dev)))
    return out
