"""Traced parameters compute the numbers of the same values compiled in (issue 27).

A value that became a traced leaf must not move a run: the force filter's bandwidth
(XLA folded a constant ``ω_f`` into the integrator's step coefficient; the rate keeps
that product, :class:`pvfc.sensors.force.FilterRate`) and the observer's matrices
(SciPy's ``expm`` where the poles are known, read by the loop as parameters;
:func:`pvfc.sensors.observer.observer_matrices` where a tuning sets the poles).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from pvfc.integrators import RK4
from pvfc.scenarios.build import build
from pvfc.sensors import observer as ob
from pvfc.sensors.force import FilterRate, filter_rate, to_robot_frame
from pvfc.sensors.suite import SensorSuite
from pvfc.sim.loop import ClosedLoop


@dataclasses.dataclass(frozen=True)
class CompiledIn(SensorSuite):
    """The suite with its bandwidth and its observer's matrices constants of the
    program, as before issue 27 (``ω_f (λ − y)`` formed first, the matrices SciPy's)."""

    def analog(self, params):
        bw = self.force_bandwidth

        def rate(y, truth):
            return bw * (jax.vmap(to_robot_frame)(truth.robot_pose[:, 2], truth.joint_force) - y)

        return rate

    def step(self, params, state, truth, analog_y, key):
        poles = np.asarray(self.observer.poles)
        const = ob.ObserverMatrices(poles, _scipy_arrays(poles, self.period))
        params = dataclasses.replace(params, observer_poles=poles, observer_matrices=const)
        return super().step(params, state, truth, analog_y, key)


def _scipy_arrays(poles, T):
    """``(L, Φ, Γ0, Γ1)`` in NumPy: the blocks of SciPy's ``exp(M T)`` of the
    observer's augmented system."""
    import scipy.linalg

    p1, p2 = poles
    L = np.array([-(p1 + p2), p1 * p2])
    F = np.array([[-L[0], 1.0], [-L[1], 0.0]])
    M = np.zeros((4, 4))
    M[:2, :2] = F
    M[:2, 2] = F @ L
    M[2, 3] = 1.0 / T
    X = scipy.linalg.expm(M * T)
    return L, X[:2, :2], X[:2, 2], X[:2, 3]


@pytest.fixture(scope="module")
def paper():
    pvfc.configure()
    return build(pvfc.load_scenario("paper", duration=0.3)).loop


@pytest.mark.slow  # two compilations of the paper loop: 40-140 s on a loaded 2-core machine
def test_traced_sensor_values_give_the_compiled_in_bits(paper):
    """The paper loop (filter 10/(s+10), observer poles −50) with its sensor values as
    traced leaves against the same loop with them compiled in: 150 periods, every
    logged array identical bit for bit (that the values reach the program:
    tests/test_sim.py::test_batch_varies_the_sensors_numbers)."""
    s = paper.sensors
    fields = {f.name: getattr(s, f.name) for f in dataclasses.fields(SensorSuite)}
    old = ClosedLoop(
        paper.plant, CompiledIn(**fields), paper.controller, paper.timing, paper.initial,
        environment=paper.environment, params=paper.params(),
    )  # fmt: skip
    a, b = paper.run(), old.run()
    assert a.data.keys() == b.data.keys()
    moved = [
        k for k in a.data if np.asarray(a.data[k]).tobytes() != np.asarray(b.data[k]).tobytes()
    ]
    assert moved == []


def test_filter_rate_multiplies_the_step_coefficient_first():
    """``c · FilterRate`` is ``(c ω_f) e``: one RK4 step of the filter with a traced
    ``ω_f`` equals the step with ``ω_f`` a constant of the program, bit for bit, and the
    rate's value is ``ω_f e``."""
    y0 = jnp.array([[0.3, -0.2], [1.7, 0.4]])
    lam = jnp.array([[1.0, 2.0], [-0.7, 3.1]])
    h = 0.001

    def step(bw, y):
        return RK4.step(lambda t, yy: filter_rate(bw, yy, lam), 0.0, y, h)

    traced = jax.jit(step)(10.0, y0)
    const = jax.jit(lambda y: RK4.step(lambda t, yy: 10.0 * (lam - yy), 0.0, y, h))(y0)
    assert np.asarray(traced).tobytes() == np.asarray(const).tobytes()
    r = filter_rate(10.0, y0, lam)
    assert isinstance(r, FilterRate)
    np.testing.assert_array_equal(r.value, 10.0 * (lam - y0))
    np.testing.assert_array_equal(np.asarray(r), 10.0 * (lam - y0))
    # the rate is linear in ω_f: d y(h)/d ω_f through the step, against the exact
    # solution y(h) = λ + (y0 − λ) e^{−ω_f h} (RK4's error O(h⁵) is far below the tolerance)
    g = jax.jacfwd(lambda w: step(w, y0))(10.0)
    np.testing.assert_allclose(g, -(y0 - lam) * h * np.exp(-10.0 * h), rtol=1e-9)


@pytest.mark.parametrize("poles", [(-50.0, -50.0), (-30.0, -70.0)])
def test_retuned_matrices_are_scipys_at_their_poles_and_the_closed_forms_elsewhere(poles):
    """At the poles SciPy's matrices were computed for, :func:`observer_matrices` of
    traced poles is SciPy's ``expm`` bit for bit with the closed form's derivative; at
    other poles it is the closed form (no matrix left over from other poles)."""
    T = 0.002
    e = ob.expm_matrices(poles, T)
    p = jnp.asarray(poles)

    def arrays(q):
        return ob.observer_matrices(q, T, e).arrays

    for a, b in zip(jax.jit(arrays)(p), e.arrays, strict=True):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    for a, b in zip(e.arrays, ob.observer_arrays(p, T), strict=True):  # agree to rounding
        np.testing.assert_allclose(a, b, rtol=0, atol=5e-14 * (1 + np.abs(b).max()))
    # elsewhere the closed form (to its rounding in another program: Γ1 cancels ~1.5
    # digits, tests/test_sensors.py), far from the matrices of the poles ``e`` is of
    moved = p + jnp.asarray([-1.0, 2.0])
    for a, b, old in zip(jax.jit(arrays)(moved), ob.observer_arrays(moved, T), e.arrays,
                         strict=True):  # fmt: skip
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.abs(b).max())
        assert np.abs(np.asarray(a) - np.asarray(old)).max() > 1e-6 * np.abs(old).max()
    jac = jax.jacfwd(arrays)(p)
    ref = jax.jacfwd(lambda q: ob.observer_arrays(q, T))(p)
    for a, b in zip(jac, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * (1 + np.abs(b).max()))
        assert np.any(np.asarray(b) != 0)


