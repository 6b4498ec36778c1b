"""Engine, integrators, batches and long runs."""

import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import pvfc
from pvfc.integrators import EULER, HEUN, RK4, ExplicitRungeKutta
from pvfc.scenarios.batch import simulate_batch
from pvfc.scenarios.load import ScenarioError


def test_integrators_orders():
    # ẏ = y: the error of one step is O(h^(p+1))
    f = lambda t, y: y  # noqa: E731
    for method, order in ((EULER, 1), (HEUN, 2), (RK4, 4)):
        errs = [
            abs(float(method.step(f, 0.0, jnp.asarray(1.0), h)) - np.exp(h)) for h in (0.1, 0.05)
        ]
        assert errs[0] / errs[1] == pytest.approx(2 ** (order + 1), rel=0.15)
    y = jnp.array([1.0, 2.0])
    g = lambda t, y: jnp.array([y[1], -y[0] + t])  # noqa: E731
    a = RK4.step(g, 0.3, y, 0.01)
    b = RK4.step(g, 0.3, y, 0.01, k1=g(0.3, y))
    assert np.array_equal(np.asarray(a), np.asarray(b))


def _tableau_step_numpy(a, b, c, f, t, y, h):
    """One explicit Runge–Kutta step written out in NumPy, stage by stage, skipping the
    zero coefficients: independent of :mod:`pvfc.integrators`' stage loop."""
    ks = []
    for i in range(len(b)):
        yi = y.copy()
        for j, aij in enumerate(a[i]):
            if aij != 0.0:
                yi = yi + (h * aij) * ks[j]
        ks.append(f(t + c[i] * h, yi))
    out = y.copy()
    for bi, k in zip(b, ks, strict=True):
        if bi != 0.0:
            out = out + (h * bi) * k
    return out


# Kutta's third-order method (every a_ij of its lower triangle nonzero) and the 3/8 rule
KUTTA3 = ExplicitRungeKutta("kutta3", a=((), (0.5,), (-1.0, 2.0)), b=(1 / 6, 2 / 3, 1 / 6),
                            c=(0.0, 0.5, 1.0))  # fmt: skip
RULE38 = ExplicitRungeKutta("3/8", a=((), (1 / 3,), (-1 / 3, 1.0), (1.0, -1.0, 1.0)),
                            b=(1 / 8, 3 / 8, 3 / 8, 1 / 8), c=(0.0, 1 / 3, 2 / 3, 1.0))  # fmt: skip


# rational in the state and the time: IEEE arithmetic rounds alike in NumPy and JAX
# (their sines and powers need not)
def _rate_np(tt, z):
    return np.array([z[1] * z[2] + tt, -z[0] * tt - 0.3 * (z[2] * z[2] * z[2]),
                     z[0] * z[1] - z[2] / (1.0 + z[2] * z[2])])  # fmt: skip


def _rate(tt, z):  # the same rate on a pytree: {"p": (2,), "q": ()}
    p, q = z["p"], z["q"]
    return {"p": jnp.stack([p[1] * q + tt, -p[0] * tt - 0.3 * (q * q * q)]),
            "q": p[0] * p[1] - q / (1.0 + q * q)}  # fmt: skip


_JITTED = {}


def _jitted_step(m):
    """One compiled step of :func:`_rate` per method (the step size an argument)."""
    if m.name not in _JITTED:
        _JITTED[m.name] = jax.jit(lambda tt, z, hh: m.step(_rate, tt, z, hh))
    return _JITTED[m.name]


