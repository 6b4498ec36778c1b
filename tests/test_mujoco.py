"""MuJoCo as a second plant (issue 16): the generated model, agreement with the minimal
plant in the no-slip limit (open and closed loop), determinism, decentralization on the
driver, divergence handling, the CLI export. Tolerances are about 3× the values measured
on this project's machine (README, "MuJoCo plant")."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

import pvfc
from pvfc.cli import app
from pvfc.io.netcdf import load_result
from pvfc.models import robot as rb
from pvfc.plants import native
from pvfc.plants.minimal import MinimalPlant
from pvfc.plants.mjcf import MjcfOptions, generate_mjcf
from pvfc.scenarios.build import build
from pvfc.scenarios.load import ScenarioError
from pvfc.sim.driver import CompiledDriver, Driver, Packer, RowView, make_driver
from pvfc.sim.loop import ClosedLoop

T_C = 0.002

#: the compiled driver's period is C++ built on first use: a machine without any C++
#: compiler runs the Python driver (tested below); with one, a failed build fails here
needs_cxx = pytest.mark.skipif(
    native._compiler() is None, reason="no C++ compiler: the compiled MuJoCo driver cannot be built"
)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


# -- the generated model -------------------------------------------------------------------
def _robot_subtree(m, d, body):
    """Mass, centre of mass and yaw inertia about it of a body and its descendants."""
    ids = [b for b in range(m.nbody) if b == body or _ancestor(m, b, body)]
    mass = sum(m.body_mass[b] for b in ids)
    com = sum(m.body_mass[b] * d.xipos[b] for b in ids) / mass
    Izz = 0.0
    for b in ids:
        R = d.ximat[b].reshape(3, 3)
        I = R @ np.diag(m.body_inertia[b]) @ R.T
        r = d.xipos[b] - com
        Izz += I[2, 2] + m.body_mass[b] * (r[0] ** 2 + r[1] ** 2)
    return mass, com, Izz


def _ancestor(m, b, root):
    while b:
        b = m.body_parentid[b]
        if b == root:
            return True
    return False


@pytest.mark.parametrize(
    "sets",
    [
        ["plant.torque_limit=4.0"],
        # three robots, off-axle centre of mass, different robots, swivel castors
        ["payload={type: polygon, n: 3, mass: 3.5}", "controller.rho=null", "robots.overrides.a=0.04",
         "robots.each=[{},{m_b: 20.0, I_b: 0.4, I_w: 0.002},{r_w: 0.06, b: 0.2}]",
         "plant.mujoco.castor=swivel", "initial.heading=[0.3,-1.2,2.5]"],
    ],
)  # fmt: skip
def test_mjcf_reads_back_the_parameters(sets):
    """Masses, inertias and geometry of the compiled MjModel are RobotParams' and the
    payload's: each robot with its wheels has m_b, its centre of mass at Q + a f and yaw
    inertia I_b about it; each wheel spins with I_w; the wheels are spheres of r_w at
    Q ± b g; the pins are at Q − h f = x_o + R(φ) a_i; the castor is L behind Q."""
    s = pvfc.load_scenario("paper", *sets)
    b = build(s)
    ini = b.loop.initial.plant
    P = b.loop.plant.model
    xml = generate_mjcf(
        b.robots, b.payload, options=MjcfOptions(castor=s.plant.mujoco.castor),
        plant_options=P.options, initial=ini, shape=s.payload.type,
    )  # fmt: skip
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    poses = np.asarray(P.robot_poses(ini))
    joints = np.asarray(P.joint_points(ini))
    swivel = s.plant.mujoco.castor == "swivel"
    for i, p in enumerate(b.robots):
        r = f"robot{i + 1}"
        Q, th = poses[i, :2], poses[i, 2]
        f, g = np.asarray(rb.forward(th)), np.asarray(rb.axle(th))
        mass, com, Izz = _robot_subtree(m, d, m.body(r).id)
        extra = 2e-3 * p.m_b if swivel else 0.0  # the swivel castor's fork and wheel
        assert abs(mass - p.m_b - extra) < 1e-9
        if not swivel:
            np.testing.assert_allclose(com[:2], Q + p.a * f, atol=1e-12)
            assert abs(Izz - p.I_b) < 1e-9 * p.I_b
        for side, sign in (("R", 1.0), ("L", -1.0)):
            w = m.body(f"{r}_wheel_{side}").id
            np.testing.assert_allclose(d.xpos[w][:2], Q + sign * p.b * g, atol=1e-12)
            assert abs(d.xpos[w][2] - p.r_w) < 1e-12
            j = m.joint(f"{r}_wheel_{side}").id
            axis = d.xaxis[j]
            spin = m.body_inertia[w][0] + m.dof_armature[m.jnt_dofadr[j]]
            assert abs(spin - p.I_w) < 1e-12
            np.testing.assert_allclose(axis, [-g[0], -g[1], 0.0], atol=1e-12)
            assert m.geom(f"{r}_wheel_{side}").size[0] == p.r_w
        np.testing.assert_allclose(d.site(f"{r}_pin").xpos[:2], joints[i], atol=1e-12)
        np.testing.assert_allclose(d.site(f"{r}_pin").xpos[:2], Q - p.h * f, atol=1e-12)
        name = f"{r}_castor"
        c = d.xpos[m.body(name).id][:2] if swivel else d.geom(name).xpos[:2]
        np.testing.assert_allclose(c, Q - p.L * f, atol=1e-12)
        force = m.sensor(f"{r}_force")
        assert force.type == mujoco.mjtSensor.mjSENS_FORCE
        assert m.site_bodyid[force.objid[0]] == m.body(r).id
    o = m.body("object").id
    assert abs(m.body_mass[o] - b.payload.mass) < 1e-12
    assert abs(m.body_inertia[o][2] - b.payload.inertia) < 1e-12
    np.testing.assert_allclose(d.xipos[o][:2], ini.xo, atol=1e-12)
    assert m.nu == 2 * len(b.robots)
    if s.plant.torque_limit is not None:
        np.testing.assert_array_equal(m.actuator_ctrlrange, [[-4.0, 4.0]] * m.nu)
        assert m.actuator_ctrllimited.all()


def test_schema_and_export(tmp_path):
    out = tmp_path / "paper.xml"
    res = CliRunner().invoke(app, ["export-mjcf", "paper", "--out", str(out),
                                   "--set", "plant.mujoco.friction=0.3"])  # fmt: skip
    assert res.exit_code == 0, res.output
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.geom("ground").friction[0] == 0.3 and m.nbody == 8
    with pytest.raises(ScenarioError, match=r"plant\.mujoco\.castor"):
        pvfc.load_scenario("paper", "plant.mujoco.castor=wheel")
    with pytest.raises(ScenarioError, match="whole number"):
        pvfc.simulate(pvfc.load_scenario("paper", "plant.type=mujoco",
                                         "plant.mujoco.timestep=0.0015", duration=0.1))  # fmt: skip


def test_packer_and_rowview_round_trip():
    with pytest.raises(ValueError, match="larger than 64"):
        Packer({"big": jnp.zeros(65)})
    tree = {"a": jnp.arange(50.0), "b": jnp.array(True), "c": jnp.arange(30.0), "k": jnp.array(-3)}
    pk = Packer(tree)
    pieces = jax.jit(pk.pack)(tree)
    assert [p.shape[0] for p in pieces] == [64, 18]
    back = jax.jit(pk.unpack)(pieces)
    for k in tree:
        assert back[k].dtype == tree[k].dtype
        np.testing.assert_array_equal(back[k], tree[k])
    flat = np.arange(150.0)
    idx = np.array([[0, 1, 2, 3, 4], [70, 71, 72, 80, 5]])
    pieces = tuple(flat[i : i + 64] for i in range(0, 150, 64))
    got = jax.jit(lambda pieces: RowView(pieces, 60)[idx])(pieces)
    np.testing.assert_array_equal(got, 60 + idx)


# -- no-slip agreement with the minimal plant ---------------------------------------------
@pytest.fixture(scope="module")
def paper_runs():
    """The paper run for 10 s on both plants."""
    out = {}
    for plant in ("minimal", "mujoco"):
        s = pvfc.load_scenario("paper", f"plant.type={plant}", duration=10.0)
        out[plant] = pvfc.simulate(s)
    return out


def test_open_loop_same_torques_agree(paper_runs):
    """The torques logged by the MuJoCo run, played open loop through both plants for
    5 s: object centre within 0.14 mm, φ within 9e-5 rad, headings within 1.7e-4 rad,
    joint forces within 1.7 mN rms (measured); the residual is the contacts' compliance
    (it scales with solref's time constant, README)."""
    r = paper_runs["mujoco"]
    K = round(5.0 / T_C)
    u = np.stack([r["torque_right"], r["torque_left"]], -1)[:K]
    b = build(pvfc.load_scenario("paper", "plant.type=mujoco"))
    mj, ini = b.loop.plant, b.loop.initial.plant
    o = mj.open_loop(ini, u)
    mp = MinimalPlant(mj.model, substeps=8)  # h = 0.25 ms: RK4's error far below MuJoCo's
    pp = mp.params()

    def body(st, uk):
        st, _, log = mp.step(pp, st, uk, 0.0, T_C)
        return st, (log["xo"], log["phi"], log["theta"], log["lam"])

    run = jax.jit(lambda st, u: jax.lax.scan(body, st, u)[1])
    xo, phi, theta, lam = (np.asarray(a) for a in run(mp.init(pp, ini), jnp.asarray(u)))
    assert np.linalg.norm(o["xo"] - xo, axis=1).max() < 4e-4
    assert np.abs(o["phi"] - phi).max() < 3e-4
    assert np.abs(o["theta"] - theta).max() < 5e-4
    assert np.sqrt(np.mean(np.sum((o["lam"] - lam) ** 2, -1))) < 5e-3
    assert np.sqrt(np.mean(np.sum(lam**2, -1))) > 0.2  # the forces compared are not nothing


def test_closed_loop_agrees_and_converges(paper_runs):
    """The paper's closed loop on both plants for 10 s: object centres within 0.36 mm,
    φ and headings within 5e-4 rad, joint forces within 0.9 mN rms (measured); on MuJoCo
    the centre approaches the circle as on the minimal plant (0.3 m → 0.048 m)."""
    a, b = paper_runs["minimal"], paper_runs["mujoco"]
    assert a.status == b.status == "ok"
    assert set(a.data) == set(b.data)
    e = np.hypot(a["object_x"] - b["object_x"], a["object_y"] - b["object_y"])
    assert e.max() < 1.1e-3
    assert np.abs(_wrap(a["object_phi"] - b["object_phi"])).max() < 1.5e-3
    assert np.abs(_wrap(a["robot_theta"] - b["robot_theta"])).max() < 1.5e-3
    ef = np.hypot(a["force_x"] - b["force_x"], a["force_y"] - b["force_y"])
    assert np.sqrt(np.mean(ef**2)) < 3e-3
    dist = np.abs(np.hypot(b["object_x"], b["object_y"]) - 1.0)
    assert dist[0] > 0.29 and dist[-1] < 0.06
    assert np.all(np.diff(dist[::250]) < 0)  # monotone approach, sampled every 0.5 s
    for k in ("speed_ratio", "contour_error_rms"):
        assert abs(a.metrics[k] - b.metrics[k]) < 3e-3 * abs(a.metrics[k])


@pytest.mark.slow
def test_paper_acceptance_on_mujoco():
    """``pvfc run paper --set plant.type=mujoco``: contour error rms over the last 20 s
    below 0.01 m (measured 2.5e-4 m), orientation error 4.5e-4 rad."""
    r = pvfc.simulate(pvfc.load_scenario("paper", "plant.type=mujoco"))
    assert r.status == "ok"
    assert r.metrics["contour_error_rms"] < 1e-3
    assert r.metrics["orientation_error_rms"] < 2e-3


# -- the driver ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "sets",
    [
        # a push (the external wrench through xfrc_applied), log_every 2 (the late
        # entries from a period's second step), MuJoCo at 1 ms (two steps a period)
        ["timing.log_every=2", "plant.mujoco.timestep=0.001", "duration=0.6",
         "disturbances=[{type: push, start: 0.1, duration: 0.3, force: [-4.0, 3.0]}]"],
        # diverges (MODEL.md §7): the rows up to divergence, status, reason
        ["sensors.force.filter=ideal", "duration=1.0"],
    ],
)  # fmt: skip
@needs_cxx
def test_compiled_driver_is_the_python_driver_bit_for_bit(sets):
    """The whole run in one XLA program with MuJoCo's period as an FFI call gives the
    very bits of the driver that steps MuJoCo from Python each period: the same period
    map, the same MuJoCo calls in the same order on the same ``MjData``."""
    loop = build(pvfc.load_scenario("paper", "plant.type=mujoco", *sets)).loop
    a, b = Driver(loop).run(), CompiledDriver(loop).run()
    assert a.status == b.status
    assert a.time.tobytes() == b.time.tobytes()
    assert a.data.keys() == b.data.keys()
    for k, v in a.data.items():
        assert v.tobytes() == b.data[k].tobytes(), k
    for x, y in zip(jax.tree.leaves(a.carry), jax.tree.leaves(b.carry), strict=True):
        assert np.asarray(x).tobytes() == np.asarray(y).tobytes()


