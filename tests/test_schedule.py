"""The ``schedule:`` section (issue 33, deliver 1–2): changes of Ē_ref, the stored
energy, γ, K_p/K_d and v_I at times or on events, each robot on its own clock and
signals, with the energy supplied through an explicit, logged supply."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from conftest import IDEAL
from pvfc.control.decentralized import DecentralizedController
from pvfc.control.scheduled import ScheduledController, blend, values
from pvfc.scenarios.build import build
from pvfc.scenarios.load import ScenarioError
from pvfc.scenarios.schedule import compile_schedule
from pvfc.scenarios.schema import Scenario

#: the stored energy doubled over 1.5 s (β → 2), gains changed, then Ē_ref raised to the
#: stored level on a pseudo-time event (β back to 1), a push on the object meanwhile
CHANGES = [
    {"at": 1.0, "ramp": 1.5, "set": {"energy": 2.0}},
    {"at": 3.0, "set": {"Kp": 4.0, "Kd": 1.5, "gamma_ref": 5.0, "v_I": 1.0}},
    {"when": {"pseudo_time": 0.6}, "ramp": 1.0, "set": {"energy_ref": 2.0}},
]
PUSH = [{"type": "push", "start": 2.0, "duration": 0.5, "force": [0.0, -1.0]}]


@pytest.fixture(scope="module")
def run():
    s = pvfc.load_scenario(
        "figure_eight", *IDEAL, "duration=8", "metrics.window=[2,8]", schedule=CHANGES,
        disturbances=PUSH,
    )  # fmt: skip
    return build(s), pvfc.simulate(s)


def test_energy_identity_through_every_change(run):
    """Σ_i (E_i − S_i) − ∫ F_extᵀ v dt is constant (continuous timing, exact signals),
    while the supply moved c_i (ē_end − ē_0) = 2 kg × 1.5 J/kg = 3 J into each robot and
    the push did work."""
    _, r = run
    assert r.status == "ok"
    d = r.data
    E, S, W = d["energy"], d["energy_supply"], d["env_work"]
    res = E.sum(1) - S.sum(1) - W
    assert np.max(np.abs(res - res[0])) < 1e-9  # J; measured 3.2e-11 without the push
    assert np.max(np.abs(W)) > 1e-3  # the push's work enters the identity
    np.testing.assert_allclose(S[-1], 2.0 * (2.0 - 0.5), rtol=1e-6)  # ε's share: 1e-9


def test_the_stored_energy_sets_the_pace(run):
    """β = sqrt(E_i/Ē_i) (Li & Horowitz): the stored energy four times Ē (J/kg 2 over
    0.5) doubles the pseudo-time's rate; Ē_ref raised to it brings β back to 1."""
    built, r = run
    t, sd = r.time, r.data["pseudo_time_rate"][:, 0]
    w = built.reference.nominal_rate
    fired = np.argmax(r.data["pseudo_time"][:, 0] >= 0.6)
    assert t[fired] > 3.0  # the event fired after the doubling had settled
    plateau = (t > 2.8) & (t < t[fired])
    assert np.all(np.abs(sd[plateau] / w - 2.0) < 0.02)  # measured within 0.3 %
    assert abs(sd[-1] / w - 1.0) < 0.02


def test_no_schedule_is_the_plain_controller_and_a_null_change_changes_nothing():
    """Without a schedule the scenario builds the plain decentralized controller (the
    same programs, bit-identical arrays); a change to the values already in force gives
    the same arrays bit for bit (the deltas are exact zeros, no supply)."""
    assert type(build(pvfc.load_scenario("figure_eight")).loop.controller) is DecentralizedController
    args = ("figure_eight", "duration=1.0", "metrics.window=[0,1]")
    a = pvfc.simulate(pvfc.load_scenario(*args))
    null = [{"at": 0.3, "set": {"Kp": 2.0, "gamma_ref": 10.0, "v_I": 0.0}}]
    b = pvfc.simulate(pvfc.load_scenario(*args, schedule=null))
    for k, v in a.data.items():
        np.testing.assert_array_equal(b.data[k], v, err_msg=k)


