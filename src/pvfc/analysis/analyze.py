"""``analyze(scenario)``: the steady motion, the multipliers and the §7 margins together."""

from __future__ import annotations

import json
import time as _time
from dataclasses import dataclass, field

import numpy as np

from pvfc.analysis.floquet import Multipliers, multipliers
from pvfc.analysis.steady import (
    PeriodMaps,
    SteadyState,
    SteadyStateError,
    find_steady_state,
)
from pvfc.registry import PARTS
from pvfc.runtime import Cache, configure
from pvfc.safeio.atomic import write_text
from pvfc.safeio.places import written
from pvfc.safeio.render import quote
from pvfc.scenarios import schema as sc
from pvfc.scenarios.build import structure_of
from pvfc.scenarios.checks import margins_of
from pvfc.scenarios.load import ScenarioError, load_scenario, preset_names, validate
from pvfc.scenarios.run import build_checked

#: the sensor noise keys the linearisation sets to zero (noise is an input, not a state)
NOISE_KEYS = (
    "sensors.force.noise_std",
    "sensors.joint_encoder.noise_std",
    "sensors.encoders.noise_std",
)


#: compiled maps by loop structure, so that analyses of one structure (a grid, the
#: start and the target of a continuation, repeated calls) trace and compile once
_MAPS_SIZE = 8
_MAPS = Cache(_MAPS_SIZE)


def structure_key(s: sc.Scenario, loop) -> str:
    """What the compiled maps depend on besides the parameter values (JSON text): the
    loop's structure (:func:`~pvfc.scenarios.build.structure_of`) and the whole
    ``sensors`` section, whose observer gains the maps' symmetry actions hold
    (:class:`~pvfc.analysis.steady.PeriodMaps`).

    Parameters
    ----------
    s
        The scenario.
    loop
        Its closed loop (unused: the scenario names its structure).
    """
    key = structure_of(s)
    key["sensors"] = s.model_dump(mode="json")["sensors"]
    return json.dumps(key, sort_keys=True)


def _maps_for(s: sc.Scenario, loop) -> PeriodMaps:
    key = structure_key(s, loop)
    if key not in _MAPS:
        _MAPS[key] = PeriodMaps(
            loop, loop.initial_carry(), round(loop.timing.duration / loop.timing.period)
        )
    return _MAPS[key]


class AnalysisError(ValueError):
    """The scenario is outside what the analysis handles; the message says why."""


def check_analysable(s: sc.Scenario) -> None:
    """Raise :class:`AnalysisError` unless the steady motion is a relative equilibrium.

    The analysis needs a loop that is time-invariant and invariant under rotations
    about the field's centre: sampled timing, a circle field, no disturbances, a
    constant ``v_I``, a PVFC controller (the tracking baseline follows a timed
    reference) and exact encoders (quantisation has no linearisation).

    Parameters
    ----------
    s : Scenario
        The validated scenario to check.

    Raises
    ------
    AnalysisError
        Listing every reason the scenario cannot be analysed.
    """
    why = []
    if s.timing.mode != "sampled":
        why.append("timing.mode must be sampled (the analysis is of the sampled loop)")
    if s.field.type != "circle":
        why.append(f"field.type must be circle (a steady motion along it), got {s.field.type}")
    if s.disturbances:
        why.append("disturbances must be empty (they break time invariance)")
    v = s.controller.v_I
    if not isinstance(v, int | float | sc.ConstantSignal):
        why.append("controller.v_I must be constant")
    if not PARTS.part("controller", s.controller.type).passive:
        passive = " or ".join(p.name for p in PARTS.types("controller") if p.passive)
        why.append(
            f"controller.type must be a passive velocity-field law ({passive}), got "
            f"{s.controller.type} (its reference is not a relative equilibrium)"
        )
    if s.sensors.encoders.counts_per_rev:
        why.append("sensors.encoders.counts_per_rev must be 0 (quantisation is not differentiable)")
    if why:
        raise AnalysisError("cannot analyse this scenario: " + "; ".join(why))


def without_noise(s: sc.Scenario) -> tuple[sc.Scenario, list[str]]:
    """The scenario with its sensor noise set to zero, and the keys that were nonzero.

    Parameters
    ----------
    s : Scenario
        The scenario; it is not modified.

    Returns
    -------
    scenario : Scenario
        ``s`` with every :data:`NOISE_KEYS` entry set to 0 (``s`` itself when none was
        nonzero).
    changed : list of str
        ``"key=value"`` for each noise setting that was nonzero, with its old value.
    """
    d = s.model_dump(mode="json")
    changed = []
    for key in NOISE_KEYS:
        node = d
        *path, last = key.split(".")
        for k in path:
            node = node[k]
        if node[last]:
            changed.append(f"{key}={node[last]}")
            node[last] = 0.0
    return (validate(d) if changed else s), changed


