"""How time advances in the closed loop."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Timing:
    """How time advances (dm_control style: the control period is a whole number of
    physics steps).

    Attributes
    ----------
    mode : ``"sampled"`` (digital controller, zero-order hold) or ``"continuous"``
        (controller at every integrator stage, ideal sensing, algebraic loops solved)
    period : control period ``T_c`` (s)
    substeps : RK4 physics steps per control period (``h = T_c / substeps``)
    duration : simulated time (s)
    log_every : log every k-th control period
    """

    mode: str = "sampled"
    period: float = 0.002
    substeps: int = 2
    duration: float = 60.0
    log_every: int = 1

    def __post_init__(self):
        if self.mode not in ("sampled", "continuous"):
            raise ValueError(f"timing.mode must be 'sampled' or 'continuous', got {self.mode!r}")
        if not (self.period > 0 and math.isfinite(self.period)):
            raise ValueError(f"timing.period must be > 0 s, got {self.period!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"timing.substeps must be an integer >= 1, got {self.substeps!r}")
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"duration must be a finite number > 0 s, got {self.duration!r}")
        if not (isinstance(self.log_every, int) and self.log_every >= 1):
            raise ValueError(f"timing.log_every must be an integer >= 1, got {self.log_every!r}")

    @property
    def physics_step(self) -> float:
        """The integrator step ``h = T_c / substeps`` (s)."""
        return self.period / self.substeps

    @property
    def n_logs(self) -> int:
        """Logged samples of the run."""
        return self.n_periods // self.log_every

    @property
    def n_periods(self) -> int:
        """Control periods of the run: ``duration / period`` rounded, down to a whole
        number of logging intervals (at least one)."""
        k = round(self.duration / self.period)
        return max(self.log_every, k - k % self.log_every)
