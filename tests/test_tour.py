"""The ``tour`` preset (issue 33, deliver 5): to the start, two laps of the circle, the
figure eight with the energy raised halfway (twice the speed), the goal — every change
from each robot's own clock and signals, the energy bookkept through every change."""

import numpy as np
import pytest

import pvfc
from conftest import IDEAL
from pvfc.fields.blend import BlendedReference
from pvfc.scenarios.build import build

START, GOAL = np.array([1.0, 0.0]), np.array([1.0, -1.2])
LAPS2 = 2 * 2 * np.pi * 1.0 / 0.2  # two laps of the circle at 0.2 m/s (s)
S0 = np.pi / 2  # the eight entered at its tip


def _identity(r) -> float:
    d = r.data
    res = d["energy"].sum(1) - d["energy_supply"].sum(1) - d["env_work"]
    return float(np.max(np.abs(res - res[0])))


def test_tour_is_a_blend_of_four_fields():
    """The preset builds the blended task: the point, the circle, the eight (the one
    self-paced path) and the goal; its schedule compiles to one weight column each."""
    built = build(pvfc.load_scenario("tour"))
    ref = built.reference
    assert isinstance(ref, BlendedReference) and len(ref.fields) == 4
    assert ref.path is ref.fields[2] and ref.path.s0 == pytest.approx(S0)
    sched = built.loop.controller.schedule
    assert sched.value.shape == (4, 6 + 4)
    np.testing.assert_array_equal(np.asarray(sched.kind), [1, 4, 2, 3])  # near, after, s, laps
    # the eight's tip is the circle's start, both heading -y there (a tangent hand-over)
    np.testing.assert_allclose(np.asarray(ref.path.curve(S0)), START, atol=1e-15)


def test_tour_reaches_the_start_and_switches_with_exact_bookkeeping():
    """The first 12 s with exact signals (continuous timing): the object reaches the
    start, the circle's blend fires there, the energy identity holds to 1e-9 J."""
    r = pvfc.simulate(pvfc.load_scenario("tour", *IDEAL, "duration=12", "metrics.window=[11,12]"))
    assert r.status == "ok"
    X = np.stack([r.data["object_x"], r.data["object_y"]], 1)
    assert np.min(np.linalg.norm(X - START, axis=1)) < 0.05
    assert _identity(r) < 1e-9  # J


@pytest.mark.long  # 150 s of continuous timing: minutes of wall time (pytest -m long)
def test_tour_acceptance():
    """Issue 33's acceptance with exact signals, continuous timing: the energy identity
    through every change to 1e-9 J; the object within 0.02 m of each active path after
    its convergence; stopped within 0.01 m of the goal."""
    built = build(pvfc.load_scenario("tour", *IDEAL))
    r = pvfc.simulate(built.scenario)
    assert r.status == "ok"
    assert _identity(r) < 1e-9  # J
    d, t = r.data, r.time
    X = np.stack([d["object_x"], d["object_y"]], 1)
    ref = built.reference
    t0 = t[np.argmax(np.linalg.norm(X - START, axis=1) < 0.05)]  # the circle's change
    circle = (t > t0 + 12.0) & (t < t0 + LAPS2)
    assert np.max(ref.contour_distances_of(1, X[circle])) < 0.02  # m
    s = d["pseudo_time"][:, 0]
    t_lap = t[np.argmax(s >= S0 + 2 * np.pi)]
    eight = (t > t0 + LAPS2 + 12.0) & (t < t_lap)
    assert np.max(ref.contour_distances_of(2, X[eight])) < 0.02  # m
    assert np.linalg.norm(X[-1] - GOAL) < 0.01  # m
    # the energy raised halfway doubled the pace: ṡ/ω → 2 before the last change
    half = t[np.argmax(s >= S0 + np.pi)]
    fast = (t > half + 6.0) & (t < t_lap)
    assert np.all(np.abs(d["pseudo_time_rate"][fast, 0] / ref.path.rate - 2.0) < 0.05)
