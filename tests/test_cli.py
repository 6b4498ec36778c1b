"""The command line through Typer's runner, result files, scenario validation."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import pvfc
from pvfc.cli import app
from pvfc.safeio.atomic import atomic_path
from pvfc.scenarios.load import ScenarioError

runner = CliRunner()
SHORT = ["--duration", "1.0", "--quiet"]


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = runner.invoke(app, ["run", "paper", "--out", str(out), *SHORT])
    assert res.exit_code == 0, res.output
    return out


def recomputed_metrics(nc):
    """Metrics of a paper-field run from its result file, in closed form (unit circle
    about the origin, φ_off = 0; a 1 s run: the 20 s window is the whole run):
    contour ``rms(‖x_o‖ − 1)`` (MODEL.md §2), orientation ``rms(wrap(atan2(y, x) − φ))``
    (eq. 78 corrected), energy drift ``E(T)/E(0) − 1`` per robot."""
    ds = xr.open_dataset(nc, engine="h5netcdf")
    x, y, phi, E, t = (
        ds[k].values for k in ("object_x", "object_y", "object_phi", "energy", "time")
    )
    ds.close()
    rms = lambda z: float(np.sqrt(np.mean(z**2)))  # noqa: E731
    return {
        "contour_error_rms": rms(np.hypot(x, y) - 1.0),
        "orientation_error_rms": rms(np.angle(np.exp(1j * (np.arctan2(y, x) - phi)))),
        "energy_drift": list(E[-1] / E[0] - 1.0),
        "window": [t[0], t[-1]],
    }


def test_run_writes_everything(paper_run):
    """``run`` writes what it claims: three decodable figures (RGBA images with content),
    and a summary whose metrics are those of the arrays in result.nc (recomputed here in
    closed form; measured agreement ≤ 1.1e-15 relative)."""
    import imageio.v2 as imageio

    for name in ("fig_trajectories.png", "fig_orientation.png", "fig_energy.png"):
        img = np.asarray(imageio.imread(paper_run / name))
        assert img.ndim == 3 and img.shape[2] in (3, 4) and min(img.shape[:2]) >= 300, name
        # measured 487, 646, 1209 distinct colours: axes, curves and labels were drawn
        assert len(np.unique(img.reshape(-1, img.shape[2]), axis=0)) > 100, name
    summary = json.loads((paper_run / "summary.json").read_text())
    assert summary["status"] == "ok" and summary["diverged_at"] is None
    for key in ("metrics", "margins", "wall_time_s", "realtime_factor"):
        assert key in summary
    m, ref = summary["metrics"], recomputed_metrics(paper_run / "result.nc")
    for key, value in ref.items():
        assert m[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    assert m["contour_error_rms"] > 0.2  # 1 s from x_o = (1.3, 0): still far from the contour


def test_netcdf_self_describing(paper_run):
    ds = xr.open_dataset(paper_run / "result.nc", engine="h5netcdf")
    assert ds["object_x"].attrs["units"] == "m"
    assert ds["torque_right"].dims == ("time", "robot")
    assert ds["time"].attrs["units"] == "s"
    assert "paper" in ds.attrs["scenario"] and ds.attrs["pvfc_version"] == pvfc.__version__
    assert ds.sizes["time"] == 500 and ds.sizes["robot"] == 2
    ds.close()
    r = pvfc.load_result(paper_run / "result.nc")
    assert r.scenario.name == "paper" and r.scenario.duration == 1.0


def test_rerun_from_result_is_bit_identical(paper_run, tmp_path):
    res = runner.invoke(
        app,
        ["run", str(paper_run / "result.nc"), "--out", str(tmp_path), "--quiet", "--no-figures"],
    )
    assert res.exit_code == 0, res.output
    assert "identical (bit for bit)" in res.output
    a = pvfc.load_result(paper_run / "result.nc")
    b = pvfc.load_result(tmp_path / "result.nc")
    for k in a.data:
        assert a.data[k].tobytes() == b.data[k].tobytes(), k


def test_same_seed_same_result_with_noise():
    noisy = ["sensors.force.noise_std=0.2", "sensors.joint_encoder.noise_std=0.001"]
    a = pvfc.simulate(pvfc.load_scenario("paper", *noisy, duration=0.5, seed=7))
    b = pvfc.simulate(pvfc.load_scenario("paper", *noisy, duration=0.5, seed=7))
    c = pvfc.simulate(pvfc.load_scenario("paper", *noisy, duration=0.5, seed=8))
    for k in a.data:
        assert a.data[k].tobytes() == b.data[k].tobytes(), k
    assert not np.array_equal(a["force_meas_x"], c["force_meas_x"])


def test_plot_animate_compare(paper_run, tmp_path):
    nc = str(paper_run / "result.nc")
    r = runner.invoke(app, ["plot", nc, "--out", str(tmp_path / "figs")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "figs" / "fig_energy.png").exists()
    for ext in ("gif", "mp4"):
        f = tmp_path / f"anim.{ext}"
        r = runner.invoke(app, ["animate", nc, "--out", str(f), "--max-frames", "3"])
        assert r.exit_code == 0, r.output
        assert f.stat().st_size > 1000
    import imageio.v2 as imageio

    assert len(imageio.mimread(tmp_path / "anim.gif")) == 3
    # compare two different runs: each row holds the metrics of its own file (closed
    # forms from the arrays, as above), and the stiffer orientation PD shows in its row
    other = tmp_path / "kp4"
    r = runner.invoke(
        app,
        ["run", "paper", "--set", "controller.Kp=4", "--out", str(other), *SHORT, "--no-figures"],
    )
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app, ["compare", nc, str(other / "result.nc"), "--out", str(tmp_path / "cmp")]
    )
    assert r.exit_code == 0, r.output
    assert "contour_error_rms" in r.output
    rows = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert len(rows) == 2
    for row, f in zip(rows, (paper_run, other), strict=True):
        for key, value in recomputed_metrics(f / "result.nc").items():
            assert row[key] == pytest.approx(value, rel=1e-12, abs=1e-15), key
    # measured 8.05e-3 rad (K_p = 2) and 6.01e-3 rad (K_p = 4)
    assert rows[1]["orientation_error_rms"] < 0.85 * rows[0]["orientation_error_rms"]
    assert (tmp_path / "cmp" / "compare_trajectories.png").exists()
    r = runner.invoke(app, ["animate", nc, "--out", str(tmp_path / "x.avi")])
    assert r.exit_code == 2


def test_info_commands():
    r = runner.invoke(app, ["presets"])
    assert r.exit_code == 0 and "paper" in r.output
    r = runner.invoke(app, ["schema"])
    assert r.exit_code == 0
    schema = json.loads(r.output)
    assert "controller" in schema["properties"]
    r = runner.invoke(app, ["validate", "paper"])
    assert r.exit_code == 0 and "valid" in r.output
    r = runner.invoke(app, ["check", "paper"])
    assert r.exit_code == 0 and "checks passed" in r.output
    r = runner.invoke(app, ["check", "paper", "--set", "robots.overrides.I_b=1.0"])
    assert r.exit_code == 0 and "predicted unstable" in r.output


def test_diverging_run_exit_1_keeps_results(tmp_path):
    r = runner.invoke(
        app,
        [
            "run",
            "paper",
            "--set",
            "robots.overrides.I_b=1.0",
            "--out",
            str(tmp_path),
            "--duration",
            "5",
            "-q",
        ],
    )
    assert r.exit_code == 1, r.output
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["status"] == "diverged" and 0 < s["diverged_at"] < 5
    ds = xr.open_dataset(tmp_path / "result.nc", engine="h5netcdf")
    assert ds.attrs["status"] == "diverged"
    assert np.all(np.isfinite(ds["object_x"].values))
    ds.close()


BAD = [
    ("field:\n  radus: 1.0\n", "field.radus", "did you mean 'radius'"),
    ("duration: fast\n", "duration", "valid number"),
    ("payload:\n  type: rod\n  mass: -2\n", "payload.mass", "greater than 0"),
    ("robots:\n  overrides:\n    h: 0\n", "robots.overrides.h", "≠ 0"),
    ("controller:\n  rho: [0.5, 0.6]\n", "rho must sum to 1", "1.1"),
    ("timing:\n  period: 0.002\n  physics_step: 0.0015\n", "integer multiple", "physics_step"),
    ("", "empty", "mapping"),
    ("initial:\n  heading: sideways\n", "initial.heading", "against_travel"),
    ("contrller: {}\n", "contrller", "did you mean 'controller'"),
]


@pytest.mark.parametrize("text,key,hint", BAD)
def test_invalid_files_exit_2(tmp_path, text, key, hint):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    for cmd in (["validate", str(f)], ["run", str(f), "--out", str(tmp_path / "o"), "-q"]):
        r = runner.invoke(app, cmd)
        assert r.exit_code == 2, (cmd, r.output)
        assert key in r.output and hint in r.output, r.output
    assert not (tmp_path / "o").exists()


def test_missing_file_and_unknown_preset():
    r = runner.invoke(app, ["run", "nope.yaml", "-q"])
    assert r.exit_code == 2 and "not found" in r.output
    r = runner.invoke(app, ["run", "nopreset", "-q"])
    assert r.exit_code == 2 and "unknown preset" in r.output
    r = runner.invoke(app, ["plot", "missing.nc"])
    assert r.exit_code == 2 and "not found" in r.output
    r = runner.invoke(app, ["run", "paper", "--set", "controller.mu", "-q"])
    assert r.exit_code == 2 and "key.path=value" in r.output


def test_toml_and_degrees(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(
        'name = "t"\nduration = 0.1\n[controller]\nphi_off_deg = 90\n'
        '[field]\ntype = "ellipse"\nangle_deg = 30\n'
    )
    s = pvfc.load_scenario(f)
    assert s.controller.phi_off == pytest.approx(np.pi / 2)
    assert s.field.angle == pytest.approx(np.pi / 6)
    with pytest.raises(ScenarioError, match="not both"):
        pvfc.load_scenario("paper", controller={"phi_off": 0.1, "phi_off_deg": 3})


def test_python_api_overrides():
    s = pvfc.load_scenario("paper", controller__mu=2.0, duration=3.0)
    assert s.controller.mu == 2.0 and s.duration == 3.0 and s.controller.rho == [0.5, 0.5]
    with pytest.raises(ScenarioError, match=r"controller\.mu"):
        pvfc.load_scenario("paper", controller__mu=-1)


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.txt"
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        with open(tmp, "w") as f:
            f.write("partial")
        raise RuntimeError("interrupted")
    assert not target.exists() and list(tmp_path.iterdir()) == []


def test_compare_runs_each_controller(tmp_path):
    r = runner.invoke(
        app,
        ["compare", "--run", "hold", "--set", "duration=11.0", "--set", "disturbances.0.start=10.2",
         "--set", "disturbances.0.duration=0.5", "--out", str(tmp_path)],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    for t in ("decentralized", "centralized", "tracking"):
        assert (tmp_path / t / "result.nc").exists()
    assert (tmp_path / "compare_contact.png").exists()
    rows = json.loads((tmp_path / "compare.json").read_text())
    assert [row["label"] for row in rows] == [
        f"hold ({t})" for t in ("decentralized", "centralized", "tracking")
    ]
    assert rows[2]["peak_contact_force"] > rows[0]["peak_contact_force"]


def test_preset_name_beside_a_folder_of_that_name(tmp_path, monkeypatch):
    (tmp_path / "paper").mkdir()  # e.g. an earlier `--out paper`
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["validate", "paper"])
    assert r.exit_code == 0, r.output


def _imports_jax(*args: str) -> bool:
    """Whether ``pvfc ARGS`` in a new process imports JAX (``-X importtime`` lists every
    module imported, one per line, the name last)."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "pvfc.cli", *args],
        capture_output=True, text=True, check=False,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    names = [ln.rsplit("|", 1)[-1].strip() for ln in proc.stderr.splitlines() if "|" in ln]
    return any(n.split(".")[0] in ("jax", "jaxlib") for n in names)


@pytest.mark.parametrize(
    "args", [("--help",), ("presets",), ("schema",), ("validate", "paper")], ids=str
)
def test_quick_commands_import_no_jax(args):
    """``--help``, ``presets``, ``schema`` and ``validate`` start without JAX (~2 s)."""
    assert not _imports_jax(*args)


def test_validate_result_file_imports_no_jax(paper_run):
    """Validating a RESULT.nc reads its scenario, not the robots' geometry (JAX)."""
    assert not _imports_jax("validate", str(paper_run / "result.nc"))


def test_run_prints_the_runs_warnings(tmp_path):
    """A run that does not diverge but loses passivity says so (issue 12): the CLI prints
    the summary's warnings, and summary.json carries the same list."""
    r = CliRunner().invoke(
        app,
        ["run", "paper", "--set", "sensors.joint_encoder.noise_std=0.003", "--duration", "4",
         "--no-figures", "-q", "--out", str(tmp_path / "o")],
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    warnings = json.loads((tmp_path / "o" / "summary.json").read_text())["warnings"]
    assert any(w.startswith("passivity lost") for w in warnings)  # +160 % at 3 mrad
    assert all(w[:30] in r.output for w in warnings)