def test_without_a_compiler_the_python_driver_runs_and_says_why(monkeypatch):
    monkeypatch.setattr(native, "_STATE", {})
    monkeypatch.setattr(native, "_compiler", lambda: None)
    monkeypatch.setattr("pvfc.sim.driver._FALLBACK_SAID", {})
    loop = build(pvfc.load_scenario("paper", "plant.type=mujoco", duration=0.1)).loop
    with pytest.warns(RuntimeWarning, match=r"no C\+\+ compiler found"):
        driver = make_driver(loop)
    assert type(driver) is Driver
    with pytest.raises(RuntimeError, match=r"no compiled period call here: no C\+\+ compiler"):
        CompiledDriver(loop)
    monkeypatch.setattr(native, "_STATE", {})
    monkeypatch.setenv("PVFC_MUJOCO_DRIVER", "python")
    monkeypatch.setattr(native, "_compiler", lambda: "c++")
    with pytest.warns(RuntimeWarning, match="PVFC_MUJOCO_DRIVER=python"):
        assert type(make_driver(loop)) is Driver


def test_a_failed_build_is_reported_with_the_compilers_message(monkeypatch, tmp_path):
    bad = tmp_path / "bad.cc"
    bad.write_text("this is not C++\n")
    monkeypatch.setattr(native, "SOURCE", bad)
    monkeypatch.setattr(native, "_folder", lambda: tmp_path / "lib")
    with pytest.raises(RuntimeError, match=r"building bad\.cc failed"):
        native.build()
    assert list((tmp_path / "lib").iterdir()) == []  # no library, no temporary left