@settings(max_examples=30, deadline=None)
@given(
    # no subnormals: XLA:CPU flushes them to zero, NumPy does not
    st.lists(st.floats(-2.0, 2.0, allow_subnormal=False), min_size=3, max_size=3),
    st.floats(0.0, 5.0, allow_subnormal=False), st.floats(1e-4, 0.2),
    st.sampled_from(["rk4", "heun", "euler", "kutta3", "3/8"]),
)  # fmt: skip
def test_stage_loop_equals_the_written_out_tableau(y0, t, h, name):
    """The stages in one loop (the tableau read by the stage index) compute the
    written-out method: a nonlinear, time-varying rate on a pytree state, every method,
    against the NumPy stage-by-stage oracle. Op by op (no fusion, so no contracted
    multiply–adds) the two are the same bits."""
    m = {**{k.name: k for k in (RK4, HEUN, EULER)}, "kutta3": KUTTA3, "3/8": RULE38}[name]

    y = np.asarray(y0, dtype=float)
    want = _tableau_step_numpy(m.a, m.b, m.c, _rate_np, t, y, h)
    with jax.disable_jit():
        got = m.step(_rate, jnp.asarray(t), {"p": jnp.asarray(y[:2]), "q": jnp.asarray(y[2])}, h)
    got = np.concatenate([np.asarray(got["p"]), [float(got["q"])]])
    np.testing.assert_array_equal(got, want)
    # has_aux: the same step, and the aux of the first stage, i.e. at (t, y) itself
    with jax.disable_jit():
        z0 = {"p": jnp.asarray(y[:2]), "q": jnp.asarray(y[2])}
        got_a, aux = m.step(lambda tt, z: (_rate(tt, z), (tt, jnp.sum(z["p"]) * z["q"])),
                            jnp.asarray(t), z0, h, has_aux=True)  # fmt: skip
    np.testing.assert_array_equal(
        np.concatenate([np.asarray(got_a["p"]), [float(got_a["q"])]]), want)
    assert float(aux[0]) == t and float(aux[1]) == float(jnp.sum(z0["p"]) * z0["q"])
    jitted = _jitted_step(m)(
        jnp.asarray(t), {"p": jnp.asarray(y[:2]), "q": jnp.asarray(y[2])}, jnp.asarray(h))
    jitted = np.concatenate([np.asarray(jitted["p"]), [float(jitted["q"])]])
    # compiled, XLA may contract a multiply–add (measured ≤ 0.77 of this bound's unit
    # over 1500 random steps of the five methods)
    tol = 2 * np.finfo(float).eps * (1 + np.abs(want).max())
    np.testing.assert_allclose(jitted, want, rtol=0, atol=tol)


def test_tableau_validation():
    with pytest.raises(ValueError, match="sum to"):
        ExplicitRungeKutta("bad", a=((), (1.0,)), b=(0.5, 0.6), c=(0.0, 1.0))
    with pytest.raises(ValueError, match="differs from sum"):
        ExplicitRungeKutta("bad", a=((), (1.0,)), b=(0.5, 0.5), c=(0.0, 0.5))


def test_batch_matches_single_runs():
    over = {
        "controller.Kp": [1.0, 3.0, 2.0],
        "robots.overrides.I_b": [0.5, 0.6, 0.45],
        "seed": [0, 1, 2],
    }
    b = simulate_batch(pvfc.load_scenario("paper", duration=2.0), over, chunk_size=2)
    assert len(b) == 3 and b.chunk_size == 2
    df = b.to_dataframe()
    assert list(df["controller.Kp"]) == [1.0, 3.0, 2.0]
    import json
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as d:
        b.write_table(Path(d) / "t.json")
        rows = json.loads((Path(d) / "t.json").read_text())
    assert [r["controller.Kp"] for r in rows] == [1.0, 3.0, 2.0] and "contour_error_rms" in rows[0]
    for i in range(3):
        s = pvfc.load_scenario(
            "paper",
            f"controller.Kp={over['controller.Kp'][i]}",
            f"robots.overrides.I_b={over['robots.overrides.I_b'][i]}",
            duration=2.0,
            seed=i,
        )
        r = pvfc.simulate(s)
        for k in ("object_x", "object_phi", "torque_right", "energy", "force_meas_x"):
            np.testing.assert_allclose(b[i][k], r[k], atol=1e-8, rtol=0)
        assert df["contour_error_rms"][i] == pytest.approx(r.metrics["contour_error_rms"], rel=1e-6)


