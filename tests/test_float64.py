"""float64 wherever a user calls in (issue 27 item 6), each in a fresh process that never
calls ``pvfc.configure()``: every public entry point configures on first use
(:func:`pvfc.runtime.ensure_x64`), float32 inputs are promoted, a process that turned
float64 off gets an error instead of a float32 result, and the README's general-PVFC
example, run exactly as printed, conserves the energy to rounding."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

#: the child's start: JAX imported and an input array made (float32: x64 is still off),
#: pvfc imported, nothing configured yet
_HEAD = """
import json, sys
import jax, jax.numpy as jnp, numpy as np
x32 = jnp.array([0.9, 0.4])
z32 = jnp.array([0.9, 0.4, 0.3])
assert x32.dtype == jnp.float32 and not jax.config.jax_enable_x64
import pvfc
from pvfc import runtime
assert not runtime._STATE and not jax.config.jax_enable_x64
"""

#: the child's end: the dtypes of everything in ``out`` and the values in ``check``
_TAIL = """
dtypes = sorted({str(leaf.dtype) for leaf in jax.tree.leaves(out)})
print(json.dumps({"x64": bool(jax.config.jax_enable_x64), "dtypes": dtypes,
                  "check": {k: float(v) for k, v in check.items()}}))
"""


def _env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "PVFC_XLA"))}
    return env


def _fresh(body: str, tmp_path: Path) -> dict:
    """Run ``body`` in a new interpreter between :data:`_HEAD` and :data:`_TAIL`."""
    code = _HEAD + textwrap.dedent(body) + "\ncheck = globals().get('check', {})\n" + _TAIL
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
        env=_env(), timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


_POINT_MASS = """
from pvfc.core import PVFC, point_mass
from pvfc.fields import CircleField
ctrl = PVFC(point_mass(2.0), CircleField(center=(0.0, 0.0), radius=1.0, speed=0.3), energy=1.0)
"""

#: entry point -> the child's body (``out``: arrays whose dtype is checked, every one
#: computed from float32 inputs; ``check``: values that float32 would miss)
ENTRY_POINTS = {
    "core.simulate": _POINT_MASS
    + """
from pvfc.core import simulate
r = simulate(ctrl, x32, jnp.zeros(2, jnp.float32), duration=1.0, dt=1e-3)
out = [r.q, r.qdot, r.flywheel_velocity, r.energy, r.alpha, r.external_work]
check = {"drift": np.max(np.abs(r.energy - r.energy[0])) / r.energy[0]}
""",
    "PVFC": _POINT_MASS
    + """
qF = jnp.float32(0.5)
tau, tauF = ctrl.torque(x32, 0.1 * x32, qF)
qbar = jnp.concatenate([0.1 * x32, qF[None]])
out = [tau, tauF, ctrl.augmented_torque(x32, qbar), *ctrl.augmented_terms(x32, qbar),
       ctrl.augmented_field(x32), ctrl.augmented_mass(x32), ctrl.field_energy(x32),
       ctrl.flywheel_field(x32), ctrl.total_energy(x32, x32, qF), ctrl.alpha(x32, x32, qF),
       ctrl.initial_flywheel_velocity(x32, 0.1 * x32)]
check = {"passive": float(qbar @ ctrl.augmented_torque(x32, qbar))}  # P1: q̄̇ᵀτ̄ = 0
""",
    "MechanicalSystem": """
from pvfc.core import two_link_arm
system, fk = two_link_arm()
out = [system.acceleration(x32, x32, x32), system.coriolis(x32, x32), fk(x32),
       system.kinetic_energy(x32, x32), system.mass_matrix_dot(x32, x32)]
S = system.mass_matrix_dot(x32, x32) - 2.0 * system.coriolis(x32, x32)
check = {"skew": float(jnp.max(jnp.abs(S + S.T)))}  # Ṁ − 2C skew
""",
    "self_paced": """
from pvfc.core import figure_eight, point_mass, self_paced
path = figure_eight()
system, field = self_paced(point_mass(), path)
out = [path(jnp.float32(0.3)), field(z32), field.jacobian(z32), field.path_error(z32),
       system.mass_matrix(z32)]
""",
    "CircleField": """