def preset_start(s: sc.Scenario) -> sc.Scenario | None:
    """The scenario's structure with its preset's values (robots, controller gains,
    initial condition): a start for the continuation when the scenario itself does
    not converge in a run. ``None`` when its name is not a preset.

    Parameters
    ----------
    s : Scenario
        The scenario; its name selects the preset, and its ``controller.v_I`` is kept.

    Returns
    -------
    Scenario or None
        ``s`` with the preset's ``robots``, ``initial`` and controller values (``v_I``
        kept); ``None`` when ``s.name`` is not a preset or the preset's controller or
        payload type differs from ``s``'s.
    """
    if s.name not in preset_names():
        return None
    base = load_scenario(s.name)
    if base.controller.type != s.controller.type or base.payload.type != s.payload.type:
        return None
    d = s.model_dump(mode="json")
    b = base.model_dump(mode="json")
    d["robots"] = b["robots"]
    d["initial"] = b["initial"]
    d["controller"] = {**b["controller"], "v_I": d["controller"]["v_I"]}
    return validate(d)


@dataclass
class Analysis:
    """The result of :func:`analyze`.

    Attributes
    ----------
    scenario : the analysed scenario (noise removed)
    steady : the :class:`~pvfc.analysis.steady.SteadyState`
    multipliers : the :class:`~pvfc.analysis.floquet.Multipliers`
    margins : MODEL.md §7's margins (``pvfc check``) as a dict
    noise_removed : the noise settings set to zero for the linearisation
    timings : seconds: steady state, Jacobian and eigenvalues, total
    steady_summary : the steady motion in physical terms (radius, speed, …)
    maps : the compiled :class:`~pvfc.analysis.steady.PeriodMaps` (to reuse for
        other parameter values of the same structure; not serialised)
    """

    scenario: sc.Scenario
    steady: SteadyState
    multipliers: Multipliers
    margins: dict
    noise_removed: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    steady_summary: dict = field(default_factory=dict)
    maps: PeriodMaps | None = field(default=None, repr=False)

    @property
    def stable(self) -> bool:
        """All non-symmetry multipliers inside the unit circle."""
        return self.multipliers.stable

    @property
    def spectral_radius(self) -> float:
        """The largest modulus among the modes (symmetry directions excluded)."""
        return self.multipliers.spectral_radius

    @property
    def predicted_rate(self) -> float:
        """``−ln ρ / T`` (1/s): the decay rate of the slowest mode (negative: growth)."""
        return -float(np.log(self.spectral_radius)) / self.multipliers.period

    def write_json(self, path) -> None:
        """Write :meth:`to_dict` (every mode) as JSON, atomically (``analyze --json``).

        Parameters
        ----------
        path : str or os.PathLike
            The file to (over)write.

        Raises
        ------
        OutputError
            The write failed (a full disk): nothing written.
        """
        with written(path, "--json"):
            write_text(path, json.dumps(self.to_dict(None), indent=2, default=float) + "\n")

    def to_dict(self, n_modes: int | None = 12) -> dict:
        """Everything as plain JSON types.

        Parameters
        ----------
        n_modes : int or None, default 12
            How many modes (largest modulus first) to list; ``None``: all.

        Returns
        -------
        dict
            The verdict, spectral radius, predicted rate (1/s), steady state, multipliers
            (:meth:`~pvfc.analysis.floquet.Multipliers.to_dict`), margins, removed noise
            and timings (s).
        """
        ss = self.steady
        return {
            "scenario": self.scenario.name,
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "predicted_rate_1_s": self.predicted_rate,
            "steady_state": {
                "residual": ss.residual,
                "iterations": ss.iterations,
                "newton_history": ss.history,
                "settle_s": ss.settle_s,
                "start": ss.start,
                "continuation_steps": ss.continuation,
                "rotation_per_period_rad": ss.rotation,
                **self.steady_summary,
            },
            "multipliers": self.multipliers.to_dict(n_modes),
            "margins": self.margins,
            "margins_stable": bool(self.margins.get("stable")),
            "noise_removed": self.noise_removed,
            "timings_s": self.timings,
        }


def _as_scenario(scenario, sets) -> sc.Scenario:
    if isinstance(scenario, sc.Scenario) and not sets:
        return scenario
    return load_scenario(scenario, *(sets or ()))


def _start_of(s: sc.Scenario, start) -> tuple[sc.Scenario, object]:
    """``(scenario, label)`` of ``start``: a :class:`~pvfc.scenarios.schema.Scenario`, or
    ``key.path=value`` overrides of ``s`` (``--start``; an error names the option)."""
    if isinstance(start, sc.Scenario):
        return start, f"scenario {start.name}"
    start = [start] if isinstance(start, str) else list(start)
    for t in start:
        if not isinstance(t, str) or "=" not in t or not t.split("=", 1)[0].strip():
            raise ScenarioError(f"--start expects key.path=value, got {quote(t)}")
    try:
        return load_scenario(s, *start), start
    except ScenarioError as e:
        raise ScenarioError(f"--start: {e}") from None