def test_batch_varies_the_sensors_numbers():
    """Every number of the sensors is a traced parameter (issue 27): one batch varies the
    filter's bandwidth, the observer's poles, a noise level, the encoder's resolution and
    the force bias; with ``chunk_size = 1`` each variant is its single run bit for bit,
    vmapped (3 lanes) within rounding; a branch (a noise switched on) is refused."""
    base = pvfc.load_scenario("paper", "sensors.force.noise_std=0.05", duration=1.0)
    over = {
        "sensors.force.bandwidth": [10.0, 4.0, 25.0],
        "sensors.observer.poles": [[-50.0, -50.0], [-30.0, -70.0], [-80.0, -80.0]],
        "sensors.force.noise_std": [0.05, 0.2, 0.1],
        "sensors.encoders.counts_per_rev": [0.0, 0.0, 0.0],
        "sensors.force.bias": [[0.0, 0.0], [0.3, -0.1], [0.0, 0.2]],
    }
    one = simulate_batch(base, over, chunk_size=1, check=False)
    lanes = simulate_batch(base, over, chunk_size=3, check=False)
    for i in range(3):
        sets = [f"{k}={json.dumps(v[i])}" for k, v in over.items()]
        r = pvfc.simulate(pvfc.load_scenario(base, *sets), check=False)
        for k in ("object_phi", "force_meas_x", "phi_ddot_est", "torque_right"):
            assert one[i][k].tobytes() == r[k].tobytes(), (i, k)
            a, b = np.asarray(lanes[i][k]), np.asarray(r[k])
            assert np.max(np.abs(a - b)) <= 1e-10 * (1 + np.max(np.abs(b))), (i, k)
    assert not np.array_equal(one[0]["force_meas_x"], one[1]["force_meas_x"])
    with pytest.raises(ScenarioError, match=r"sensors\.encoders\.noise_std != 0 differs"):
        simulate_batch(base, {"sensors.encoders.noise_std": [0.0, 0.1]})
    # the disturbances are compiled in: another push is another program
    from pvfc.scenarios.build import structure_key

    push = pvfc.load_scenario("push")
    d = push.disturbances[0].model_dump(mode="json")
    other = pvfc.load_scenario(push, f"disturbances=[{json.dumps({**d, 'start': d['start'] + 1})}]")
    assert structure_key(push, 1.0) != structure_key(other, 1.0)
    assert structure_key(push, 1.0) == structure_key(pvfc.load_scenario(push, "seed=3"), 1.0)


def test_batch_refuses_structure_changes():
    with pytest.raises(ScenarioError, match="timing differs"):
        simulate_batch("paper", [{"timing.substeps": 2}, {"timing.substeps": 3}])
    with pytest.raises(ScenarioError, match="same length"):
        simulate_batch("paper", {"seed": [1, 2], "controller.Kp": [1.0]})
    with pytest.raises(ScenarioError, match=r"variant 1 .*controller\.mu"):
        simulate_batch("paper", [{"controller.mu": 1.0}, {"controller.mu": -1.0}])


def test_batch_keeps_diverged_variants_apart():
    b = simulate_batch(
        pvfc.load_scenario("paper", duration=3.0),
        {"robots.overrides.I_b": [0.5, 1.0]},
        check=False,
    )
    assert b[0].status == "ok" and b[1].status == "diverged"
    assert len(b[0].time) == 1500 and len(b[1].time) < 1500
    assert np.all(np.isfinite(b[1]["object_x"]))


def test_rows_copied_into_out_are_the_joined_chunks_bit_for_bit():
    """ClosedLoop.run_chunks(out=...) (a batch's rows, written where the caller chose):
    the same bits as joining the chunks, the chunks not run after a divergence NaN (over
    whatever ``out`` held), and of a vmapped chunk only the first lanes."""
    import jax
    import jax.numpy as jnp

    from pvfc.scenarios.run import build_checked

    loop = build_checked(
        pvfc.load_scenario("paper", "robots.overrides.I_b=1.0", duration=3.0)
    ).loop  # diverges at ~1 s: chunks are left unrun
    _, per = loop.chunking()
    p, c = loop.params(), loop.initial_carry()
    one = jax.jit(loop.build(per))
    c1, joined = loop.run_chunks(one, p, c)
    out = np.full((loop.n_logs, loop.row_width), 7.0)
    c2, got = loop.run_chunks(one, p, c, out=out)
    assert got is out and out.tobytes() == joined.tobytes()
    assert np.isnan(out[-per:]).all() and not np.isnan(out[0]).any()
    assert np.asarray(c1.health.alive) == np.asarray(c2.health.alive) == False  # noqa: E712
    lanes = jax.tree.map(lambda x: jnp.stack([x, x]), (p, c))
    two = jax.jit(jax.vmap(loop.build(per), in_axes=(0, 0, None)))
    _, both = loop.run_chunks(two, *lanes)
    first = np.empty((1, loop.n_logs, loop.row_width))
    loop.run_chunks(two, *lanes, out=first)
    assert both.shape[0] == 2 and first.tobytes() == both[:1].tobytes()


