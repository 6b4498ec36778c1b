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


# -- pvfc.analysis: exact stability of the sampled loop and tuning (issue 18) -------------
@app.command("analyze")
def analyze_cmd(
    scenario: Annotated[str, typer.Argument(help="Preset name or scenario file.")],
    sets: Sets = None,
    start: Annotated[
        list[str] | None,
        typer.Option(
            "--start",
            help="Warm up from this override of the scenario (key.path=value, repeatable) "
            "when the scenario itself does not converge in a run.",
        ),
    ] = None,
    settle: Annotated[float | None, typer.Option(help="Warm-up simulated time (s).")] = None,
    json_file: Annotated[Path | None, typer.Option("--json", help="Write the analysis here.")] = None,
    modes: Annotated[int, typer.Option(help="Modes to list.")] = 8,
):
    """Multipliers of the sampled closed loop about its steady motion: the exact
    small-signal stability (exit 1 when a mode lies outside the unit circle)."""
    from pvfc.analysis.analyze import AnalysisError, analyze
    from pvfc.analysis.steady import SteadyStateError
    from pvfc.io.atomic import write_text

    configure()
    s = _load(scenario, sets)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            a = analyze(s, start=start or None, settle=settle)
    except (AnalysisError, SteadyStateError) as e:
        _fail(str(e))
    ss, m = a.steady, a.multipliers
    st = a.steady_summary
    out.print(
        f"steady motion: r = {st['radius_m']:.9g} m, v = {st['speed_m_s']:.6g} m/s, "
        f"φ − φ_d = {st['phi_minus_phi_d_rad']:+.2e} rad; Newton residual {ss.residual:.2e} "
        f"after {ss.iterations} iterations (warm-up {ss.settle_s:g} s from {ss.start}"
        + (f", continued in {ss.continuation} parameter step(s)" if ss.continuation else "")
        + ")"
    )
    t = Table(title=f"{s.name}: modes of the sampled loop ({m.size} states, T = {m.period:g} s)")
    for col in ("multiplier", "|λ|", "τ (s)", "f (Hz)", "lives in"):
        t.add_column(col, justify="left" if col == "lives in" else "right")
    for md in m.modes[:modes]:
        z = md.multiplier
        colour = "red" if md.modulus >= 1 else ""
        t.add_row(
            f"{z.real:+.6f}{z.imag:+.6f}j", f"[{colour}]{md.modulus:.6f}[/]" if colour else f"{md.modulus:.6f}",
            f"{md.time_constant_s:.4g}", f"{md.frequency_hz:.3g}", ", ".join(md.lives_in()),
        )  # fmt: skip
    out.print(t)
    t = Table(title="symmetry multipliers (on the unit circle by structure)")
    for col in ("direction", "count", "multipliers", "max |λ − predicted|"):
        t.add_column(col, justify="left" if col == "direction" else "right")
    for g in m.symmetry:
        shown = sorted({f"{z.real:.9f}{z.imag:+.2e}j" for z in g.multipliers})
        t.add_row(g.label, str(len(g.multipliers)), ", ".join(shown), f"{g.deviation:.1e}")
    out.print(t)
    tc = m.slowest_time_constant_s
    verdict = (
        f"[green]stable[/]: spectral radius {a.spectral_radius:.6f} (slowest mode decays "
        f"in {tc:.4g} s)"
        if a.stable
        else f"[bold red]UNSTABLE[/]: spectral radius {a.spectral_radius:.6f} (grows e-fold "
        f"in {-tc:.4g} s)"
    )
    out.print(
        verdict + "; MODEL.md §7 margins: " + ("stable" if a.margins.get("stable") else "unstable")
    )
    if a.noise_removed:
        out.print("linearised without noise: " + ", ".join(a.noise_removed))
    if json_file is not None:
        write_text(json_file, json.dumps(a.to_dict(None), indent=2, default=float) + "\n")
        out.print(f"written: {json_file}")
    if not a.stable:
        raise typer.Exit(1)