def analyze(
    scenario,
    *sets: str,
    start=None,
    settle: float | None = None,
    tol: float = 1e-11,
    maps: PeriodMaps | None = None,
) -> Analysis:
    """Steady motion, multipliers of the sampled loop and §7 margins of a scenario.

    Parameters
    ----------
    scenario
        A :class:`~pvfc.scenarios.schema.Scenario`, a preset name or a file.
    *sets
        ``key.path=value`` overrides (as ``pvfc run --set``).
    start
        Where the warm-up run starts the search when the scenario itself does not
        converge (an unstable configuration): a scenario of the same structure, or a
        list of ``key=value`` overrides applied to this one. Default: the scenario
        itself, then its preset's values with its structure (:func:`preset_start`).
    settle
        Warm-up simulated time (s); default the scenario's duration.
    tol
        Newton's target residual ``max |g(r) − r|``.
    maps
        Compiled :class:`~pvfc.analysis.steady.PeriodMaps` of the same structure
        (a grid reuses them).

    Returns
    -------
    Analysis

    Raises
    ------
    AnalysisError
        If the scenario is not analysable (:func:`check_analysable`).
    SteadyStateError
        If no start converges.
    """
    configure()  # float64 before any loop is built
    t0 = _time.perf_counter()
    s = _as_scenario(scenario, sets)
    check_analysable(s)
    if start is not None:
        start = _start_of(s, start)  # the option's errors before any loop is built
    s, removed = without_noise(s)
    built = build_checked(s)
    loop = built.loop
    if maps is None:
        maps = _maps_for(s, loop)
    candidates: list = []
    if start is None:
        candidates.append((None, "scenario"))
        ps = preset_start(s)
        if ps is not None:
            candidates.append((ps, f"preset {s.name} values"))
    else:
        st, label = start
        candidates.append((without_noise(st)[0], label))
    errors = []
    ss = None
    for cand, label in candidates:
        try:
            if cand is None:
                ss, maps = find_steady_state(loop, settle=settle, tol=tol, maps=maps, label=label)
            else:
                sl = build_checked(cand).loop
                ss, maps = find_steady_state(
                    loop, settle=settle, tol=tol, maps=maps, label=label,
                    start=(sl.params(), sl.initial),
                )  # fmt: skip
            break
        except SteadyStateError as e:
            errors.append(f"{label}: {e}")
    if ss is None:
        raise SteadyStateError("no start reached the steady motion:\n" + "\n".join(errors))
    t1 = _time.perf_counter()
    mult = multipliers(maps, loop.params(), ss)
    t2 = _time.perf_counter()
    margins = margins_of(built).to_dict()
    return Analysis(
        scenario=s,
        steady=ss,
        multipliers=mult,
        margins=margins,
        noise_removed=removed,
        timings={"steady_state": t1 - t0, "multipliers": t2 - t1, "total": t2 - t0},
        steady_summary=ss.summary(loop),
        maps=maps,
    )


def contour_rate(time, distance, window=None) -> dict:
    """The exponential rate of a contour-error record: a straight-line fit of
    ``ln |d|`` against time over ``window`` (default: where ``|d|`` lies between 10⁻²
    and 10⁻⁵ of its peak, the clean exponential tail of a run from rest).

    Parameters
    ----------
    time, distance
        Samples (s, m).
    window
        ``(t0, t1)`` (s), or ``None``.

    Returns
    -------
    dict
        ``rate_1_s`` (decay rate), ``window`` and the fit's ``r2``.
    """
    t = np.asarray(time, dtype=float)
    d = np.abs(np.asarray(distance, dtype=float))
    if window is None:
        peak = np.nanmax(d)
        i0 = int(np.argmax(d <= 1e-2 * peak))
        m = (np.arange(len(t)) >= i0) & (d <= 1e-2 * peak) & (d >= 1e-5 * peak)
    else:
        m = (t >= window[0]) & (t <= window[1])
    m &= d > 0
    if m.sum() < 10:
        raise ValueError("too few samples in the window to fit a rate")
    y = np.log(d[m])
    A = np.stack([t[m], np.ones(m.sum())], axis=1)
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    fit = A @ coef
    r2 = 1.0 - float(np.sum((y - fit) ** 2) / max(np.sum((y - y.mean()) ** 2), 1e-300))
    return {"rate_1_s": float(-coef[0]), "window": [float(t[m][0]), float(t[m][-1])], "r2": r2}


def measured_rate(result, window=None) -> dict:
    """:func:`contour_rate` of a :class:`~pvfc.sim.result.Result` of the circle field.

    Parameters
    ----------
    result
        The run.
    window
        ``(t0, t1)`` (s), or ``None`` for :func:`contour_rate`'s default.
    """
    d = result.data
    f = result.scenario.field
    r = np.hypot(d["object_x"] - f.center[0], d["object_y"] - f.center[1]) - f.radius
    return contour_rate(result.time, r, window)
