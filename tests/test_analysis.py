"""pvfc.analysis: the steady motion, the multipliers of the sampled loop and their
agreement with simulation, and gradients through a full sampled run.

The analyses share compiled maps (one loop structure each), so after the first test
of a structure the others cost seconds.
"""

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from conftest import preset_run
from gradient_check import assert_gradient_is_central_differences
from pvfc.analysis import analyze, measured_rate
from pvfc.analysis import tunable as tn
from pvfc.analysis.analyze import _MAPS, structure_key
from pvfc.analysis.grid import verdict
from pvfc.analysis.tune import Objective, make_objective
from pvfc.scenarios.build import build

UNSTABLE = ("robots.overrides.I_b=1.0", "controller.mu=1")
STABLE_HEAVY = (
    "controller.mu=60",
    "sensors.force.filter=ideal",
    "sensors.observer.poles=[-200,-200]",
    "controller.Kd=4",
)


#: the tests of the ``paper`` analysis (a module fixture: one per worker that runs one of
#: them) and of scenarios of its structure and sensors (which reuse its compiled period
#: maps, pvfc.analysis.analyze._MAPS) run on one worker: on another, the heavy robot's
#: analysis compiled the maps again (5.9 s, session 20's profile)
PAPER_MAPS = pytest.mark.xdist_group("preset-paper")


@pytest.fixture(scope="module")
def paper():
    return analyze("paper")


@PAPER_MAPS
def test_steady_motion_is_a_fixed_point(paper):
    """Newton on the reduced period map reaches the steady motion: on the circle,
    radial (φ = φ_d), at the speed the energy sets, residual ≤ 1e-10."""
    ss = paper.steady
    assert ss.residual <= 1e-10
    st = paper.steady_summary
    assert abs(st["radius_m"] - 1.0) < 1e-9
    assert abs(st["phi_minus_phi_d_rad"]) < 1e-9
    # the flywheels hold the rest of Ē_i: the speed is β v0 with β just below 1
    assert 0.19 < st["speed_m_s"] < 0.2
    assert abs(ss.rotation - st["speed_m_s"] * 0.002) < 1e-12


@PAPER_MAPS
def test_symmetry_multipliers_are_identified(paper):
    """Every direction that is neutral by structure is found, with its count, at its
    predicted location to ~1e-8, far from the loop's own modes."""
    groups = {g.label: g for g in paper.multipliers.symmetry}
    counts = {k: len(g.multipliers) for k, g in groups.items()}
    assert counts == {
        "rotation along the circle": 1,
        "flywheel energy": 1,
        "wheel angles": 4,
        "work integrals": 2,
        "dead-reckoning heading offsets": 2,
        "dead-reckoning position offsets": 4,
    }
    for g in groups.values():
        assert g.deviation < 1e-8, (g.label, g.deviation)
        assert all(abs(abs(z) - 1.0) < 1e-8 for z in g.multipliers), g.label
    # the position offsets turn with the rotating frame: e^{±iΔψ}
    z = groups["dead-reckoning position offsets"].multipliers
    assert max(abs(abs(np.angle(w)) - paper.steady.rotation) for w in z) < 1e-9
    # identification margins: the nearest mode is 1e5 farther than the farthest pick
    for inside, outside in paper.multipliers.gaps.values():
        assert outside > 1e4 * inside
    assert paper.multipliers.size == 45
    assert len(paper.multipliers.eigenvalues) == 45


@PAPER_MAPS
def test_paper_preset_modes(paper):
    """The paper preset is stable; its slowest mode is the contour's convergence."""
    m = paper.multipliers
    assert paper.stable and paper.margins["stable"]
    dom = m.dominant
    assert abs(dom.multiplier - 0.99960231) < 1e-7
    assert dom.lives_in() == ["object position"]
    assert dom.participation["object position"] > 0.9
    assert abs(m.slowest_time_constant_s - 5.028) < 1e-2
    # participation factors are shares
    for md in m.modes:
        assert abs(sum(md.participation.values()) - 1.0) < 1e-9
    d = json.loads(json.dumps(paper.to_dict(), default=float))
    assert d["stable"] and d["steady_state"]["residual"] <= 1e-10


