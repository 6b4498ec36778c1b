"""Hostile and careless input (issue 13): each class through the real command line.

Every class has at least one test in a subprocess (``python -m pvfc.cli``, the
package found from ``pvfc.__file__``, ``tmp_path`` as the working folder) asserting the
exit code, no traceback, the key named in the message, nothing under the final name
and nothing outside ``--out``. Further cases of a class run in-process (Typer's
runner, the loader) because a subprocess costs a JAX import each.
"""

from __future__ import annotations

import contextlib
import gc
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5netcdf
import numpy as np
import pytest
import xarray as xr
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import pvfc
from conftest import dead_pid
from pvfc.cli import app
from pvfc.io import output
from pvfc.io.netcdf import load_result
from pvfc.safeio import safe_yaml
from pvfc.safeio.render import quote
from pvfc.scenarios import limits
from pvfc.scenarios.load import (
    ScenarioError,
    load_scenario,
    parse_yaml,
    preset_names,
    read_mapping,
    scenario_yaml,
    validate,
)
from pvfc.scenarios.schema import Scenario

SRC = Path(pvfc.__file__).resolve().parents[1]
ENV = {
    **os.environ,
    "PYTHONPATH": os.pathsep.join([str(SRC), *filter(None, [os.environ.get("PYTHONPATH")])]),
    "MPLBACKEND": "Agg",
}
runner = CliRunner()
SHORT = ["--duration", "0.2", "-q"]


def cli(*args: str, cwd: Path, env: dict | None = None, timeout: float = 180):
    """``pvfc ARGS`` in a new process."""
    return subprocess.run(
        [sys.executable, "-m", "pvfc.cli", *args],
        cwd=cwd,
        env=env or ENV,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def input_error(r, *words: str) -> None:
    """Exit code 2, no traceback, every word in the message."""
    text = getattr(r, "stderr", None)
    text = r.output if text is None else text
    code = getattr(r, "returncode", getattr(r, "exit_code", None))
    assert code == 2, (code, text)
    assert "Traceback" not in text, text
    for w in words:
        assert w in text, (w, text)


def tree(root: Path) -> set[str]:
    """Every path under ``root``, relative."""
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def bomb_yaml(levels: int = 9, key: str = "name") -> str:
    """A few lines whose aliases stand for 10**levels nodes under ``key``."""
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]")
    return "\n".join(lines) + f"\n{key}: *a{levels - 1}\n"


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """A short paper run written by the real command line (its folder)."""
    cwd = tmp_path_factory.mktemp("base")
    r = cli("run", "paper", *SHORT, "--out", "paper", cwd=cwd)
    assert r.returncode == 0, r.stderr
    return cwd / "paper"


def tamper(path: Path, what: str) -> None:
    """Change a result file in place, as an editor (or a bit flip) would."""
    with h5netcdf.File(path, "a") as f:
        if what == "array":
            v = f.variables["object_x"]
            a = v[:]
            a[3] += 1e-12
            v[:] = a
        elif what == "scenario":
            f.attrs["scenario"] = f.attrs["scenario"].replace("mu: 1.0", "mu: 1.5")
        elif what == "name":
            f.attrs["scenario"] = f.attrs["scenario"].replace("name: paper", "name: renamed")
        elif what == "no digest, scenario":
            del f.attrs["content_sha256"]
            f.attrs["scenario"] = f.attrs["scenario"].replace("mu: 1.0", "mu: 1.5")
        elif what == "robot coordinate":
            f.variables["robot"][:] = f.variables["robot"][:][::-1]
        elif what == "added coordinate":
            f.dimensions["extra"] = 2
            f.create_variable("extra", ("extra",), data=np.array([1.0, 2.0]))
        elif what == "attribute":
            f.attrs["seed"] = 7
        else:
            raise ValueError(what)


# -- 1. a re-run into its own folder -----------------------------------------------------
def test_rerun_into_own_folder_reports_tampering_and_keeps_the_file(base, tmp_path):
    own = tmp_path / "runs" / "paper"  # the default --out of the paper scenario
    shutil.copytree(base, own)
    tamper(own / "result.nc", "array")
    before = (own / "result.nc").read_bytes()
    r = cli("run", "runs/paper/result.nc", "-q", "--no-figures", cwd=tmp_path)
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr
    assert "DIFFER" in r.stdout and "object_x" in r.stdout and "content_sha256" in r.stdout
    assert "--force" in r.stderr
    assert (own / "result.nc").read_bytes() == before
    assert tree(tmp_path) == {"runs", "runs/paper", *(f"runs/paper/{n}" for n in tree(base))}


@pytest.mark.parametrize("what", ["scenario", "name"])
def test_rerun_tampered_scenario_differs_and_force_replaces(base, tmp_path, what):
    own = tmp_path / "own"
    shutil.copytree(base, own)
    tamper(own / "result.nc", what)
    before = (own / "result.nc").read_bytes()
    args = ["run", str(own / "result.nc"), "--out", str(own), "-q", "--no-figures"]
    r = runner.invoke(app, args)
    assert r.exit_code == 3, r.output
    assert "DIFFER" in r.output and (own / "result.nc").read_bytes() == before
    r = runner.invoke(app, [*args, "--force"])
    assert r.exit_code == 3, r.output
    new = load_result(own / "result.nc")
    assert new.extra["digest_ok"] is True and (own / "result.nc").read_bytes() != before


def test_rerun_untouched_into_own_folder_is_identical(base, tmp_path):
    own = tmp_path / "own"
    shutil.copytree(base, own)
    old = load_result(own / "result.nc")
    r = runner.invoke(app, ["run", str(own / "result.nc"), "--out", str(own), "-q"])
    assert r.exit_code == 0, r.output
    assert "identical (bit for bit)" in r.output
    new = load_result(own / "result.nc")
    for k in old.data:
        assert old.data[k].tobytes() == new.data[k].tobytes(), k


def test_changed_run_refuses_to_replace_its_source(base, tmp_path):
    own = tmp_path / "own"
    shutil.copytree(base, own)
    before = (own / "result.nc").read_bytes()
    r = runner.invoke(
        app, ["run", str(own / "result.nc"), "--out", str(own), "--set", "controller.mu=2", "-q"]
    )
    input_error(r, "--force")
    assert (own / "result.nc").read_bytes() == before


# -- 2. the scenario name stays inside runs/ ----------------------------------------------
def test_name_cannot_escape_the_output_folder(tmp_path):
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    (work / "s.yaml").write_text("name: ../../elsewhere\nduration: 0.2\n")
    r = cli("run", "s.yaml", "-q", "--no-figures", cwd=work)
    assert r.returncode == 0, r.stderr
    assert tree(tmp_path) == {
        "a",
        "a/b",
        "a/b/s.yaml",
        "a/b/runs",
        "a/b/runs/elsewhere",
        "a/b/runs/elsewhere/result.nc",
        "a/b/runs/elsewhere/summary.json",
        "a/b/runs/elsewhere/.pvfc-manifest.json",
    }


@pytest.mark.parametrize(
    "name,want",
    [
        ("/abs/elsewhere", "abs_elsewhere"),
        ("..", "scenario"),
        ("", "scenario"),
        ("a\0b", "a_b"),
        ("x/../../y", "x_.._.._y"),
        (".hidden", "hidden"),
        ("ok-1.2", "ok-1.2"),
        ("C:\\win", "C_win"),
        ("é l", "é_l"),
    ],
)
def test_safe_component(name, want):
    got = output.safe_component(name)
    assert got == want
    assert "/" not in got and got not in ("", ".", "..") and "\0" not in got


def test_embedded_name_of_a_result_cannot_escape(base, tmp_path, monkeypatch):
    f = tmp_path / "r.nc"
    shutil.copy(base / "result.nc", f)
    with h5netcdf.File(f, "a") as h:
        h.attrs["scenario"] = h.attrs["scenario"].replace("name: paper", f"name: {tmp_path}/x")
    work = tmp_path / "w"
    work.mkdir()
    monkeypatch.chdir(work)
    r = runner.invoke(app, ["run", str(f), "-q", "--no-figures"])
    assert r.exit_code == 3, r.output  # the file was changed after it was written
    assert not (tmp_path / "x").exists()
    assert (work / "runs" / output.safe_component(f"{tmp_path}/x") / "result.nc").is_file()


# -- 3. alias bombs: bounded messages, no hang ----------------------------------------------
def test_alias_bomb_file_refused_quickly(tmp_path):
    (tmp_path / "bomb.yaml").write_text(bomb_yaml())
    r = cli("validate", "bomb.yaml", cwd=tmp_path, timeout=120)  # a hang fails here
    input_error(r, "bomb.yaml", "aliases")
    assert len(r.stderr) < 2000


def test_alias_bomb_in_a_result_file(base, tmp_path):
    f = tmp_path / "r.nc"
    shutil.copy(base / "result.nc", f)
    with h5netcdf.File(f, "a") as h:
        h.attrs["scenario"] = bomb_yaml(key="initial")
    for cmd in (["run", str(f), "-q", "--out", str(tmp_path / "o")], ["plot", str(f)]):
        input_error(runner.invoke(app, cmd), "aliases")
    assert not (tmp_path / "o").exists()


@pytest.mark.timeout(120)  # 10**40 nodes walked would never end
def test_bounded_messages_for_python_bombs():
    b: list = [1] * 10
    for _ in range(40):
        b = [b] * 10  # 10**40 nodes, a few kilobytes
    for key in ("name", "description"):
        with pytest.raises(ScenarioError) as e:
            validate({key: b})
        assert key in str(e.value) and len(str(e.value)) < 400
    with pytest.raises(ScenarioError, match=r"initial\.heading"):
        validate({"initial": {"heading": b}})
    with pytest.raises(ScenarioError, match="more than"):
        load_scenario("paper", initial={"heading": b})
    assert len(quote(b)) <= 200 and len(quote("x" * 10**7)) <= 200
    assert "digits" in quote(10**5000)