def test_blend_is_c2_and_values_fold_in_order():
    """w(0) = 0, w(1) = 1 with zero first and second derivatives at both ends; two
    changes of one value, the second ramping from the first's value."""
    for u in (0.0, 1.0):
        d1 = jax.grad(blend)(u)
        d2 = jax.grad(jax.grad(blend))(u)
        assert float(d1) == pytest.approx(0.0, abs=1e-12)
        assert float(d2) == pytest.approx(0.0, abs=1e-12)
    s = Scenario.model_validate({"schedule": [
        {"at": 1.0, "set": {"Kp": 4.0}}, {"at": 2.0, "ramp": 2.0, "set": {"Kp": 8.0}},
    ]})  # fmt: skip
    sched = compile_schedule(s.schedule)
    base = jnp.array([0.5, 0.5, 10.0, 2.0, 1.0, 0.0])
    assert float(values(sched, base, jnp.array([0.5, 1.0]))[3]) == pytest.approx(6.0)
    np.testing.assert_array_equal(values(sched, base, jnp.zeros(2)), base)


def test_schedule_is_decentralized(run):
    """Robot 0's torques and every rate of its state (flywheel with the supply, timers,
    S_0, pseudo-time) have a zero Jacobian in robot 1's measurement and state."""
    from pvfc.control.scheduled import ScheduleState
    from pvfc.fields.reference import Pace
    from pvfc.sensors.suite import Measurement

    built, _ = run
    loop = built.loop
    ctrl, K = loop.controller, loop.params().controller
    assert isinstance(ctrl, ScheduledController)
    P = loop.plant.model
    s = P.initial_state(xo=(0.1, 0.1), phi=0.7, theta=jnp.array([0.7, 0.8]), nu=(0.1, 0.1, 0.02))
    meas = Measurement(
        pose=P.robot_poses(s), eta=P.velocities(s), force=jnp.array([[0.3, -0.2], [0.5, 0.1]]),
        phi=jnp.full(2, s.phi), phi_dot=jnp.full(2, s.nu[2]), phi_ddot=jnp.full(2, 0.1),
    )  # fmt: skip
    state = ScheduleState(
        jnp.array([0.8, 0.7]), Pace(jnp.array([0.5, 0.55]), jnp.array([0.1, 0.12])),
        jnp.array([[0.7, 0.0, 0.2], [0.6, 0.0, 0.1]]), jnp.array([0.1, 0.2]),
    )  # fmt: skip

    def robot0(m, st):
        u, rate, _ = ctrl.law(K, st, m, 1.7)
        return jnp.concatenate([u[0], jnp.stack([rate.flywheel[0], rate.supply[0]]),
                                rate.reference.s[:1], rate.reference.s_dot[:1]])  # fmt: skip

    J = jax.jit(jax.jacfwd(robot0, argnums=(0, 1)))(meas, state)
    leaves = [np.asarray(leaf) for leaf in jax.tree.leaves(J)]
    assert max(np.max(np.abs(leaf[:, 0])) for leaf in leaves) > 0
    supply_row = [np.max(np.abs(leaf[3, 0])) for leaf in leaves]
    assert max(supply_row) > 0  # the supply depends on robot 0's own flywheel
    for leaf in leaves:
        np.testing.assert_array_equal(leaf[:, 1], 0.0)  # robot 1's inputs: bit for bit


def _refused(schedule):
    with pytest.raises(ScenarioError) as e:
        pvfc.load_scenario("figure_eight", schedule=schedule)
    return str(e.value)


