"""Running a scenario: checks, the compiled closed loop, a :class:`Result` with metrics."""

from __future__ import annotations

import dataclasses
import warnings

from pvfc.registry import PARTS
from pvfc.scenarios.build import (
    Built,
    build,
    build_environment,
    build_payload,
    build_reference,
)
from pvfc.scenarios.checks import run_checks
from pvfc.scenarios.load import ScenarioError, load_scenario
from pvfc.sim.budget import BudgetLoop
from pvfc.sim.driver import make_driver, steps_itself
from pvfc.sim.metrics import compute_metrics
from pvfc.sim.result import Result, make_result


class PredictedUnstableWarning(UserWarning):
    """The margins of MODEL.md §7 predict that the run diverges."""


def build_checked(s) -> Built:
    """:func:`pvfc.scenarios.build.build`, its ``ValueError`` as a :class:`ScenarioError`.

    Parameters
    ----------
    s : Scenario
        A validated scenario.

    Returns
    -------
    Built
    """
    try:
        return build(s)
    except ValueError as e:
        raise ScenarioError(str(e)) from None


def result_of(run, built: Built, margins: dict, **kw) -> Result:
    """The :class:`Result` of a loop's output, with the scenario's metrics.

    Parameters
    ----------
    run : RunOutput
        The loop's output.
    built : Built
        The built scenario (metrics settings, field, disturbances, robots, payload).
    margins : dict
        MODEL.md §7's margins as a mapping (:meth:`Margins.to_dict`).
    **kw
        Passed to :func:`pvfc.sim.result.make_result` (``wall_time_s``,
        ``compile_time_s``, ``created``).

    Returns
    -------
    Result
    """
    s = built.scenario
    m = s.metrics
    return make_result(
        run,
        s,
        reference=built.reference,
        margins=margins,
        metrics_window=m.window,
        metrics_last=m.last,
        disturbance_end=built.environment.end(),
        recovery_tolerance=m.recovery_tolerance,
        robots=[dataclasses.asdict(r) for r in built.robots],
        attachments=built.payload.attachments,
        torque_limit=s.plant.torque_limit,
        passive=PARTS.part("controller", s.controller.type).passive,
        **kw,
    )


def run_loop(built: Built, progress=None, sink=None):
    """Run a built scenario's loop: compiled whole (:meth:`ClosedLoop.run`), or period by
    period through :func:`pvfc.sim.driver.make_driver` when its plant steps itself (MuJoCo).

    Parameters
    ----------
    built : Built
        The scenario's built loop (:func:`pvfc.scenarios.build.build`).
    progress : callable, optional
        ``progress(stage, done, total)``, as :meth:`pvfc.sim.loop.ClosedLoop.run`.
    sink : object, optional
        Log sink (:meth:`pvfc.sim.loop.ClosedLoop.run`); not for a plant that steps
        itself.

    Returns
    -------
    RunOutput
    """
    if steps_itself(built.loop.plant):
        if sink is not None:
            raise ScenarioError(
                f"plant.type = {built.scenario.plant.type}: a streamed log (stream_to, "
                "--stream) needs the compiled loop of plant.type = minimal"
            )
        return make_driver(built.loop).run(progress)
    net = built.scenario.network
    if net is not None and net.split:
        # a hand-off up (as Result.plot's): the period cut at the wire is pvfc.deploy's
        from pvfc.deploy.lockstep import run_in_process

        return run_in_process(built, progress)
    return built.loop.run(progress, sink)