@pytest.mark.parametrize(
    "text,words",
    [
        ("a: &a [*a]\n", ["aliases"]),
        ("a: " + "[" * 5000 + "]" * 5000 + "\n", ["deeper"]),
        ("a: " + "{b: " * 3000 + "1" + "}" * 3000 + "\n", ["deeper"]),
        ("a0: &a0 [1]\n" + "".join(f"a{i}: &a{i} [*a{i - 1}]\n" for i in range(1, 80)), ["deeper"]),
    ],
    ids=["recursive", "deep-lists", "deep-maps", "alias-chain"],
)
def test_yaml_structure_limits(text, words):
    with pytest.raises(ScenarioError) as e:
        parse_yaml(text, "t")
    for w in words:
        assert w in str(e.value)


# -- 4. NaN and ±inf rejected for every float ------------------------------------------------
def test_nan_in_a_list_refused_by_the_cli(tmp_path):
    r = cli(
        "run", "wall", "--set", "disturbances.0.point=[.nan,0.9]", "-q", "--out", "o", cwd=tmp_path
    )
    input_error(r, "disturbances.0.point.0", "finite")
    assert tree(tmp_path) == set()


def _leaves(data, path=()):
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _leaves(v, (*path, str(i)))
    else:
        yield ".".join(path), data


def _float_paths():
    # every float (or optional float, now null) of the resolved presets
    paths = {}
    for preset in preset_names():
        for variant in ([], ["payload={type: polygon, n: 3}", "controller.rho=null", "robots.each=null"]):
            s = load_scenario(preset, *variant)
            for p, v in _leaves(yaml.safe_load(scenario_yaml(s))):
                if (isinstance(v, float) or v is None) and p not in paths:
                    paths[p] = (preset, variant)
    return paths


FLOAT_PATHS = _float_paths()


@pytest.mark.parametrize("bad", [".nan", ".inf", "-.inf"])
def test_every_float_rejects_nan_and_inf(bad):
    assert len(FLOAT_PATHS) > 60
    for p, (preset, variant) in FLOAT_PATHS.items():
        with pytest.raises(ScenarioError) as e:
            load_scenario(preset, *variant, f"{p}={bad}")
        assert p in str(e.value), (p, str(e.value))


def test_nan_and_inf_from_options_and_files(tmp_path):
    input_error(runner.invoke(app, ["run", "paper", "--duration", "inf", "-q"]), "duration")
    input_error(runner.invoke(app, ["run", "paper", "--duration", "nan", "-q"]), "duration")
    (tmp_path / "s.toml").write_text("[payload]\nmass = nan\n")
    input_error(runner.invoke(app, ["validate", str(tmp_path / "s.toml")]), "payload.mass")
    with pytest.raises(ScenarioError, match=r"controller\.mu"):
        load_scenario("paper", controller__mu=float("inf"))


# -- 5. no tracebacks for invalid input ---------------------------------------------------------
def test_non_utf8_file_exit_2(tmp_path):
    (tmp_path / "s.yaml").write_bytes(b"name: \xff\xfe\n")
    input_error(cli("validate", "s.yaml", cwd=tmp_path), "s.yaml", "UTF-8")


BAD_FILES = [
    ("a: " + "[" * 5000 + "]" * 5000 + "\n", "deeper"),
    ("1: 2\n", "key 1"),
    ("on: 2\n", "not a string"),
    ("seed: 1.0e+29\n", "seed"),
    ("seed: 100000000000000000000000000000\n", "seed"),
    ("seed: " + "9" * 5000 + "\n", "digits"),
    ("timing: {physics_step: 5.0e-324}\n", "timing"),
    ("payload: {type: polygon, n: 100000}\n", "payload.n"),
    ("duration: 1.0e9\n", "memory"),
    ("x" * 100 + ": 1\n", "unknown key"),
    ("- 1\n- 2\n", "mapping"),
    ("!!binary aGVsbG8=\n", "mapping"),
    ("name: !!python/object:os.system x\n", "cannot parse"),
]


@pytest.mark.parametrize("text,word", BAD_FILES, ids=[w for _, w in BAD_FILES])
def test_bad_files_exit_2(tmp_path, text, word):
    f = tmp_path / "s.yaml"
    f.write_text(text)
    for cmd in ("validate", "check"):
        input_error(runner.invoke(app, [cmd, str(f)]), word)
    input_error(runner.invoke(app, ["run", str(f), "-q", "--out", str(tmp_path / "o")]), word)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "assignment,words",
    [
        ("sensors.observer.poles.5=-10", ["sensors.observer.poles.5", "out of range"]),
        ("sensors.observer.poles.x=", ["sensors.observer.poles", "not an index"]),
        ("sensors.observer.poles.0.x=1", ["sensors.observer.poles.0"]),
        ("controller.[/]=1", ["controller.[/]", "unknown key"]),
        ("controller..mu=1", ["empty key"]),
        ("seed=100000000000000000000000000000", ["seed"]),
        ("payload={type: polygon, n: 100000};controller.rho=null", ["payload.n", "1000"]),
        ("disturbances.0.type=bogus", ["disturbances.0", "bogus"]),
    ],
)
def test_bad_sets_exit_2(assignment, words):
    sets = [a for x in assignment.split(";") for a in ("--set", x)]
    input_error(runner.invoke(app, ["validate", "paper", *sets]), *words)


def test_memory_limit_refused_with_the_figure(monkeypatch, tmp_path):
    monkeypatch.chdir(tmp_path)
    s = load_scenario("paper")
    need = limits.estimate_memory(s)
    assert need == pytest.approx(limits.PEAK_FACTOR * (60 / 0.002) * (14 + 50) * 8, rel=1e-3)
    monkeypatch.setenv("PVFC_MAX_MEMORY", "1M")
    input_error(runner.invoke(app, ["run", "paper", "-q"]), "memory", "MB", "PVFC_MAX_MEMORY")
    monkeypatch.setenv("PVFC_MAX_MEMORY", "lots")
    input_error(runner.invoke(app, ["validate", "paper"]), "PVFC_MAX_MEMORY")
    assert tree(tmp_path) == set()


@pytest.mark.parametrize("sets", [[], ["payload={type: polygon, n: 3, radius: 0.5, mass: 3.0}",
                                         "controller.rho=null"]])  # fmt: skip
def test_the_log_size_estimate_is_the_built_loops_row(sets):
    """limits.ROW, known before anything is built, against the row the loop then logs."""
    import pvfc
    from pvfc.scenarios.build import build

    pvfc.configure()
    s = load_scenario("paper", *sets, duration=1.0)
    assert limits.log_bytes(s) == limits.samples(s) * build(s).loop.row_width * 8


def _write(ds: xr.Dataset, path: Path) -> Path:
    ds.to_netcdf(path, engine="h5netcdf")
    return path