def test_schedule_validation_names_the_field_value_and_allowed():
    msg = _refused([{"at": 1.0, "set": {"Kq": 1.0}}])
    assert "schedule.0.set.Kq" in msg and "allowed" in msg and "Kp" in msg
    msg = _refused([{"at": "soon", "set": {"Kp": 1.0}}])
    assert "schedule.0.at" in msg and "soon" in msg
    msg = _refused([{"at": 200.0, "set": {"Kp": 1.0}}])
    assert "schedule[0].at = 200.0" in msg and "< duration (135.0 s)" in msg
    assert "ramp > 0" in _refused([{"at": 1.0, "set": {"energy": 1.0}}])
    assert "exactly one of at" in _refused([{"set": {"Kp": 1.0}}])
    assert "near, pseudo_time, laps" in _refused([{"when": {}, "set": {"Kp": 1.0}}])
    assert "at least one" in _refused([{"at": 1.0, "set": {}}])
    with pytest.raises(ScenarioError, match=r"when\.laps: needs a self-paced field"):
        pvfc.load_scenario("paper", schedule=[{"when": {"laps": 1}, "set": {"Kp": 1.0}}])
    with pytest.raises(ScenarioError, match=r"needs controller\.type = decentralized"):
        pvfc.load_scenario("paper", "controller.type=centralized",
                           schedule=[{"at": 1.0, "set": {"Kp": 1.0}}])  # fmt: skip


def test_a_field_switch_keeps_the_energy_identity_and_blends_linearly():
    """The circle blended into a point attractor over 1.5 s (continuous, exact signals):
    Σ E_i − ∫ F_extᵀ v dt constant with no supply (Ω is skew for any field, time-varying
    included); the blended field is Σ_j w_j V̄_j exactly, with zero pseudo-time rate off
    a self-paced path."""
    from pvfc.fields.blend import BlendedReference

    goal = {"type": "point", "goal": [0.0, 0.0], "speed": 0.2, "radius": 0.2}
    s = pvfc.load_scenario(
        "paper", *IDEAL, "duration=4", "metrics.last=1", "controller.orientation=constant",
        schedule=[{"at": 1.0, "ramp": 1.5, "set": {"field": goal}}],
    )  # fmt: skip
    built = build(s)
    ref = built.reference
    assert isinstance(ref, BlendedReference) and len(ref.fields) == 2
    z = jnp.array([0.7, -0.4, 0.3])
    w = jnp.array([0.25, 0.75])
    v0, v1 = np.asarray(ref.fields[0](z[:2])), np.asarray(ref.fields[1](z[:2]))
    np.testing.assert_allclose(np.asarray(ref.blended(z, w))[:2], 0.25 * v0 + 0.75 * v1,
                               rtol=1e-15, atol=1e-16)  # fmt: skip
    assert float(ref.blended(z, w)[2]) == 0.0
    r = pvfc.simulate(s)
    assert r.status == "ok"
    E, W = r.data["energy"], r.data["env_work"]
    assert np.max(np.abs(r.data["energy_supply"])) == 0.0
    res = E.sum(1) - W
    assert np.max(np.abs(res - res[0])) < 1e-9  # J


def test_map_matching_is_decentralized_and_keeps_the_identity():
    """field.correction.localize: each robot's offset estimate moves the configuration
    it reads (its field and its pull), not the velocities: with exact signals E_i is
    still constant (continuous timing, no supply), the offset's rate is nonzero off the
    path, and robot 0's rates have a zero Jacobian in robot 1's inputs."""
    from pvfc.control.decentralized import FlywheelState, control_all
    from pvfc.fields.reference import MatchedPace
    from pvfc.sensors.suite import Measurement

    eight = pvfc.load_scenario("figure_eight").model_dump()["field"]
    eight["correction"] = {"gain": 1.0, "localize": 0.5}
    s = pvfc.load_scenario("figure_eight", *IDEAL, "duration=3", "metrics.window=[1,3]",
                           field=eight)  # fmt: skip
    built = build(s)
    ref = built.reference
    assert ref.localize == 0.5
    with pytest.raises(ScenarioError, match="localize"):
        pvfc.load_scenario("figure_eight", field={**eight, "correction": {"localize": -1}})
    r = pvfc.simulate(s)
    assert r.status == "ok"
    E = r.data["energy"]
    assert np.max(np.abs(E - E[0])) < 1e-9  # J
    loop = built.loop
    K = loop.params().controller
    P = loop.plant.model
    st = P.initial_state(xo=(0.3, 0.2), phi=0.7, theta=jnp.array([0.7, 0.8]), nu=(0.1, 0.1, 0.0))
    meas = Measurement(
        pose=P.robot_poses(st), eta=P.velocities(st), force=jnp.zeros((2, 2)),
        phi=jnp.full(2, st.phi), phi_dot=jnp.full(2, st.nu[2]), phi_ddot=jnp.zeros(2),
    )  # fmt: skip
    state = FlywheelState(jnp.array([0.8, 0.7]), MatchedPace(
        jnp.array([0.1, 0.12]), jnp.array([0.1, 0.1]), jnp.array([[0.05, -0.02], [0.0, 0.03]])
    ))  # fmt: skip

    def robot0(m, x):
        out, accel = control_all(ref, K, m, x, jnp.zeros(2))
        return jnp.concatenate([out.u[0], accel[0]])

    y = jax.jit(robot0)(meas, state)  # one program, not ~100 eager ones (issue 37)
    assert y.shape == (2 + 4,) and float(jnp.max(jnp.abs(y[4:]))) > 0  # ḃ_0 acts
    J = jax.jit(jax.jacfwd(robot0, argnums=(0, 1)))(meas, state)
    for leaf in jax.tree.leaves(J):
        np.testing.assert_array_equal(np.asarray(leaf)[:, 1], 0.0)


