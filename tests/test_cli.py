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


def _imports_jax(*args: str, code: int = 0) -> bool:
    """Whether ``pvfc ARGS`` in a new process (exit code ``code``) imports JAX
    (``-X importtime`` lists every module imported, one per line, the name last)."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "pvfc.cli", *args],
        capture_output=True, text=True, check=False,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )  # fmt: skip
    assert proc.returncode == code, proc.stderr[-2000:]
    names = [ln.rsplit("|", 1)[-1].strip() for ln in proc.stderr.splitlines() if "|" in ln]
    return any(n.split(".")[0] in ("jax", "jaxlib") for n in names)


@pytest.mark.parametrize("args", [("--help",), ("presets",), ("schema",)], ids=str)
def test_quick_commands_import_no_jax(args):
    """``--help``, ``presets`` and ``schema`` start without JAX (~2 s). ``validate``
    runs the checks a run makes before it starts (issue 29: it refuses what ``run``
    refuses, the energy margin of the built loop among them), so it builds the loop."""
    assert not _imports_jax(*args)


@pytest.mark.parametrize("args", [("validate", "paper", "--set", "controller.mu=-1"),
                                  ("check", "paper", "--set", "duration=-1"),
                                  ("validate", "no_such_file.yaml")], ids=str)  # fmt: skip
def test_refused_input_is_answered_without_jax(args):
    """A scenario that the schema or the limits refuse is answered (exit 2) before the
    checks' imports: no JAX (~2–3 s of start-up) for a typo."""
    assert not _imports_jax(*args, code=2)


def test_validate_result_file_checks_its_digest(paper_run, tmp_path):
    """Validating a RESULT.nc checks its ``content_sha256`` and its scenario's pre-run
    checks; an untouched file is valid."""
    r = CliRunner().invoke(app, ["validate", str(paper_run / "result.nc")])
    assert r.exit_code == 0, r.output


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


# -- a thin CLI: each command one library function, the same result from Python (issue 27)
def test_cli_is_thin():
    """cli.py ≤ 450 lines, and each command's code (after its signature of options and
    its docstring) ≤ 35 lines: the work is the library's (AST)."""
    import ast
    import pathlib

    import pvfc.cli

    src = pathlib.Path(pvfc.cli.__file__).read_text(encoding="utf-8")
    assert len(src.splitlines()) <= 450
    commands = {}
    for node in ast.parse(src).body:
        if isinstance(node, ast.FunctionDef) and any(
            "app.command" in ast.unparse(d) for d in node.decorator_list
        ):
            body = node.body[1:] if ast.get_docstring(node) else node.body
            commands[node.name] = body[-1].end_lineno - body[0].lineno + 1
    assert len(commands) >= 13 and {"run", "compare", "sweep", "tune_cmd"} <= set(commands)
    assert max(commands.values()) <= 35, commands


def _arrays_equal(a, b) -> None:
    assert a.time.tobytes() == b.time.tobytes()
    assert set(a.data) == set(b.data)
    for k in a.data:
        assert a.data[k].tobytes() == b.data[k].tobytes(), k


def test_run_to_folder_is_pvfc_run(paper_run, tmp_path):
    """``pvfc.run_to_folder`` writes the arrays ``pvfc run`` wrote, bit for bit, with the
    same metrics; from the result file it is a re-run that reproduces it."""
    out = pvfc.run_to_folder("paper", tmp_path / "lib", duration=1.0, figures=False)
    assert out.written and not out.rerun and out.out == tmp_path / "lib"
    cli_res, lib_res = (pvfc.load_result(p / "result.nc") for p in (paper_run, tmp_path / "lib"))
    _arrays_equal(cli_res, lib_res)
    _arrays_equal(cli_res, out.result)
    summaries = [json.loads((p / "summary.json").read_text()) for p in (paper_run, out.out)]
    assert summaries[0]["metrics"] == summaries[1]["metrics"]
    again = pvfc.run_to_folder(paper_run / "result.nc", tmp_path / "again", figures=False)
    assert again.rerun and again.differences == [] and again.written
    with pytest.raises(ScenarioError, match="which this changed run would replace"):
        pvfc.run_to_folder(paper_run / "result.nc", paper_run, duration=0.5)


def test_compare_is_pvfc_compare(paper_run, tmp_path):
    """``pvfc.compare`` writes the compare.json (and the figures) of ``pvfc compare``;
    its rows are the file's."""
    nc = paper_run / "result.nc"
    r = runner.invoke(app, ["compare", str(nc), str(nc), "--out", str(tmp_path / "cli")])
    assert r.exit_code == 0, r.output
    c = pvfc.compare([nc, nc], tmp_path / "lib")
    text = (tmp_path / "cli" / "compare.json").read_text()
    assert (tmp_path / "lib" / "compare.json").read_text() == text
    labels = ["paper (decentralized)", "paper (decentralized) [2]"]
    assert [row["label"] for row in c.rows] == labels
    assert json.loads(text) == json.loads(json.dumps(c.rows))  # all finite: nothing nulled
    assert sorted(p.name for p in c.figures) == sorted(
        p.name for p in (tmp_path / "cli").glob("compare_*.png")
    )
    with pytest.raises(ScenarioError, match="more than once"):
        pvfc.compare(run="paper", controllers="tracking,tracking", out=tmp_path / "x")
    assert not (tmp_path / "x").exists()