@needs_cxx
def test_same_seed_same_bits():
    """With sensor noise on, the same seed gives bit-identical results, another seed not
    (one driver: the later runs reuse its compiled program). The Python driver gives the
    compiled driver's bits (``test_compiled_driver_is_the_python_driver_bit_for_bit``)."""
    noisy = [
        "plant.type=mujoco",
        "sensors.force.noise_std=0.3",
        "sensors.joint_encoder.noise_std=1e-4",
    ]
    loop = build(pvfc.load_scenario("paper", *noisy, "seed=3", duration=0.4)).loop
    driver = CompiledDriver(loop)
    p = loop.params()
    runs = [driver.run(params=p._replace(seed=jnp.asarray(sd))) for sd in (3, 3, 4)]
    for k, v in runs[0].data.items():
        assert v.tobytes() == runs[1].data[k].tobytes(), k
    assert not np.array_equal(runs[0].data["torque_right"], runs[2].data["torque_right"])


class ForcePerturbed:
    """The sensor suite with robot 2's force reading offset by ``params[1]`` from period
    ``k0`` on (a fault in robot 2's sensor)."""

    def __init__(self, inner, k0):
        self.inner, self.k0 = inner, k0
        self.noisy = inner.noisy

    def analog(self, params):
        return self.inner.analog(params[0])

    def init(self, params, truth):
        s, y = self.inner.init(params[0], truth)
        return (s, jnp.asarray(0)), y

    def step(self, params, state, truth, y, key):
        s, k = state
        s, meas, log = self.inner.step(params[0], s, truth, y, key)
        force = meas.force.at[1].add(jnp.where(k >= self.k0, params[1], 0.0))
        return (s, k + 1), meas._replace(force=force), log

    def log_layout(self):
        return self.inner.log_layout()

    def margin_inputs(self, params):
        return self.inner.margin_inputs(params[0])


