"""Running a scenario: checks, the compiled engine, metrics, a :class:`Result`."""

from __future__ import annotations

import datetime as _dt
import warnings

from pvfc.scenarios.build import build_setup
from pvfc.scenarios.checks import run_checks
from pvfc.scenarios.load import ScenarioError, load_scenario
from pvfc.sim.engine import Engine
from pvfc.sim.metrics import scenario_metrics
from pvfc.sim.result import Result


class PredictedUnstableWarning(UserWarning):
    """The margins of MODEL.md §7 predict that the run diverges."""


def simulate_scenario(
    scenario, *, duration: float | None = None, progress=None, check: bool = True
) -> Result:
    """Run a scenario to the end (or to divergence) and return its :class:`Result`.

    Parameters
    ----------
    scenario
        A :class:`Scenario`, a preset name or a file path.
    duration
        Override of the simulated time (s).
    progress
        Optional callback ``(stage, done, total)``.
    check
        Run the pre-run checks: errors raise :class:`ScenarioError`, warnings (the
        margins of MODEL.md §7, the heading branch) are issued as warnings.
    """
    s = load_scenario(scenario) if not hasattr(scenario, "model_dump") else scenario
    if duration is not None:
        s = load_scenario(s, duration=duration)
    try:
        setup = build_setup(s)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    findings, margins = run_checks(setup)
    if check:
        errors = [f for f in findings if f.level == "error"]
        if errors:
            raise ScenarioError("\n".join(f"{f.check}: {f.message}" for f in errors))
        for f in findings:
            cat = PredictedUnstableWarning if f.check == "margins" else UserWarning
            warnings.warn(f"{f.check}: {f.message}", cat, stacklevel=2)
    engine = Engine(setup)
    times, logs, _, status, timing = engine.run(progress)
    res = Result(
        time=times,
        data=logs,
        scenario=s,
        status=status["status"],
        diverged_at=status["diverged_at"],
        reason=status["reason"],
        margins=margins.to_dict(),
        wall_time_s=timing["run_s"],
        compile_time_s=timing["compile_s"],
        realtime_factor=(float(times[-1]) if len(times) else 0.0) / max(timing["run_s"], 1e-12),
        created=_dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
    )
    res.metrics = scenario_metrics(res, setup)
    return res
