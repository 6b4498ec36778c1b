"""The closed loop as three parts: a toy plant and toy controllers defined here only,
run through :class:`pvfc.sim.loop.ClosedLoop` (docs/extending.md), against closed forms."""

import ast
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from pvfc.fields import CircleField
from pvfc.fields.reference import FieldReference
from pvfc.models import nomad_scout, stack_robots
from pvfc.parts import Controller, Plant, Reference, Sensors, Truth
from pvfc.plants.minimal import MinimalPlant
from pvfc.scenarios.build import build
from pvfc.sensors.suite import SensorSuite
from pvfc.sim.loop import ClosedLoop, Initial, LoopParams
from pvfc.sim.timing import Timing


class Puck:
    """A toy plant: the object is a puck of mass ``m`` on ice, pushed along x by the sum
    of all wheel torques (``ẍ = Σ u / m``); the robots ride on it, rigidly at its centre.
    Integrated exactly over a period with the torques held (a parabola)."""

    def __init__(self, n=2, mass=2.0):
        self.n, self.mass = n, mass

    def params(self):
        return {"mass": jnp.asarray(self.mass)}

    def init(self, params, initial):
        x, v = initial
        return {"x": jnp.asarray(x, float), "v": jnp.asarray(v, float), "work": jnp.zeros(())}

    def truth(self, params, st):
        N = self.n
        pose = jnp.tile(jnp.stack([st["x"], 0.0, 0.0]), (N, 1))
        return Truth(
            wheel_angles=jnp.zeros((N, 2)), wheel_rates=jnp.zeros((N, 2)), robot_pose=pose,
            robot_twist=jnp.zeros((N, 2)), castor=jnp.zeros(N), joint_angle=jnp.zeros(N),
            object_pose=jnp.stack([st["x"], 0.0, 0.0]), object_twist=jnp.stack([st["v"], 0.0, 0.0]),
            joint_force=jnp.zeros((N, 2)), object_accel=jnp.zeros(3),
        )  # fmt: skip

    def log_layout(self):
        N = self.n
        return {"xo": (2,), "phi": (), "nu": (3,), "theta": (N,), "beta": (N,), "lam": (N, 2),
                "wrench": (3,), "work": (2,)}  # fmt: skip

    def step(self, params, st, u, t, period, wrench=None, analog=None):
        a = jnp.sum(u) / params["mass"]
        T = period
        x1 = st["x"] + st["v"] * T + 0.5 * a * T**2
        v1 = st["v"] + a * T
        work1 = st["work"] + 0.5 * params["mass"] * (v1**2 - st["v"] ** 2)
        N = self.n
        log = {
            "xo": jnp.stack([st["x"], 0.0]), "phi": jnp.zeros(()), "nu": jnp.stack([st["v"], 0.0, 0.0]),
            "theta": jnp.zeros(N), "beta": jnp.zeros(N), "lam": jnp.zeros((N, 2)),
            "wrench": jnp.zeros(3), "work": jnp.stack([0.0, st["work"]]),
        }  # fmt: skip
        return {"x": x1, "v": v1, "work": work1}, None, log

    def signals(self, params, row):
        N = self.n
        pose = jnp.tile(jnp.stack([row["xo"][0], 0.0, 0.0]), (N, 1))
        return {"robot_pose": pose, "robot_twist": jnp.zeros((N, 2))}


class ConstantTorque:
    """A toy controller: the same torque on every wheel, no state."""

    def __init__(self, n, torque):
        self.n, self.torque = n, torque
        self.reference = FieldReference(FIELD)

    def params(self):
        return {"tau": jnp.asarray(self.torque)}

    def phi_offset(self, params):
        return 0.0

    def init(self, params, twist0):
        return None

    def log_layout(self):
        return {"energy": (self.n,), "flywheel_velocity": (self.n,)}

    def _log(self):
        return {"energy": jnp.zeros(self.n), "flywheel_velocity": jnp.zeros(self.n)}

    def step(self, params, state, meas, t):
        return state, jnp.full((self.n, 2), params["tau"]), self._log()

    def law(self, params, state, meas, t):
        return jnp.full((self.n, 2), params["tau"]), None, self._log()

    def energy_levels(self, params):
        return None

    def margin_inputs(self, params):
        return {"mu": 1.0, "Kp": None, "Kd": 0.0}


FIELD = CircleField((0.0, 0.0), 1.0, 0.2, 0.05, False)


def _sensors(n, T):
    return SensorSuite(n=n, period=T, force_bandwidth=None, observer=None, dead_reckoning=False)


def test_parts_satisfy_the_protocols():
    loop = build(pvfc.load_scenario("paper", duration=0.01)).loop
    assert isinstance(loop.plant, Plant)
    assert isinstance(loop.sensors, Sensors)
    assert isinstance(loop.controller, Controller)
    assert isinstance(loop.controller.reference, Reference)
    assert isinstance(Puck(), Plant) and isinstance(ConstantTorque(2, 0.1), Controller)