@PAPER_MAPS
def test_multiplier_predicts_simulated_convergence_rate(paper):
    """The dominant multiplier's −ln|λ|/T is the contour error's measured exponential
    rate in the simulation (measured: 0.19890 vs 0.19888 1/s, 1e-4)."""
    r = preset_run("paper")
    fit = measured_rate(r)
    assert fit["r2"] > 0.9999
    assert abs(fit["rate_1_s"] - paper.predicted_rate) < 1e-3 * paper.predicted_rate


@PAPER_MAPS
def test_heavy_robot_with_unit_mu_is_unstable(paper):
    """I_b = 1 kg m², μ = 1: a multiplier near −1.11 in the force filters (the §7
    force loop flipping at the Nyquist rate), and the run diverges. Found from the
    preset's own values by continuation (a run cannot converge to it). Its scenario has
    the paper preset's structure and sensors, so it runs on the paper analysis's
    compiled period maps: each traced once for both analyses."""
    key = structure_key(pvfc.load_scenario("paper"), None)
    assert structure_key(pvfc.load_scenario("paper", *UNSTABLE), None) == key
    a = analyze("paper", *UNSTABLE)
    maps = _MAPS[key]
    for fn in (maps.advance, maps.raw_and_jacobian):
        assert fn.jitted._cache_size() == 1
    assert a.steady.residual <= 1e-10 and a.steady.continuation >= 1
    assert not a.stable and not a.margins["stable"]
    dom = a.multipliers.dominant
    assert abs(dom.multiplier - (-1.11134)) < 1e-4
    assert dom.lives_in()[0] == "force filters"
    # §7's pole for the sideways loop is the same flip, cruder: −1.21
    assert -1.25 < a.margins["robots"][0]["pole_sideways"] < -1.15
    # the only mode outside; everything else as in the paper preset
    assert sum(md.modulus > 1 for md in a.multipliers.modes) == 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = pvfc.simulate(pvfc.load_scenario("paper", *UNSTABLE, duration=5.0))
    assert r.status == "diverged" and r.diverged_at < 5.0


def test_heavy_mu_with_ideal_force_and_fast_observer_is_stable():
    """μ = 60, ideal force sensor, observer poles −200, K_d = 4: every non-symmetry
    multiplier inside, and a run converges."""
    a = analyze("paper", *STABLE_HEAVY)
    assert a.steady.residual <= 1e-10
    assert a.stable
    assert a.spectral_radius < 0.99961
    assert max(g.deviation for g in a.multipliers.symmetry) < 1e-8
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = pvfc.simulate(pvfc.load_scenario("paper", *STABLE_HEAVY, duration=20.0))
    assert r.status == "ok" and verdict(r) == "ok"


def test_gradient_through_a_sampled_run_matches_central_differences():
    """d J / d(K_d, γ_ref, ω_f, observer pole) through 150 periods of the full sampled loop
    (plant, filters, observer, dead reckoning, flywheels) by forward mode, against
    central differences: relative error ≤ 1e-5 (measured ≤ 2e-6); at the scenario's
    values the tuned parameters are the built loop's, bit for bit."""
    s = pvfc.load_scenario("paper", duration=0.3)
    keys = ["controller.Kd", "controller.gamma_ref", "sensors.force.bandwidth", tn.POLES]
    b = build(s)
    tuning = tn.Tuning(b, keys)
    x0 = jnp.asarray([t.value for t in tuning.tunables])
    assert [t.value for t in tuning.tunables] == [1.0, 10.0, 10.0, -50.0]
    p0, p = b.loop.params(), tuning.params(x0)
    assert jax.tree.structure(p) == jax.tree.structure(p0)
    for a, c in zip(jax.tree.leaves(p), jax.tree.leaves(p0), strict=True):
        assert np.asarray(a).tobytes() == np.asarray(c).tobytes()
    assert_gradient_is_central_differences(b, tuning, x0, start=50)


