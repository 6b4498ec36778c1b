"""The bound on the virtual energy that estimate noise creates (issue 31, deliver 5;
pvfc.analysis.energy_bound, docs/open-questions.md "A bound"): the closed form against
the controller's own law, its exactness for symmetric noise, the bound above it, and
the bound against the measured noise table (docs/passivity.md)."""

import warnings
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pvfc
from pvfc.analysis.energy_bound import estimate_trace, heating, law_heating, rise_bound
from pvfc.control.objectlevel import point_mass_pvfc

f = partial(jnp.asarray, dtype=float)


def _state(rng, c=2.0, MF=2.0, energy=1.0):
    """A random state of a robot's virtual system inside its energy (½c|V|² < Ē)."""
    V = rng.normal(size=2) * 0.3
    V *= min(1.0, 0.9 * np.sqrt(2 * energy / c) / np.linalg.norm(V))  # V_F > 0
    J = rng.normal(size=(2, 2)) * 0.3
    v = V * rng.uniform(0.5, 1.5) + rng.normal(size=2) * 0.05
    qF = rng.uniform(0.3, 1.2)
    A = rng.normal(size=(2, 2))
    return dict(c=c, v=v, qF=qF, V=V, dV=J, energy=energy, MF=MF, gamma=5.0,
                cov=A @ A.T * 1e-4)  # fmt: skip


