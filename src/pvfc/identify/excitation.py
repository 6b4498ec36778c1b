"""Persistently exciting wheel torques: a seeded multisine (docs/identification.md).

A multisine ``τ(t) = A Σ_k cos(2π f_k t + ψ_k) / sqrt(K/2)`` (RMS ``A``), periodic with
the period ``P``: its lines are the harmonics ``f_k = k/P`` inside the band
``[f_lo, f_hi]``, flat amplitude spectrum, Schroeder phases ``ψ_k = −π k (k − 1)/K``
plus a seeded random offset (low crest factor, Schroeder 1970). The right and left
wheels take alternate harmonics (interleaved spectra): over any whole number of periods
their torques are orthogonal, so the forward and yaw channels (``τ_R ± τ_L``,
MODEL.md §3) are both excited, independently.
The torque is held over each control period (zero-order hold), as a robot applies it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Multisine"]


@dataclass(frozen=True)
class Multisine:
    """A two-channel multisine of wheel torques.

    Attributes
    ----------
    amplitude : float
        RMS torque of each wheel (N m).
    band : (float, float)
        Lowest and highest line (Hz).
    period : float
        ``P`` (s): the lines are its harmonics (resolution ``1/P``); a run of whole
        periods sees every line exactly.
    seed : int
        Seeds the phases' random offset (the same seed, the same torques).
    offset : float
        Constant torque added to both wheels (N m); 0 keeps the robot near its start.
    """

    amplitude: float = 0.5
    band: tuple[float, float] = (0.1, 2.0)
    period: float = 20.0
    seed: int = 0
    offset: float = 0.0

    def frequencies(self) -> np.ndarray:
        """The lines of both wheels: right the first, third, … harmonic in the band, left
        the second, fourth, … (Hz).

        Returns
        -------
        (ndarray, ndarray)
        """
        k = np.arange(np.ceil(self.band[0] * self.period - 1e-9),
                      np.floor(self.band[1] * self.period + 1e-9) + 1)
        f = k / self.period
        return f[0::2], f[1::2]

    def torques(self, t: np.ndarray) -> np.ndarray:
        """Wheel torques ``(τ_R, τ_L)`` at the times ``t`` (N m), shape ``(len(t), 2)``.

        Parameters
        ----------
        t : (n,) ndarray
            Times (s): the control periods' starts, so that the torque is held.

        Returns
        -------
        (n, 2) ndarray
        """
        rng = np.random.default_rng(self.seed)
        out = []
        for f in self.frequencies():
            K = len(f)
            k = np.arange(1, K + 1)
            psi = -np.pi * k * (k - 1) / K + rng.uniform(0.0, 2.0 * np.pi)
            s = np.cos(2.0 * np.pi * f[None, :] * t[:, None] + psi[None, :]).sum(axis=1)
            out.append(self.amplitude * s / np.sqrt(K / 2.0) + self.offset)
        return np.stack(out, axis=1)