def test_tuning_refuses_keys_it_cannot_trace():
    b = build(pvfc.load_scenario("paper", "sensors.force.filter=ideal", duration=0.1))
    with pytest.raises(ValueError, match="no filter"):
        tn.Tuning(b, ["sensors.force.bandwidth"])
    with pytest.raises(ValueError, match=r"cannot tune 'plant\.viscous'"):
        tn.Tuning(b, ["plant.viscous"])
    c = build(pvfc.load_scenario("paper", "sensors.observer.poles=[-40, -60]", duration=0.1))
    with pytest.raises(ValueError, match="double pole"):
        tn.Tuning(c, [tn.POLES])


def test_tune_varies_the_sensor_numbers():
    """``pvfc tune`` over the filter's bandwidth and the observer's poles together
    (issue 27): one step on a short run, its gradient finite and, in the box coordinates
    the optimiser moves, each component equal to a central difference of the objective
    (~1e-6 relative). Both keys in one tuning: one gradient program, not one a key
    (issue 37)."""
    from pvfc.analysis import tune
    from pvfc.analysis.tune import _box, window_mask

    keys = ["sensors.force.bandwidth", "sensors.observer.poles"]
    res = tune("paper", keys, duration=0.3, steps=1, learning_rate=0.05,
               objective=Objective(window=(0.1, 0.3)))  # fmt: skip
    step = res.history[0]
    assert np.isfinite(step["objective"]) and np.isfinite(step["grad_norm"])
    assert step["grad_norm"] > 0
    for key in keys:
        assert res.final["values"][key] != res.initial["values"][key], key
    # the gradient again, against central differences of the same objective
    b = build(pvfc.load_scenario("paper", duration=0.3))
    tuning = tn.Tuning(b, keys)
    n, T = b.loop.timing.n_periods, b.loop.timing.period
    mask = window_mask(np.arange(n) * T, n * T, (0.1, 0.3), None)  # as tune() takes it
    k0, k1 = int(np.argmax(mask)), int(len(mask) - np.argmax(mask[::-1]))
    f = make_objective(b.loop, tuning, Objective(window=(0.1, 0.3)), (k0, k1), n)
    boxes = [_box(*res.bounds[key]) for key in keys]
    J = jax.jit(lambda u: f(jnp.stack([bx[0](ui) for bx, ui in zip(boxes, u, strict=True)]),
                            jnp.asarray(0))[0])  # fmt: skip
    u0 = jnp.asarray([bx[1](t.value) for bx, t in zip(boxes, tuning.tunables, strict=True)])
    g = np.asarray(jax.jit(jax.jacfwd(J))(u0))
    assert float(np.linalg.norm(g)) == pytest.approx(step["grad_norm"], rel=1e-9)
    h = 1e-4
    for i, key in enumerate(keys):
        e = jnp.zeros(len(keys)).at[i].set(h)
        fd = (float(J(u0 + e)) - float(J(u0 - e))) / (2 * h)
        assert g[i] != 0 and abs(g[i] - fd) <= 1e-6 * abs(fd), (key, g[i], fd)


def test_unanalysable_scenarios_are_refused():
    from pvfc.analysis import AnalysisError

    with pytest.raises(AnalysisError, match="disturbances must be empty"):
        analyze("push")
    with pytest.raises(AnalysisError, match=r"controller\.type"):
        analyze("paper", "controller.type=tracking")


def test_cli_analyze_writes_json(tmp_path, paper):
    from typer.testing import CliRunner

    from pvfc.cli import app

    out = tmp_path / "a.json"
    res = CliRunner().invoke(app, ["analyze", "paper", "--json", str(out), "--modes", "3"])
    assert res.exit_code == 0, res.output
    assert "symmetry multipliers" in res.output and "stable" in res.output
    d = json.loads(out.read_text())
    assert d["multipliers"]["spectral_radius"] == pytest.approx(paper.spectral_radius, rel=1e-12)
    sets = [a for s in UNSTABLE for a in ("--set", s)]
    res = CliRunner().invoke(app, ["analyze", "paper", *sets])
    assert res.exit_code == 1 and "UNSTABLE" in res.output