def test_damaged_result_files_exit_2(base, tmp_path):
    ds = xr.open_dataset(base / "result.nc", engine="h5netcdf").load()
    blob = (base / "result.nc").read_bytes()
    (tmp_path / ".result.x.tmp.nc").write_bytes(blob[: len(blob) // 2])
    (tmp_path / "text.nc").write_text("not netcdf\n")
    bad = {
        "notime.nc": _write(xr.Dataset({"a": ("x", np.arange(3.0))}), tmp_path / "notime.nc"),
        "missing.nc": _write(ds.drop_vars("energy"), tmp_path / "missing.nc"),
        "zero.nc": _write(ds.isel(time=slice(0, 0)), tmp_path / "zero.nc"),
        "robots.nc": _write(ds.isel(robot=slice(0, 1)), tmp_path / "robots.nc"),
        ".result.x.tmp.nc": tmp_path / ".result.x.tmp.nc",
        "text.nc": tmp_path / "text.nc",
    }
    for attr, value, name in [
        ("scenario", "a: [\n", "badyaml.nc"),
        ("scenario", 5, "int.nc"),
        ("diverged_at", "soon", "text_da.nc"),
        ("status", "fine", "st.nc"),
    ]:
        d = ds.copy(deep=True)
        d.attrs[attr] = value
        bad[name] = _write(d, tmp_path / name)
    words = {
        "notime.nc": "time",
        "missing.nc": "energy",
        "zero.nc": "no samples",
        "robots.nc": "robots",
        "badyaml.nc": "scenario",
        "int.nc": "scenario",
        "text_da.nc": "diverged_at",
        "st.nc": "status",
        ".result.x.tmp.nc": "not a pvfc",
        "text.nc": "not a pvfc",
    }
    others = [
        lambda f: ["plot", str(f)],
        lambda f: ["animate", str(f), "--out", str(tmp_path / "a.gif")],
        lambda f: ["compare", str(f), "--out", str(tmp_path / "c")],
    ]
    for k, (name, f) in enumerate(bad.items()):  # each through run and one other command
        for cmd in (["run", str(f), "-q", "--out", str(tmp_path / "o")], others[k % 3](f)):
            input_error(runner.invoke(app, cmd), name, words[name])
    assert not any((tmp_path / n).exists() for n in ("o", "a.gif", "c"))


def test_bad_animate_options_exit_2(base, tmp_path):
    nc = str(base / "result.nc")
    gif = str(tmp_path / "a.gif")
    for opts, word in [
        (["--fps", "0"], "--fps"),
        (["--fps", "-5"], "--fps"),
        (["--speedup", "nan"], "--speedup"),
        (["--speedup", "0"], "--speedup"),
        (["--speedup", "inf"], "--speedup"),
        (["--max-frames", "0"], "--max-frames"),
    ]:
        input_error(runner.invoke(app, ["animate", nc, "--out", gif, *opts]), word)
    assert tree(tmp_path) == set()


def test_compare_different_robot_counts_exit_2(base, tmp_path):
    ds = xr.open_dataset(base / "result.nc", engine="h5netcdf").load()
    grown = {
        k: (
            v.dims,
            np.concatenate([v.values, v.values[:, -1:]], axis=1) if "robot" in v.dims else v.values,
            v.attrs,
        )
        for k, v in ds.data_vars.items()
    }
    three = xr.Dataset(grown, coords={"time": ds["time"], "robot": np.arange(3)}, attrs=ds.attrs)
    three.attrs["scenario"] = (
        ds.attrs["scenario"]
        .replace(
            "payload:\n  type: rod\n  half_length: 0.4\n  mass: 2.0\n  inertia: null",
            "payload:\n  type: polygon\n  n: 3",
        )
        .replace("  rho:\n  - 0.5\n  - 0.5\n", "  rho: null\n")
    )
    f = _write(three, tmp_path / "three.nc")
    assert load_result(f).n_robots == 3
    r = runner.invoke(
        app, ["compare", str(base / "result.nc"), str(f), "--out", str(tmp_path / "c")]
    )
    input_error(r, "same number of robots", "three.nc")
    assert not (tmp_path / "c").exists()


# -- 6. rich markup in user strings is never interpreted --------------------------------------
def test_markup_in_names_printed_as_text(tmp_path):
    (tmp_path / "s.yaml").write_text('name: "[/]"\n')
    r = cli("validate", "s.yaml", cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr
    assert "valid: [/]" in r.stdout


def test_markup_link_and_keys_not_rendered(tmp_path):
    (tmp_path / "s.yaml").write_text('name: "[link=http://example.com]click[/link] [bold]b"\n')
    r = runner.invoke(app, ["validate", str(tmp_path / "s.yaml")])
    assert r.exit_code == 0 and "[link=http://example.com]click[/link] [bold]b" in r.output
    input_error(runner.invoke(app, ["run", "paper", "--set", "[red]x[/]=1"]), "[red]x[/]")
    input_error(runner.invoke(app, ["run", "[/]", "-q"]), "unknown preset '[/]'")


# -- 7. output problems found before compiling ------------------------------------------------
# a run that would take minutes (1e5 s simulated, little memory): a refusal after the
# simulation would run past the subprocess timeout
LONG = ["--duration", "1e5", "--set", "timing.log_every=1000", "-q"]


def test_output_file_in_the_way_refused_up_front(tmp_path):
    (tmp_path / "o").write_text("mine\n")
    r = cli("run", "paper", *LONG, "--out", "o", cwd=tmp_path, timeout=60)
    input_error(r, "--out o", "not a folder")
    assert tree(tmp_path) == {"o"} and (tmp_path / "o").read_text() == "mine\n"


def test_output_problems_refused_up_front(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sj" / "summary.json").mkdir(parents=True)
    (tmp_path / "user").mkdir()
    (tmp_path / "user" / "notes.txt").write_text("mine\n")
    cases = [
        ("sj", "summary.json"),
        ("user", "notes.txt"),
        ("a\0b", "null byte"),
        (".", "current folder"),
        (str(tmp_path), "current folder"),
        ("/proc/pvfc-no/x", "--out"),
    ]
    before = tree(tmp_path)
    for dest, word in cases:
        r = runner.invoke(app, ["run", "paper", *LONG, "--out", dest])
        input_error(r, word)
    assert tree(tmp_path) == before


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_output_refused(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        input_error(runner.invoke(app, ["run", "paper", *LONG, "--out", str(ro / "x")]), "write")
        input_error(runner.invoke(app, ["run", "paper", *LONG, "--out", str(ro)]), "writable")
    finally:
        ro.chmod(0o700)


# -- 8. a result folder is written as a set ------------------------------------------------------
def _consistent(folder: Path) -> int:
    """The set in ``folder`` comes from one run (seed 2 without figures, another seed
    with them): its seed."""
    r = load_result(folder / "result.nc")
    s = json.loads((folder / "summary.json").read_text())
    assert s["seed"] == r.scenario.seed and s["simulated_s"] == pytest.approx(float(r.time[-1]))
    figs = {p.name for p in folder.glob("fig_*.png")}
    want = {"fig_trajectories.png", "fig_orientation.png", "fig_energy.png", "fig_estimates.png"}
    assert figs == (set() if r.scenario.seed == 2 else want)
    return r.scenario.seed


# the same duration as every other run here: one compiled program, from the cache
FIRST = ["--seed", "1", *SHORT]
SECOND = ["--seed", "2", *SHORT, "--no-figures"]


def test_second_run_replaces_the_whole_set(base, tmp_path):
    shutil.copytree(base, tmp_path / "o")  # a run with figures (seed 0)
    b = cli("run", "paper", *SECOND, "--out", "o", cwd=tmp_path)
    assert b.returncode == 0, b.stderr
    assert _consistent(tmp_path / "o") == 2
    assert tree(tmp_path) == {"o", "o/result.nc", "o/summary.json", "o/.pvfc-manifest.json"}


def test_concurrent_runs_never_mix(tmp_path):
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "pvfc.cli", "run", "paper", "--out", "o", *args],
            cwd=tmp_path,
            env=ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for args in (FIRST, SECOND)
    ]
    for p in procs:
        _, e = p.communicate(timeout=180)
        assert p.returncode == 0, e
    _consistent(tmp_path / "o")
    assert {p.split("/")[0] for p in tree(tmp_path)} == {"o"}


def test_killed_run_leaves_nothing_finished_and_is_cleaned(tmp_path):
    p = subprocess.Popen(
        [sys.executable, "-m", "pvfc.cli", "run", "paper", *LONG, "--out", "o"],
        cwd=tmp_path,
        env=ENV,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while not list(tmp_path.glob(".o.pvfc-tmp.*")) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert list(tmp_path.glob(".o.pvfc-tmp.*")), "no staging folder appeared"
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=30)
    assert not (tmp_path / "o").exists()
    r = cli("run", "paper", *SHORT, "--no-figures", "--out", "o", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    # the stale one is gone
    assert tree(tmp_path) == {"o", "o/result.nc", "o/summary.json", "o/.pvfc-manifest.json"}


@pytest.mark.parametrize("where", ["figure process", "this process"])
def test_interrupted_figures_leave_nothing(tmp_path, monkeypatch, where):
    """Ctrl-C while the figures are drawn: by the figures' process (while the command
    waits for it) or, when that process failed, by the command itself."""
    from pvfc.sim.result import Result
    from pvfc.viz.painter import Painter

    def interrupted(self, out_dir=None):
        (Path(out_dir) / "fig_trajectories.png").write_bytes(b"half")
        raise KeyboardInterrupt  # as Ctrl-C while the figures are drawn

    monkeypatch.setattr(Result, "plot", interrupted)
    if where == "figure process":

        def waiting(self):
            (tmp_path / "o").parent.joinpath("seen").write_text("")
            raise KeyboardInterrupt

        monkeypatch.setattr(Painter, "finish", waiting)
    else:
        monkeypatch.setattr(Painter, "finish", lambda self: "the figure process exited with 1")
    r = runner.invoke(app, ["run", "paper", *SHORT, "--out", str(tmp_path / "o")])
    assert r.exit_code != 0
    if where == "figure process":
        (tmp_path / "seen").unlink()
    assert tree(tmp_path) == set()


def test_stale_staging_folders(tmp_path):
    host = output._host()
    old = tmp_path / f".o.pvfc-tmp.{host}.{dead_pid()}.abc"
    alive = tmp_path / f".o.pvfc-tmp.{host}.{os.getpid()}.abc"
    remote = tmp_path / ".o.pvfc-tmp.elsewhere.1.abc"
    for d in (old, alive, remote):
        d.mkdir()
        (d / "result.nc").write_bytes(b"x" * 10)
    os.utime(remote, (time.time() - 2 * output.STALE_AGE_S,) * 2)
    removed = output.clean_stale(tmp_path, "o")
    assert set(removed) == {old, remote} and alive.exists()


# -- 9. summary.json is standard JSON --------------------------------------------------------------
def _strict(text: str):
    def refuse(name):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_summary_is_standard_json_with_nan_metrics(tmp_path):
    # a metrics window past the end of the run: every windowed metric is NaN
    r = cli(
        "run",
        "paper",
        *SHORT,
        "--no-figures",
        "--set",
        "metrics.window=[10,20]",
        "--set",
        "metrics.last=null",
        "--out",
        "o",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr
    s = _strict((tmp_path / "o" / "summary.json").read_text())
    assert s["metrics"]["contour_error_rms"] is None


def test_summary_json_writer():
    s = {"a": float("nan"), "b": [1.0, float("inf")], "c": np.float64("-inf"), "d": np.array([1.5])}
    assert _strict(output.summary_json(s)) == {"a": None, "b": [1.0, None], "c": None, "d": [1.5]}


# -- 10. smaller ------------------------------------------------------------------------------------
def test_validate_rejects_what_run_rejects(tmp_path):
    (tmp_path / "s.yaml").write_text("payload: {type: rod, mass: .inf}\n")
    input_error(runner.invoke(app, ["validate", str(tmp_path / "s.yaml")]), "payload.mass")
    (tmp_path / "d.yaml").write_text("duration: .inf\n")
    input_error(runner.invoke(app, ["check", str(tmp_path / "d.yaml")]), "duration")


def test_compare_validates_every_controller_first(tmp_path):
    r = runner.invoke(
        app,
        [
            "compare",
            "--run",
            "paper",
            "--controllers",
            "decentralized,bogus",
            "--out",
            str(tmp_path / "c"),
        ],
    )
    input_error(r, "bogus", "controller.type")
    assert tree(tmp_path) == set()
    r = runner.invoke(app, ["compare", "--run", "paper", "--controllers", "tracking,tracking"])
    input_error(r, "tracking")


def test_unwritable_cache_warns_once(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    cache.chmod(0o500)
    locked = False
    if os.access(cache, os.W_OK):  # root: only an immutable folder refuses writes
        locked = subprocess.run(["chattr", "+i", str(cache)], capture_output=True).returncode == 0
        if not locked:
            cache.chmod(0o700)
            pytest.skip("cannot make a folder unwritable here")
    try:
        env = {**ENV, "PVFC_CACHE_DIR": str(cache)}
        env.pop("PVFC_NO_CACHE", None)
        r = cli("run", "paper", *SHORT, "--no-figures", "--out", "o", cwd=tmp_path, env=env)
    finally:
        if locked:
            subprocess.run(["chattr", "-i", str(cache)], check=False)
        cache.chmod(0o700)
    assert r.returncode == 0, r.stderr
    # one from the CLI; at most two more from programs compiled while pvfc is imported
    assert r.stderr.count("compilation cache") <= 3, r.stderr[:3000]


def test_numbers_are_numbers():
    for text in (
        "controller.mu=true",
        "controller.mu='60'",
        "field.clockwise=1",
        "seed=true",
        "seed='1'",
        "initial.heading=[1, '2']",
    ):
        with pytest.raises(ScenarioError, match=text.split("=")[0]):
            load_scenario("paper", text)
    s = load_scenario("paper", "controller.mu=60", "seed=3.0", "timing.period=1e-3")
    assert s.controller.mu == 60.0 and s.seed == 3 and s.timing.period == 0.001
    s = load_scenario("paper", "initial.object.phi=desired", "controller.v_I={type: step}")
    assert s.initial.object.phi == "desired"


def test_duplicate_keys_name_both_lines(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text("controller:\n  mu: 1\n  Kp: 2\n  mu: 3\n")
    input_error(runner.invoke(app, ["validate", str(f)]), "duplicate key 'mu'", "lines 2 and 4")
    f.write_text("base: &b {mu: 2, Kp: 1}\ncontroller:\n  <<: *b\n  mu: 3\n")
    assert read_mapping(f)["controller"] == {"mu": 3, "Kp": 1}  # a merge may be overridden


def test_set_creates_lists_and_maps():
    s = load_scenario("paper", "robots.each.0.I_b=1", "robots.each.1.I_b=2")
    assert [e.I_b for e in s.robots.each] == [1.0, 2.0]
    s = load_scenario("paper", "robots.each.1.I_b=2")  # item 0 created empty
    assert [e.I_b for e in s.robots.each] == [None, 2.0]
    s = load_scenario("paper", "disturbances.0.type=push", "disturbances.0.start=0.1")
    assert s.disturbances[0].start == 0.1
    with pytest.raises(ScenarioError, match=r"robots.each: 1 entries|robots.each has 1"):
        load_scenario("paper", "robots.each.0.I_b=1")


# -- the loader under random mutations ---------------------------------------------------------------
PRESETS = {n: read_mapping(n) for n in preset_names()}
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(),
    st.sampled_from([float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 1e308, 5e-324]),
    st.text(max_size=20),
    st.sampled_from(
        [
            "desired",
            "polygon",
            "push",
            "wall",
            "hold",
            "post",
            "circle",
            "ellipse",
            "[/]",
            "1e3",
            "60",
            "",
        ]
    ),
    st.text(min_size=5000, max_size=6000),
)
VALUES = st.recursive(
    SCALARS,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


def _paths(data, prefix=()):
    # not below 8 levels: a mutation may have nested a value 5000 deep
    yield prefix
    if len(prefix) >= 8:
        return
    if isinstance(data, dict):
        for k, v in data.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield from _paths(v, (*prefix, i))


def _nest(v, depth):
    for _ in range(depth):
        v = [v]
    return v


@st.composite
def mutated(draw):
    data = json.loads(json.dumps(PRESETS[draw(st.sampled_from(sorted(PRESETS)))]))
    for _ in range(draw(st.integers(1, 4))):
        paths = list(_paths(data))
        path = draw(st.sampled_from(paths))
        parent = data
        for k in path[:-1]:
            parent = parent[k]
        action = draw(st.sampled_from(["replace", "delete", "add", "nest", "key"]))
        if not path:
            if action == "replace":
                data = draw(VALUES)
                if not isinstance(data, dict):
                    return data
            continue
        last = path[-1]
        if action == "replace":
            parent[last] = draw(VALUES)
        elif action == "delete":
            del parent[last]
        elif action == "add" and isinstance(parent[last], dict):
            parent[last][draw(st.text(max_size=10))] = draw(VALUES)
        elif action == "add" and isinstance(parent[last], list):
            parent[last].append(draw(VALUES))
        elif action == "nest":
            parent[last] = _nest(parent[last], draw(st.sampled_from([1, 3, 60, 5000])))
        elif action == "key" and isinstance(parent, dict):
            parent[draw(st.one_of(st.integers(), st.none(), st.booleans()))] = parent.pop(last)
    return data


FUZZ_DIR = Path(tempfile.mkdtemp(prefix="pvfc-fuzz-"))


def _depth(data) -> int:
    deepest, stack = 0, [(data, 0)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if isinstance(node, dict):
            stack.extend((v, d + 1) for v in node.values())
        elif isinstance(node, list):
            stack.extend((v, d + 1) for v in node)
    return deepest


def _route(data, route: str):
    """The scenario (or the error) ``data`` gives along one way into the loader."""
    if route == "dict":
        return validate(data) if isinstance(data, dict) else load_scenario("paper", name=data)
    if _depth(data) > 100:  # beyond what json/yaml here can write (the files test it)
        return None
    if route == "set":
        text = "initial=" + json.dumps(data, allow_nan=True)
    else:
        text = yaml.safe_dump(data, allow_unicode=True)
    if route == "set":
        return load_scenario("paper", text)
    f = FUZZ_DIR / "s.yaml"
    f.write_text(text, encoding="utf-8")
    return validate(read_mapping(f))


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated(), st.sampled_from(["dict", "file", "set"]))
def test_loader_fuzz_scenario_error_or_valid(data, route):
    try:
        s = _route(data, route)
        if s is None:
            return
        limits.check_limits(s)
    except ScenarioError as e:
        assert len(str(e)) < 20_000
        return
    assert isinstance(s, Scenario)
    # a valid scenario survives its own result file's round trip
    assert validate(parse_yaml(scenario_yaml(s), "round trip")) == s
    for p, v in _leaves(yaml.safe_load(scenario_yaml(s))):
        assert not (isinstance(v, float) and not math.isfinite(v)), p


def test_safe_yaml_numbers():
    got = safe_yaml.load("a: 1e3\nb: .5\nc: 2.0e4\nd: -1E-3\ne: 12\nf: '1e3'\ng: ._\n")
    assert got == {"a": 1000.0, "b": 0.5, "c": 20000.0, "d": -0.001, "e": 12, "f": "1e3", "g": "._"}


# -- issue 29: ownership, not name patterns; one output check before any work -----------
@pytest.mark.parametrize("names", [["fig_vacation.png", "compare_budget.png", ".thesis.tmp.tex"]])
def test_user_files_named_like_pvfc_files_are_kept(tmp_path, names):
    o = tmp_path / "o"
    o.mkdir()
    for n in names:
        (o / n).write_bytes(b"mine " + n.encode())
    r = cli("run", "paper", *SHORT, "--no-figures", "--out", "o", cwd=tmp_path, timeout=60)
    input_error(r, "did not write", *names)
    assert tree(tmp_path) == {"o", *(f"o/{n}" for n in names)}
    assert all((o / n).read_bytes() == b"mine " + n.encode() for n in names)


def test_a_set_file_changed_by_the_user_is_the_users(base, tmp_path):
    own = tmp_path / "own"
    shutil.copytree(base, own)
    (own / "summary.json").write_text("{}\n")  # the user's notes now
    assert output.unowned_entries(own) == ["summary.json (changed)"]
    r = runner.invoke(app, ["run", "paper", *SHORT, "--out", str(own)])
    input_error(r, "summary.json (changed)")
    assert (own / "summary.json").read_text() == "{}\n"


def test_set_folder_is_replaced_when_every_file_is_pvfcs(base, tmp_path):
    own = tmp_path / "own"
    shutil.copytree(base, own)
    assert output.unowned_entries(own) == []
    (own / "sub").mkdir()  # a folder pvfc did not make is the user's too
    assert output.unowned_entries(own) == ["sub/"]
    (own / "sub").rmdir()
    (own / "link").symlink_to(own / "result.nc")
    assert output.unowned_entries(own) == ["link"]
    (own / "link").unlink()
    (own / output.MANIFEST).write_text("[]")  # a damaged manifest owns nothing
    assert "result.nc" in output.unowned_entries(own)


def test_figures_and_exports_added_later_are_recorded(base, tmp_path):
    own = tmp_path / "own"
    shutil.copytree(base, own)
    r = runner.invoke(app, ["plot", str(own / "result.nc")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["report", str(own / "result.nc")])
    assert r.exit_code == 0, r.output
    assert (own / "result.html").is_file()
    assert output.unowned_entries(own) == []  # a later run may replace the whole set


def test_compare_cannot_replace_its_own_input(base, tmp_path):
    res = tmp_path / "res"
    shutil.copytree(base, res)
    before = {n: (res / n).read_bytes() for n in ("result.nc", "summary.json")}
    r = cli("compare", "res/result.nc", "--out", "res", cwd=tmp_path, timeout=60)
    input_error(r, "an input of this command", "result.nc")
    assert {n: (res / n).read_bytes() for n in before} == before
    assert tree(tmp_path) == {"res", *(f"res/{n}" for n in tree(base))}


@pytest.mark.parametrize(
    "args,words",
    [
        (["export-mjcf", "paper", "--out", "{tmp}"], ["is a folder"]),
        (["export-mjcf", "paper", "--out", "/"], ["is a folder"]),
        (["export-mjcf", "paper", "--out", "/dev/null"], ["not a regular file"]),
        (["export-mjcf", "paper", "--out", "{tmp}/f/x.xml"], ["not a folder"]),
        (["animate", "{res}", "--out", "{tmp}"], ["is a folder"]),
        (["animate", "{res}", "--out", "{tmp}/a.png"], [".gif or .mp4"]),
        (["report", "{res}", "--out", "{tmp}"], ["is a folder"]),
        (["export", "{res}", "--out", "{res}"], [".mcap"]),
        (["analyze", "paper", "--json", "{tmp}"], ["--json", "is a folder"]),
        (["analyze", "paper", "--settle", "nan"], ["--settle", "finite"]),
        (["analyze", "paper", "--settle", "1e12"], ["--settle"]),
        (["analyze", "paper", "--modes", "-1"], ["--modes"]),
        (["tune", "paper", "--vary", "controller.Kd", "--out", "{tmp}"], ["is a folder"]),
        (["tune", "paper", "--vary", "controller.Kd", "--steps", "0"], ["--steps"]),
        (["tune", "paper", "--vary", "controller.Kd", "--steps", "-1"], ["--steps"]),
        (["tune", "paper", "--vary", "controller.Kd", "--lr", "nan"], ["--lr"]),
        (["tune", "paper", "--vary", "controller.Kd", "--lr", "-1"], ["--lr"]),
        (["tune", "paper", "--vary", "controller.Kd", "--holdout-seed", "-1"], ["--holdout-seed"]),
        (["tune", "paper", "--vary", "controller.Kd", "--bound", "controller.Kp=1:3"],
         ["controller.Kp", "does not vary"]),
    ],
)
def test_single_file_outputs_and_options_checked_before_work(base, tmp_path, args, words, no_simulation):
    (tmp_path / "f").write_text("a file")
    subs = {"{tmp}": str(tmp_path), "{res}": str(base / "result.nc")}
    argv = [a.replace(k, v) for a in args for k, v in [next(
        ((k, v) for k, v in subs.items() if k in a), ("", ""))]]  # fmt: skip
    before = tree(tmp_path)
    r = runner.invoke(app, argv)
    input_error(r, *words)
    assert tree(tmp_path) == before


@pytest.mark.parametrize(
    "what", ["no digest, scenario", "robot coordinate", "added coordinate", "attribute", "array"]
)
def test_tampered_result_is_a_difference_and_kept(base, tmp_path, what):
    res = tmp_path / "res"
    shutil.copytree(base, res)
    tamper(res / "result.nc", what)
    before = (res / "result.nc").read_bytes()
    r = runner.invoke(app, ["run", str(res / "result.nc"), "--out", str(res), "-q", "--no-figures"])
    assert r.exit_code == 3, r.output
    assert "content_sha256" in r.output and "identical" not in r.output
    assert (res / "result.nc").read_bytes() == before  # not replaced without --force
    r = runner.invoke(app, ["validate", str(res / "result.nc")])
    input_error(r, "content_sha256")


def test_validate_checks_the_digest_of_an_untouched_result(base):
    r = runner.invoke(app, ["validate", str(base / "result.nc")])
    assert r.exit_code == 0, r.output


def test_a_result_declaring_huge_arrays_is_refused_before_reading(tmp_path):
    f = tmp_path / "big.nc"
    with h5netcdf.File(f, "w") as h:  # a few kB on disk: the arrays are never written
        h.dimensions["time"] = 700_000_000
        h.create_variable("time", ("time",), dtype="f8", chunks=(1024,))
        h.create_variable("object_x", ("time",), dtype="f8", chunks=(1024,))
    assert f.stat().st_size < 100_000
    r = cli("validate", "big.nc", cwd=tmp_path, env={**ENV, "PVFC_MAX_MEMORY": "1G"},
            timeout=120)  # a hang (reading 5.6 GB) fails here
    input_error(r, "big.nc", "declared", "GB")


@pytest.mark.parametrize(
    "text,want",
    [("1:30", "1:30"), ("010", 10), ("0o10", 8), ("0x1F", 31), ("1_000", "1_000"),
     ("1e3", 1000.0), ("-.5", -0.5), ("+7", 7), (".inf", math.inf)],
)
def test_yaml_12_numbers(text, want):
    got = safe_yaml.load(f"a: {text}\n")["a"]
    assert got == want and type(got) is type(want)
    assert safe_yaml.load(safe_yaml.dump({"a": text}))["a"] == text  # strings stay strings


def test_yaml_11_forms_refused_where_a_number_is_meant(tmp_path):
    r = runner.invoke(app, ["validate", "paper", "--set", "duration=1:30"])
    input_error(r, "duration", "1:30")
    s = load_scenario("paper", "seed=010")
    assert s.seed == 10


def test_long_flat_list_refused_quickly_and_named(tmp_path, no_simulation):
    (tmp_path / "l.yaml").write_text("name: x\nlist: [" + ", ".join(["1"] * 2_000_000) + "]\n")
    r = runner.invoke(app, ["validate", str(tmp_path / "l.yaml")])
    input_error(r, "more than 100000 values")
    assert "alias" not in r.output


def test_huge_integer_named_without_python_advice(tmp_path):
    r = runner.invoke(app, ["validate", "paper", "--set", "seed=" + "9" * 5000])
    input_error(r, "seed")
    assert "set_int_max_str_digits" not in r.output and len(r.output) < 1000
    (tmp_path / "s.yaml").write_text("seed: " + "9" * 5000 + "\n")
    r = runner.invoke(app, ["validate", str(tmp_path / "s.yaml")])
    input_error(r, "5000 digits", "line 1")
    assert "set_int_max_str_digits" not in r.output


# -- studies: bounds, bad options, damaged folders ---------------------------------------
def _study(tmp_path: Path, body: str) -> str:
    f = tmp_path / "st.yaml"
    f.write_text(f"name: st\nbase: paper\nset: {{duration: 0.2}}\n{body}")
    return str(f)


_MU = "random:\n  controller.mu: {type: uniform, low: 1.0, high: 2.0}\n"


@pytest.mark.parametrize(
    "body,options,words",
    [
        ("samples: 2\nrandom:\n  controller.mu: {type: uniform, low: 2.0, high: 1.0}\n", [],
         ["controller.mu", "low (2) must not exceed high (1)"]),
        ("samples: 1e9\n" + _MU, [], ["1e+09 variants", "PVFC_MAX_VARIANTS"]),
        ("grid:\n  controller.mu: [" + ", ".join(["1.5"] * 300) + "]\n  controller.Kd: ["
         + ", ".join(["1.5"] * 300) + "]\n", [], ["9e+04 variants", "s to plan"]),
        ("samples: 2\n" + _MU, ["--scheduler", "not a url"], ["--scheduler", "tcp://host:8786"]),
        ("samples: 2\n" + _MU, ["--workers", "100000"], ["--workers", "PVFC_MAX_WORKERS"]),
        ("samples: 2\n" + _MU, ["--workers", "-1"], ["--workers"]),
    ],
)
def test_study_bounds_and_options_refused_up_front(tmp_path, body, options, words, no_simulation):
    study = _study(tmp_path, body)
    r = runner.invoke(app, ["sweep", study, "--out", str(tmp_path / "o"), "-q", *options])
    input_error(r, *words)
    assert not (tmp_path / "o").exists()


def test_one_variant_is_not_padded_to_the_chunk_size():
    from pvfc.study.spec import plan

    p = plan({"base": "paper", "chunk_size": 4096, "grid": {"controller.mu": [1.5]}})
    assert p.study.chunk_size == 1 and list(p.chunks.values()) == [[0]]


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory) -> Path:
    """A finished two-variant study (one process, no Dask)."""
    d = tmp_path_factory.mktemp("study")
    f = d / "st.yaml"
    f.write_text("name: st\nbase: paper\nset: {duration: 0.2}\nchunk_size: 1\n"
                 "grid:\n  controller.mu: [1.0, 1.5]\n")  # fmt: skip
    r = runner.invoke(app, ["sweep", str(f), "--out", str(d / "o"), "--workers", "0", "-q"])
    assert r.exit_code == 0, r.output
    return d


def _damage(o: Path, what: str) -> None:
    m = json.loads((o / "manifest.json").read_text())
    chunk = sorted((o / "chunks").glob("*.parquet"))[0]
    if what == "truncated chunk":
        chunk.write_bytes(chunk.read_bytes()[:100])
        (o / "metrics.parquet").unlink()
    elif what == "done null":
        m["done"] = None
    elif what == "manifest a list":
        m = [m]
    elif what == "no variants":
        del m["variants"]
    elif what == "file outside":
        m["done"][next(iter(m["done"]))]["file"] = "../../elsewhere.parquet"
    elif what == "corrupt metrics":
        (o / "metrics.parquet").write_bytes(b"PAR1 not really")
    if what not in ("truncated chunk", "corrupt metrics"):
        (o / "manifest.json").write_text(json.dumps(m))


@pytest.mark.parametrize(
    "what,words",
    [("done null", ["damaged study manifest", "'done'"]),
     ("manifest a list", ["damaged study manifest", "list"]),
     ("no variants", ["damaged study manifest", "'variants'"]),
     ("file outside", ["damaged study manifest", "elsewhere"]),
     ("corrupt metrics", ["metrics.parquet", "not a readable parquet"])],
)
def test_damaged_study_folder_exit_2(study_dir, tmp_path, what, words):
    o = tmp_path / "o"
    shutil.copytree(study_dir / "o", o)
    _damage(o, what)
    for args in (["sweep", "--report", str(o), "--no-figures"],
                 ["sweep", str(study_dir / "st.yaml"), "--out", str(o), "--workers", "0", "-q"]):
        r = runner.invoke(app, args)
        if what == "corrupt metrics" and args[1] != "--report":
            assert r.exit_code == 0, r.output  # the chunks are intact: the table is rebuilt
            continue
        input_error(r, *words)


def test_truncated_chunk_is_computed_again(study_dir, tmp_path):
    o = tmp_path / "o"
    shutil.copytree(study_dir / "o", o)
    before = pd_table(study_dir / "o")
    _damage(o, "truncated chunk")
    r = runner.invoke(app, ["sweep", str(study_dir / "st.yaml"), "--out", str(o), "--workers",
                            "0", "-q"])  # fmt: skip
    assert r.exit_code == 0, r.output
    after = pd_table(o)
    assert after["contour_error_rms"].tolist() == before["contour_error_rms"].tolist()


def pd_table(o: Path):
    from pvfc.study.run import read_table

    return read_table(o)


# -- terminal control characters, a `$` in a name -----------------------------------------
@pytest.mark.parametrize(
    "name", ["\x1b[2J\x1b[H", "\x1b]0;pwned\x07", "ok\nerror: forged", "a\rb", "\u202eevil", "\x9b31m"]
)
def test_control_characters_in_names_are_escaped(tmp_path, name):
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump({"name": name, "duration": 0.2}))
    r = runner.invoke(app, ["validate", str(f)])
    assert r.exit_code == 0, r.output
    raw = r.output
    assert not any(c in raw for c in "\x1b\x07\r\x9b\u202e"), repr(raw)
    assert not any(line.startswith("error:") for line in raw.splitlines()), raw


@given(st.text(st.characters(codec="utf-8"), min_size=1, max_size=30))
@settings(max_examples=300, deadline=None)
def test_printed_user_strings_hold_no_control_character(s):
    from pvfc.cli_render import message, text

    acted_on = {*map(chr, range(0x20)), "\x7f", *map(chr, range(0x80, 0xA0)), "\u2028",
                "\u2029", *map(chr, range(0x202A, 0x202F)), *map(chr, range(0x2066, 0x206A))}
    acted_on.discard("\t")
    assert not set(text(s)) & acted_on
    shown = message(f"x {s}")
    assert not set(shown) & (acted_on - {"\n"})
    assert all(line.startswith("  ") for line in shown.split("\n")[1:])


def test_dollar_in_the_name_draws_the_figures(tmp_path):
    r = runner.invoke(app, ["run", "paper", "--set", "name=$x^{$", *SHORT, "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "o" / "fig_trajectories.png").stat().st_size > 1000


# -- environment variables, validate = run's refusals, bounds on the timing ----------------
@pytest.mark.parametrize(
    "var,value",
    [("PVFC_XLA_THREADS", "bogus"), ("PVFC_CPU", "abc"), ("PVFC_CPU", "99999"),
     ("PVFC_MAX_MEMORY", "lots"), ("PVFC_MAX_VARIANTS", "-3"), ("PVFC_MAX_WORKERS", "x"),
     ("PVFC_MAX_STEPS", "0"), ("PVFC_NO_CACHE", "maybe"), ("PVFC_LOOP_KERNEL", "2"),
     ("PVFC_FMA", "off")],
)
def test_bad_environment_variables_exit_2(monkeypatch, var, value):
    monkeypatch.setenv(var, value)
    r = runner.invoke(app, ["validate", "paper"])
    input_error(r, var, value)


def test_bad_environment_variable_through_the_real_cli(tmp_path):
    r = cli("run", "paper", *SHORT, cwd=tmp_path, env={**ENV, "PVFC_XLA_THREADS": "bogus"},
            timeout=60)  # fmt: skip
    input_error(r, "PVFC_XLA_THREADS", "one or all")
    assert tree(tmp_path) == set()


@pytest.mark.parametrize(
    "assignment,words",
    [("field.speed=1e9", ["energy", "energy_ref"]),
     ("timing.substeps=1000000000", ["integrator steps", "PVFC_MAX_STEPS"]),
     ("timing.period=1e-9", ["of memory", "PVFC_MAX_MEMORY"])],
)
def test_validate_refuses_what_run_refuses(tmp_path, assignment, words, no_simulation):
    for cmd in (["validate", "paper"], ["run", "paper", "-q", "--out", str(tmp_path / "o")]):
        r = runner.invoke(app, [*cmd, "--set", assignment])
        input_error(r, *words)
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("base", ["{type: circle, radius: 1.0}", "{type: ellipse}"])
def test_obstacles_over_a_circle_or_an_ellipse_check_and_run(tmp_path, base):
    f = tmp_path / "obs.yaml"
    f.write_text(f"name: obs\nduration: 0.2\nfield:\n  type: obstacles\n  field: {base}\n"
                 "  obstacles: [{type: circle, center: [3.0, 0.0], radius: 0.3}]\n")  # fmt: skip
    r = runner.invoke(app, ["check", str(f)])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["run", str(f), "-q", "--no-figures", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output


# -- faults of the machine: a full disk ------------------------------------------------------
@pytest.fixture
def small_disk(tmp_path):
    """A 1 MB tmpfs with 700 kB free (root only: skipped elsewhere)."""
    d = tmp_path / "disk"
    d.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(d)],
                      capture_output=True, check=False).returncode != 0:  # fmt: skip
        pytest.skip("cannot mount a small tmpfs here")
    (d / "filler").write_bytes(b"\0" * 300_000)
    yield d
    subprocess.run(["umount", str(d)], check=False)


def test_full_disk_refused_up_front_by_the_estimate(small_disk):
    r = cli("run", "paper", "--duration", "2", "-q", "--out", "o", cwd=small_disk, timeout=60)
    input_error(r, "needs about", "free on that device")
    assert tree(small_disk) == {"filler"}


@pytest.mark.parametrize("stream", [[], ["--stream"]])
def test_disk_full_during_the_write_exit_2_nothing_left(small_disk, monkeypatch, stream):
    from pvfc.safeio import places

    monkeypatch.setattr(places, "SPACE_MARGIN", 0)  # past the estimate: the write fails
    monkeypatch.chdir(small_disk)
    r = runner.invoke(app, ["run", "paper", "--duration", "2", "-q", "--out", "o", *stream])
    input_error(r, "No space left on device", "nothing was written")
    assert tree(small_disk) == {"filler"}


def _drawn(*args, **kwargs):
    raise AssertionError("frames were drawn: the animation should have been refused first")


def test_an_animation_of_too_many_frames_is_refused_before_drawing(base, tmp_path, monkeypatch):
    from pvfc.io import figure_files
    from pvfc.sim.result import Result

    monkeypatch.setattr(figure_files, "MAX_FRAMES", 50)  # the 0.2 s result has 100 samples
    monkeypatch.setattr(Result, "animate", _drawn)
    out = tmp_path / "a.gif"
    r = runner.invoke(app, ["animate", str(base / "result.nc"), "--out", str(out),
                            "--speedup", "0.01"])  # fmt: skip
    input_error(r, "100 frames", "--max-frames")
    assert not out.exists()


@pytest.mark.parametrize("name", ["../../esc", "/abs/esc", "..", "a/../../esc"])
def test_tune_default_out_stays_inside_runs(name):
    from pvfc.io.folder import default_out

    s = load_scenario("paper", f"name={json.dumps(name)}")
    out = default_out(s) / "tune.json"
    assert out.parts[0] == "runs" and len(out.parts) == 3 and ".." not in out.parts


@pytest.mark.slow
def test_tune_with_an_escaping_name_writes_inside_runs(tmp_path):
    """Through the real CLI (a 1-step tuning: ~40 s with its compilation)."""
    work = tmp_path / "a" / "b"
    work.mkdir(parents=True)
    (work / "s.yaml").write_text("name: ../../esc\nduration: 0.1\n")
    r = cli("tune", "s.yaml", "--vary", "controller.Kd", "--steps", "1", "-q", cwd=work)
    assert r.returncode == 0, r.stderr
    assert tree(tmp_path) == {"a", "a/b", "a/b/s.yaml", "a/b/runs", "a/b/runs/esc",
                              "a/b/runs/esc/tune.json"}  # fmt: skip


# -- unclear messages ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["folder", "fifo", "dev-zero link", "toml duplicate"])
def test_not_a_scenario_file_is_named_for_what_it_is(tmp_path, kind, no_simulation):
    f = tmp_path / "s.yaml"
    if kind == "folder":
        f.mkdir()
        words = ["is a folder"]
    elif kind == "fifo":
        os.mkfifo(f)
        words = ["not a regular file"]
    elif kind == "dev-zero link":
        f.symlink_to("/dev/zero")
        words = ["not a regular file"]
    else:
        f = tmp_path / "s.toml"
        f.write_text('name = "a"\nduration = 1.0\nname = "b"\n')
        words = ["duplicate key 'name' (line 3)"]
    r = runner.invoke(app, ["validate", str(f)])
    input_error(r, *words)


def test_a_long_valid_out_is_accepted(tmp_path):
    out = tmp_path / ("o" * 240)
    r = runner.invoke(app, ["run", "paper", *SHORT, "--no-figures", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert (out / "result.nc").is_file()


def test_a_huge_option_value_is_cut_in_the_message(base, tmp_path):
    r = runner.invoke(app, ["animate", str(base / "result.nc"), "--out", str(tmp_path / "a.gif"),
                            "--renderer", "x" * 100_000])  # fmt: skip
    input_error(r, "--renderer")
    assert len(r.output) < 1000


# -- the fuzz extended: option values and result file contents ---------------------------------
@given(
    option=st.sampled_from(["--workers", "--scheduler"]),
    value=st.one_of(
        st.integers(-(10**6), 10**6).map(str),
        st.text(max_size=40),
        st.floats(allow_nan=True).map(str),
    ),
)
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_fuzz_sweep_options_exit_2_or_name_the_study(tmp_path, option, value):
    (tmp_path / "bad.yaml").write_text("name: st\nbase: paper\nsamples: 1\n")  # no random keys
    r = runner.invoke(app, ["sweep", str(tmp_path / "bad.yaml"), "--out", str(tmp_path / "o"),
                            option, value, "-q"])  # fmt: skip
    assert r.exit_code == 2, r.output
    assert r.exc_info is None or r.exc_info[0] is SystemExit, r.exc_info
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def result_bytes(base) -> bytes:
    return (base / "result.nc").read_bytes()


@given(data=st.data())
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_fuzz_flipped_bytes_refused_or_unchanged(base, result_bytes, tmp_path, data):
    """A result file with bytes flipped anywhere: an input error, a digest mismatch, or
    (a byte HDF5 does not read) the same content; never another exception."""
    from pvfc.io.netcdf import check_integrity

    raw = bytearray(result_bytes)
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] ^= data.draw(st.integers(1, 255))
    f = tmp_path / "r.nc"
    f.write_bytes(bytes(raw))
    try:
        res = load_result(f, geometry=False)
        check_integrity(res, f)
    except ScenarioError:
        return
    ref = load_result(base / "result.nc", geometry=False)
    for k in ref.data:
        assert res.data[k].tobytes() == ref.data[k].tobytes(), k


@pytest.fixture
def read_only_disk(tmp_path):
    """A read-only tmpfs (root only: skipped elsewhere); root cannot write it either."""
    d = tmp_path / "ro"
    d.mkdir()
    ok = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(d)],
                        capture_output=True, check=False).returncode == 0  # fmt: skip
    if not ok:
        pytest.skip("cannot mount a tmpfs here")
    (d / "x").mkdir()
    subprocess.run(["mount", "-o", "remount,ro", str(d)], check=True)
    yield d
    subprocess.run(["umount", str(d)], check=False)


@pytest.mark.parametrize(
    "args",
    [["run", "paper", *SHORT, "--out", "{d}/x/o"], ["export-mjcf", "paper", "--out", "{d}/m.xml"],
     ["analyze", "paper", "--json", "{d}/a.json"], ["plot", "{res}", "--out", "{d}/x"],
     ["report", "{res}", "--out", "{d}/r.html"], ["compare", "{res}", "--out", "{d}/c"]],
)
def test_read_only_file_system_exit_2_before_work(read_only_disk, base, args, no_simulation):
    argv = [a.replace("{d}", str(read_only_disk)).replace("{res}", str(base / "result.nc"))
            for a in args]  # fmt: skip
    r = runner.invoke(app, argv)
    input_error(r)
    assert "writ" in r.output  # "not writable", "cannot write into"
    assert tree(read_only_disk) == {"x"}


def test_path_samples_bounded(tmp_path, no_simulation):
    f = tmp_path / "p.yaml"
    f.write_text("name: p\nduration: 0.2\nfield:\n  type: path\n  points: [[0, 0], [1, 0], [1, 1]]\n"
                 "  samples: 1000000000\n")  # fmt: skip
    r = runner.invoke(app, ["validate", str(f)])
    input_error(r, "field.samples", "10000")


# -- issue 29, round two: the defects of the issue not covered above, and a new round ------
@pytest.fixture
def full_disk(small_disk):
    """The small tmpfs filled to the last byte (root only: skipped elsewhere)."""
    with contextlib.suppress(OSError), open(small_disk / "filler", "ab") as f:
        while True:
            f.write(b"\0" * 4096)
            f.flush()
    assert shutil.disk_usage(small_disk).free == 0
    return small_disk


@pytest.mark.parametrize("when", ["up front", "writing"])
@pytest.mark.parametrize(
    "args",
    [["compare", "{res}", "--out", "c"], ["animate", "{res}", "--out", "a.gif"],
     ["animate", "{res}", "--out", "a.mp4"], ["export-mjcf", "paper", "--out", "m.xml"],
     ["analyze", "paper", "--json", "a.json"], ["plot", "{res}", "--out", "p"],
     ["report", "{res}", "--out", "r.html"], ["export", "{res}", "--out", "e.mcap"],
     ["sweep", "{study}", "--out", "s", "--workers", "0", "-q"]],
    ids=lambda a: f"{a[0]} {a[-1] if a[0] != 'sweep' else ''}".strip(),
)
def test_full_disk_every_writer_exit_2_nothing_left(full_disk, base, args, when, monkeypatch):
    """Issue 29 item 7 (compare, animate gave tracebacks; an MP4 was an empty file with
    exit 0) and every other command that writes, refused by the estimate or failing in
    the write itself (the estimate bypassed): exit 2 naming the device's reason, no
    exception left for a finaliser (Pillow's GIF writer raised again from one), nothing
    left on the full device."""
    from pvfc.io import output as output_module
    from pvfc.safeio import places

    if when == "writing":
        for m in (places, output_module):
            monkeypatch.setattr(m, "_need_space", lambda *a: None)
    unraisable: list = []
    monkeypatch.setattr(sys, "unraisablehook", unraisable.append)
    (full_disk.parent / "st.yaml").write_text(
        "name: st\nbase: paper\nset: {duration: 0.2}\ngrid:\n  controller.mu: [1.0]\n")
    subs = {"{res}": str(base / "result.nc"), "{study}": str(full_disk.parent / "st.yaml")}
    monkeypatch.chdir(full_disk)
    r = runner.invoke(app, [subs.get(a, a) for a in args])
    input_error(r)
    assert "No space left on device" in r.output or "free on that device" in r.output, r.output
    gc.collect()
    assert not unraisable, [u.exc_value for u in unraisable]
    assert tree(full_disk) == {"filler"}


@pytest.fixture
def immutable_dir(tmp_path):
    """A folder with the immutable attribute (``chattr +i``) on a tmpfs: even root cannot
    create anything in it (root only: skipped elsewhere)."""
    d = tmp_path / "imm"
    d.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(d)],
                      capture_output=True, check=False).returncode != 0:  # fmt: skip
        pytest.skip("cannot mount a tmpfs here")
    (d / "x").mkdir()
    if subprocess.run(["chattr", "+i", str(d / "x")], capture_output=True,
                      check=False).returncode != 0:  # fmt: skip
        subprocess.run(["umount", str(d)], check=False)
        pytest.skip("no chattr here")
    yield d / "x"
    subprocess.run(["chattr", "-i", str(d / "x")], check=False)
    subprocess.run(["umount", str(d)], check=False)


@pytest.mark.parametrize(
    "args",
    [["sweep", "{study}", "--out", "{d}/o", "--workers", "0", "-q"],
     ["run", "paper", *SHORT, "--out", "{d}/o"], ["export-mjcf", "paper", "--out", "{d}/m.xml"],
     ["tune", "paper", "--vary", "controller.Kd", "--out", "{d}/t.json"]],
    ids=lambda a: a[0],
)
def test_immutable_output_folder_refused_before_work(immutable_dir, tmp_path, args, no_simulation):
    """Issue 29 item 9: ``sweep --out`` in an immutable folder (and the other writers)."""
    (tmp_path / "st.yaml").write_text(
        "name: st\nbase: paper\nset: {duration: 0.2}\ngrid:\n  controller.mu: [1.0]\n")
    argv = [a.replace("{d}", str(immutable_dir)).replace("{study}", str(tmp_path / "st.yaml"))
            for a in args]  # fmt: skip
    r = runner.invoke(app, argv)
    input_error(r)
    assert "writ" in r.output, r.output
    assert list(immutable_dir.iterdir()) == []


def test_plot_keeps_the_users_figures(base, tmp_path):
    """``pvfc plot`` writes its figures by name into a folder: a file of that name the
    user made or changed is refused up front, never replaced."""
    res = tmp_path / "res"
    shutil.copytree(base, res)
    (res / "fig_energy.png").write_bytes(b"my retouched figure")
    r = runner.invoke(app, ["plot", str(res / "result.nc")])
    input_error(r, "fig_energy.png (changed)")
    assert (res / "fig_energy.png").read_bytes() == b"my retouched figure"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "fig_trajectories.png").write_bytes(b"mine")
    r = runner.invoke(app, ["plot", str(res / "result.nc"), "--out", str(mine)])
    input_error(r, "fig_trajectories.png", "not written by pvfc")
    assert tree(mine) == {"fig_trajectories.png"}
    (mine / "fig_trajectories.png").unlink()
    (mine / "notes.txt").write_text("mine")  # other files of the user's: kept, figures added
    r = runner.invoke(app, ["plot", str(res / "result.nc"), "--out", str(mine)])
    assert r.exit_code == 0, r.output
    assert (mine / "notes.txt").read_text() == "mine" and (mine / "fig_energy.png").is_file()


@pytest.mark.parametrize(
    "args,input_name",
    [(["export-mjcf", "{f}", "--out", "{f}"], "s.yaml"),
     (["export-mjcf", "{res}", "--out", "{res}"], "result.nc"),
     (["tune", "{f}", "--vary", "controller.Kd", "--out", "{f}"], "s.json"),
     (["analyze", "{f}", "--json", "{f}"], "s.json"),
     (["identify", "{res}", "--out", "{res}"], "result.nc")],
    ids=["export-mjcf yaml", "export-mjcf nc", "tune", "analyze", "identify"],
)
def test_single_file_outputs_never_replace_the_commands_input(base, tmp_path, args, input_name,
                                                               no_simulation):
    """``export-mjcf s.yaml --out s.yaml`` replaced the scenario file, ``identify log.nc
    --out log.nc`` the log, ``tune s.json --out s.json`` the scenario (after the work):
    refused before any work, the input unchanged."""
    f = tmp_path / input_name
    if input_name == "result.nc":
        shutil.copy(base / "result.nc", f)
    else:
        f.write_text('{"name": "s", "duration": 0.2}\n')
    before = f.read_bytes()
    r = runner.invoke(app, [a.replace("{f}", str(f)).replace("{res}", str(f)) for a in args])
    input_error(r, "an input of this command")
    assert f.read_bytes() == before and tree(tmp_path) == {input_name}


def _log_with(path: Path, **attrs) -> Path:
    with h5netcdf.File(path, "w") as h:
        h.attrs.update(attrs)
    return path


@pytest.mark.parametrize("robots,words", [(-1, ["'robots' is -1", "from 1 to 1000"]),
                                          (10**9, ["'robots' is 1000000000"]),
                                          ("x", ["'robots' is 'x'"])])  # fmt: skip
def test_identify_damaged_logs_exit_2(tmp_path, robots, words):
    """A log's ``robots`` attribute of -1 raised a TypeError deep in the estimation."""
    log = _log_with(tmp_path / "log.nc", robots=robots)
    r = runner.invoke(app, ["identify", str(log), "--out", str(tmp_path / "m.yaml")])
    input_error(r, "log.nc", "not an identification log", *words)
    assert tree(tmp_path) == {"log.nc"}


def test_identify_output_checked_before_the_work(tmp_path, monkeypatch):
    """``--out`` a folder, or ``/``: refused before the log is read (it was a traceback
    after the identification)."""
    import pvfc.identify as ident

    monkeypatch.setattr(ident, "read_log", _drawn)
    log = _log_with(tmp_path / "log.nc", robots=1)
    (tmp_path / "m").mkdir()
    for out in (tmp_path / "m", Path("/")):
        input_error(runner.invoke(app, ["identify", str(log), "--out", str(out)]), "is a folder")


def test_identify_a_log_declaring_huge_arrays(tmp_path):
    """A few kB declaring 700 M samples: 18 GB allocated before; refused unread now."""
    with h5netcdf.File(tmp_path / "log.nc", "w") as h:
        h.attrs["robots"] = 1
        g = h.create_group("robot0/floor")
        g.dimensions["time"] = 700_000_000
        for n in ("time", "counts_right", "counts_left", "torque_right", "torque_left"):
            g.create_variable(n, ("time",), dtype="f8", chunks=(1024,))
    r = cli("identify", "log.nc", cwd=tmp_path, env={**ENV, "PVFC_MAX_MEMORY": "1G"},
            timeout=120)  # fmt: skip
    input_error(r, "log.nc", "declared", "GB")


def _no_wait(*args, **kwargs):
    raise AssertionError("the plant or robot started waiting: its options were not refused first")


@pytest.mark.parametrize(
    "args,words",
    [(["plant", "paper", "--deadline", "nan", "--realtime"], ["--deadline", "nan"]),
     (["plant", "paper", "--deadline", "-1", "--realtime"], ["--deadline", "-1"]),
     (["plant", "paper", "--late", "bogus", "--realtime"], ["--late", "bogus"]),
     (["plant", "paper", "--listen", "garbage"], ["--listen", "garbage", "PROTOCOL/ADDRESS"]),
     (["plant", "paper", "--out", "/"], ["--out", "root folder"]),
     (["plant", "paper", "--out", "{u}"], ["--out", "result.nc", "did not write"]),
     (["plant", "paper", "--out", "{u}/result.nc"], ["--out", "not a folder"]),
     (["robot", "paper", "--robot", "0", "--timeout", "nan"], ["--timeout", "nan"]),
     (["robot", "paper", "--robot", "0", "--timeout", "-5"], ["--timeout", "-5"]),
     (["robot", "paper", "--robot", "0", "--timeout", "1e12"], ["--timeout", "3600"]),
     (["robot", "paper", "--robot", "0", "--connect", "garbage"], ["--connect", "garbage"])],
)
def test_plant_and_robot_options_refused_before_waiting(tmp_path, monkeypatch, args, words):
    """``pvfc plant``/``robot`` waited 300 s for the other side with a NaN deadline or
    timeout, then (plant) wrote into any ``--out`` after the run: a user's folder's
    ``result.nc`` replaced, a traceback for ``/`` or a file; a bad endpoint was a zenoh
    traceback. All refused now before anything waits, nothing written."""
    from pvfc.deploy import hardware, processes

    monkeypatch.setattr(processes, "_serve", _no_wait)
    monkeypatch.setattr(hardware, "drive", _no_wait)
    monkeypatch.setattr(processes, "drive", _no_wait)
    u = tmp_path / "u"
    u.mkdir()
    (u / "result.nc").write_bytes(b"the user's own result")
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, [a.replace("{u}", str(u)) for a in [*args, "--duration", "0.1"]])
    input_error(r, *words)
    assert tree(tmp_path) == {"u", "u/result.nc"}
    assert (u / "result.nc").read_bytes() == b"the user's own result"


@pytest.mark.parametrize("start,words", [("garbage", ["--start expects key.path=value", "garbage"]),
                                         ("controller.mu=abc", ["--start", "controller.mu", "abc"])])
def test_analyze_start_errors_name_the_option(start, words, no_simulation):
    """Issue 29 item 8: ``analyze --start garbage`` named ``--set``."""
    r = runner.invoke(app, ["analyze", "paper", "--start", start])
    input_error(r, *words)
    assert "--set" not in r.output


def test_control_characters_escaped_by_run_and_sweep_report(study_dir, tmp_path):
    """Issue 29 item 10 for ``run`` and ``sweep --report`` (``validate``: above)."""
    name = "\x1b]0;pwned\x07\x1b[2Jok\nerror: forged"
    r = runner.invoke(app, ["run", "paper", *SHORT[:2], "--no-figures", "--set",
                            f"name={json.dumps(name)}", "--out", str(tmp_path / "o")])  # fmt: skip
    assert r.exit_code == 0, r.output
    o = tmp_path / "study"
    shutil.copytree(study_dir / "o", o)
    m = json.loads((o / "manifest.json").read_text())
    m["study"]["name"] = name
    (o / "manifest.json").write_text(json.dumps(m))
    r2 = runner.invoke(app, ["sweep", "--report", str(o), "--no-figures"])
    assert r2.exit_code == 0, r2.output
    for out in (r.output, r2.output):
        assert not any(c in out for c in "\x1b\x07"), repr(out)
        assert not any(line.startswith("error:") for line in out.splitlines()), out


@pytest.mark.parametrize(
    "assignment,words",
    [("controller.type=[1]", ["controller.type", "[1]", "decentralized"]),
     ("timing.substeps=1e9", ["integrator steps", "PVFC_MAX_STEPS"])],
)
def test_issue_29_bad_sets(assignment, words, no_simulation):
    input_error(runner.invoke(app, ["validate", "paper", "--set", assignment]), *words)


def test_a_cube_of_a_grid_and_more_workers_than_allowed(tmp_path, no_simulation):
    """Issue 29 item 6: a 1000³ grid (refused by its count, not expanded) and ``--workers``
    one above the bound (the issue's 200 on its machine)."""
    vals = "[" + ", ".join(f"{1 + i / 1000:.3f}" for i in range(1000)) + "]"
    body = "".join(f"  controller.{k}: {vals}\n" for k in ("mu", "Kd", "Kp"))
    study = _study(tmp_path, "grid:\n" + body)
    r = runner.invoke(app, ["sweep", study, "--out", str(tmp_path / "o"), "-q"])
    input_error(r, "1e+09 variants", "PVFC_MAX_VARIANTS")
    from pvfc.scenarios.limits import max_workers

    study = _study(tmp_path, "samples: 2\n" + _MU)
    r = runner.invoke(app, ["sweep", study, "--out", str(tmp_path / "o"), "--workers",
                            str(max_workers() + 1), "-q"])  # fmt: skip
    input_error(r, "--workers", "PVFC_MAX_WORKERS")
    assert not (tmp_path / "o").exists()


# -- promises of docs/guarantees.md that had no test of their own ---------------------------
def test_a_scenario_file_over_10_mb_is_refused_unparsed(tmp_path, no_simulation):
    f = tmp_path / "big.yaml"
    f.write_text("name: big\n" + "#" * (10 * 2**20) + "\n")
    input_error(runner.invoke(app, ["validate", str(f)]), "big.yaml", "larger than 10485760 bytes")


def test_tune_steps_bounded_above(no_simulation):
    r = runner.invoke(app, ["tune", "paper", "--vary", "controller.Kd", "--steps", "100001"])
    input_error(r, "--steps", "1 to 100000")


def test_compare_json_is_standard_json_with_nan_metrics(tmp_path):
    """compare.json as summary.json: a metric with no finite value is null."""
    r = runner.invoke(app, ["run", "paper", *SHORT, "--no-figures", "--set", "metrics.window=[10,20]",
                            "--set", "metrics.last=null", "--out", str(tmp_path / "o")])  # fmt: skip
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["compare", str(tmp_path / "o" / "result.nc"), "--out", str(tmp_path / "c")])
    assert r.exit_code == 0, r.output
    rows = _strict((tmp_path / "c" / "compare.json").read_text())
    assert rows[0]["contour_error_rms"] is None