def test_the_closed_form_is_the_laws_own_derivative():
    """``heating`` = ``−tr(Σ D_v τ)`` of point_mass_pvfc by jacfwd, at random states."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        st = _state(rng)
        a, b = heating(**st), law_heating(**st)
        assert abs(a - b) <= 1e-12 * max(1.0, abs(b)), (a, b)


def test_the_mean_is_exact_for_symmetric_noise():
    """For ``n = ±d`` (each with probability ½, ``Σ = d dᵀ``) the mean of
    ``−nᵀ τ(ū + n)`` is ``heating`` exactly: the law is quadratic in ``q̄̇``."""
    rng = np.random.default_rng(2)
    for _ in range(10):
        st = _state(rng)
        d = rng.normal(size=2) * 0.01

        def tau(x, st=st):
            return np.asarray(point_mass_pvfc(
                f(st["c"]), f(x), f(st["qF"]), f(st["V"]), f(st["dV"]), f(st["energy"]),
                f(st["MF"]), f(st["gamma"]))[0])  # fmt: skip

        mean = -0.5 * (d @ tau(st["v"] + d) - d @ tau(st["v"] - d))
        want = heating(**{**st, "cov": np.outer(d, d)})
        assert abs(mean - want) <= 1e-13 * max(1e-6, abs(want)) + 1e-17, (mean, want)


def test_the_bound_is_above_the_closed_form():
    """``rise_bound`` (Cauchy–Schwarz on both parts) ≥ ``T · heating`` at random states
    of every energy, and ``4 T γ c tr Σ Ē`` on the invariant motion ``ū = V̄`` is within
    ``c|V|²/(4Ē)`` of the γ part."""
    rng = np.random.default_rng(3)
    T = 0.002
    for _ in range(200):
        st = _state(rng)
        c, MF, En = st["c"], st["MF"], st["energy"]
        V, J, v, qF = st["V"], st["dV"], st["v"], st["qF"]
        VF = np.sqrt(2 / MF * (En - 0.5 * c * V @ V))
        E = 0.5 * c * v @ v + 0.5 * MF * qF**2
        b = rise_bound(T, np.trace(st["cov"]), c, En, E, st["gamma"], J_norm=np.linalg.norm(J, 2),
                       V=np.linalg.norm(V), v=np.linalg.norm(v), q_ratio=qF / VF)  # fmt: skip
        assert b >= T * heating(**st) - 1e-18
    # on the invariant motion with Σ = σ² I and J = 0: γ c σ² (4Ē − c|V|²) exactly
    st = _state(rng)
    c, MF, En, V = st["c"], st["MF"], st["energy"], st["V"]
    VF = np.sqrt(2 / MF * (En - 0.5 * c * V @ V))
    exact = heating(**{**st, "v": V, "qF": VF, "dV": np.zeros((2, 2)), "cov": 1e-4 * np.eye(2)})
    np.testing.assert_allclose(exact, st["gamma"] * c * 1e-4 * (4 * En - c * V @ V), rtol=1e-12)


def test_the_estimate_trace_bound():
    """``tr Σ ≤ (|a| σ_φ̂̇ + √tr Σ_η)²`` for correlated errors (Minkowski)."""
    rng = np.random.default_rng(4)
    a = np.array([0.0, 0.4])
    for _ in range(50):
        e1 = rng.normal(size=(4000, 1)) * 0.01  # φ̂̇ error
        eta = rng.normal(size=(4000, 2)) * 0.002 + 0.5 * e1 * rng.normal()
        n = -e1 * np.array([-a[1], a[0]]) + eta  # −φ̂̇ E a + J_x η error
        tr = np.trace(np.cov(n.T))
        assert tr <= estimate_trace(0.4, float(np.std(e1)), float(np.trace(np.cov(eta.T)))) + 1e-15


#: the noise table (docs/passivity.md): joint-encoder white noise and a 4096-count encoder
ROWS = {"0.1 mrad": 1e-4, "0.3 mrad": 3e-4, "1 mrad": 1e-3, "3 mrad": 3e-3}


def bound_against_run(r, loop, robot: int) -> dict:
    """Robot ``robot``'s measured virtual-energy rise over the run and the sum of the
    per-period bound, with ``Σ`` the sample covariance of ``v̂ − v`` (after 1 s) and
    the true ``E``, ``|v|``, ``q̇_F`` and the field at the estimate each period."""
    d, T = r.data, r.scenario.timing.period
    k = jax.tree.map(lambda x: x[robot], loop.params().controller)
    c, MF, En, g = (float(x) for x in (k.c, k.flywheel, k.energy, k.gamma))
    i = robot
    vh = np.stack([d["object_vx_est"][:, i], d["object_vy_est"][:, i]], 1)
    xh = np.stack([d["object_x_est"][:, i], d["object_y_est"][:, i]], 1)
    v = np.stack([d["object_vx"], d["object_vy"]], 1)
    q = np.asarray(d["flywheel_velocity"][:, i])
    E = np.asarray(d["energy"][:, i])
    S = np.cov((vh - v)[r.time > 1.0].T)
    field = loop.controller.reference.field
    VV, JJ = (np.asarray(x) for x in jax.jit(jax.vmap(field.value_and_jacobian))(jnp.asarray(xh)))
    Et = 0.5 * c * np.sum(v**2, 1) + 0.5 * MF * q**2
    VF = np.sqrt(np.maximum(2 / MF * (En - 0.5 * c * np.sum(VV**2, 1)), 1e-300))
    Jn = np.linalg.norm(JJ, 2, axis=(1, 2))
    tr = float(np.trace(S))
    b = sum(rise_bound(T, tr, c, En, Et[j], g, J_norm=Jn[j], V=np.linalg.norm(VV[j]),
                       v=np.linalg.norm(v[j]), q_ratio=abs(q[j]) / VF[j])
            for j in range(len(q) - 1))  # fmt: skip
    return {"rise": float(E[-1] - E[0]), "bound": float(b), "trace": tr}


def _rows(duration):
    from pvfc.scenarios.batch import simulate_batch
    from pvfc.scenarios.build import build

    base = pvfc.load_scenario("paper", "controller.energy_guard=false", duration=duration)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        b = simulate_batch(base, [{"sensors.joint_encoder.noise_std": s} for s in ROWS.values()])
        enc = pvfc.simulate(pvfc.load_scenario(
            base, "sensors.joint_encoder.counts_per_rev=4096"))  # fmt: skip
    loop = build(base).loop
    return {**dict(zip(ROWS, b.results, strict=True)), "4096 counts": enc}, loop


@pytest.mark.long  # five 60 s runs without the guard (pytest -m long)
def test_the_bound_holds_in_every_row_of_the_noise_table():
    """60 s of the paper's design without the guard (docs/passivity.md's table): per
    robot, the measured rise ≤ the summed bound ≤ 10 × the rise (slow: five 60 s runs)."""
    runs, loop = _rows(60.0)
    for name, r in runs.items():
        for i in range(2):
            x = bound_against_run(r, loop, i)
            assert x["rise"] > 0, (name, i, x)
            assert x["rise"] <= x["bound"] <= 10 * x["rise"], (name, i, x)