@pytest.mark.parametrize("plant", ["minimal", pytest.param("mujoco-compiled", marks=needs_cxx)])
def test_structural_decentralization(plant):
    """Robot 2's force sensor goes wrong at k0 (t = 0.5 s): robot 2's torques change at
    k0, robot 1's stay bit-identical up to k0 and change at k0 + 1, when the physics of
    period k0 has carried robot 2's new torques to robot 1's own sensors."""
    k0 = 250
    kind = plant.split("-")[0]
    loop = build(pvfc.load_scenario("paper", f"plant.type={kind}", duration=0.7)).loop
    p = loop.params()
    perturbed = ClosedLoop(
        loop.plant, ForcePerturbed(loop.sensors, k0), loop.controller, loop.timing,
        loop.initial, environment=loop.environment,
        params=p._replace(sensors=(p.sensors, jnp.zeros(2))),
    )  # fmt: skip
    variants = [p._replace(sensors=(p.sensors, jnp.array([d, -d]))) for d in (0.0, 0.4)]
    if kind == "mujoco":
        driver = (CompiledDriver if plant == "mujoco-compiled" else Driver)(perturbed)
        logs = [driver.run(params=v).data for v in variants]
        torques = [np.stack([g["torque_right"], g["torque_left"]], -1) for g in logs]
    else:  # one compiled scan for both variants
        fn = jax.jit(perturbed.build())
        c0 = perturbed.initial_carry()
        torques = [perturbed.unpack(np.asarray(fn(v, c0, 0)[1]))["u"] for v in variants]
    a, b = torques
    np.testing.assert_array_equal(a[: k0 + 1, 0], b[: k0 + 1, 0])  # robot 1, bit for bit
    assert np.all(a[k0 + 1, 0] != b[k0 + 1, 0])
    np.testing.assert_array_equal(a[:k0, 1], b[:k0, 1])
    assert np.all(a[k0, 1] != b[k0, 1])