def test_toy_plant_and_controller_closed_form():
    """Σu = 4τ pushes the puck: x(t) = x0 + v0 t + ½ (4τ/m) t², work = ½ m (v² − v0²)."""
    T, tau, m, x0, v0 = 0.01, 0.05, 2.0, 0.3, -0.1
    timing = Timing(mode="sampled", period=T, substeps=1, duration=2.0)
    plant = Puck(mass=m)
    loop = ClosedLoop(
        plant, _sensors(2, T), ConstantTorque(2, tau), timing, Initial((x0, v0), jnp.zeros(3)),
        params=LoopParams(plant.params(), _sensors(2, T).params(stack_robots([nomad_scout()] * 2)),
                          {"tau": jnp.asarray(tau)}, jnp.asarray(0)),
    )  # fmt: skip
    run = loop.run()
    t = run.time
    a = 4 * tau / m
    assert run.status["status"] == "ok" and len(t) == 200
    np.testing.assert_allclose(run.data["object_x"], x0 + v0 * t + 0.5 * a * t**2, atol=1e-13)
    np.testing.assert_allclose(run.data["object_vx"], v0 + a * t, atol=1e-13)
    v = v0 + a * t
    np.testing.assert_allclose(run.data["actuator_work"], 0.5 * m * (v**2 - v0**2), atol=1e-13)
    np.testing.assert_array_equal(run.data["torque_right"], tau)
    # the loop's derived signals come from the toy plant's own signals()
    np.testing.assert_array_equal(run.data["robot_x"][:, 1], run.data["object_x"])


def test_toy_controller_on_the_minimal_plant_conserves_energy():
    """Constant wheel torques on the real plant (no friction, no contact): the actuators'
    work equals the kinetic energy gained, ∫Στϕ̇ dt = ½νᵀM(q)ν − 0 (RK4 at h = 1 ms)."""
    built = build(pvfc.load_scenario("paper", duration=1.0))
    ref = built.loop
    tau = 0.02
    loop = ClosedLoop(
        ref.plant, ref.sensors, ConstantTorque(2, tau), ref.timing, ref.initial,
        params=ref.params()._replace(controller={"tau": jnp.asarray(tau)}),
    )  # fmt: skip
    run = loop.run()
    c = run.carry
    model = ref.plant.model
    ke = float(model.kinetic_energy(c.plant.q))
    work = float(c.plant.work[1])
    assert ke > 1e-3  # it really moved
    assert abs(work - ke) < 1e-13 * ke, (work, ke)  # measured 6e-15


def test_controller_never_sees_the_plant_state():
    """The loop hands the controller a Measurement only: perturbing the true state where
    the sensors do not look (the wheel angles, with dead reckoning off and tachometer
    rates) changes nothing the controller computes."""
    loop = build(pvfc.load_scenario("paper", "sensors.dead_reckoning=false", duration=0.1)).loop
    p = loop.params()
    c0 = loop.initial_carry()
    wheels = c0.plant.q.wheels + 123.0
    c1 = c0._replace(plant=c0.plant._replace(q=c0.plant.q._replace(wheels=wheels)))
    _, log0 = jax.jit(lambda c: loop.step(p, c, 0))(c0)
    _, log1 = jax.jit(lambda c: loop.step(p, c, 0))(c1)
    np.testing.assert_array_equal(np.asarray(log0["u"]), np.asarray(log1["u"]))


def test_loop_refuses_parts_that_do_not_log_the_registry():
    class Mute(ConstantTorque):
        def log_layout(self):
            return {"energy": (self.n,)}

    T = 0.01
    with pytest.raises(ValueError, match="flywheel_velocity"):
        ClosedLoop(
            Puck(), _sensors(2, T), Mute(2, 0.0), Timing(period=T, substeps=1, duration=1.0),
            Initial((0.0, 0.0), jnp.zeros(3)),
            params=LoopParams({"mass": 1.0}, None, {"tau": 0.0}, jnp.asarray(0)),
        )  # fmt: skip


def test_continuous_timing_needs_a_differentiable_plant():
    T = 0.01
    with pytest.raises(ValueError, match="continuous needs a plant with a derivative"):
        ClosedLoop(
            Puck(), _sensors(2, T), ConstantTorque(2, 0.0),
            Timing(mode="continuous", period=T, substeps=1, duration=1.0),
            Initial((0.0, 0.0), jnp.zeros(3)),
            params=LoopParams({"mass": 1.0}, None, {"tau": 0.0}, jnp.asarray(0)),
        )  # fmt: skip


def test_minimal_plant_substeps_validated():
    model = build(pvfc.load_scenario("paper", duration=0.01)).loop.plant.model
    with pytest.raises(ValueError, match="substeps must be an integer >= 1"):
        MinimalPlant(model, substeps=0)