def test_log_every_subsamples_exactly():
    full = pvfc.simulate(pvfc.load_scenario("paper", duration=1.0))
    sub = pvfc.simulate(pvfc.load_scenario("paper", "timing.log_every=10", duration=1.0))
    assert len(sub.time) == 50
    np.testing.assert_allclose(sub.time, full.time[::10], atol=1e-15)
    # two programs (a logged period, nine unlogged ones between) that LLVM rounds
    # differently, each compiled into one kernel (pvfc.runtime): measured 4.4e-16 m,
    # 9.3e-15 rad, 1.7e-14 J, and 1.3e-12 N m in the torques (the minor loop's gain)
    tol = {"object_x": 1e-13, "robot_theta": 1e-13, "energy": 1e-13, "torque_left": 1e-11}
    for k, atol in tol.items():
        np.testing.assert_allclose(sub[k], full[k][::10], atol=atol, rtol=0)


@pytest.mark.slow  # 19–32 s alone (warm compilation cache), 115 s on a loaded machine
def test_one_hour_run():
    """An hour of the paper's run (1.8 M periods), logged once a second. Still on the
    contour at the end (~3× the measured values), and once converged the virtual energy
    stays put: no secular drift over the hour, only a ~1e-6 J wander (MODEL.md §9)."""
    r = pvfc.simulate(pvfc.load_scenario("paper", "timing.log_every=500", duration=3600.0))
    assert r.status == "ok"
    assert len(r.time) == 3600 and r.time[-1] == pytest.approx(3599.0)  # one sample a second
    assert r.metrics["contour_error_rms"] < 3.3e-7  # measured 1.08e-7 m (last 20 s)
    assert r.metrics["orientation_error_rms"] < 3.3e-7  # measured 1.11e-7 rad
    # the drift at 1 h is the drift at 60 s (−0.9460 %, test_control): measured −0.94605 %
    assert all(-0.0095 < d < -0.0094 for d in r.metrics["energy_drift"])
    # t ≥ 60 s: measured range 9.8e-7 J, 1.02e-6 J per robot, 2.0e-6 J in total
    E = r["energy"][r.time >= 60.0]
    assert np.max(np.ptp(E, axis=0)) < 3e-6 and np.ptp(E.sum(axis=1)) < 6e-6
    # logged memory is what was asked for: samples × variables
    from pvfc.sim.variables import REGISTRY

    cols = sum(1 if v.dims == ("time",) else r.n_robots for v in REGISTRY if v.name in r.data)
    assert sum(v.nbytes for v in r.data.values()) == 3600 * cols * 8