def _experiment_eight(correction: dict | None, duration: float, bandwidth=None, dead_reckoning=True,
                      localisation=None):
    """figure_eight with the experiment's robots, sensors, friction and guard (the wheel
    tracking loop's ``bandwidth`` given, dead reckoning off and each robot's own pose
    fixes (``sensors.localisation``) added, where asked)."""
    e = pvfc.load_scenario("experiment").model_dump()
    if bandwidth is not None:
        e["sensors"]["encoders"]["bandwidth"] = bandwidth
    e["sensors"]["dead_reckoning"] = dead_reckoning
    if localisation is not None:
        e["sensors"]["localisation"] = localisation
    f8 = pvfc.load_scenario("figure_eight").model_dump()
    ctrl = {**f8["controller"], "model": e["controller"]["model"],
            "compensation": e["controller"]["compensation"],
            "energy_guard": e["controller"]["energy_guard"]}  # fmt: skip
    return pvfc.load_scenario(
        "figure_eight", f"duration={duration}", f"metrics.window=[10,{duration}]",
        robots=e["robots"], plant=e["plant"], sensors=e["sensors"], controller=ctrl,
        field={**f8["field"], "correction": correction},
    )  # fmt: skip


@pytest.mark.long  # two 100 s runs with the experiment's sensing: minutes (pytest -m long)
def test_map_matching_keeps_the_copies_closer_under_the_experiments_sensing():
    """100 s of the figure eight with the experiment's sensing (docs/missions.md): the
    pull alone leaves the copies 0.31 rad apart; with each robot's offset matched to
    the path (localize 0.5) 0.081 rad, and the object keeps its pace (1.41 laps, no
    stall). Not the issue's 0.05 rad over 300 s (0.27 rad measured there at 400 rad/s)."""
    gaps, laps = {}, {}
    for name, corr in (("pull", {"gain": 0.5}), ("matched", {"gain": 1.0, "localize": 0.5})):
        r = pvfc.simulate(_experiment_eight(corr, 100.0))
        s = r.data["pseudo_time"]
        gaps[name] = float(np.max(np.abs(s[:, 0] - s[:, 1])))
        laps[name] = float((s[-1, 0] - s[0, 0]) / (2 * np.pi))
    assert gaps["pull"] > 0.25  # measured 0.311 rad (tracking loop 400 rad/s)
    assert gaps["matched"] < 0.1  # measured 0.081 rad
    assert laps["matched"] > 1.3  # measured 1.41 (the pull alone: 1.23)


def _copies(r):
    """The copies' largest gap (rad), the last sample's, and the laps."""
    ps = r.data["pseudo_time"]
    gap = np.abs(ps[:, 0] - ps[:, 1])
    return float(gap.max()), float(gap[-1]), float((ps[-1, 0] - ps[0, 0]) / (2 * np.pi))


