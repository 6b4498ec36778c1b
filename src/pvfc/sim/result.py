"""The result of a run: arrays with names from ARCHITECTURE.md, parameters, metrics.

:meth:`Result.save` and :meth:`Result.to_xarray` write through
:mod:`pvfc.sim.result_file`, this layer's own encoder (reading a file back is
:func:`pvfc.io.netcdf.load_result`, one layer up, which imports this one: no circle).
:meth:`Result.plot` and :meth:`Result.animate` hand off to :mod:`pvfc.viz` (as
python-control's ``TimeResponseData.plot`` does): those are the only imports from this
layer upwards, made inside the methods, and the layering test lists them
(``tests/test_layers.py::HANDOFFS``).
"""

from __future__ import annotations

import datetime as _dt
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pvfc.safeio.atomic import write_text
from pvfc.sim.metrics import compute_metrics, run_warnings
from pvfc.sim.result_file import save_result, to_dataset
from pvfc.sim.variables import VARIABLES

__all__ = ["VARIABLES", "Result", "make_result"]


@dataclass
class Result:
    """A finished (or diverged) run.

    Attributes
    ----------
    time : (K,) sample instants ``t_k`` (s); the state at ``t_k`` is logged before the
        torques of step ``k`` act
    data : variable name → array (see :data:`pvfc.sim.variables.REGISTRY`)
    scenario : the resolved :class:`pvfc.scenarios.Scenario`
    status : ``"ok"`` or ``"diverged"``
    diverged_at : when the run diverged (s), or ``None``
    reason : why (:data:`pvfc.sim.divergence.REASONS`), or ``None``
    metrics, margins : see ARCHITECTURE.md
    wall_time_s, compile_time_s, realtime_factor : the loop's own time (after
        compilation), its compilation, and simulated ÷ wall time
    created : ISO time stamp (UTC)
    robots : the plant's robot parameters (one mapping of ``RobotParams`` fields per robot)
    attachments : (N, 2) the payload's attachment points ``a_i`` (object frame)
    warnings : what the run breaks of the method's promises though it did not diverge
        (passivity lost, speed far from the field's, estimation errors, saturation);
        ``status`` stays ``ok``
    final_state : the loop's final carry (every part's state: plant, sensor estimates,
        flywheels), on the host; not written to files
    extra : free-form additions of callers
    """

    time: np.ndarray
    data: dict[str, np.ndarray]
    scenario: object
    status: str = "ok"
    diverged_at: float | None = None
    reason: str | None = None
    metrics: dict = field(default_factory=dict)
    margins: dict = field(default_factory=dict)
    wall_time_s: float = 0.0
    compile_time_s: float = 0.0
    realtime_factor: float = 0.0
    created: str = ""
    robots: list = field(default_factory=list)
    attachments: np.ndarray | None = None
    warnings: list = field(default_factory=list)
    final_state: object = None
    extra: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """``True`` when the run reached its end (``status == "ok"``), as scipy's ``OdeResult``."""
        return self.status == "ok"

    @property
    def message(self) -> str:
        """One line on how the run ended."""
        if self.status == "ok":
            t = float(self.time[-1]) if len(self.time) else 0.0
            return f"reached the end (t = {t:g} s)"
        return f"diverged at t = {self.diverged_at:g} s: {self.reason}"

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @property
    def n_robots(self) -> int:
        """Number of robots ``N`` (the robot axis of the data)."""
        return int(self.data["robot_x"].shape[1])

    # -- export -----------------------------------------------------------------------
    def to_xarray(self):
        """An ``xarray.Dataset`` with units and long names as attributes."""
        return to_dataset(self)

    def save(self, path) -> Path:
        """Write NetCDF-4 atomically (temporary name, then rename).

        Parameters
        ----------
        path : str or path-like
            Target ``.nc`` file.

        Returns
        -------
        Path
            The file written (see :func:`pvfc.sim.result_file.save_result`).
        """
        return save_result(self, path)

    def summary(self) -> dict:
        """The run's ``summary.json`` content (ARCHITECTURE.md).

        Returns
        -------
        dict
            Scenario name, status, success, message, divergence, metrics, margins,
            timings, simulated time and seed.
        """
        return {
            "scenario": "" if self.scenario is None else self.scenario.name,
            "status": self.status,
            "success": self.success,
            "message": self.message,
            "warnings": list(self.warnings),
            "diverged_at": self.diverged_at,
            "reason": self.reason,
            "metrics": self.metrics,
            "margins": self.margins,
            "wall_time_s": self.wall_time_s,
            "compile_time_s": self.compile_time_s,
            "realtime_factor": self.realtime_factor,
            "simulated_s": float(self.time[-1]) if len(self.time) else 0.0,
            "seed": None if self.scenario is None else self.scenario.seed,
        }

    def write_summary(self, path) -> Path:
        """Write :meth:`summary` as indented JSON, atomically.

        Parameters
        ----------
        path : str or path-like
            Target file (``summary.json``).

        Returns
        -------
        Path
        """
        write_text(path, json.dumps(self.summary(), indent=2, default=_json_default) + "\n")
        return Path(path)

    # -- figures --------------------------------------------------------------------------
    def plot(self, out_dir=None) -> dict:
        """The paper's figures (trajectories, orientation, energy); see :mod:`pvfc.viz`.

        Parameters
        ----------
        out_dir : str or path-like, optional
            Save them there as PNG.

        Returns
        -------
        dict
            File name → figure, or (with ``out_dir``) file name → path written.
        """
        from pvfc.viz.figures import paper_figures  # hand-off to the viz layer

        return paper_figures(self, out_dir)

    def animate(self, path, **kw) -> Path:
        """GIF or MP4 of the run (see :func:`pvfc.viz.animation.animate`).

        Parameters
        ----------
        path : str or path-like
            Target ``.gif`` or ``.mp4``.
        **kw
            ``fps``, ``speedup``, ``max_frames``, ``dpi``, ``force_scale`` of
            :func:`pvfc.viz.animation.animate`.

        Returns
        -------
        Path
        """
        from pvfc.viz.animation import animate  # hand-off to the viz layer

        return animate(self, path, **kw)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o)!r}")