def test_plot_and_animate_files_are_the_commands(paper_run, tmp_path):
    """``plot_file`` and ``animate_file`` write the bytes ``pvfc plot`` and ``pvfc animate``
    write."""
    from pvfc.io.figure_files import animate_file, plot_file

    nc = paper_run / "result.nc"
    r = runner.invoke(app, ["plot", str(nc), "--out", str(tmp_path / "cli")])
    assert r.exit_code == 0, r.output
    paths = plot_file(nc, tmp_path / "lib")
    assert len(paths) >= 3
    for p in paths:
        assert p.read_bytes() == (tmp_path / "cli" / p.name).read_bytes(), p.name
    gif = tmp_path / "cli.gif"
    r = runner.invoke(app, ["animate", str(nc), "--out", str(gif), "--max-frames", "2"])
    assert r.exit_code == 0, r.output
    path, fallback = animate_file(nc, tmp_path / "lib.gif", max_frames=2)
    assert fallback is None and path.read_bytes() == gif.read_bytes()
    with pytest.raises(ScenarioError, match="--fps must be an integer from 1 to 120, got 0"):
        animate_file(nc, tmp_path / "x.gif", fps=0)


def test_export_mjcf_is_the_command(tmp_path):
    pytest.importorskip("mujoco")
    from pvfc.scenarios.export import scenario_mjcf

    f = tmp_path / "m.xml"
    r = runner.invoke(app, ["export-mjcf", "paper", "--out", str(f)])
    assert r.exit_code == 0, r.output
    assert f.read_text() == scenario_mjcf(pvfc.load_scenario("paper"))


TINY_STUDY = """\
name: tiny
base: paper
set: {duration: 0.2, metrics.last: 0.2}
grid: {controller.mu: [1.0, 2.0]}
chunk_size: 1
"""


def test_sweep_and_rerun_are_the_commands(tmp_path):
    """``pvfc.study.sweep`` gives ``pvfc sweep``'s table, ``rerun_to_folder`` the arrays of
    ``pvfc sweep-rerun`` (both in this process: ``--workers 0``)."""
    from pvfc.study import read_table, rerun_to_folder, sweep

    f = tmp_path / "study.yaml"
    f.write_text(TINY_STUDY)
    r = runner.invoke(app, ["sweep", str(f), "-o", str(tmp_path / "cli"), "--workers", "0", "-q"])
    assert r.exit_code == 0, r.output
    res = sweep(f, tmp_path / "lib", workers=0)
    assert res.n_variants == 2 and len(res.computed_chunks) == 2
    a, b = (read_table(tmp_path / d) for d in ("cli", "lib"))
    a, b = (t.drop(columns=["summary"], errors="ignore") for t in (a, b))
    assert a.equals(b)
    r = runner.invoke(app, ["sweep-rerun", str(tmp_path / "cli"), "1", "--out",
                            str(tmp_path / "v1"), "--no-figures"])  # fmt: skip
    assert r.exit_code == 0, r.output
    lib = rerun_to_folder(tmp_path / "lib", 1, tmp_path / "w1", figures=False)
    _arrays_equal(pvfc.load_result(tmp_path / "v1" / "result.nc"), lib)
    assert lib.metrics["contour_error_rms"] == b.loc[1, "contour_error_rms"]
    with pytest.raises(ScenarioError, match="would replace the study folder"):
        rerun_to_folder(tmp_path / "lib", 0, tmp_path)


def test_tune_options_are_read_by_the_library(tmp_path):
    """``--bound``, ``--weight`` and ``--window`` are read by ``parse_bounds`` and
    ``Objective.parse``: the CLI's refusals are the library's messages (exit 2)."""
    from pvfc.analysis.tune import Objective, parse_bounds, parse_keys

    assert parse_bounds(["controller.Kp = 1:3"]) == {"controller.Kp": (1.0, 3.0)}
    o = Objective.parse(["energy=2", "contour=5"], "0.5:1.5")
    assert (o.energy, o.contour, o.window, o.orientation) == (2.0, 5.0, (0.5, 1.5), 1.0e3)
    assert parse_keys(" a, b,,") == ["a", "b"] and parse_keys(["a"]) == ["a"]
    for opts, words in (
        (["--bound", "controller.Kd"], "--bound expects key=lo:hi"),
        (["--bound", "controller.Kd=5:1"], "expects finite lo < hi (key=lo:hi), got lo = 5, hi = 1"),
        (["--bound", "controller.Kd=0:inf"], "expects finite lo < hi"),
        (["--weight", "window=1"], "--weight expects one of contour, orientation"),
        (["--window", "1"], "--window expects t0:t1, got '1'"),
    ):
        r = runner.invoke(app, ["tune", "paper", "--vary", "controller.Kd", *opts,
                                "--out", str(tmp_path / "t.json"), "-q"])  # fmt: skip
        assert r.exit_code == 2 and words in r.output, r.output
    assert not (tmp_path / "t.json").exists()


@pytest.mark.slow
def test_tune_is_pvfc_tune(tmp_path):
    """``pvfc.analysis.tune`` with the parsed options gives ``pvfc tune``'s steps."""
    from pvfc.analysis.tune import Objective, parse_bounds, tune

    r = runner.invoke(app, [
        "tune", "paper", "--vary", "controller.Kd", "--steps", "2", "--duration", "0.5",
        "--bound", "controller.Kd=0.5:20", "--weight", "energy=2", "--window", "0.2:0.5",
        "-q", "--out", str(tmp_path / "cli.json"),
    ])  # fmt: skip
    assert r.exit_code == 0, r.output
    res = tune("paper", "controller.Kd", duration=0.5, steps=2,
               bounds=parse_bounds(["controller.Kd=0.5:20"]),
               objective=Objective.parse(["energy=2"], "0.2:0.5"), out=tmp_path / "lib.json")  # fmt: skip
    cli = json.loads((tmp_path / "cli.json").read_text())
    for key in ("initial", "best", "final", "bounds", "objective", "overrides"):
        assert cli[key] == json.loads(json.dumps(res.to_dict()[key])), key
    assert [h["values"] for h in cli["history"]] == [h["values"] for h in res.history]