@app.command("tune")
def tune_cmd(
    scenario: Annotated[str, typer.Argument(help="Preset name or scenario file.")],
    vary: Annotated[
        str, typer.Option(help="Comma-separated keys, e.g. controller.Kp,controller.Kd.")
    ],
    steps: Annotated[int, typer.Option(help="Adam steps.")] = 30,
    lr: Annotated[float, typer.Option(help="Adam's step in the box coordinates.")] = 0.1,
    sets: Sets = None,
    duration: Annotated[float | None, typer.Option(help="Simulated time (s).")] = None,
    bound: Annotated[
        list[str] | None, typer.Option(help="Bounds key=lo:hi (repeatable).")
    ] = None,
    weight: Annotated[
        list[str] | None,
        typer.Option(
            help="Objective weights name=value (contour, orientation, energy, multiplier, "
            "rho_max; repeatable)."
        ),
    ] = None,
    window: Annotated[str | None, typer.Option(help="Error window t0:t1 (s).")] = None,
    mode: Annotated[str, typer.Option(help="forward or reverse gradients.")] = "forward",
    holdout_seed: Annotated[int | None, typer.Option(help="Noise seed to check on.")] = None,
    out_file: Annotated[Path | None, typer.Option("--out", "-o", help="Result JSON.")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
):
    """Tune scenario values by gradients through the sampled simulation (Adam, optax)."""
    from dataclasses import replace

    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    from pvfc.analysis.analyze import AnalysisError
    from pvfc.analysis.tune import Objective, tune

    configure()
    s = _load(scenario, sets, duration)
    keys = [k.strip() for k in vary.split(",") if k.strip()]
    bounds = {}
    for b in bound or []:
        try:
            k, rng = b.split("=", 1)
            lo, hi = (float(x) for x in rng.split(":"))
        except ValueError:
            _fail(f"--bound expects key=lo:hi, got {b!r}")
        bounds[k.strip()] = (lo, hi)
    obj = Objective()
    for w in weight or []:
        try:
            k, v = w.split("=", 1)
            obj = replace(obj, **{k.strip(): float(v)})
        except (ValueError, TypeError):
            _fail(f"--weight expects one of contour, orientation, energy, multiplier, rho_max=value; got {w!r}")
    if window is not None:
        try:
            t0, t1 = (float(x) for x in window.split(":"))
        except ValueError:
            _fail(f"--window expects t0:t1, got {window!r}")
        obj = replace(obj, window=(t0, t1))
    out_file = out_file or Path("runs") / s.name / "tune.json"
    bar = Progress(
        TextColumn("[bold]tuning"), BarColumn(), TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(), console=err, disable=quiet,
    )  # fmt: skip
    task = bar.add_task("tune", total=steps, info="compiling")

    def cb(i, n, J):
        bar.update(task, completed=i, info=f"step {i}/{n}  J = {J:.6g}")

    try:
        with bar, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = tune(
                s, keys, objective=obj, bounds=bounds or None, steps=steps, learning_rate=lr,
                mode=mode, holdout_seed=holdout_seed, out=out_file, progress=cb,
            )  # fmt: skip
    except (AnalysisError, ValueError, FloatingPointError) as e:
        _fail(str(e))
    t = Table(title=f"{s.name}: tuning ({res.settings['mode']} gradients, {steps} steps)")
    t.add_column("")
    t.add_column("initial", justify="right")
    t.add_column(f"best (step {res.best['step']})", justify="right")
    t.add_row("objective", f"{res.initial['objective']:.6g}", f"{res.best['objective']:.6g}")
    for k in res.initial["terms"]:
        t.add_row(k, f"{res.initial['terms'][k]:.4g}", f"{res.best['terms'][k]:.4g}")
    for k in res.vary:
        t.add_row(k, f"{res.initial['values'][k]:.5g}", f"{res.best['values'][k]:.5g}")
    if res.holdout:
        h = res.holdout
        t.add_row(
            f"objective, seed {h['seed']}", f"{h['initial']['objective']:.6g}",
            f"{h['best']['objective']:.6g}",
        )  # fmt: skip
    out.print(t)
    out.print(
        f"improvement {res.improvement:.1%}; wall time {res.wall_s:.1f} s "
        f"(compile {res.compile_s:.1f} s)"
    )
    out.print("use: " + " ".join(f"--set {o}" for o in res.overrides()))
    out.print(f"written: {out_file}")
