"""The loop closed: a scenario run with the identified model beside the nominal and the
true one (issue 32 item 4; the README's table "Identification")."""

from __future__ import annotations

from pvfc.runtime import ensure_x64
from pvfc.scenarios.load import load_scenario
from pvfc.scenarios.run import scenario_metrics, simulate_scenario

__all__ = ["METRICS", "compare_models", "true_model"]

#: the metrics compared (:func:`pvfc.scenarios.run.scenario_metrics`)
METRICS = ("contour_error_rms", "contour_error_max", "orientation_error_rms",
           "orientation_error_max", "dead_reckoning_drift", "heading_drift")


def true_model(robots, friction, payload=None) -> dict:
    """The ``controller.model`` section equal to the true plant.

    Parameters
    ----------
    robots : list of RobotParams
        The true robots.
    friction : pvfc.identify.runs.Friction
        Their wheel friction.
    payload : Payload, optional
        The true payload (unset: the scenario's, which is the truth).

    Returns
    -------
    dict
    """
    keys = ("m_b", "I_b", "a", "I_w", "r_w", "b")
    out = {"robots": {"preset": "nomad_scout",
                      "each": [{k: float(getattr(p, k)) for k in keys} for p in robots]},
           "friction": {"viscous": friction.viscous, "coulomb": friction.coulomb,
                        "coulomb_smoothing": friction.coulomb_smoothing}}
    if payload is not None:
        out["payload"] = {"mass": float(payload.mass), "inertia": float(payload.inertia)}
    return out


def compare_models(models: dict, scenario: str = "experiment",
                   duration: float | None = None) -> dict:
    """Run ``scenario`` once per believed model and return each run's metrics.

    Parameters
    ----------
    models : dict
        Name → ``controller.model`` section (``None``: the scenario's own).
    scenario : str
        Preset name or file.
    duration : float, optional
        Override of the simulated time (s).

    Returns
    -------
    dict
        Name → the :data:`METRICS` of its run.
    """
    ensure_x64()  # before the first build: the loop's parameters are float64
    out = {}
    for name, model in models.items():
        s = (load_scenario(scenario, controller={"model": model}) if model is not None
             else load_scenario(scenario))
        m = scenario_metrics(simulate_scenario(s, duration=duration, check=False))
        out[name] = {k: m[k] for k in METRICS}
    return out