@pytest.mark.long  # five 300 s runs with the experiment's sensing: minutes (pytest -m long)
def test_force_consensus_over_300_s_under_the_experiments_sensing():
    """Issue 33's line, 300 s of the figure eight with the experiment's sensing, wheel
    tracking loop 400 rad/s (docs/missions.md "Self-paced copies under estimation
    errors"). The cause is dead reckoning: with it off (every other error kept) even
    the open copies stay within 0.0031 rad, and the force consensus (k_f = 0.3) within
    0.0034 rad, its last gap 0.0024 rad. With it on, the force consensus does not
    close the gap: its fixed point is where the robots' fields agree, i.e. the copies
    differ by the estimates' along-path disagreement, as with the projection pull; it
    adds to the best correction (gain 1, localize 0.5: 0.27 rad) and does not remove
    it (0.33 rad with k_f = 0.03). The line (≤ 0.05 rad) FAILS there for every
    self-paced correction; asserted as measured. It holds with the clock pull k_c = 2
    (0.031 rad), which reads no estimate: the path is then paced by each robot's clock
    (4.92 laps = ω × 300 s / 2π), no longer self-paced, and the object strays further
    (contour error max 0.81 m after 10 s against 0.47 m)."""
    best = {"gain": 1.0, "localize": 0.5}
    runs = {
        "open, no dead reckoning": (None, False),
        "force, no dead reckoning": ({"gain": 0.0, "force": 0.3}, False),
        "best": (best, True),
        "best + force": ({**best, "force": 0.03}, True),
        "clock": ({"gain": 0.0, "clock": 2.0}, True),
    }
    got = {}
    for name, (corr, dr) in runs.items():
        r = pvfc.simulate(_experiment_eight(corr, 300.0, bandwidth=400.0, dead_reckoning=dr))
        assert r.status == "ok", name
        got[name] = (*_copies(r), r.metrics["contour_error_max"])
    assert got["open, no dead reckoning"][0] < 0.01  # measured 0.0031 rad
    assert got["force, no dead reckoning"][0] < 0.01  # measured 0.0033 rad: ≤ 0.05 holds
    assert got["force, no dead reckoning"][2] > 4.4  # laps: measured 4.61 (open 4.57)
    assert 0.2 < got["best"][0] < 0.35  # measured 0.271 rad (3.42 laps)
    assert got["best + force"][0] > 0.25  # measured 0.334 rad: the consensus adds nothing
    assert got["clock"][0] < 0.05  # measured 0.031 rad: the line holds, not self-paced
    w = build(pvfc.load_scenario("figure_eight")).reference.nominal_rate  # ω (rad/s)
    assert got["clock"][2] == pytest.approx(w * 300.0 / (2 * np.pi), rel=2e-3)  # 4.915 laps
    assert got["clock"][3] > 0.7  # m: measured 0.81 (best: 0.47): the price


@pytest.mark.long  # two 300 s runs with the experiment's sensing: minutes (pytest -m long)
def test_with_each_robots_own_fixes_the_copies_stay_together():
    """Issue 33's line with each robot's own 20 Hz pose fixes added to the experiment's
    sensing (docs/missions.md): the copies stay within 0.05 rad over 300 s, self-paced,
    open (measured 0.021 rad) and with the pull (gain 0.5: 0.018 rad), the object on the
    path (contour error max 0.0049 and 0.0047 m after 10 s)."""
    for corr, gap_max, contour_max in ((None, 0.03, 0.01), ({"gain": 0.5}, 0.03, 0.01)):
        fixes = {"rate": 20.0, "odometry_std": 0.02}
        r = pvfc.simulate(_experiment_eight(corr, 300.0, bandwidth=400.0, localisation=fixes))
        assert r.status == "ok"
        gap, _, laps = _copies(r)
        assert gap < gap_max, (corr, gap)
        assert laps > 4.5  # measured 4.65, 4.66: the pace kept
        assert r.metrics["contour_error_max"] < contour_max