from pvfc.fields import CircleField
f = CircleField(center=(0.0, 0.0), radius=1.0, speed=0.3)
out = [f(x32), f.jacobian(x32), *f.value_and_jacobian(x32)]
check = {"jacobian": float(jnp.max(jnp.abs(f.jacobian(x32) - jax.jacfwd(f)(x32))))}
""",
    "FunctionField": """
from pvfc.fields import FunctionField, as_field
f = FunctionField(lambda x: jnp.stack([-x[1], x[0]]) / 3.0)
out = [f(x32), f.jacobian(x32), as_field(lambda x: -x)(x32)]
check = {"third": float(f(x32)[1]) - float(np.float32(0.9)) / 3.0}
""",
    "LevelSetField": """
from pvfc.fields import ellipse_field
f = ellipse_field(center=(0.0, 0.0), semi_axes=(1.2, 0.8), speed=0.2)
out = [f(x32), f.jacobian(x32)]
""",
    "paths": """
from pvfc.fields import LineField, PathField, PointField
fields = [LineField(point=(0.0, 0.0), angle=0.3), PointField(goal=(1.0, 1.0)),
          PathField([(0.0, 0.0), (1.0, 0.5), (2.0, 0.0)])]
out = [g for f in fields for g in f.value_and_jacobian(x32)]
""",
    "obstacles": """
from pvfc.fields import CircleField, ObstacleField, box_obstacle, circle_obstacle
obstacles = [circle_obstacle((1.5, 0.0), 0.2), box_obstacle((0.0, 1.5), (0.2, 0.1))]
f = ObstacleField(CircleField(center=(0.0, 0.0), radius=1.0, speed=0.2), obstacles)
out = [f(x32), f.jacobian(x32), obstacles[0].gamma(x32), obstacles[1].clearance(x32)]
""",
    "figure_eight_field": """
from pvfc.fields.selfpaced import figure_eight_field
f = figure_eight_field()
out = [f(z32), f.jacobian(z32)]
""",
    "check_field": """
from pvfc.fields import check_field
r = check_field(lambda x: x / 3.0, [(-1.0, 1.0), (-1.0, 1.0)], n=5)
out = []
check = {"max_speed": r.max_speed - np.sqrt(2.0) / 3.0}
""",
    "simulate": """
r = pvfc.simulate("paper", duration=0.2)
out = [np.asarray(r[k]) for k in ("object_x", "object_phi", "energy")]
""",
    "scenarios.run.simulate_scenario": """
from pvfc.scenarios.run import simulate_scenario
r1 = simulate_scenario("paper", duration=0.2)
r2 = simulate_scenario("paper", duration=0.2)  # the first build's loop, reused
out = [np.asarray(r[k]) for r in (r1, r2) for k in ("object_x", "object_phi", "energy")]
check = {"rerun": max(float(np.max(np.abs(np.asarray(r1[k]) - np.asarray(r2[k]))))
                      for k in ("object_x", "object_phi", "energy"))}
""",
    "simulate_batch": """