def test_result_status_success_message():
    r = pvfc.simulate(pvfc.load_scenario("paper", duration=0.1))
    assert r.status == "ok" and r.success and r.message.startswith("reached the end")
    s = pvfc.load_scenario("paper", "robots.overrides.I_b=1.0", duration=5.0)
    r = pvfc.simulate(s, check=False)
    assert r.status == "diverged" and not r.success
    assert r.message == f"diverged at t = {r.diverged_at:g} s: {r.reason}"
    assert r.summary()["success"] is False


class BiasFrom:
    """Sensors that add a bias to one robot's force reading from period ``k1`` on (a
    test-only wrapper around the real suite: its state gains a period counter)."""

    def __init__(self, inner, robot, k1, bias):
        self.inner, self.robot, self.k1, self.bias = inner, robot, k1, jnp.asarray(bias)
        self.noisy, self.analog, self.n = inner.noisy, inner.analog, inner.n

    def init(self, params, truth):
        st, y = self.inner.init(params, truth)
        return (st, jnp.array(0)), y

    def step(self, params, state, truth, analog_y, key):
        st, k = state
        st, meas, log = self.inner.step(params, st, truth, analog_y, key)
        on = jnp.where(k >= self.k1, 1.0, 0.0)
        meas = meas._replace(force=meas.force.at[self.robot].add(on * self.bias))
        return (st, k + 1), meas, log

    def log_layout(self):
        return self.inner.log_layout()

    def margin_inputs(self, params):
        return self.inner.margin_inputs(params)


def test_decentralization_in_the_loop():
    """Robot 1's force sensor reads a bias from t = 1 s (period k1 = 500): robot 0's
    torques are bit-identical up to and including period k1 (its own measurement at k1
    depends only on the physics up to t_k1, which robot 1's new torque has not yet
    touched), and differ from the next period on, when the physics carries the change."""
    ref = build(pvfc.load_scenario("paper", duration=1.2)).loop
    k1 = 500
    loop = ClosedLoop(
        ref.plant, BiasFrom(ref.sensors, 1, k1, [3.0, -2.0]), ref.controller, ref.timing,
        ref.initial, params=ref.params(),
    )  # fmt: skip
    a, b = ref.run().data, loop.run().data
    for name in ("torque_right", "torque_left"):
        assert a[name][: k1 + 1, 0].tobytes() == b[name][: k1 + 1, 0].tobytes()
        assert not np.array_equal(a[name][k1 + 1 :, 0], b[name][k1 + 1 :, 0])
        # robot 1 reacts at once, and nothing before k1 changed for it either
        assert a[name][:k1, 1].tobytes() == b[name][:k1, 1].tobytes()
        assert a[name][k1, 1] != b[name][k1, 1]


SIM = pathlib.Path(pvfc.__file__).parent / "sim"
#: getattr/hasattr in sim/ on what is no part: the result's own fields (a file's data
#: mapping knows its path, a result from outside may carry no scenario)
NOT_PARTS = {("result_file.py", "result.data"), ("result_file.py", "result.scenario")}


def test_sim_dispatches_on_declared_capabilities_only():
    """No ``getattr``/``hasattr`` on a part anywhere in ``pvfc.sim``: what a part can do
    is a protocol of :mod:`pvfc.parts` (``Watched``, ``ContinuousPlant``,
    ``ContinuousSensors``, ``SteppingPlant``), checked when the loop or driver is built."""
    found = []
    for f in sorted(SIM.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if (
                isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
                and node.func.id in ("getattr", "hasattr")
                and (f.name, ast.unparse(node.args[0])) not in NOT_PARTS
            ):  # fmt: skip
                found.append(f"{f.name}:{node.lineno} {ast.unparse(node)}")
    assert not found, found


def test_sim_functions_fit_on_a_screen():
    """Every function in ``pvfc.sim`` (docstring included) is at most 60 lines."""
    long = []
    for f in sorted(SIM.glob("*.py")):
        for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = node.end_lineno - node.lineno + 1
                if n > 60:
                    long.append(f"{f.name}:{node.lineno} {node.name} ({n} lines)")
    assert not long, long


def test_capabilities_of_the_built_parts():
    """The minimal plant and the sensor suite declare continuous timing's capabilities
    and are watched in part; the MuJoCo plant steps itself and has no derivative; the
    driver refuses a plant that does not step itself."""
    from pvfc.parts import ContinuousPlant, ContinuousSensors, SteppingPlant, Watched
    from pvfc.sim.driver import Driver, steps_itself

    loop = build(pvfc.load_scenario("paper", duration=0.01)).loop
    assert isinstance(loop.plant, ContinuousPlant) and isinstance(loop.sensors, ContinuousSensors)
    assert isinstance(loop.plant, Watched) and isinstance(loop.sensors, Watched)
    assert not isinstance(loop.controller, Watched)
    assert not steps_itself(loop.plant) and not isinstance(Puck(), SteppingPlant)
    with pytest.raises(TypeError, match="does not step itself"):
        Driver(loop)
    mj = build(pvfc.load_scenario("paper", "plant.type=mujoco", duration=0.01)).loop.plant
    assert isinstance(mj, SteppingPlant) and steps_itself(mj)
    assert not isinstance(mj, ContinuousPlant)