def test_divergence_is_reported_and_stops():
    """An unfiltered sampled force sensor (MODEL.md §7: unstable for any loop gain > 1)
    diverges on MuJoCo too: status, time and reason; the run stops at once."""
    s = pvfc.load_scenario("paper", "plant.type=mujoco", "sensors.force.filter=ideal", duration=5.0)
    r = pvfc.simulate(s, check=False)
    assert r.status == "diverged" and r.reason in ("runaway speed", "runaway joint force")
    assert 0.005 < r.diverged_at < 0.1
    assert len(r.time) == round(r.diverged_at / T_C)
    assert all(np.all(np.isfinite(v)) for v in r.data.values())


# -- rendering (pvfc animate --renderer mujoco) -----------------------------------------


@pytest.fixture(scope="module")
def short_result(tmp_path_factory):
    import warnings as _w

    with _w.catch_warnings():
        _w.simplefilter("ignore")
        r = pvfc.simulate(pvfc.load_scenario("paper", duration=1.0))
    path = tmp_path_factory.mktemp("render") / "result.nc"
    r.save(path)
    return r, path


def test_the_rendered_pose_puts_the_mjcf_bodies_where_pvfc_logged_them(short_result):
    # the MJCF's kinematic chain (object free joint, pins at a_i, Q at h along the
    # heading) against pvfc's logged axle midpoints: two independent kinematics
    from pvfc.viz.mujoco_render import _model, pose

    r, _ = short_result
    m = mujoco.MjModel.from_xml_string(_model(r))
    d = mujoco.MjData(m)
    err = 0.0
    for k in (0, len(r.time) // 2, len(r.time) - 1):
        pose(m, d, r.data, k)
        for i in range(2):
            Q = d.site(f"robot{i + 1}_Q").xpos[:2]
            err = max(err, float(np.abs(Q - [r["robot_x"][k, i], r["robot_y"][k, i]]).max()))
        xo = d.site("object_com").xpos[:2]
        err = max(err, float(np.abs(xo - [r["object_x"][k], r["object_y"][k]]).max()))
    assert err < 1e-12, err


def test_animate_with_mujocos_renderer_or_a_clear_fallback(short_result, tmp_path, monkeypatch):
    from PIL import Image

    import pvfc.viz.mujoco_render as mr

    _, path = short_result
    out = tmp_path / "a.gif"
    try:
        mr.render_mujoco(load_result(path), out, fps=10, speedup=0.2,
                         max_frames=3)  # fmt: skip
    except mr.RendererUnavailableError:
        pass  # no EGL/OSMesa on this machine: the fallback below is what users get
    else:
        im = Image.open(out)
        assert im.n_frames == 3 and im.size == (640, 480)
        first = np.asarray(im.convert("RGB")).astype(int)
        im.seek(2)
        assert np.abs(np.asarray(im.convert("RGB")).astype(int) - first).sum() > 0  # it moved

    def unavailable(*a, **k):
        raise mr.RendererUnavailableError("no OpenGL platform (test)")

    monkeypatch.setattr(mr, "render_mujoco", unavailable)
    out2 = tmp_path / "b.gif"
    res = CliRunner().invoke(app, ["animate", str(path), "--out", str(out2), "--renderer",
                                   "mujoco", "--max-frames", "2"])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "no OpenGL platform (test)" in res.output and "matplotlib" in res.output
    assert Image.open(out2).n_frames == 2
    res = CliRunner().invoke(app, ["animate", str(path), "--out", str(out2), "--renderer", "vtk"])
    assert res.exit_code == 2 and "--renderer" in res.output