def test_expm_matrices_are_the_augmented_exponential():
    """``expm_matrices`` are the blocks of ``exp(M T)`` of the observer's augmented
    system (the definition in :func:`pvfc.sensors.observer.discretisation`), and ``L``
    the gains of the poles."""
    T, poles = 0.002, (-40.0, -55.0)
    got = ob.expm_matrices(poles, T).arrays
    for a, b in zip(got, _scipy_arrays(poles, T), strict=True):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    np.testing.assert_array_equal(got[0], ob.PhiObserver(poles, T).gains)


#: a task part from outside the package: an attractor field whose orientation
#: reference is a fixed heading of its own section (pvfc.register_reference's ``part``)
HEADING_PARTS = '''
from typing import Literal

import jax.numpy as jnp
import numpy as np

import pvfc
from pvfc.fields.base import FieldBase
from pvfc.fields.reference import FieldReference
from pvfc.scenarios import schema as sc


class Attractor(FieldBase):
    def __init__(self, goal, gain):
        self.goal, self.gain = np.asarray(goal, dtype=float), float(gain)

    def __call__(self, x):
        return self.gain * (jnp.asarray(self.goal) - x)

    def contour_distance(self, x):
        return jnp.linalg.norm(x - jnp.asarray(self.goal))

    def bounds(self):
        return self.goal - 1.0, self.goal + 1.0


class Heading(FieldReference):
    """phi_d = the section's heading + phi_off, at rest."""

    def __init__(self, field, heading):
        super().__init__(field, "constant", field.goal)
        self.heading = float(heading)

    def orientation(self, params, state, accel, xo, xo_dot, V, dV, phi, phi_off):
        zero = jnp.zeros(())
        return jnp.asarray(self.heading) + phi_off, zero, zero

    def orientation_along(self, xo, v, phi, phi_off):
        return jnp.asarray(self.heading) + phi_off, jnp.zeros(())

    def start_orientation(self, xo, phi_off):
        return self.heading + float(phi_off)


class HeadingSpec(sc.FieldSpecBase):
    type: Literal["heading_goal"] = "heading_goal"
    goal: tuple[float, float] = (0.0, 0.0)
    gain: float = 0.5
    heading: float = 0.0


pvfc.register_reference(
    "heading_goal", HeadingSpec, lambda f: Attractor(f.goal, f.gain),
    part=lambda s, field, orientation: Heading(field, s.field.heading),
)
'''


