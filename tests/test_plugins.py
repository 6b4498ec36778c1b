"""Extension from outside the package (docs/extending.md): part types registered through
:mod:`pvfc.registry`, validated like the built-ins, built and run by ``pvfc run``.

The acceptance test writes a module into a temporary folder (outside ``src/pvfc``) with
a toy controller, sensor suite, plant and reference, registers them, names them in a
scenario file and runs ``pvfc run`` in a subprocess with ``PVFC_PLUGINS``; the result's
arrays are then checked against what the toy parts imply, exactly.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from pvfc.registry import KINDS, PARTS, PartType, Registry
from pvfc.scenarios import schema as sc

#: the plugin: one module, four registrations (the example of docs/extending.md)
TOY_PARTS = '''
"""Toy parts for pvfc: a speed law without flywheel, biased ideal sensors, a slowed
minimal plant and a linear attractor field."""

from typing import Literal

import jax.numpy as jnp
import numpy as np

import pvfc
from pvfc.fields.base import FieldBase
from pvfc.registry import PARTS
from pvfc.scenarios import schema as sc


# -- the reference: V(x) = k (g - x), towards the goal g ----------------------------
class Attractor(FieldBase):
    def __init__(self, goal, gain):
        self.goal, self.gain = np.asarray(goal, dtype=float), float(gain)

    def __call__(self, x):
        return self.gain * (jnp.asarray(self.goal) - x)

    def contour_distance(self, x):
        return jnp.linalg.norm(x - jnp.asarray(self.goal))

    def bounds(self):
        return self.goal - 1.0, self.goal + 1.0


class AttractorSpec(sc.FieldSpecBase):
    type: Literal["attractor"] = "attractor"
    goal: tuple[float, float] = (0.0, 0.0)
    gain: float = 0.5


pvfc.register_reference("attractor", AttractorSpec, lambda f: Attractor(f.goal, f.gain))


# -- the controller: both wheels u = K (v - zeta1_hat), no flywheel -------------------
class SpeedLaw:
    def __init__(self, reference, n, speed, gain):
        self.reference, self.n = reference, n
        self._defaults = {"speed": jnp.asarray(speed), "gain": jnp.asarray(gain)}

    def params(self):
        return self._defaults

    def phi_offset(self, params):
        return jnp.asarray(0.0)

    def init(self, params, twist0):
        return ()

    def law(self, params, state, meas, t):
        tau = params["gain"] * (params["speed"] - meas.eta[:, 0])
        zero = jnp.zeros(self.n)
        return jnp.stack([tau, tau], axis=1), state, {"energy": zero, "flywheel_velocity": zero}

    def step(self, params, state, meas, t):
        u, _, log = self.law(params, state, meas, t)
        return state, u, log

    def energy_levels(self, params):
        return None

    def margin_inputs(self, params):
        return {"mu": 1.0, "Kp": None, "Kd": 0.0}

    def log_layout(self):
        return {"energy": (self.n,), "flywheel_velocity": (self.n,)}


class SpeedLawSpec(sc.ControllerSpecBase):
    type: Literal["speed_law"] = "speed_law"
    speed: float = 0.1
    gain: float = 2.0


def build_speed_law(s, ctx):
    c = s.controller
    return SpeedLaw(ctx["reference"], len(ctx["robots"]), c.speed, c.gain)


pvfc.register_controller("speed_law", SpeedLawSpec, build_speed_law)


# -- the sensors: the built-in suite's ideal sensing, the force offset by a bias -------
class Biased:
    def __init__(self, inner, bias):
        self._inner, self.bias = inner, jnp.asarray(bias, dtype=float)
        self.noisy = inner.noisy

    def params(self, robots):
        return self._inner.params(robots)

    def analog(self, params):
        return self._inner.analog(params)

    def margin_inputs(self, params):
        return self._inner.margin_inputs(params)

    def init(self, params, truth):
        return self._inner.init(params, truth)

    def log_layout(self):
        return self._inner.log_layout()

    def step(self, params, state, truth, analog_y, key):
        state, meas, log = self._inner.step(params, state, truth, analog_y, key)
        force = meas.force + self.bias
        return state, meas._replace(force=force), {**log, "force_meas": force}


class BiasedSpec(sc.SensorsSpecBase):
    type: Literal["biased"] = "biased"
    bias: tuple[float, float] = (0.0, 0.0)


def build_biased(s, ctx):
    ideal = sc.SensorsSpec(force={"filter": "ideal"}, observer={"type": "exact"},
                           dead_reckoning=False)
    suite = PARTS.part("sensors", "suite").builder()(s.model_copy(update={"sensors": ideal}), ctx)
    return Biased(suite, s.sensors.bias)


pvfc.register_sensor("biased", BiasedSpec, build_biased)


# -- the plant: the minimal plant with the torques scaled (a gearbox's efficiency) -----
class Geared:
    def __init__(self, inner, efficiency):
        self._inner, self.n, self.efficiency = inner, inner.n, float(efficiency)

    def params(self):
        return self._inner.params()

    def init(self, params, initial):
        return self._inner.init(params, initial)

    def step(self, params, state, u, t, period, wrench=None, analog=None):
        return self._inner.step(params, state, self.efficiency * u, t, period, wrench, analog)

    def truth(self, params, state):
        return self._inner.truth(params, state)

    def log_layout(self):
        return self._inner.log_layout()

    def signals(self, params, row):
        return self._inner.signals(params, row)


class GearedSpec(sc.PlantSpecBase):
    type: Literal["geared"] = "geared"
    efficiency: float = 1.0


def build_geared(s, ctx):
    inner = PARTS.part("plant", "minimal").builder()(s, ctx)
    return Geared(inner, s.plant.efficiency)


pvfc.register_plant("geared", GearedSpec, build_geared, traced=True)
'''

SCENARIO = """\
name: toy
controller: {type: speed_law, speed: 0.05, gain: 3.0}
sensors: {type: biased, bias: [0.25, -0.125]}
plant: {type: geared, efficiency: 1.0}
field: {type: attractor, goal: [0.5, 0.25], gain: 0.4}
initial: {object: {x: 1.3, y: 0.0, phi: 0.0}}
duration: 0.2
"""


def _env(folder) -> dict:
    path = os.pathsep.join([str(folder), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path, "PVFC_PLUGINS": "toy_parts"}


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory):
    """``pvfc run toy.yaml`` with the toy parts, in a subprocess: the result file."""
    folder = tmp_path_factory.mktemp("plugin")
    (folder / "toy_parts.py").write_text(TOY_PARTS, encoding="utf-8")
    (folder / "toy.yaml").write_text(SCENARIO, encoding="utf-8")
    out = folder / "out"
    r = subprocess.run(
        [sys.executable, "-m", "pvfc", "run", str(folder / "toy.yaml"), "--out", str(out),
         "--no-figures"],
        capture_output=True, text=True, env=_env(folder), cwd=folder, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return folder, out


def test_toy_parts_run_through_pvfc_run_and_give_the_arrays_they_imply(toy_run):
    """The bias appears in the measured force exactly; the torques are the toy law of
    the measured (ideal: true) forward speed; no flywheel; the field at the object is
    the attractor's ``k (g − x_o)``; the embedded scenario names the toy types."""
    import xarray as xr

    folder, out = toy_run
    with xr.open_dataset(out / "result.nc", engine="h5netcdf") as ds:
        d = {k: np.asarray(v.values) for k, v in ds.data_vars.items()}
        text = ds.attrs["scenario"]
    n = d["robot_x"].shape[1]
    assert n == 2 and len(d["robot_x"]) == 100
    bias = np.array([0.25, -0.125])
    ideal = subprocess.run(  # the same scenario with the built-in suite's ideal sensing
        [sys.executable, "-c", textwrap.dedent(f"""
            import numpy as np, pvfc
            s = pvfc.load_scenario({str(folder / "toy.yaml")!r}, "sensors.bias=[0, 0]")
            r = pvfc.simulate(s)
            np.savez({str(folder / "unbiased.npz")!r}, fx=r["force_meas_x"],
                     fy=r["force_meas_y"], x=r["object_x"])
        """)],
        capture_output=True, text=True, env=_env(folder), cwd=folder, timeout=600,
    )  # fmt: skip
    assert ideal.returncode == 0, ideal.stderr[-3000:]
    # the law ignores the force: the same motion with and without the bias, whose
    # reading is the unbiased one plus the bias, bit for bit
    unbiased = np.load(folder / "unbiased.npz")
    np.testing.assert_array_equal(d["object_x"], unbiased["x"])
    np.testing.assert_array_equal(d["force_meas_x"], unbiased["fx"] + bias[0])
    np.testing.assert_array_equal(d["force_meas_y"], unbiased["fy"] + bias[1])
    # ideal sensing: the true force of the period before (to rounding: the robot frame
    # and back)
    np.testing.assert_allclose(unbiased["fx"][1:], d["force_x"][:-1], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(unbiased["fy"][1:], d["force_y"][:-1], rtol=1e-14, atol=1e-15)
    # the law: u_R = u_L = K (v − ζ1), ζ1 measured exactly (ideal encoders)
    want = 3.0 * (0.05 - d["robot_zeta1"])
    np.testing.assert_allclose(d["torque_right"], want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(d["torque_left"], d["torque_right"])
    assert not np.any(d["energy"]) and not np.any(d["flywheel_velocity"])
    # the reference: V(x_o) = k (g − x_o) at the true object centre
    np.testing.assert_allclose(d["field_vx"], 0.4 * (0.5 - d["object_x"]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(d["field_vy"], 0.4 * (0.25 - d["object_y"]), rtol=0, atol=1e-12)
    for key in ("type: speed_law", "type: biased", "type: geared", "type: attractor"):
        assert key in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok"


def test_the_plant_part_is_the_toys(toy_run, tmp_path):
    """The plant is the toy's: a gear efficiency of 0 leaves the robots at rest (zero
    torque reaches the wheels) while the law still commands ``K v``."""
    folder, _ = toy_run
    code = textwrap.dedent(f"""
        import numpy as np, pvfc
        s = pvfc.load_scenario({str(folder / "toy.yaml")!r}, "plant.efficiency=0.0")
        r = pvfc.simulate(s)
        print(float(np.max(np.abs(r["robot_zeta1"]))), float(r["torque_right"][0, 0]))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=_env(folder), cwd=folder, timeout=600)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    speed, torque = map(float, r.stdout.split()[-2:])
    assert speed == 0.0 and torque == pytest.approx(3.0 * 0.05, abs=1e-15)


def test_a_plant_type_compiles_its_model_in_unless_it_declares_it_traced():
    """``structure_key`` keeps the robots, payload and start of a plant that does not
    declare ``traced`` (an engine's model), and leaves them to the parameters of one
    that does: the capability, not the type's name, decides (in a fresh process: this
    one's registry is left alone)."""
    code = textwrap.dedent("""
        from typing import Literal
        import pvfc
        from pvfc.scenarios import schema as sc
        from pvfc.scenarios.build import structure_of

        class EngineSpec(sc.PlantSpecBase):
            type: Literal["engine"] = "engine"

        pvfc.register_plant("engine", EngineSpec, print)
        pvfc.register_plant("jax_plant", type("JaxSpec", (sc.PlantSpecBase,), {
            "__annotations__": {"type": Literal["jax_plant"]}, "type": "jax_plant"}),
            print, traced=True)
        for plant in ("minimal", "mujoco", "engine", "jax_plant"):
            s = pvfc.load_scenario("paper", f"plant.type={plant}")
            print(plant, "payload" in structure_of(s))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    got = dict(line.split() for line in r.stdout.strip().splitlines())
    assert got == {"minimal": "False", "mujoco": "True", "engine": "True", "jax_plant": "False"}


def test_a_registered_section_is_as_strict_as_a_built_in_one(tmp_path):
    """Unknown keys of a plugin's section are refused with a did-you-mean hint; an
    unknown type names the registered ones; the JSON schema lists the plugin's type."""
    (tmp_path / "toy_parts.py").write_text(TOY_PARTS, encoding="utf-8")
    code = textwrap.dedent("""
        import json, pvfc
        from pvfc.scenarios.load import ScenarioError
        from pvfc.scenarios.schema import Scenario
        for sets in (["controller.type=speed_law", "controller.sped=1"],
                     ["sensors.type=biased", "sensors.bias=[1, 2, 3]"],
                     ["controller.type=speed_lwa"]):
            try:
                pvfc.load_scenario("paper", *sets)
            except ScenarioError as e:
                print(json.dumps(str(e)))
        schema = json.dumps(Scenario.model_json_schema())
        print("SpeedLawSpec" in schema, "BiasedSpec" in schema, "GearedSpec" in schema)
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=_env(tmp_path), cwd=tmp_path, timeout=300)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    lines = r.stdout.strip().splitlines()
    assert "controller.sped: unknown key 'sped'; did you mean 'speed'?" in json.loads(lines[0])
    assert "sensors.bias" in json.loads(lines[1])
    assert "speed_law" in json.loads(lines[2]) and "decentralized" in json.loads(lines[2])
    assert lines[3] == "True True True"


def test_the_built_in_types_are_registered_through_the_same_api():
    """Every built-in type is in the registry with a builder that resolves, and the
    schema's static unions are exactly the registered configs (a plugin's
    registration rebuilds them to these plus its own)."""
    want = {
        "controller": {"decentralized", "centralized", "tracking"},
        "sensors": {"suite"},
        "plant": {"minimal", "mujoco"},
        "reference": {"circle", "ellipse", "path", "line", "point", "figure_eight", "obstacles"},
    }
    for kind in KINDS:
        assert want[kind] <= set(PARTS.names(kind))
        for part in PARTS.types(kind):
            if part.name in want[kind]:
                assert callable(part.builder())
    for kind, key in (("controller", "controller"), ("reference", "field")):
        built_in = {p.config for p in PARTS.types(kind) if p.name in want[kind]}
        members = set(sc.Scenario.model_fields[key].annotation.__args__)
        assert members >= built_in
    capabilities = {p.name: (p.passive, p.paced) for p in PARTS.types("controller")}
    assert capabilities["decentralized"] == (True, True)
    assert capabilities["centralized"] == (True, False)
    assert capabilities["tracking"] == (False, False)
    assert PARTS.part("plant", "minimal").traced and not PARTS.part("plant", "mujoco").traced
    assert not PARTS.part("reference", "obstacles").modulable


def test_a_registration_is_checked_and_undone_when_refused():
    """A fresh :class:`Registry` (the process's one is left alone): a config without the
    ``type`` literal, a duplicate name, a listener's refusal (undone)."""
    from typing import Literal

    reg = Registry()

    class Spec(sc.ControllerSpecBase):
        type: Literal["mine"] = "mine"

    with pytest.raises(ValueError, match="type: Literal"):
        reg.register(PartType("controller", "other", Spec, lambda s, c: None))
    reg.register(PartType("controller", "mine", Spec, lambda s, c: None))
    with pytest.raises(ValueError, match="registered already"):
        reg.register(PartType("controller", "mine", Spec, lambda s, c: None))

    def refuse(part):
        raise TypeError("no")

    reg.subscribe(refuse)
    with pytest.raises(TypeError, match="no"):
        reg.register(PartType("controller", "mine", Spec, print), replace=True)
    assert reg.part("controller", "mine").build is not print
    with pytest.raises(KeyError, match="registered: mine"):
        reg.part("controller", "yours")


def test_an_entry_point_registers_the_parts_without_the_variable(tmp_path):
    """An installed distribution whose metadata declares ``[pvfc.parts]`` (here a
    ``.dist-info`` folder on the path) is loaded before the first scenario is read:
    ``pvfc validate`` accepts the toy types with no ``PVFC_PLUGINS``; without the entry
    point the same file is refused, naming the registered types."""
    (tmp_path / "toy_parts.py").write_text(TOY_PARTS, encoding="utf-8")
    (tmp_path / "toy.yaml").write_text(SCENARIO, encoding="utf-8")
    env = {k: v for k, v in _env(tmp_path).items() if k != "PVFC_PLUGINS"}
    cmd = [sys.executable, "-m", "pvfc", "validate", str(tmp_path / "toy.yaml")]
    refused = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert refused.returncode != 0 and "speed_law" in refused.stdout + refused.stderr
    info = tmp_path / "toy_parts-1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-parts\nVersion: 1.0\n")
    (info / "entry_points.txt").write_text("[pvfc.parts]\ntoy = toy_parts\n")
    ok = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert ok.returncode == 0, ok.stdout[-2000:] + ok.stderr[-2000:]


def test_no_module_branches_on_a_part_types_name():
    """No comparison of ``controller.type``, ``sensors.type`` or ``plant.type`` with a
    type's name anywhere in the package (an AST scan): what differs between types is a
    capability of the registry or a method of the part or of its section."""
    import ast
    import pathlib

    import pvfc

    def is_type_of_part(node) -> bool:
        return (
            isinstance(node, ast.Attribute) and node.attr == "type"
            and isinstance(node.value, ast.Attribute)
            and node.value.attr in ("controller", "sensors", "plant")
        )  # fmt: skip

    def is_name(node) -> bool:
        if isinstance(node, ast.Tuple | ast.List | ast.Set):
            return any(is_name(e) for e in node.elts)
        return isinstance(node, ast.Constant) and isinstance(node.value, str)

    bad = []
    src = pathlib.Path(pvfc.__file__).parent
    for path in sorted(src.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Compare):
                sides = [node.left, *node.comparators]
                if any(map(is_type_of_part, sides)) and any(map(is_name, sides)):
                    bad.append(f"{path.relative_to(src)}:{node.lineno}")
    assert not bad, bad
