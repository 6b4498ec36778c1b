"""The drives' current-loop lag (``plant.current_loop``, issue 28 deliver 2): each wheel's
applied torque follows the command as ``τ̇_a = (τ_cmd − τ_a)/T_i``, solved exactly over a
held period in sampled timing and integrated as plant state in continuous timing; the
energy budget (pvfc.sim.budget) splits its effect as the term ``drive_lag`` and still sums
to the measured change of ``Σ E_i``."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from budget_runs import EARLY_PUSH, IDEAL, budget_run
from pvfc.scenarios.build import build
from pvfc.scenarios.load import ScenarioError

LAG = "plant.current_loop.time_constant={}"


def _run(name, *sets, duration):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pvfc.simulate(pvfc.load_scenario(name, *sets), duration=duration)


def test_the_applied_torque_step_response_is_the_first_order_lag():
    """A unit torque step on every wheel from ``τ_a = 0`` (the plant free to move: the
    lag does not depend on the motion): at the samples ``τ_a = 1 − e^{−t/T_i}`` to 1e-10."""
    Ti = 0.002
    loop = build(pvfc.load_scenario("paper", LAG.format(Ti), duration=0.1)).loop
    mp, T = loop.plant, loop.timing.period
    p = mp.params()
    s = mp.init(p, mp.model.initial_state(xo=(1.3, 0.0)))
    u = np.ones((mp.n, 2))
    got = []
    step = jax.jit(mp.step, static_argnums=4)  # one program, not each operation eagerly
    for k in range(10):
        s, _, log = step(p, s, u, k * T, T)
        got.append(np.asarray(s.applied))
    t = T * np.arange(1, 11)
    want = (1.0 - np.exp(-t / Ti))[:, None, None] * np.ones((1, mp.n, 2))
    assert np.max(np.abs(np.stack(got) - want)) < 1e-10
    assert np.array_equal(log["applied"], got[-2])  # the log holds τ_a at the period's start


def test_the_logged_applied_torque_follows_the_logged_command():
    """In a closed-loop run the logged applied torque obeys the exact ZOH solution
    ``τ_a,k+1 = u_k + (τ_a,k − u_k) e^{−T/T_i}`` of the logged commands."""
    Ti = 0.0005
    r = _run("experiment", LAG.format(Ti), duration=0.5)
    T = r.scenario.timing.period
    for side in ("right", "left"):
        u = np.asarray(r.data[f"torque_{side}"])
        a = np.asarray(r.data[f"torque_applied_{side}"])
        pred = u[:-1] + (a[:-1] - u[:-1]) * np.exp(-T / Ti)
        scale = np.max(np.abs(u))
        assert scale > 1e-2
        assert np.max(np.abs(a[1:] - pred)) < 1e-12 * scale


def _open_loop(*sets, periods=200):
    """The plant alone under a smooth torque sequence, held per period: object positions."""
    loop = build(pvfc.load_scenario("paper", *sets, duration=1.0)).loop
    mp, T = loop.plant, loop.timing.period
    p = mp.params()
    s = mp.init(p, mp.model.initial_state(xo=(1.3, 0.0), nu=(0.0, 0.1, 0.0)))
    step = jax.jit(lambda s, u, t: mp.step(p, s, u, t, T)[0])
    xs = []
    for k in range(periods):
        t = k * T
        u = 0.3 * np.array([[np.sin(3 * t), np.cos(2 * t)], [np.cos(3 * t), -np.sin(2 * t)]])
        s = step(s, jnp.asarray(u), jnp.asarray(t))
        xs.append(np.asarray(s.q.xo))
    return np.stack(xs)


def test_without_a_lag_nothing_is_logged_and_a_short_lag_approaches_the_plain_plant():
    """``current_loop: null`` logs no applied torque; as ``T_i → 0`` the plant tends to the
    unlagged one at first order in ``T_i`` (object position over 0.4 s of a smooth torque
    sequence held per period)."""
    plain = _run("paper", duration=0.1)
    assert "torque_applied_right" not in plain.data
    # the stages sample τ_a: a command's step is resolved when the physics step h <= T_i
    # (h = T/20 = 0.1 ms here; at h = 1 ms both lags deviate alike, 1.2e-5 m, the
    # first stage's sample of the step)
    x0 = _open_loop("timing.substeps=20")
    dev = [np.max(np.abs(_open_loop(LAG.format(Ti), "timing.substeps=20") - x0))
           for Ti in (2e-4, 2e-3)]  # fmt: skip
    assert 0 < dev[0] < 2e-5  # measured 1.48e-5 m at T_i = 0.2 ms
    assert 9 < dev[1] / dev[0] < 11  # measured 9.97


def test_the_budget_sums_with_the_lag_sampled():
    """``push`` with a 2 ms current loop, sampled: the terms, ``drive_lag`` among them,
    sum to the change of ``Σ E_i`` to the integrator's error, which falls as ``h⁵`` per
    halving of the physics step (measured 1.0e-10 J at h = 0.5 ms, 3.2e-12 J at 0.25 ms)."""
    r, _, res4 = budget_run("push", *EARLY_PUSH, LAG.format(0.002), "timing.substeps=4", duration=2.0)
    assert res4 < 3e-10
    assert abs(r.data["budget_drive_lag"][-1]) > 1e-4  # the term is at work (1.4e-3 J)
    _, _, res8 = budget_run("push", *EARLY_PUSH, LAG.format(0.002), "timing.substeps=8", duration=2.0)
    assert res8 < res4 / 16


def test_the_budget_sums_with_the_lag_continuous():
    """Continuous timing, the lag as plant state (20 ms, h = 0.5 ms): measured 1.0e-10 J."""
    _, _, res = budget_run("push", *EARLY_PUSH, *IDEAL, LAG.format(0.02), "timing.substeps=4", duration=2.0)
    assert res < 3e-10


@pytest.mark.parametrize(
    ("sets", "needle"),
    [
        ((LAG.format(0),), "plant.current_loop.time_constant"),
        ((LAG.format(-0.001),), "plant.current_loop.time_constant"),
        (("plant.current_loop.tau=0.001",), "plant.current_loop"),
    ],
)
def test_a_bad_time_constant_is_refused_naming_it(sets, needle):
    with pytest.raises(ScenarioError, match=needle.replace(".", r"\.")):
        pvfc.load_scenario("paper", *sets)


def test_the_mujoco_plant_refuses_the_lag():
    s = pvfc.load_scenario("paper", "plant.type=mujoco", LAG.format(0.001), duration=0.01)
    with pytest.raises((ValueError, ScenarioError), match=r"plant\.current_loop"):
        build(s)


def test_a_lag_below_the_physics_step_is_said_before_the_run():
    """Sampled, ``T_i < h`` is a warning (the lag is not resolved: the step's sampling,
    not ``O(T_i)``, sets the difference); continuous, RK4 on the lag is unstable for
    ``h > 2.785 T_i`` (its real-axis limit), an error naming the key and the substeps
    that resolve it; ``T_i ≥ h`` says nothing."""
    from pvfc.scenarios.checks import run_checks

    def said(*sets):
        s = pvfc.load_scenario("paper", *sets, duration=0.1)
        return [f for f in run_checks(build(s))[0] if f.check == "current loop"]

    assert said(LAG.format(0.002)) == []  # h = 1 ms
    (w,) = said(LAG.format(0.0005))
    assert w.level == "warning" and "time_constant = 0.0005 s" in w.message
    assert "timing.substeps to at least 4" in w.message
    (w,) = said(*IDEAL, LAG.format(0.0004))  # h / T_i = 2.5: stable, not resolved
    assert w.level == "warning"
    (e,) = said(*IDEAL, LAG.format(0.0003))  # h = 1 ms > 2.785 × 0.3 ms
    assert e.level == "error" and "unstable" in e.message and "at least 7" in e.message