def test_a_registered_reference_type_builds_the_whole_task_part(tmp_path, monkeypatch):
    """``register_reference(..., part=...)`` from a module outside ``src/pvfc``: the
    scenario's task is the module's own part (its field and its orientation reference,
    a heading of its section), the loop runs it, and the logged ``phi_desired`` is that
    heading exactly while the rod turns from 0 towards it."""
    import sys

    (tmp_path / "heading_parts.py").write_text(HEADING_PARTS, encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "heading_parts", raising=False)
    import heading_parts

    s = pvfc.load_scenario(
        "paper", "field={type: heading_goal, goal: [0.8, 0.2], gain: 0.4, heading: 0.3}",
        "initial.object={x: 1.0, y: 0.0, phi: 0.0}", duration=1.0,
    )  # fmt: skip
    loop = build(s).loop
    assert type(loop.controller.reference) is heading_parts.Heading
    r = pvfc.simulate(s, check=False)
    assert r.status == "ok"
    np.testing.assert_array_equal(r["phi_desired"], np.full(len(r.time), 0.3))
    err = np.abs(np.asarray(r["object_phi"]) - 0.3)
    assert err[0] == pytest.approx(0.3, abs=1e-12) and err[-1] < 0.5 * err[0]
    np.testing.assert_allclose(
        r["field_vx"], 0.4 * (0.8 - np.asarray(r["object_x"])), rtol=0, atol=1e-12
    )


def test_tuning_varies_the_robots_and_the_payload_mass():
    """``pvfc tune``'s parameters over every robot's body mass and the payload's mass
    (issue 27): at the scenario's values the loop's parameters bit for bit; the belief
    follows the plant where the scenario has none of its own (``c_i = μ + ρ_i m``, the
    rod's inertia ``m (2l)²/12``); the gradient: the slow test below."""
    from pvfc.analysis import tunable as tn

    b = build(pvfc.load_scenario("paper", duration=0.2))
    keys = ["robots.overrides.m_b", "payload.mass"]
    tuning = tn.Tuning(b, keys)
    x0 = jnp.asarray([t.value for t in tuning.tunables])
    assert [t.value for t in tuning.tunables] == [b.robots[0].m_b, b.believed_payload.mass]
    p0, p = b.loop.params(), tuning.params(x0)
    assert jax.tree.structure(p) == jax.tree.structure(p0)
    for a, c in zip(jax.tree.leaves(p), jax.tree.leaves(p0), strict=True):
        assert np.asarray(a).tobytes() == np.asarray(c).tobytes()
    moved = tuning.params(x0 * jnp.asarray([1.5, 2.0]))
    np.testing.assert_array_equal(moved.plant.robots.m_b, 1.5 * p0.plant.robots.m_b)
    np.testing.assert_array_equal(moved.controller.robot.m_b, 1.5 * p0.controller.robot.m_b)
    assert float(moved.plant.payload.mass) == 2.0 * float(p0.plant.payload.mass)
    half = b.scenario.payload.half_length  # the rod's inertia follows its mass
    assert float(moved.plant.payload.inertia) == pytest.approx(
        2.0 * float(p0.plant.payload.mass) * (2 * half) ** 2 / 12, rel=1e-15
    )
    rho = np.asarray(b.scenario.controller.rho)
    mu = b.scenario.controller.mu
    np.testing.assert_allclose(moved.controller.c, mu + rho * 2.0 * float(p0.plant.payload.mass))


@pytest.mark.slow  # forward-mode Jacobian of 100 periods: 60-170 s on a loaded 2-core machine
def test_tuning_gradient_over_the_robots_and_the_payload_mass():
    """d J / d(m_b, m) through 100 periods of the sampled loop (plant, filters,
    observer, flywheels) by forward mode, against central differences (relative 1e-5)."""
    from gradient_check import assert_gradient_is_central_differences
    from pvfc.analysis import tunable as tn

    b = build(pvfc.load_scenario("paper", duration=0.2))
    tuning = tn.Tuning(b, ["robots.overrides.m_b", "payload.mass"])
    x0 = jnp.asarray([t.value for t in tuning.tunables])
    assert_gradient_is_central_differences(b, tuning, x0, start=20)


def test_tuning_refuses_robots_that_differ():
    s = pvfc.load_scenario(
        "paper", "robots.each=[{m_b: 20.0}, {m_b: 30.0}]", duration=0.1
    )  # fmt: skip
    from pvfc.analysis import tunable as tn

    with pytest.raises(ValueError, match="every robot's value"):
        tn.Tuning(build(s), ["robots.overrides.m_b"])
