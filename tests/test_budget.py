"""The exact energy budget (pvfc.sim.budget, MODEL.md §9, docs/passivity.md; issue 28's
second acceptance line): its terms, each a computed power integrated by the plant's own
Runge–Kutta stages or an exact difference of the controller's state, sum to the logged
change of ``Σ_i E_i`` in sampled and in continuous timing; with exact signals and no
friction every term but the environment's work vanishes."""

import re
import warnings

import numpy as np
import pytest

import pvfc
from budget_runs import EARLY_PUSH, IDEAL
from budget_runs import budget_run as _budget
from pvfc.scenarios.load import ScenarioError
from pvfc.scenarios.run import energy_budget
from pvfc.sim.budget import TERMS


@pytest.fixture(scope="module")
def continuous_push():
    return _budget("push", *EARLY_PUSH, *IDEAL, duration=2.0)


@pytest.mark.parametrize(
    ("name", "sets", "bound"),
    [
        # measured 5.0e-11 J (its largest, in the start-up's first second; the same over
        # 60 s), 1.6e-14 J (push over its pulse): the integrator's O(h⁴) error, h = 1 ms;
        # the terms themselves are 1e-2 J
        ("experiment", (), 1e-10),
        ("push", EARLY_PUSH, 1e-12),
    ],
)
def test_the_terms_sum_to_the_energy_change_sampled(name, sets, bound):
    """Sampled timing (the 2 ms law, ZOH, the real sensors of ``experiment``, its
    friction and believed model; guard off): ``Σ terms(t) = Σ E_i(t) − Σ E_i(0)`` at every
    sample, while the terms themselves are four to nine orders larger."""
    r, terms, resid = _budget(name, *sets, duration=3.0 if name == "experiment" else 2.0)
    assert r.scenario.controller.energy_guard is False
    assert resid < bound
    big = max(abs(v[-1]) for v in terms.values())
    assert big > 1e-3  # the identity is not 0 = 0
    if name == "experiment":  # every mechanism is at work
        for k in ("friction", "estimate_tau", "estimate_loop", "force_sensing", "model",
                  "sampling"):  # fmt: skip
            assert abs(terms[k][-1]) > 1e-5, k
        assert terms["friction"][-1] < 0  # friction takes energy out
    else:
        assert terms["environment"][-1] == pytest.approx(r.data["env_work"][-1], rel=1e-12)


def test_the_terms_sum_to_the_energy_change_continuous(continuous_push):
    """Continuous timing (the law at every stage, the algebraic loop closed exactly):
    the identity holds to the integrator's error (measured 2.2e-11 J over 2 s)."""
    _, _, resid = continuous_push
    assert resid < 1e-10


@pytest.mark.slow  # reason: a continuous 2 s run of the experiment's plant, ~40-60 s on 2 cores
def test_the_terms_sum_to_the_energy_change_continuous_with_friction_and_a_model_error():
    """``experiment`` in continuous timing (ideal sensing; its friction, castor and
    believed robots kept): friction and the model error are the only terms, and they
    sum to the change (measured 1.6e-11 J over 2 s)."""
    _, terms, resid = _budget("experiment", *IDEAL, duration=2.0)
    assert resid < 3e-11
    assert terms["friction"][-1] < -1e-3 and abs(terms["model"][-1]) > 1e-5
    for k in ("environment", "estimate_tau", "estimate_loop", "estimate_offset",
              "force_sensing", "saturation", "sampling", "guard"):  # fmt: skip
        assert np.max(np.abs(terms[k])) < 1e-12, k


def test_with_exact_signals_and_no_friction_only_the_environment_is_left(continuous_push):
    """The closed form: continuous timing, believed model = true, no friction: every
    term but the environment's is zero to rounding (measured ≤ 3e-17 J), the
    environment's is the plant's own work integral ``∫ F·ν dt`` (the push has no torque),
    and ``Σ E_i`` gains exactly that work (paper eq. 4, MODEL.md P2)."""
    r, terms, _ = continuous_push
    assert np.all(np.asarray(r.data["wrench_torque"]) == 0.0)
    for k in TERMS:
        if k != "environment":
            assert np.max(np.abs(terms[k])) < 1e-14, k
    np.testing.assert_allclose(terms["environment"], r.data["env_work"], rtol=0, atol=1e-14)
    assert terms["environment"][-1] > 0.2  # the push did work