def energy_budget(
    scenario, *, duration: float | None = None, progress=None, check: bool = True
) -> Result:
    """Run a scenario with the exact energy budget of its robots' virtual energies
    (:mod:`pvfc.sim.budget`, docs/passivity.md): its :class:`Result` holds the variables
    ``budget_<term>`` (J since ``t = 0``, :data:`pvfc.sim.budget.TERMS`) beside the plain
    run's, which are the same arrays.

    Parameters
    ----------
    scenario
        A :class:`Scenario`, a preset name or a file path.
    duration
        Override of the simulated time (s).
    progress
        Optional callback ``(stage, done, total)``.
    check
        Run the pre-run checks (as :func:`simulate_scenario`).

    Returns
    -------
    Result

    Raises
    ------
    ScenarioError
        For a scenario the budget does not split (naming its key: ``plant.type``,
        ``controller.type``, ``schedule``, ``field.type``, ``network``).
    """
    s = _loaded(scenario, duration)
    # the plant and the controller are checked by what they are (BudgetLoop), after the
    # build: no branch on a part type's name (tests/test_plugins.py)
    refused = [
        (bool(s.schedule), "schedule (set)", "no schedule"),
        (s.network is not None and not s.network.ideal, "network (a command channel)",
         "no network section (the torques applied in the period they are computed)"),
    ]  # fmt: skip
    for bad, what, allowed in refused:
        if bad:
            raise ScenarioError(f"the energy budget cannot split {what}; it needs {allowed}")
    built = build_checked(s)
    try:
        loop = BudgetLoop(built.loop)
    except ValueError as e:  # its message names the key (plant.type, controller.type, field.type)
        raise ScenarioError(str(e)) from None
    margins = _checked(built, check)
    return result_of(loop.run(progress), built, margins.to_dict())


def _loaded(scenario, duration: float | None):
    """``scenario`` as a :class:`Scenario` (a preset name or a file loaded), with
    ``duration`` in place of its own when given."""
    s = load_scenario(scenario) if not hasattr(scenario, "model_dump") else scenario
    return s if duration is None else load_scenario(s, duration=duration)


def _checked(built, check: bool):
    """The pre-run checks of a built run: with ``check``, errors raised
    (:func:`refuse_errors`) and warnings issued at the public caller's line (the
    margins of MODEL.md §7 as :class:`PredictedUnstableWarning`); their margins."""
    findings, margins = run_checks(built)
    if check:
        refuse_errors(findings)
        for f in findings:
            cat = PredictedUnstableWarning if f.check == "margins" else UserWarning
            warnings.warn(f"{f.check}: {f.message}", cat, stacklevel=3)
    return margins


def scenario_metrics(result: Result) -> dict:
    """The metrics of a result (e.g. one read from a file) by its own scenario.

    Parameters
    ----------
    result : Result
        A result with its embedded scenario.

    Returns
    -------
    dict
        As :func:`pvfc.sim.metrics.compute_metrics`.
    """
    s = result.scenario
    m = s.metrics
    try:  # what the metrics need only: not the controllers, the sensors or the plant
        reference, payload = build_reference(s), build_payload(s)
        env = build_environment(s)
    except ValueError as e:
        raise ScenarioError(str(e)) from None
    return compute_metrics(
        result, reference, payload.attachments, m.window, m.last,
        disturbance_end=env.end(), recovery_tolerance=m.recovery_tolerance,
        torque_limit=result.scenario.plant.torque_limit,
    )  # fmt: skip


def refuse_errors(findings) -> None:
    """Raise the pre-run checks' errors (:func:`pvfc.scenarios.checks.run_checks`) as
    one :class:`ScenarioError`, a line each: what ``pvfc run`` refuses, and so what
    ``pvfc validate`` refuses (:func:`check_scenario`).

    Parameters
    ----------
    findings : list of Finding
        The checks' findings; those of level ``error`` are raised.

    Raises
    ------
    ScenarioError
    """
    errors = [f for f in findings if f.level == "error"]
    if errors:
        raise ScenarioError("\n".join(f"{f.check}: {f.message}" for f in errors))


def check_scenario(s) -> list:
    """The pre-run checks of a run of ``s``, as :func:`simulate_scenario` does them
    before it runs: the errors raised, the warnings returned.

    Parameters
    ----------
    s : Scenario
        A validated scenario.

    Returns
    -------
    list of Finding
        The warnings.

    Raises
    ------
    ScenarioError
        The scenario cannot be built, or a check finds an error (the energy margin of
        an over-fast field, say).
    """
    findings, _ = run_checks(build_checked(s))
    refuse_errors(findings)
    return findings


def simulate_scenario(
    scenario, *, duration: float | None = None, progress=None, check: bool = True, sink=None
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
    sink
        Where the log goes chunk by chunk instead of memory (the contract of
        :meth:`pvfc.sim.loop.ClosedLoop.run`; :class:`pvfc.io.stream.ResultStream`).

    Returns
    -------
    Result
    """
    built = build_checked(_loaded(scenario, duration))
    margins = _checked(built, check)
    run = run_loop(built, progress, sink)
    return result_of(run, built, margins.to_dict())