@pytest.mark.slow  # three fresh processes that compile: 33 s on a loaded 2-core machine
def test_shared_compilation_cache_two_processes(tmp_path):
    """Two processes compiling into one empty cache at once both succeed; a third hits it."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, PVFC_CACHE_DIR=str(tmp_path / "cache"))
    code = "import pvfc, json; r = pvfc.simulate('paper', duration=0.2); print(json.dumps(r.compile_time_s))"
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs)
    entries = list((tmp_path / "cache").glob("*-cache"))
    assert len(entries) >= 1
    third = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    cold = min(float(o.strip().splitlines()[-1]) for o in outs)
    warm = float(third.stdout.strip().splitlines()[-1])
    assert warm < cold  # compiled code came from the cache


def test_batch_in_worker_processes_is_bit_identical():
    """Chunks run in spawned workers (one core each) give the bits of one process."""
    s = pvfc.load_scenario("paper", duration=0.5)
    over = {"seed": [0, 1, 2], "controller.mu": [1.0, 1.1, 1.2]}
    one = simulate_batch(s, over, chunk_size=2, workers=1)
    seen = []
    two = simulate_batch(
        s, over, chunk_size=2, workers=2, progress=lambda d, n: seen.append((d, n))
    )
    assert seen == [(2, 3), (3, 3)]  # each chunk's results as they arrive
    # chunks of one variant run the single-run program, in the workers too
    lone = simulate_batch(s, over, chunk_size=1, workers=2)
    singles = [pvfc.simulate(pvfc.load_scenario(s, f"seed={i}", f"controller.mu={m}"))
               for i, m in zip(over["seed"], over["controller.mu"], strict=True)]  # fmt: skip
    for a, b in [*zip(one.results, two.results, strict=True),
                 *zip(singles, lone.results, strict=True)]:  # fmt: skip
        assert a.status == b.status and a.metrics == b.metrics
        assert list(a.data) == list(b.data)  # the variables in their order
        for k, v in a.data.items():
            assert np.asarray(v).tobytes() == np.asarray(b.data[k]).tobytes(), k
    # the rows came back through one shared file per chunk, removed once mapped; they
    # are the parent's own (copy-on-write): writable, and no file is left behind
    from pvfc.scenarios import batch

    if os.path.isdir(batch.SHARED_FOLDER):
        import mmap

        x = two.results[0].data["object_x"]
        root = x
        while getattr(root, "base", None) is not None:
            root = root.base
        assert isinstance(getattr(root, "obj", root), mmap.mmap) and x.flags.writeable
        x[0] += 0.0
        mine = [f for f in os.listdir(batch.SHARED_FOLDER) if f.startswith("pvfc-batch-")]
        assert mine == []


def test_a_spinning_object_is_warned_of_and_the_margins_predicted_it():
    # MODEL.md §7's φ loop (pvfc.control.margins): at μ = 6.4 with the paper's PD and
    # observer, the orientation loop has a pole at Re s ≈ +0.11 1/s; the run stays
    # finite (status ok) but the object turns away from its reference
    import warnings

    s = pvfc.load_scenario("paper", "controller.mu=6.4", "robots.overrides.I_b=0.05",
                           "sensors.force.bandwidth=40", "metrics.last=10", duration=30.0)  # fmt: skip
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = pvfc.simulate(s)
    assert r.status == "ok"
    assert r.margins["phi_loop_max_real_pole"] > 0 and not r.margins["stable"]
    assert r.metrics["orientation_error_max"] > np.pi / 4
    assert any(w.startswith("orientation lost") for w in r.warnings)


def test_a_batch_of_one_is_the_single_run_and_a_second_batch_reuses_the_program():
    import warnings

    import pvfc.scenarios.batch as batch_module

    s = pvfc.load_scenario("paper", duration=0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        single = pvfc.simulate(pvfc.load_scenario(s, "controller.mu=1.5"))
        one = simulate_batch(s, [{"controller.mu": 1.5}], check=False).results[0]
        over = {"controller.mu": [1.5, 2.0, 2.5]}
        first = simulate_batch(s, over, chunk_size=3, check=False)
        n = len(batch_module._COMPILED)
        again = simulate_batch(s, {"controller.mu": [1.5, 2.0, 2.5]}, chunk_size=3, check=False)
    # one lane runs the single-run program: the same bits
    assert all(np.array_equal(single[k], one[k]) for k in single.data)
    # the second batch of that structure runs the cached program: nothing compiled
    assert len(batch_module._COMPILED) == n and again.compile_time_s == 0.0
    for a, b in zip(first.results, again.results, strict=True):
        assert all(np.array_equal(a[k], b[k]) for k in a.data)


def test_a_dead_parents_shared_files_are_removed_and_a_live_ones_kept(tmp_path, monkeypatch):
    """The files a worker leaves for its parent (scenarios.batch._shared_rows) are named by the
    parent's pid: the next batch removes those of parents that no longer run."""
    from conftest import dead_pid
    from pvfc.scenarios import batch

    monkeypatch.setattr(batch, "SHARED_FOLDER", str(tmp_path))
    stale = tmp_path / f"pvfc-batch-{dead_pid()}-abc123"
    mine = tmp_path / f"pvfc-batch-{os.getpid()}-def456"
    other = tmp_path / "pvfc-batch-notapid"
    for f in (stale, mine, other):
        f.write_bytes(b"x")
    assert batch._clean_shared() == [stale.name]
    assert not stale.exists() and mine.exists() and other.exists()