@pytest.mark.slow  # reason: two more 2 s runs with their compilations, ~40 s on 2 cores
def test_the_residual_is_the_integrators_fourth_order_error(continuous_push):
    """Halving the physics step divides the identity's residual by ~16 (RK4: measured
    3.6e-10 and 2.2e-11 J for 1 and 2 substeps of the 2 ms period)."""
    _, _, r2 = continuous_push
    _, _, r1 = _budget("push", *EARLY_PUSH, *IDEAL, "timing.substeps=1", duration=2.0)
    assert 10.0 < r1 / r2 < 25.0


@pytest.mark.slow  # reason: a plain and a budget run with their compilations, ~25 s on 2 cores
def test_the_budget_run_is_the_plain_run():
    """The budget rides along: the arrays of the run are the plain run's (to rounding,
    the program differs: measured ≤ 3e-11 relative over 2 s of ``push``)."""
    s = pvfc.load_scenario("push", *EARLY_PUSH)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a, b = pvfc.simulate(s, duration=2.0), energy_budget(s, duration=2.0)
    assert set(b.data) - set(a.data) == {f"budget_{k}" for k in TERMS}
    for k, v in a.data.items():
        v, w = np.asarray(v), np.asarray(b.data[k])
        assert np.max(np.abs(v - w)) <= 1e-9 * max(np.max(np.abs(v)), 1e-12), k


@pytest.mark.parametrize(
    ("sets", "key"),
    [
        (("controller.type=centralized",), "controller.type"),
        (("plant.type=mujoco",), "plant.type"),
        (("network.delay=0.004",), "network"),
    ],
)
def test_what_the_budget_does_not_split_is_refused_naming_its_key(sets, key):
    with pytest.raises(ScenarioError, match=re.escape(key)):
        energy_budget(pvfc.load_scenario("paper", *sets), duration=0.1)


def test_a_self_paced_path_is_refused():
    with pytest.raises(ScenarioError, match=r"field\.type"):
        energy_budget(pvfc.load_scenario("figure_eight"), duration=0.1)


# -- the energy guard in continuous timing (issue 28, deliver 5) ---------------------------
def test_the_guard_acts_in_continuous_timing(continuous_push):
    """The guard is applied at every period's start in continuous timing too (it was
    skipped there: guarded and unguarded runs were identical): each robot's logged
    ``E_i`` stays at or below ``Ē_i``, and the budget books what it clipped, which with
    exact signals is the environment's work (measured: −0.370 J against +0.370 J over 2 s,
    their sum 2e-11 J; unguarded, ``ΣE`` keeps it all)."""
    r, terms, resid = _budget("push", *EARLY_PUSH, *IDEAL, "controller.energy_guard=true",
                              duration=2.0)  # fmt: skip
    E = np.asarray(r.data["energy"])
    ceiling = 0.5 * (1.0 + 0.5 * 2.0)  # Ē_i = c_i Ē_ref, c_i = μ + ρ_i m
    assert np.max(E - ceiling) < 1e-12
    assert resid < 1e-10
    assert terms["environment"][-1] > 0.2
    assert terms["guard"][-1] == pytest.approx(-terms["environment"][-1], abs=1e-10)
    free, free_terms, _ = continuous_push
    dE = np.asarray(free.data["energy"]).sum(axis=1)
    assert dE[-1] - dE[0] == pytest.approx(free_terms["environment"][-1], abs=1e-10)


@pytest.mark.slow  # reason: a continuous 1.5 s run with its compilation, ~20 s on 2 cores
@pytest.mark.parametrize("ctype", ["decentralized", "centralized"])
def test_the_plain_loop_guards_in_continuous_timing(ctype):
    """The plain loop (not the budget's) applies it too, for both PVFC laws: the pushed
    ``ΣE`` ends where it started (measured ±4e-15 J; unguarded +0.350 J)."""
    s = pvfc.load_scenario("push", *IDEAL, "disturbances.0.start=0.5",
                           f"controller.type={ctype}", "controller.energy_guard=true")  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = pvfc.simulate(s, duration=1.5)
    E = np.asarray(r.data["energy"]).sum(axis=1)
    assert r.data["env_work"][-1] > 0.3
    assert np.max(np.abs(E - E[0])) < 1e-12
