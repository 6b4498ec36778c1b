"""The experiment as it really was (issue 12): the believed model, real sensors, friction
compensation, passivity under noise with the energy guard (docs/passivity.md)."""

import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from pvfc.models import nomad_scout, stack_robots
from pvfc.parts import Truth
from pvfc.scenarios.load import ScenarioError
from pvfc.sensors.suite import SensorSuite

IDEAL = [
    "timing.mode=continuous",
    "sensors.force.filter=ideal",
    "sensors.observer.type=exact",
    "sensors.dead_reckoning=false",
]


def _truth(wheels, pose0):
    N = wheels.shape[0]
    z = jnp.zeros((N, 2))
    return Truth(
        wheel_angles=wheels, wheel_rates=z, robot_pose=pose0, robot_twist=z,
        castor=jnp.zeros(N), joint_angle=jnp.zeros(N), object_pose=jnp.zeros(3),
        object_twist=jnp.zeros(3), joint_force=z, object_accel=jnp.zeros(3),
    )  # fmt: skip


def dead_reckon(true_robot, believed_robot, ds, dth, n, counts=0.0):
    """Dead reckoning through the sensor suite's own step of a robot driven by ``n``
    periods of the true increments ``(ds, dθ)`` per period, with the believed model."""
    r, b = true_robot.r_w, true_robot.b
    dR, dL = (ds + b * dth) / r, (ds - b * dth) / r
    steps = jnp.arange(n + 1, dtype=float)[:, None, None] * jnp.array([[dR, dL]])
    suite = SensorSuite(n=1, period=0.002, force_bandwidth=None, counts_per_rev=counts)
    params = suite.params(stack_robots([believed_robot]))
    st, _ = suite.init(params, _truth(steps[0], jnp.zeros((1, 3))))

    def body(st, w):
        st, _, _ = suite.step(params, st, _truth(w, jnp.zeros((1, 3))), None, None)
        return st, None

    st, _ = jax.lax.scan(body, st, steps[1:])
    return np.asarray(st.pose_hat[0])


def test_wheel_radius_error_drifts_by_delta_times_distance():
    """Straight run, believed r̂ = (1 + δ) r: the dead-reckoned distance is (1 + δ) D."""
    p = nomad_scout()
    delta, ds, n = 0.013, 4e-4, 5000
    pose = dead_reckon(p, p.replace(r_w=p.r_w * (1 + delta)), ds, 0.0, n)
    D = ds * n
    # forward is f(0) = (0, 1): the drift is δ D along y, nothing across
    assert abs(pose[1] - (1 + delta) * D) < 1e-12 and abs(pose[0]) < 1e-15 and pose[2] == 0.0
    assert abs((pose[1] - D) - delta * D) < 1e-12


def test_track_error_on_an_arc_gives_the_closed_form_heading_error():
    """Arc of total turn Θ, believed b̂ = (1 + ε) b: θ̂ = Θ/(1 + ε) (error Θ ε/(1 + ε)), and
    the estimated path is the arc of the same length D turning θ̂: end point
    (D/θ̂)(cos θ̂ − 1, sin θ̂) with f(θ) = (−sin θ, cos θ)."""
    p = nomad_scout()
    eps, ds, dth, n = 0.02, 4e-4, 4e-4, 5000
    pose = dead_reckon(p, p.replace(b=p.b * (1 + eps)), ds, dth, n)
    Theta, D = dth * n, ds * n
    th_hat = Theta / (1 + eps)
    assert abs(pose[2] - th_hat) < 1e-12
    assert abs((Theta - pose[2]) - Theta * eps / (1 + eps)) < 1e-12
    R = D / th_hat
    np.testing.assert_allclose(pose[:2], [R * (np.cos(th_hat) - 1), R * np.sin(th_hat)], atol=1e-12)