def make_result(run, scenario, *, reference, margins: dict, metrics_window=None, metrics_last=None,
                disturbance_end=None, recovery_tolerance=0.01, robots=(), attachments=None,
                torque_limit=None, passive=True, wall_time_s=None, compile_time_s=None,
                created=None) -> Result:
    """A :class:`Result` from a loop's :class:`~pvfc.sim.loop.RunOutput`, its metrics
    computed here (ARCHITECTURE.md: ``summary.json``).

    Parameters
    ----------
    run
        The loop's output (``time``, ``data``, ``status``, ``timings``).
    scenario
        The resolved scenario the run came from.
    reference
        The task (:class:`pvfc.parts.Reference`: contour distance, obstacles and pace
        for the metrics).
    margins
        MODEL.md §7's margins as a mapping.
    metrics_window, metrics_last
        The metrics window: ``(t0, t1)`` or the last seconds (default: the last third).
    disturbance_end
        When the last push or hold ends (for the recovery time), or ``None``.
    recovery_tolerance
        Contour error (m) below which the run counts as recovered.
    robots, attachments
        The plant's robot parameters and the payload's attachment points.
    torque_limit
        The wheels' torque limit (N m), for the saturation time, or ``None``.
    passive
        Whether the controller claims passivity (the energy warning applies).
    wall_time_s, compile_time_s, created
        Overrides of the run's own timings and time stamp (a batch shares them).
    """
    times = run.time
    wall = run.timings["run_s"] if wall_time_s is None else wall_time_s
    res = Result(
        time=times,
        data=run.data,
        scenario=scenario,
        status=run.status["status"],
        diverged_at=run.status["diverged_at"],
        reason=run.status["reason"],
        margins=margins,
        wall_time_s=wall,
        compile_time_s=run.timings["compile_s"] if compile_time_s is None else compile_time_s,
        realtime_factor=(float(times[-1]) if len(times) else 0.0) / max(wall, 1e-12),
        created=created or _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        robots=list(robots),
        attachments=None if attachments is None else np.asarray(attachments, dtype=float),
    )
    res.metrics = compute_metrics(
        res, reference, res.attachments, metrics_window, metrics_last,
        disturbance_end=disturbance_end, recovery_tolerance=recovery_tolerance,
        torque_limit=torque_limit,
    )  # fmt: skip
    res.warnings = run_warnings(res.metrics, passive=passive)
    import jax  # start-up time: a result read from a file needs no JAX (~2 s to import)

    res.final_state = jax.tree.map(np.asarray, run.carry)
    return res