@pytest.mark.slow
def test_tune_lowers_the_objective(tmp_path):
    """A few Adam steps on a short noisy run lower the objective and write the history."""
    from pvfc.analysis import tune

    out = tmp_path / "tune.json"
    res = tune(
        "paper", ["controller.Kd", "sensors.observer.poles"],
        "sensors.joint_encoder.noise_std=0.0005",
        duration=2.0, steps=4, learning_rate=0.2, out=out,
        objective=Objective(window=(1.0, 2.0)),
    )  # fmt: skip
    assert res.best["objective"] < res.initial["objective"]
    d = json.loads(out.read_text())
    assert len(d["history"]) == 4 and d["improvement"] > 0
    assert res.overrides()[1].startswith("sensors.observer.poles=[")


@pytest.mark.slow
def test_stability_map_small_grid():
    """Two cells each side of the force-loop boundary: analysis, the runs from the steady
    motion and §7 agree."""
    from pvfc.analysis import stability_map

    m = stability_map(
        "paper", {"robots.overrides.I_b": [0.5, 1.0], "controller.mu": [1.0, 2.0]},
        duration=5.0,
    )  # fmt: skip
    ag = m.agreement()
    assert ag["analysis vs simulation:from_steady"]["agree"] == 1.0
    assert ag["analysis vs margins"]["agree"] == 1.0
    cell = next(c for c in m.cells if c["values"]["robots.overrides.I_b"] == 1.0
                and c["values"]["controller.mu"] == 1.0)  # fmt: skip
    assert cell["analysis"]["stable"] is False
    assert cell["simulation"]["from_steady"]["verdict"] == "diverged"


def test_the_flat_state_takes_any_part_state():
    """The flat state is the parts' floating leaves (ravel_pytree), so a controller state
    with a pseudo-time (figure_eight: each robot's copy of s) flattens and comes back
    bit for bit, without a layout written for it; it is free and invariant under the
    rotation, while the plant's and sensors' declared actions apply (a full turn is the
    identity, and a rotation is undone by its inverse)."""
    from pvfc.analysis import carry as cy

    loop = build(pvfc.load_scenario("figure_eight", duration=0.1)).loop
    p, c = loop.params(), loop.initial_carry()
    # twenty periods in one compiled loop (stepping eagerly compiled each of the period's
    # operations alone: 240 programs, issue 37)
    c = jax.jit(
        lambda c: jax.lax.fori_loop(0, 20, lambda k, c: loop.step(p, c, k, False)[0], c)
    )(c)
    v = cy.flatten(c)
    lay = cy.layout_of(c)
    s_leaves = jax.tree.leaves(c.controller.reference)
    assert s_leaves and lay.size == v.size
    assert sum(g.startswith("controller.reference") for g in lay.labels()) == sum(
        np.size(x) for x in s_leaves
    )
    back = cy.unflatten(v, c)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(c), strict=True):
        assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    gains, center = jnp.array([100.0, 2500.0]), jnp.array([0.3, -0.2])
    r = cy.rotate(c, 0.7, center, gains)
    assert jax.tree.leaves(r.controller) and all(
        np.asarray(a).tobytes() == np.asarray(b).tobytes()
        for a, b in zip(jax.tree.leaves(r.controller), jax.tree.leaves(c.controller), strict=True)
    )
    np.testing.assert_allclose(cy.flatten(cy.rotate(r, -0.7, center, gains)), v, atol=1e-12)
    turned = cy.flatten(cy.rotate(c, 2 * np.pi, center, gains))
    phis = [i for i, g in enumerate(lay.labels()) if g in ("object angle", "robot headings")]
    w = np.asarray(v).copy()
    w[phis] += 2 * np.pi  # angles shift by the full turn, the rest is back
    keep = [i for i, g in enumerate(lay.labels()) if g not in ("pose estimates", "observer")]
    np.testing.assert_allclose(np.asarray(turned)[keep], w[keep], atol=1e-12)
    # the slice: the cyclic coordinates at zero, the encoder readings moved with them
    sl = cy.to_slice(c, center, gains)
    assert np.all(np.asarray(sl.plant.q.wheels) == 0) and np.all(np.asarray(sl.plant.work) == 0)
    r0 = cy.rotate(c, -cy.polar_angle(c, center), center, gains)
    np.testing.assert_array_equal(sl.sensors.enc_prev, r0.sensors.enc_prev - r0.plant.q.wheels)
    assert len(cy.reduced_indices(lay)) == lay.size - 1 - 2 * loop.n - 2
