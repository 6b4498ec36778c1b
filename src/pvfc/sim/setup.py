"""The static description of one run, as the engine consumes it (built from a scenario)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import jax
import numpy as np

from pvfc.control.decentralized import RobotController
from pvfc.fields.base import VelocityField
from pvfc.models.plant import Plant, PlantState
from pvfc.sensors.observer import PhiObserver

Array = jax.Array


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
        if not self.period > 0:
            raise ValueError(f"timing.period must be > 0 s, got {self.period!r}")
        if not (isinstance(self.substeps, int) and self.substeps >= 1):
            raise ValueError(f"timing.substeps must be an integer >= 1, got {self.substeps!r}")
        if not self.duration > 0:
            raise ValueError(f"timing.duration must be > 0 s, got {self.duration!r}")
        if not (isinstance(self.log_every, int) and self.log_every >= 1):
            raise ValueError(f"timing.log_every must be an integer >= 1, got {self.log_every!r}")

    @property
    def physics_step(self) -> float:
        return self.period / self.substeps

    @property
    def n_periods(self) -> int:
        k = round(self.duration / self.period)
        return max(self.log_every, k - k % self.log_every)


@dataclass(frozen=True)
class SensorSetup:
    """Sensors of every robot (MODEL.md §6).

    ``force_bandwidth``: ``ω_f`` of ``ω_f/(s+ω_f)`` (rad/s) or ``None`` for an
    unfiltered sampled force (one period old). ``observer``: the φ observer, or
    ``None`` for exact ``φ̇`` and the previous period's ``φ̈``. ``dead_reckoning``:
    pose from the wheel encoders (else the true pose). ``counts_per_rev``: encoder
    resolution (0 = exact). ``wheel_velocity``: ``"rate"`` (tachometer) or
    ``"difference"`` (encoder increments over the period). Noise (standard deviations,
    seeded): ``force_noise`` (N), ``force_bias`` (N, robot frame, constant),
    ``phi_noise`` (rad), ``rate_noise`` (rad/s on each wheel rate).
    """

    force_bandwidth: float | None = 10.0
    observer: PhiObserver | None = field(default_factory=PhiObserver)
    dead_reckoning: bool = True
    counts_per_rev: float = 0.0
    wheel_velocity: str = "rate"
    force_noise: float = 0.0
    force_bias: tuple[float, float] = (0.0, 0.0)
    phi_noise: float = 0.0
    rate_noise: float = 0.0

    @property
    def noisy(self) -> bool:
        return bool(self.force_noise or self.phi_noise or self.rate_noise)


@dataclass(frozen=True)
class Setup:
    """One run: plant, controllers, field, sensors, timing and initial state.

    ``controller_type`` selects the control law; ``controller`` holds its static
    parameters. ``v_I(t)`` is the internal-force command, ``wrench(t, state, env)``
    the external wrench on the object (``None``: none), ``env_update(t, state, env)``
    latches the environment state at control periods (a hold's anchor).
    """

    plant: Plant
    field: VelocityField
    center: np.ndarray
    controller: RobotController
    sensors: SensorSetup
    timing: Timing
    initial: PlantState
    v_I: Callable[[Array], Array]
    wrench: Callable | None = None
    env_update: Callable | None = None
    controller_type: str = "decentralized"
    seed: int = 0
    runaway_speed: float = 20.0
    runaway_force: float = 1e5
