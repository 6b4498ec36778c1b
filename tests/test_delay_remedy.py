"""The orientation loop behind a command delay and its delay-aware remedy (issue 30
deliver 5; docs/network.md): the delayed loop's poles by two computations, against the
undelayed continuous margin, the loss model at no loss, the option off bit for bit, bad
values refused, and a delay that diverges without ``controller.rotation_compensation``
staying bounded with it."""

import numpy as np
import pytest

from pvfc.control.margins import compute_margins, orientation_loop_max_real_pole
from pvfc.scenarios.load import ScenarioError, load_scenario, validate
from pvfc.scenarios.run import simulate_scenario
from pvfc.scenarios.schema import Scenario
from pvfc.sim.channel import (
    orientation_loop_matrices,
    orientation_loop_ms_radius,
    orientation_loop_poles,
    orientation_loop_polynomial,
)

T = 0.002
I_O = 2.0 * 0.8**2 / 12.0  # the paper's rod: 2 kg, 0.8 m
S2 = 2 * 0.4**2  # Σ|a_i|²
OBS = (-50.0, -50.0)


def _loop(mu, obs=OBS, d=0, beta=1.0, Kp=2.0, Kd=1.0):
    return (I_O, mu * S2, Kp, Kd, obs, T, d, beta)


@pytest.mark.parametrize("obs", [OBS, (-30.0, -80.0), None])
@pytest.mark.parametrize("mu, d, beta", [(40, 0, 1.0), (40, 5, 0.8), (1, 3, 1.0), (40, 10, 1.0),
                                         (10, 25, 0.5)])  # fmt: skip
def test_orientation_poles_by_two_computations(obs, mu, d, beta):
    """The period map's eigenvalues (state space) against the roots of the closed-form
    characteristic polynomial (transfer functions): every root is an eigenvalue to
    1e-8 (roots near 1 are ill-conditioned, measured ≤ 8e-10), and the eigenvalues left
    over are the state's structural zeros (the held torque and the observer's previous
    sample, with an observer)."""
    ev = list(orientation_loop_poles(*_loop(mu, obs, d, beta)))
    roots = np.roots(orientation_loop_polynomial(*_loop(mu, obs, d, beta)))
    assert len(roots) == len(ev) - (2 if obs is not None else 0)
    for r in roots:
        i = int(np.argmin([abs(e - r) for e in ev]))
        assert abs(ev[i] - r) < 1e-8 * max(1.0, abs(r)), (r, ev[i])
        ev.pop(i)
    assert all(abs(e) < 1e-12 for e in ev)


@pytest.mark.parametrize("mu", [1.0, 40.0])
def test_undelayed_orientation_loop_matches_the_continuous_margin(mu):
    """Without delay the sampled loop's largest pole, as a rate ln|z|/T, is the
    continuous margin's max Re s (pvfc.control.margins) within the sampling's effect
    (measured 0.002 1/s at μ = 1, 0.007 at μ = 40): stable at μ = 1 (−2.43 1/s),
    unstable at μ = 40 (+0.47 1/s; the full loop's Floquet multiplier 1.000942, +0.471)."""
    z = float(np.max(np.abs(orientation_loop_poles(*_loop(mu)))))
    s = orientation_loop_max_real_pole(I_O, mu * S2, 2.0, 1.0, OBS, T)
    assert abs(np.log(z) / T - s) < 0.01
    assert (s > 0) == (mu == 40.0)


@pytest.mark.parametrize("mu, obs, d, beta", [(40, OBS, 0, 1.0), (40, OBS, 4, 0.77),
                                              (1, None, 2, 1.0)])  # fmt: skip
def test_ms_radius_without_loss_is_the_squared_pole(mu, obs, d, beta):
    """The Markov jump system at p = 0 is the loop itself: its second moment's radius is
    the largest pole's magnitude squared (to 1e-8: the Kronecker matrix's eigenvalues
    cluster near 1, measured ≤ 1.8e-9)."""
    r = float(np.max(np.abs(orientation_loop_poles(*_loop(mu, obs, d, beta)))))
    ms = orientation_loop_ms_radius(*_loop(mu, obs, d, beta)[:7], 0.0, beta)
    assert abs(ms - r * r) < 1e-8
    Ar, Al = orientation_loop_matrices(*_loop(mu, obs, d, beta))
    assert not np.array_equal(Ar, Al)  # a lost command holds the last one instead