def test_a_full_shared_folder_sends_the_rows_another_way(tmp_path, monkeypatch):
    """scenarios.batch._shared_rows takes the file's space first: without the room it
    returns None (the worker returns the rows through the pipe) and leaves no file."""
    import errno

    from pvfc.scenarios import batch

    monkeypatch.setattr(batch, "SHARED_FOLDER", str(tmp_path))
    path, mm, rows = batch._shared_rows((2, 3, 4))
    assert rows.shape == (2, 3, 4) and os.path.getsize(path) == 8 * 24
    del rows
    mm.close()
    os.unlink(path)

    def full(fd, offset, length):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "posix_fallocate", full, raising=False)
    assert batch._shared_rows((2, 3, 4)) is None and list(tmp_path.iterdir()) == []


@settings(max_examples=200, deadline=None)
@given(st.integers(1, 200_000), st.integers(0, 10**6))
def test_the_run_plan_covers_every_sample_once_in_chunks_of_at_most_one_program(n, start):
    """Compiled.plan and Compiled.cuts: consecutive chunks covering the samples exactly,
    each within the one compiled chunk's capacity, all but the last full."""
    from pvfc.sim import compiled

    class _Run(compiled.Compiled):
        n_logs = n

    for plan, first in ((_Run().plan(), 0), (compiled.Compiled.cuts(start, n), start)):
        assert [s for s, _ in plan] == list(first + np.cumsum([0] + [k for _, k in plan[:-1]]))
        assert sum(k for _, k in plan) == n
        assert all(k == compiled.CHUNK for _, k in plan[:-1])
        assert 1 <= plan[-1][1] <= compiled.CHUNK


def test_a_run_cut_into_counted_chunks_is_the_one_scan_run_bit_for_bit(monkeypatch):
    """The single run's chunks (build_counted: a while loop over a count given at the
    call, here of 100 samples, 100, then 50) give the rows of one fixed-length scan over
    all 250 (build), bit for bit: neither the chunk's length nor the loop's form is part
    of the arithmetic (the carry crosses a chunk's end through memory as it crosses a
    period's inside the loop). And one program runs every duration of a structure."""
    import jax

    from pvfc.scenarios.build import build
    from pvfc.sim import compiled

    monkeypatch.setattr(compiled, "CHUNK", 100)
    loop = build(pvfc.load_scenario("paper", duration=0.5)).loop
    assert loop.plan() == [(0, 100), (100, 100), (200, 50)]
    run = loop.run()
    p, c = loop.params(), loop.initial_carry()
    cK, rows = loop.run_chunks(jax.jit(loop.build(loop.n_logs)), p, c, target=1)
    _, logs, _ = loop.finish(loop.unpack(rows), cK)
    one = loop.derive(logs, p)
    assert set(one) == set(run.data)
    for k, v in one.items():
        assert np.asarray(v).tobytes() == np.asarray(run.data[k]).tobytes(), k
    # a shorter run of the structure: the same donor's one program, its first samples
    shorter = build(pvfc.load_scenario("paper", duration=0.3)).loop
    assert shorter.structure == loop.structure
    programs = dict(loop._donor()._chunk_fn)
    part = shorter.run()
    assert loop._donor()._chunk_fn == programs  # nothing compiled
    for k, v in part.data.items():
        assert np.asarray(v).tobytes() == np.asarray(run.data[k])[:150].tobytes(), k