def test_quantised_encoders_bound_the_dead_reckoning_error():
    """With q = 2π/counts, each wheel's reading is within one count of the truth, so the
    straight-run distance is within r q of the true one (no accumulation)."""
    p = nomad_scout()
    counts = 4096
    ds, n = 3.3e-4, 4000
    pose = dead_reckon(p, p, ds, 0.0, n, counts=counts)
    q = 2 * np.pi / counts
    err = abs(pose[1] - ds * n)
    assert err <= p.r_w * q + 1e-12
    assert err > 0  # the quantisation is really there


def _run(preset, *sets, duration=None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pvfc.simulate(pvfc.load_scenario(preset, *sets), duration=duration)


def test_believed_model_equal_to_the_plant_is_bit_identical():
    """The belief path is wired through every model-based part: the same values given
    as a belief (the preset's nominal robots) give the same bits."""
    a = _run("paper", duration=2.0)
    b = _run("paper", "controller.model.robots.preset=nomad_scout", duration=2.0)
    for k in a.data:
        assert a[k].tobytes() == b[k].tobytes(), k


def test_assumed_payload_is_read_as_model_payload():
    with pytest.warns(DeprecationWarning, match="assumed_payload is deprecated"):
        old = pvfc.load_scenario("paper", "controller.assumed_payload.mass=3.0")
    new = pvfc.load_scenario("paper", "controller.model.payload.mass=3.0")
    assert old == new


def test_a_wrong_belief_changes_the_run():
    """A 10 % lighter believed robot (m_b) changes the torques, not the plant."""
    a = _run("paper", duration=1.0)
    b = _run("paper", "controller.model.robots.overrides.m_b=22.5", duration=1.0)
    assert not np.array_equal(a["torque_right"], b["torque_right"])
    np.testing.assert_array_equal(a["object_x"][:1], b["object_x"][:1])


def test_friction_energy_balance():
    """With wheel friction, the plant's kinetic energy changes by the work of the
    effective (post-friction) torques: ΔKE = W_act (MODEL.md §4), to RK4 accuracy."""
    from pvfc.scenarios.build import build

    s = pvfc.load_scenario("paper", "plant.viscous=0.01", "plant.coulomb=0.02", duration=3.0)
    b = build(s)
    r = b.loop.run()
    c = r.carry
    model = b.loop.plant.model
    ke1 = float(model.kinetic_energy(c.plant.q))
    work = float(c.plant.work[1])
    assert ke1 > 1e-3
    assert abs(ke1 - work) < 3e-10, (ke1, work)  # measured 9.6e-11 (RK4, h = 1 ms)


def test_full_compensation_with_ideal_sensing_restores_the_energy_identity():
    """Continuous timing, exact wheel rates, compensation 1 of the true friction: the
    effective torques equal the frictionless law's, so each E_i is constant (MODEL.md §5)."""
    r = _run(
        "paper", *IDEAL, "plant.viscous=0.01", "plant.coulomb=0.02", "controller.compensation=1.0",
        duration=5.0,
    )  # fmt: skip
    E = r["energy"]
    assert np.max(np.abs(E / E[0] - 1)) < 3e-11  # measured 8.0e-12, as without friction
    bare = _run("paper", *IDEAL, "plant.viscous=0.01", "plant.coulomb=0.02", duration=5.0)
    assert np.max(np.abs(bare["energy"] / bare["energy"][0] - 1)) > 1e-3  # friction is felt


def test_joint_encoder_quantisation_within_one_count():
    r = _run(
        "paper", "sensors.joint_encoder.counts_per_rev=4096", "sensors.dead_reckoning=false",
        duration=1.0,
    )  # fmt: skip
    q = 2 * np.pi / 4096
    err = r["phi_meas"] - r["object_phi"][:, None]
    assert np.all(err <= 1e-12) and np.all(err > -q - 1e-12)
    assert np.max(np.abs(err)) > 0.1 * q


@pytest.mark.parametrize("noise", [0.0003, 0.001])
def test_energy_guard_keeps_passivity_under_joint_noise(noise):
    """Joint-encoder noise up to 1 mrad: with the guard each robot's virtual energy never
    exceeds E_i(0) + the environment's work by 2 % over 60 s, and the field is still
    tracked; without it the growth is reported as a warning (docs/passivity.md)."""
    on = _run("paper", f"sensors.joint_encoder.noise_std={noise}", "controller.energy_guard=true")
    assert on.status == "ok"
    assert max(on.metrics["energy_excess"]) <= 0.02  # the bound
    assert max(on.metrics["energy_excess"]) < 1e-12  # the guard's own: E_i ≤ Ē_i exactly
    assert abs(on.metrics["speed_ratio"] - 1) < 0.05  # measured 0.974 at 1 mrad
    assert not any("passivity" in w for w in on.warnings)
    off = _run("paper", f"sensors.joint_encoder.noise_std={noise}")
    assert max(off.metrics["energy_excess"]) > 0.05  # measured +16 % at 0.3, +270 % at 1 mrad
    assert any(w.startswith("passivity lost") for w in off.warnings)


def test_experiment_preset():
    """The paper's Fig. 7 shape: the energy decreases gradually (−1 % to −15 % over 60 s)
    with no rise above 1 % of its initial value after the first second; the contour is
    tracked (rms < 0.02 m over the last 20 s); dead reckoning drifts, and it is reported."""
    r = _run("experiment")
    assert r.status == "ok"
    E, t = r["energy"], r.time
    drift = np.array(r.metrics["energy_drift"])
    assert np.all((drift < -0.01) & (drift > -0.15)), drift
    after = t >= 1.0
    assert np.all(E[after] <= 1.01 * E[0]), np.max(E[after] / E[0])
    assert r.metrics["contour_error_rms"] < 0.02
    dr = r.metrics["dead_reckoning_drift"]
    assert all(d > 1e-3 for d in dr), dr
    assert max(r.metrics["energy_excess"]) <= 0.02


def test_quantised_wheel_encoders_bound_the_heading_error_in_the_loop():
    """In the loop: the dead-reckoned heading is r/(2b) times the difference of the two
    wheels' summed increments, i.e. of their current readings (the plant rolls without
    slip: θ̇ = r(ϕ̇_R − ϕ̇_L)/(2b)), so with 4096 counts its error stays within
    r q / b (q = 2π/4096) for all time and never accumulates."""
    r = _run("paper", "sensors.encoders.counts_per_rev=4096", duration=20.0)
    p = nomad_scout()
    bound = p.r_w * (2 * np.pi / 4096) / p.b
    err = np.angle(np.exp(1j * (r["robot_theta_est"] - r["robot_theta"])))
    assert np.max(np.abs(err)) <= bound + 1e-10
    assert np.max(np.abs(err)) > 0.3 * bound  # the quantisation shows


def test_joint_encoder_noise_has_its_stated_distribution():
    """φ measured = φ + N(0, σ²) per robot and period, independent of the truth: over
    10 000 samples the sample std is σ within 3 %, the mean 0 within 4 σ/√n."""
    sigma = 0.002
    r = _run(
        "paper", f"sensors.joint_encoder.noise_std={sigma}", "sensors.dead_reckoning=false",
        duration=10.0,
    )  # fmt: skip
    e = (r["phi_meas"] - r["object_phi"][:, None]).ravel()
    assert abs(e.std() / sigma - 1) < 0.03
    assert abs(e.mean()) < 4 * sigma / np.sqrt(e.size)
    # the two robots' noises are independent
    n0, n1 = (r["phi_meas"][:, i] - r["object_phi"] for i in (0, 1))
    assert abs(np.corrcoef(n0, n1)[0, 1]) < 0.05


def test_every_preset_states_its_believed_payload():
    """The believed payload (issue 28, deliver 7) is written out in each preset's YAML:
    its mass, inertia and attachments (``null``: the true payload's)."""
    import yaml

    from pvfc.scenarios.load import preset_names

    root = Path(pvfc.__file__).parent / "scenarios" / "presets"
    for name in preset_names():
        raw = yaml.safe_load((root / f"{name}.yaml").read_text())
        stated = raw["controller"]["model"]["payload"]
        assert set(stated) == {"mass", "inertia", "attachments"}, name


def test_the_believed_attachments_enter_the_grasp():
    """``controller.model.payload.attachments`` equal to the rod's own points gives the
    same arrays bit for bit; 2 cm off changes the torques (the grasp matrix and the
    internal-force basis, MODEL.md §4) and not the plant's first sample; a count that
    differs from the robots' is refused."""
    a = _run("paper", duration=0.5)
    same = _run("paper", "controller.model.payload.attachments=[[-0.4, 0.0], [0.4, 0.0]]",
                duration=0.5)  # fmt: skip
    for k in a.data:
        assert a[k].tobytes() == same[k].tobytes(), k
    off = _run("paper", "controller.model.payload.attachments=[[-0.42, 0.0], [0.38, 0.0]]",
               duration=0.5)  # fmt: skip
    assert not np.array_equal(a["torque_right"], off["torque_right"])
    np.testing.assert_array_equal(a["object_x"][:1], off["object_x"][:1])
    with pytest.raises(ScenarioError, match="attachments has 3 points for 2 robots"):
        _run("paper", "controller.model.payload.attachments=[[-0.4, 0], [0.4, 0], [0, 0.1]]",
             duration=0.5)


def test_the_hardware_page_quotes_the_margins():
    """docs/hardware.md (issue 28, deliver 8): every stability limit it quotes is where
    ``compute_margins`` changes its verdict (bisection), to the quoted digits, and the
    joint offset's equals the closed form ``h* = sqrt(α M_r[1,1]/(2μ))`` to 1e-9 m."""
    import re

    from pvfc.control.margins import compute_margins, robot_parameter_limit
    from pvfc.models.payload import rod
    from pvfc.models.robot import base_mass_matrix
    from pvfc.runtime import ensure_x64

    ensure_x64()
    text = (Path(__file__).parents[1] / "docs" / "hardware.md").read_text()
    p, P = nomad_scout(), rod(0.4, 2.0)
    design = dict(mu=1.0, force_bandwidth=10.0, period=0.002, Kp=2.0, Kd=1.0,
                  observer_poles=(-50.0, -50.0))  # fmt: skip

    def limit(name, lo, hi, **kw):
        return robot_parameter_limit(p, P, name, lo, hi, **{**design, **kw}, tol=1e-9)

    def agrees(q: str, x: float):
        # to half a unit of the last quoted digit (the bisection's 1e-9 below that)
        assert abs(float(q) - x) <= 0.5 * 10.0 ** -len(q.split(".")[1]) + 1e-9, (q, x)

    h = limit("h", 0.01, 0.2)
    alpha = 1 - np.exp(-10.0 * 0.002)
    assert abs(h - np.sqrt(alpha * float(base_mass_matrix(p)[1, 1]) / 2.0)) < 1e-9
    (q,) = re.findall(r"\*\*h\* = ([0-9.]+) m\*\*", text)
    agrees(q, h)
    for name, lo, hi in (("m_b", 1.0, 300.0), ("I_b", 0.1, 5.0), ("I_w", 1e-4, 0.1),
                         ("r_w", 0.01, 0.2), ("b", 0.05, 0.5)):  # fmt: skip
        (q,) = re.findall(rf"unstable (?:above|below) {name} = ([0-9.]+) ", text)
        agrees(q, limit(name, lo, hi))
    rows = re.findall(r"^\| ([0-9.]+) \| ([0-9.]+) \| ([0-9.]+) \|$", text, re.M)
    assert len(rows) == 6
    for mu, wf, q in rows:
        agrees(q, limit("h", 0.005, 0.5, mu=float(mu), force_bandwidth=float(wf)))
    m = compute_margins([p.replace(h=0.07)] * 2, P, **design)
    assert not m.stable and "pole is −1.488" in text
    agrees("1.488", -m.robots[0].pole_sideways)