def test_delay_and_compensation_predictions():
    """μ = 40 with exact signals: the full cancellation is stable without delay, marginal
    at one period and unstable from two (simulated: 2 ms bounded, 4 ms diverged at
    12.1 s, docs/network.md); β = 0.77 keeps every delay of the 50 ms buffer stable with
    the paper's observer, which β = 1 is not at any delay."""
    rad = [float(np.max(np.abs(orientation_loop_poles(*_loop(40, None, d))))) for d in (0, 1, 2)]
    assert rad[0] < rad[1] < 1.0 < rad[2]
    for d in range(26):
        assert np.max(np.abs(orientation_loop_poles(*_loop(40, OBS, d, 0.77)))) < 1.0
        assert np.max(np.abs(orientation_loop_poles(*_loop(40, OBS, d, 1.0)))) > 1.0
    from pvfc.scenarios.run import build_checked

    b = build_checked(load_scenario("paper"))
    args = (b.believed_robots, b.believed_payload, 40.0, 10.0, T)
    m = compute_margins(*args, Kp=2.0, Kd=1.0, observer_poles=OBS, rotation_compensation=0.77)
    assert m.phi_loop_max_real_pole < 0 and m.stable
    m1 = compute_margins(*args, Kp=2.0, Kd=1.0, observer_poles=OBS)
    assert m1.phi_loop_max_real_pole > 0 and "rotation_compensation" in m1.message()


def _paper(duration, mu=1.0, beta="unset", network=None, sensors=None):
    d = load_scenario("paper", duration=duration).model_dump(mode="json")
    d["controller"]["mu"] = mu
    if beta != "unset":
        d["controller"]["rotation_compensation"] = beta
    if network:
        d["network"] = network
    if sensors:
        d["sensors"].update(sensors)
    return Scenario.model_validate(d)


def _same_bits(a, b):
    assert set(a.data) == set(b.data)
    for k in a.data:
        assert np.asarray(a.data[k]).tobytes() == np.asarray(b.data[k]).tobytes(), k


def test_option_off_is_bit_identical():
    """``rotation_compensation`` unset and set to null: the same program, every array the
    same bit for bit (the paper's step 5); set to 1 (a traced β of one) the same bits
    too, and 0.77 another run."""
    base = simulate_scenario(_paper(1.0))
    _same_bits(base, simulate_scenario(_paper(1.0, beta=None)))
    _same_bits(base, simulate_scenario(_paper(1.0, beta=1.0)))
    other = simulate_scenario(_paper(1.0, beta=0.77))
    assert not np.array_equal(np.asarray(other.data["torque_left"]),
                              np.asarray(base.data["torque_left"]))  # fmt: skip


@pytest.mark.parametrize("value", [-0.1, 1.5, "half"])
def test_bad_values_refused(value):
    d = load_scenario("paper").model_dump(mode="json")
    d["controller"]["rotation_compensation"] = value
    with pytest.raises((ScenarioError, ValueError)) as e:
        validate(d)
    assert "rotation_compensation" in str(e.value)


def test_only_the_decentralized_law_takes_it():
    d = load_scenario("paper").model_dump(mode="json")
    d["controller"] = {"type": "centralized", "rotation_compensation": 0.5}
    with pytest.raises((ScenarioError, ValueError), match="rotation_compensation"):
        validate(d)


def test_remedy_keeps_a_diverging_delay_bounded():
    """μ = 40, exact signals, 20 ms command delay: the full cancellation diverges (runaway
    speed, measured at 5.85 s); with β = 0.77 the same run stays bounded, the object
    turning at most 0.3 rad/s (the field's 0.2 plus the transient)."""
    net = {"delay": 0.02, "max_delay": 0.05}
    exact = {"observer": {"type": "exact"}}
    off = simulate_scenario(_paper(8.0, mu=40.0, network=net, sensors=exact))
    on = simulate_scenario(_paper(8.0, mu=40.0, beta=0.77, network=net, sensors=exact))
    assert off.status == "diverged" and 5.0 < off.diverged_at < 7.0
    assert on.status == "ok"
    assert np.max(np.abs(np.asarray(on.data["object_omega"]))) < 0.4


def test_the_deployed_controller_uses_it():
    """``pvfc robot``'s controller (pvfc.deploy) is built from the scenario with the same
    β: robot 0's deployed step, fed its own readings, commands the simulation's torques
    (within 1e-11 of their scale, as tests/test_deploy.py bounds it), which differ from
    the paper's step 5."""
    from pvfc.deploy import RobotController, RobotMeasurement, record_readings
    from pvfc.scenarios.build import build

    s = _paper(2.0, mu=40.0, beta=0.77)
    loop = build(s).loop
    t, r, _, _ = record_readings(loop, round(2.0 / loop.timing.period))
    ds = simulate_scenario(s).to_xarray()
    sim = np.asarray(ds["torque_right"])[:, 0]
    rc = RobotController.from_scenario(s, robot=0)
    state, out = rc.init(), []
    for k in range(len(t)):
        m = RobotMeasurement(t[k], r.wheel_angles[k, 0], r.wheel_rates[k, 0], r.force[k, 0],
                             r.joint_angle[k, 0])  # fmt: skip
        state, tq = rc.step(state, m)
        out.append(float(np.asarray(tq)[0]))
    scale = np.abs(sim).max()
    assert np.abs(np.array(out) - sim).max() <= 1e-11 * scale
    paper = simulate_scenario(_paper(2.0, mu=40.0)).to_xarray()
    assert np.abs(np.asarray(paper["torque_right"])[:, 0] - sim).max() > 1e-6 * scale
