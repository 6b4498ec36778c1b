"""The ``pvfc`` command line: a thin Typer layer over the library.

Exit codes: 0 ok, 1 the run diverged (results kept), 2 invalid input.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from pvfc.config import configure

app = typer.Typer(
    name="pvfc",
    help="Passive Velocity Field Control of cooperative mobile robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
err = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)


def _fail(message: str, code: int = 2):
    err.print(f"[bold red]error:[/] {message}", highlight=False, markup=True)
    raise typer.Exit(code)


def _load(
    source: str, sets: list[str] | None, duration: float | None = None, seed: int | None = None
):
    from pvfc.io.netcdf import load_result
    from pvfc.scenarios.load import ScenarioError, load_scenario

    try:
        base = load_result(source).scenario if str(source).endswith(".nc") else source
        kw = {}
        if duration is not None:
            kw["duration"] = duration
        if seed is not None:
            kw["seed"] = seed
        return load_scenario(base, *(sets or []), **kw)
    except ScenarioError as e:
        _fail(str(e))


def _progress():
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=err,
        transient=False,
    )
    state = {}

    def cb(stage, done, total):
        if stage == "compile":
            state["c"] = bar.add_task("compiling", total=None, info="")
        else:
            if "c" in state:
                bar.update(state.pop("c"), total=1, completed=1, description="compiled")
            if "r" not in state:
                state["r"] = bar.add_task("simulating", total=total, info="")
            bar.update(state["r"], completed=done, info=f"t = {done:7.2f} / {total:.2f} s")

    return bar, cb


Sets = Annotated[
    list[str] | None,
    typer.Option("--set", "-s", help="Override a key: key.path=value (repeatable)."),
]


@app.command()
def run(
    scenario: Annotated[
        str, typer.Argument(help="Preset name, scenario file, or RESULT.nc to re-run.")
    ],
    out_dir: Annotated[Path | None, typer.Option("--out", "-o", help="Output folder.")] = None,
    sets: Sets = None,
    duration: Annotated[float | None, typer.Option(help="Simulated time (s).")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed.")] = None,
    figures: Annotated[bool, typer.Option(help="Write the figures.")] = True,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
):
    """Run a scenario; write result.nc, summary.json and the figures."""
    from pvfc.scenarios.load import ScenarioError
    from pvfc.scenarios.run import simulate_scenario

    configure()
    s = _load(scenario, sets, duration, seed)
    out_dir = out_dir or Path("runs") / s.name
    bar, cb = _progress()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            if quiet:
                res = simulate_scenario(s)
            else:
                with bar:
                    res = simulate_scenario(s, progress=cb)
        except ScenarioError as e:
            _fail(str(e))
    for w in caught:
        err.print(f"[yellow]warning:[/] {w.message}", highlight=False)
    res.save(out_dir / "result.nc")
    res.write_summary(out_dir / "summary.json")
    if figures and len(res.time) > 1:
        res.plot(out_dir)
    if str(scenario).endswith(".nc"):
        from pvfc.io.netcdf import load_result

        old = load_result(scenario)
        same = all(
            k in old.data
            and old.data[k].shape == v.shape
            and (old.data[k].tobytes() == v.tobytes())
            for k, v in res.data.items()
        )
        out.print(f"re-run of {scenario}: arrays {'identical (bit for bit)' if same else 'DIFFER'}")
    _print_summary(res, out_dir)
    if res.status == "diverged":
        err.print(
            f"[bold red]diverged[/] at t = {res.diverged_at:.3f} s ({res.reason}); results kept in {out_dir}"
        )
        raise typer.Exit(1)


def _print_summary(res, out_dir):
    m = res.metrics
    t = Table(title=f"{res.scenario.name}: {res.status}", show_header=True)
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k in (
        "contour_error_rms",
        "contour_error_max",
        "orientation_error_rms",
        "speed_ratio",
        "internal_force_rms",
        "max_torque",
    ):
        if k in m:
            t.add_row(k, f"{m[k]:.4g}")
    if "energy_drift" in m:
        t.add_row(
            "energy_drift",
            ", ".join("n/a" if v is None else f"{v:+.3%}" for v in m["energy_drift"]),
        )
    for k in ("peak_contact_force", "environment_energy", "controller_energy", "recovery_time"):
        if m.get(k) is not None and (k != "peak_contact_force" or m[k] > 0):
            t.add_row(k, f"{m[k]:.4g}")
    t.add_row("wall_time_s", f"{res.wall_time_s:.3f} (+ compile {res.compile_time_s:.2f})")
    t.add_row("realtime_factor", f"{res.realtime_factor:.0f}×")
    out.print(t)
    out.print(f"written: {out_dir}/result.nc, summary.json")


@app.command("validate")
def validate_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset.")], sets: Sets = None
):
    """Validate a scenario file against the schema."""
    s = _load(scenario, sets)
    out.print(
        f"[green]valid[/]: {s.name} ({s.payload.type}, {s.field.type} field, {s.controller.type})"
    )


@app.command()
def check(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset.")], sets: Sets = None
):
    """All pre-run checks and the stability margins (MODEL.md §7), without running."""
    from pvfc.scenarios.build import build
    from pvfc.scenarios.checks import run_checks

    configure()
    s = _load(scenario, sets)
    try:
        findings, m = run_checks(build(s))
    except ValueError as e:
        _fail(str(e))
    t = Table(title=f"force-loop margins (μ = {m.mu:g}, {m.mode})")
    for col in ("robot", "m_app fwd", "m_app side", "pole fwd", "pole side", "stable"):
        t.add_column(col, justify="right")
    for r in m.robots:
        t.add_row(
            str(r.robot), f"{r.apparent_mass_forward:.3g}", f"{r.apparent_mass_sideways:.3g}",
            f"{r.pole_forward:+.3f}", f"{r.pole_sideways:+.3f}", "yes" if r.stable else "[red]NO[/]",
        )  # fmt: skip
    out.print(t)
    out.print(f"φ̈ loop gain {m.phi_loop_gain:.3f} (< 1 is benign)")
    errors = [f for f in findings if f.level == "error"]
    for f in findings:
        colour = "red" if f.level == "error" else "yellow"
        err.print(f"[{colour}]{f.level}[/] {f.check}: {f.message}", highlight=False)
    if errors:
        raise typer.Exit(2)
    out.print("[green]checks passed[/]" + (" with warnings" if findings else ""))


@app.command()
def presets():
    """List the packaged presets."""
    import yaml

    from pvfc.scenarios.load import preset_names, preset_text

    t = Table(title="presets")
    t.add_column("name")
    t.add_column("description")
    for n in preset_names():
        desc = (yaml.safe_load(preset_text(n)).get("description") or "").strip().split(". ")[0]
        t.add_row(n, desc)
    out.print(t)


@app.command()
def schema():
    """Print the scenario JSON Schema."""
    from pvfc.scenarios.schema import Scenario

    typer.echo(json.dumps(Scenario.model_json_schema(), indent=2))


def _load_result(path):
    from pvfc.io.netcdf import load_result
    from pvfc.scenarios.load import ScenarioError

    try:
        return load_result(path)
    except ScenarioError as e:
        _fail(str(e))


@app.command()
def plot(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    out_dir: Annotated[Path | None, typer.Option("--out", "-o")] = None,
):
    """Draw the figures of a result file."""
    res = _load_result(result)
    paths = res.plot(out_dir or result.parent)
    for p in paths.values():
        out.print(f"written: {p}")


@app.command()
def animate(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    out_file: Annotated[Path, typer.Option("--out", "-o", help="FILE.gif or FILE.mp4")],
    fps: int = 20,
    speedup: float = 4.0,
    max_frames: Annotated[int | None, typer.Option(help="Cap the frame count.")] = None,
):
    """Animate a result (robots, castors, payload, joint forces, contour, clock)."""
    res = _load_result(result)
    if out_file.suffix.lower() not in (".gif", ".mp4"):
        _fail(f"--out must end in .gif or .mp4, got {out_file.name!r}")
    res.animate(out_file, fps=fps, speedup=speedup, max_frames=max_frames)
    out.print(f"written: {out_file}")


@app.command()
def compare(
    results: Annotated[list[Path] | None, typer.Argument(help="RESULT.nc files")] = None,
    out_dir: Annotated[Path, typer.Option("--out", "-o")] = Path("compare"),
    run_preset: Annotated[
        str | None, typer.Option("--run", help="Run this scenario with each controller first.")
    ] = None,
    controllers: Annotated[
        str, typer.Option(help="Comma-separated controller types for --run.")
    ] = "decentralized,centralized,tracking",
    sets: Sets = None,
):
    """Metrics table and overlaid figures of several results (or of one scenario run
    with each controller: ``pvfc compare --run hold``)."""
    from pvfc.scenarios.load import ScenarioError
    from pvfc.scenarios.run import scenario_metrics, simulate_scenario
    from pvfc.viz.figures import compare_figures

    configure()
    # (file, Result): files are read and their metrics computed anew; runs keep theirs
    entries = []
    for p in results or []:
        r = _load_result(p)
        r.metrics = scenario_metrics(r)
        entries.append((p, r))
    if run_preset is not None:
        for ctype in [c.strip() for c in controllers.split(",") if c.strip()]:
            s = _load(run_preset, [*(sets or []), f"controller.type={ctype}"])
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    res = simulate_scenario(s)
                except ScenarioError as e:
                    _fail(str(e))
            for w in caught:
                err.print(f"[yellow]warning ({ctype}):[/] {w.message}", highlight=False)
            path = out_dir / ctype / "result.nc"
            res.save(path)
            res.write_summary(out_dir / ctype / "summary.json")
            entries.append((path, res))
    if not entries:
        _fail("give RESULT.nc files or --run SCENARIO")
    labels = []
    cols = ("contour_error_rms", "contour_error_max", "orientation_error_rms", "speed_ratio",
            "internal_force_rms", "max_torque")  # fmt: skip
    rows = []
    for p, r in entries:
        label = f"{r.scenario.name} ({r.scenario.controller.type})"
        if label in labels:
            label = f"{label} [{len(labels) + 1}]"
        labels.append(label)
        rows.append({"label": label, "file": str(p), "status": r.status, **r.metrics})
    # one row per metric, one column per result: readable in a narrow terminal
    t = Table(title="comparison")
    t.add_column("metric")
    for i in range(len(rows)):
        t.add_column(f"[{i + 1}]", justify="right")
    t.add_row("status", *(r["status"] for r in rows))
    for c in cols:
        t.add_row(c, *(f"{r.get(c, float('nan')):.4g}" for r in rows))
    t.add_row(
        "energy_drift",
        *(
            ", ".join("n/a" if v is None else f"{v:+.2%}" for v in r.get("energy_drift", []))
            for r in rows
        ),
    )
    for c in ("peak_contact_force", "environment_energy", "controller_energy", "recovery_time"):
        t.add_row(c, *("—" if r.get(c) is None else f"{r[c]:.4g}" for r in rows))
    out.print(t)
    for i, r in enumerate(rows):
        out.print(f"[{i + 1}] {r['label']}: {r['file']}")
    from pvfc.io.atomic import write_text

    write_text(out_dir / "compare.json", json.dumps(rows, indent=2) + "\n")
    for p in compare_figures([r for _, r in entries], labels, out_dir).values():
        out.print(f"written: {p}")


@app.command("export-mjcf")
def export_mjcf(
    scenario: Annotated[str, typer.Argument(help="Preset name, scenario file, or RESULT.nc.")],
    out_file: Annotated[Path, typer.Option("--out", "-o", help="FILE.xml")],
    sets: Sets = None,
):
    """Write the scenario's MuJoCo model (MJCF), placed at its initial state, for
    MuJoCo's viewer: ``python -m mujoco.viewer --mjcf FILE.xml`` (any ``plant.type``;
    the settings are those of ``plant.mujoco``)."""
    import mujoco

    from pvfc.io.atomic import write_text
    from pvfc.plants.mjcf import generate_mjcf
    from pvfc.scenarios.build import mjcf_options
    from pvfc.scenarios.load import ScenarioError
    from pvfc.scenarios.run import build_checked

    configure()
    s = _load(scenario, sets)
    try:
        built = build_checked(s)
        xml = generate_mjcf(
            built.robots, built.payload, options=mjcf_options(s),
            plant_options=built.loop.plant.model.options, initial=built.loop.initial.plant,
            shape=s.payload.type, name=s.name,
        )  # fmt: skip
        mujoco.MjModel.from_xml_string(xml)  # refuse to write a model MuJoCo cannot load
    except (ScenarioError, ValueError) as e:
        _fail(str(e))
    write_text(out_file, xml)
    out.print(f"written: {out_file}")