b = pvfc.simulate_batch(pvfc.load_scenario("paper", duration=0.2), {"payload.mass": [2.0, 2.5]})
out = [np.asarray(r[k]) for r in b.results for k in ("object_x", "energy")]
""",
}

#: what float64 computes and float32 cannot: the entry point's ``check`` values are at
#: most this (float32's rounding is 6e-8 relative)
TOLERANCE = {"drift": 1e-12, "passive": 1e-15, "skew": 1e-15, "jacobian": 1e-15,
             "third": 1e-15, "max_speed": 1e-15, "rerun": 0.0}  # fmt: skip


@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
def test_each_entry_point_computes_in_float64_without_configure(entry, tmp_path):
    """The first pvfc call of a fresh process, with inputs made as float32 before it:
    JAX runs in float64 afterwards, every output is float64, and the values float32
    would round (energy drift, P1's q̄̇ᵀτ̄ = 0, Ṁ − 2C skew, …) hold to float64's
    rounding. Measured: drift 2.7e-14 over 1 s,
    q̄̇ᵀτ̄ 3.8e-17, Ṁ − 2C skew to 5.6e-17 (float32 rounds at 6e-8)."""
    got = _fresh(ENTRY_POINTS[entry], tmp_path)
    assert got["x64"]
    assert got["dtypes"] in ([], ["float64"]), got["dtypes"]
    for name, value in got["check"].items():
        assert abs(value) <= TOLERANCE[name], (name, value)


def test_the_analysis_configures_on_first_use(tmp_path):
    """``pvfc.analysis.analyze`` configures before anything else: here it refuses a
    tracking controller, with float64 switched on. The full analysis in a fresh process
    (55 s on 2 busy cores) is left to tests/test_analysis.py."""
    body = """
    from pvfc.analysis import AnalysisError, analyze
    try:
        analyze("paper", "controller.type=tracking")
    except AnalysisError:
        pass
    out = []
    """
    assert _fresh(body, tmp_path)["x64"]


@pytest.mark.slow
def test_a_study_in_a_fresh_process_computes_in_float64(tmp_path):
    """A fresh process's sweep (its chunks configure: :func:`pvfc.study.run.run_chunk`)
    gives the metrics a float64 run of the variant gives (52 s here): to 1e-14, not bit
    for bit, since a batch lane's sines and cosines are the vectorised ones (within 1 ulp
    of glibc's, :func:`pvfc.scenarios.batch.vector_sin`; measured 1.5e-16 rad in the
    orientation error's rms); a float32 lane would be ~1e-7 off."""
    study = {"name": "tiny", "base": "paper", "set": {"duration": 0.2, "metrics.last": 0.2},
             "grid": {"controller.mu": [1.0, 1.5]}, "chunk_size": 2}  # fmt: skip
    body = f"""
    from pvfc.study import read_table, sweep
    sweep({study!r}, "study", workers=0)
    row = read_table("study").set_index("controller.mu").loc[1.5]
    r = pvfc.simulate(pvfc.load_scenario("paper", "controller.mu=1.5", "metrics.last=0.2",
                                         duration=0.2))
    out = []
    check = {{k: float(row[k]) - float(r.metrics[k])
             for k in ("contour_error_rms", "orientation_error_rms", "max_torque")}}
    """
    got = _fresh(body, tmp_path)
    assert got["x64"] and max(map(abs, got["check"].values())) <= 1e-14, got


def test_float64_switched_off_is_an_error_not_a_float32_result(tmp_path):
    code = (
        "import pvfc\npvfc.configure(x64=False, cache=False)\n"
        "from pvfc.fields import CircleField\nCircleField(center=(0, 0), radius=1.0, speed=0.2)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=_env(), timeout=300)  # fmt: skip
    assert proc.returncode == 1 and "pvfc needs float64" in proc.stderr, proc.stderr[-2000:]


def readme_core_example() -> str:
    """The README's general-PVFC code block (the one with ``from pvfc.core import``)."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    (block,) = [b for b in blocks if "from pvfc.core import" in b]
    return block


def test_the_readme_general_pvfc_example_conserves_energy_to_rounding(tmp_path):
    """Run exactly as printed (``python - <<'PY' … PY`` in a fresh process, no
    ``pvfc.configure()``), then its ``res`` read: the energy drift over the 20 s is
    ≤ 1e-10 (relative; measured 9.3e-13; at 3180d13 it ran in float32: 6.9e-5)."""
    code = readme_core_example() + (
        "\nimport json, numpy as np\n"
        "print(json.dumps({'drift': float(np.max(np.abs(res.energy - res.energy[0]))"
        " / res.energy[0]), 'dtype': str(res.energy.dtype)}))\n"
    )
    proc = subprocess.run([sys.executable, "-"], input=code, capture_output=True, text=True,
                          cwd=tmp_path, env=_env(), timeout=600)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["dtype"] == "float64" and got["drift"] <= 1e-10, got
    assert (tmp_path / "arm.png").stat().st_size > 0  # the example's own figure


def test_float32_inputs_are_promoted_not_rounded_again():
    """In this (configured) process: a float32 input is evaluated at exactly its value,
    in float64: the same bits as the float64 array of the same numbers."""
    import jax.numpy as jnp

    from pvfc.fields import CircleField
    from pvfc.fields.base import as_float64

    f = CircleField(center=(0.0, 0.0), radius=1.0, speed=0.3)
    x32 = np.array([0.9, 0.4], dtype=np.float32)
    x64 = jnp.asarray(x32.astype(np.float64))
    assert as_float64(x64) is x64  # float64 passes through untouched (compiled loops)
    np.testing.assert_array_equal(np.asarray(f(x32)), np.asarray(f(x64)))
    assert f(x32).dtype == jnp.float64 and f.jacobian(jnp.asarray(x32)).dtype == jnp.float64
