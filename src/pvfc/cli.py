"""The ``pvfc`` command line: a thin Typer layer over the library.

Each command parses its arguments, calls the library function a Python user calls for
the same result (:func:`pvfc.io.folder.run_to_folder`, :func:`pvfc.compare`,
:func:`pvfc.study.sweep`, :func:`pvfc.analysis.tune`, …), prints what it returns
(:mod:`pvfc.cli_render`: user strings as text, never as Rich markup) and maps the
library's exceptions to exit codes: 0 done; 1 the run diverged, its results kept
(``status: diverged`` in ``summary.json``); 2 invalid input or an unusable output
location: the message names the key or option, the value and what is allowed, and
nothing is written (scenarios, options, result files read, the memory a run needs and
the output folder are checked before anything is compiled or simulated); 3 ``pvfc run
RESULT.nc`` re-ran the file's scenario and the result differs from the file (an array,
the status, or the file was changed after pvfc wrote it: its ``content_sha256`` does not
match), the differences listed. A re-run never replaces the file it was run from unless
it reproduces it bit for bit or ``--force`` is given. Every result folder is written as
a set (:mod:`pvfc.io.output`).
"""

from __future__ import annotations

import contextlib
import json
import warnings
from pathlib import Path
from typing import Annotated

import typer

from pvfc import runtime
from pvfc.cli_render import configure_once as _cache_usable
from pvfc.cli_render import err, out, plain, print_warnings
from pvfc.cli_render import fail as _fail
from pvfc.cli_render import input_errors as _input_errors
from pvfc.cli_render import printed_warnings as _printed_warnings
from pvfc.cli_render import text as _e

app = typer.Typer(name="pvfc", help="Passive Velocity Field Control of cooperative mobile robots.",
                  no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False)


@app.callback()
def _environment() -> None:
    """Passive Velocity Field Control of cooperative mobile robots."""
    from pvfc.cli_render import check_environment

    check_environment()  # pvfc's environment variables, before any command starts


def _load(source: str, sets: list[str] | None, **kw):
    """The scenario of ``source`` with the overrides and the result file it came from
    (:func:`pvfc.io.folder.load_source`)."""
    from pvfc.io.folder import load_source

    with _input_errors():
        return load_source(source, sets or (), **kw)


# the arguments and options several commands share
Sets = Annotated[list[str] | None, typer.Option(
    "--set", "-s", help="Override a key: key.path=value (repeatable).")]  # fmt: skip
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")]
Figures = Annotated[bool, typer.Option(help="Write the figures.")]
Duration = Annotated[float | None, typer.Option(help="Simulated time (s).")]
OutFolder = Annotated[Path, typer.Option("--out", "-o", help="Output folder, replaced as a whole.")]
ResultFile = Annotated[Path, typer.Argument(help="RESULT.nc")]
ScenarioName = Annotated[str, typer.Argument(help="Preset name or scenario file.")]


@app.command()
def run(
    scenario: Annotated[str, typer.Argument(
        help="Preset name, scenario file, or RESULT.nc to re-run.")],
    out_dir: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Output folder (default runs/NAME), replaced as a whole.")] = None,
    sets: Sets = None,
    duration: Duration = None,
    seed: Annotated[int | None, typer.Option(help="Random seed.")] = None,
    figures: Figures = True,
    quiet: Quiet = False,
    force: Annotated[bool, typer.Option(
        help="Replace the RESULT.nc re-run even when the re-run differs from it.")] = False,
    stream: Annotated[bool | None, typer.Option("--stream/--no-stream", help=(
        "Write the log into result.nc as the run goes (memory that does not grow with the "
        "duration); default: when the log would exceed 64 MB."))] = None,
):  # fmt: skip
    """Run a scenario; write result.nc, summary.json and the figures.

    With a RESULT.nc and no changes (--set, --duration, --seed) it is a re-run: the
    file is read first and compared bit for bit; exit code 3 when they differ.
    """
    from pvfc.cli_render import print_run, run_progress
    from pvfc.io.folder import prepare_run
    from pvfc.viz.painter import Painter

    with _input_errors():  # everything read and checked before anything starts
        plan = prepare_run(scenario, out_dir, sets=sets or (), duration=duration, seed=seed,
                           figures=figures, force=force, stream=stream)  # fmt: skip
    painter = Painter() if figures else None  # the figures' process starts now
    # stopped on every way out (an error, Ctrl-C, a re-run refused)
    stop = contextlib.closing(painter) if painter else contextlib.nullcontext()
    bar, progress = run_progress(quiet)
    with _input_errors(), runtime.terminate_cleanly(), stop, _printed_warnings():
        _cache_usable()
        runtime.pin_to_xla_core()  # after the figure process started, which keeps every core
        with bar:
            outcome = plan.execute(painter, progress)
    raise typer.Exit(print_run(scenario, outcome))  # its exit code: 0, 1 or 3


@app.command("validate")
def validate_cmd(scenario: ScenarioName, sets: Sets = None):
    """Validate a scenario file against the schema (and the limits a run checks)."""
    from pvfc.io.folder import validate_source

    with _input_errors(ValueError):
        s = validate_source(scenario, sets or ())
    out.print(f"[green]valid[/]: {_e(s.name)} ({_e(s.payload.type)}, {_e(s.field.type)} "
              f"field, {_e(s.controller.type)})", highlight=False)  # fmt: skip


@app.command()
def check(scenario: ScenarioName, sets: Sets = None):
    """All pre-run checks and the stability margins (MODEL.md §7), without running."""
    from pvfc.cli_render import print_checks
    from pvfc.scenarios.limits import check_limits

    s, _ = _load(scenario, sets)
    with _input_errors(ValueError):
        check_limits(s)
        _cache_usable()  # start-up: JAX, once the scenario and its limits have passed
        from pvfc.scenarios.run import build_checked, run_checks

        findings, m = run_checks(build_checked(s))
    raise typer.Exit(print_checks(findings, m))  # 2 for an error


@app.command()
def presets():
    """List the packaged presets."""
    from pvfc.cli_render import print_presets

    print_presets()


@app.command()
def schema():
    """Print the scenario JSON Schema."""
    from pvfc.scenarios.schema import Scenario

    typer.echo(json.dumps(Scenario.model_json_schema(), indent=2))


@app.command()
def plot(
    result: ResultFile,
    out_dir: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Folder for the figures (default: the result's folder).")] = None,
):  # fmt: skip
    """Draw the figures of a result file."""
    from pvfc.io.figure_files import plot_file

    with _input_errors():
        paths = plot_file(result, out_dir)
    for p in paths:
        out.print(f"written: {_e(p)}", highlight=False)


@app.command()
def animate(
    result: ResultFile,
    out_file: Annotated[Path, typer.Option("--out", "-o", help="FILE.gif or FILE.mp4")],
    fps: Annotated[int, typer.Option(help="Frames per second (1 to 120).")] = 20,
    speedup: Annotated[float, typer.Option(help="Simulated seconds per video second.")] = 4.0,
    max_frames: Annotated[int | None, typer.Option(help="Cap the frame count (≥ 1).")] = None,
    renderer: Annotated[str, typer.Option(help=(
        "matplotlib (the default: robots, castors, payload, joint forces, contour, clock) or "
        "mujoco (MuJoCo's offscreen renderer, EGL or OSMesa; falls back to matplotlib with a "
        "message where it cannot start)."))] = "matplotlib",
):  # fmt: skip
    """Animate a result (robots, castors, payload, joint forces, contour, clock)."""
    from pvfc.io.figure_files import animate_file

    with _input_errors():
        path, fallback = animate_file(result, out_file, fps=fps, speedup=speedup,
                                      max_frames=max_frames, renderer=renderer)  # fmt: skip
    if fallback is not None:
        err.print(f"[yellow]note:[/] {_e(fallback)}; drawing the matplotlib animation instead",
                  highlight=False)  # fmt: skip
    out.print(f"written: {_e(path)}", highlight=False)


@app.command()
def compare(
    results: Annotated[list[Path] | None, typer.Argument(help="RESULT.nc files")] = None,
    out_dir: OutFolder = Path("compare"),
    run_preset: Annotated[str | None, typer.Option(
        "--run", help="Run this scenario with each controller first.")] = None,
    controllers: Annotated[str | None, typer.Option(help="Comma-separated controller types "
                                               "for --run (default: every registered).")] = None,
    sets: Sets = None,
):  # fmt: skip
    """Metrics table and overlaid figures of several results (or of one scenario run
    with each controller: ``pvfc compare --run hold``)."""
    from pvfc.cli_render import print_comparison
    from pvfc.study.compare import compare as compare_results

    _cache_usable()
    runtime.pin_to_xla_core()
    with _input_errors(), runtime.terminate_cleanly():
        c = compare_results(
            results or (), out_dir, run=run_preset, controllers=controllers, sets=sets or (),
            on_warnings=lambda ctype, caught: print_warnings(caught, f"warning ({ctype})"),
        )  # fmt: skip
    print_comparison(c)


@app.command("analyze")
def analyze_cmd(
    scenario: ScenarioName,
    sets: Sets = None,
    start: Annotated[list[str] | None, typer.Option("--start", help=(
        "Warm up from this override of the scenario (key.path=value, repeatable) when the "
        "scenario itself does not converge in a run."))] = None,
    settle: Annotated[float | None, typer.Option(help="Warm-up simulated time (s).")] = None,
    json_file: Annotated[Path | None, typer.Option("--json", help="Write the analysis here.")] = None,
    modes: Annotated[int, typer.Option(min=0, max=10_000, help="Modes to list.")] = 8,
    roa: Annotated[str | None, typer.Option(help="Region-of-attraction map: I_b,mu or h,mu.")] = None,
):  # fmt: skip
    """Multipliers of the sampled closed loop about its steady motion: the exact
    small-signal stability (exit 1 when a mode lies outside the unit circle; ``--roa``: a map)."""
    from pvfc.analysis.analyze import AnalysisError, analyze
    from pvfc.analysis.steady import SteadyStateError
    from pvfc.cli_render import check_number, print_analysis
    from pvfc.safeio.places import check_file
    from pvfc.scenarios.limits import MAX_SETTLE_S

    runtime.configure()
    s, _ = _load(scenario, sets)
    with _input_errors(AnalysisError, SteadyStateError), warnings.catch_warnings():
        check_number(settle, "--settle", 0.0, MAX_SETTLE_S, low_open=True)
        json_file and check_file(json_file, "--json", suffixes=(".json",), need_bytes=2**16,
                                 inputs=[scenario])  # before the work; fmt: skip
        warnings.simplefilter("ignore")
        if roa is not None:
            from pvfc.analysis.roa import region_map

            a = region_map(s, roa)
            return out.print(_e(a.table()), highlight=False), json_file and a.write_json(json_file)
        a = analyze(s, start=start or None, settle=settle)
        print_analysis(s.name, a, modes)
        json_file and a.write_json(json_file)  # a full disk: exit 2, nothing written
    if json_file is not None:
        out.print(f"written: {_e(json_file)}", highlight=False)
    if not a.stable:
        raise typer.Exit(1)


@app.command("tune")
def tune_cmd(
    scenario: ScenarioName,
    vary: Annotated[str, typer.Option(
        help="Comma-separated keys, e.g. controller.Kp,controller.Kd.")],
    steps: Annotated[int, typer.Option(help="Adam steps.")] = 30,
    lr: Annotated[float, typer.Option(help="Adam's step in the box coordinates.")] = 0.1,
    sets: Sets = None,
    duration: Duration = None,
    bound: Annotated[list[str] | None, typer.Option(help="Bounds key=lo:hi (repeatable).")] = None,
    weight: Annotated[list[str] | None, typer.Option(help=(
        "Objective weights name=value (contour, orientation, energy, multiplier, rho_max; "
        "repeatable)."))] = None,
    window: Annotated[str | None, typer.Option(help="Error window t0:t1 (s).")] = None,
    mode: Annotated[str, typer.Option(help="forward or reverse gradients.")] = "forward",
    holdout_seed: Annotated[int | None, typer.Option(help="Noise seed to check on.")] = None,
    out_file: Annotated[Path | None, typer.Option("--out", "-o", help="Result JSON.")] = None,
    quiet: Quiet = False,
):  # fmt: skip
    """Tune scenario values by gradients through the sampled simulation (Adam, optax)."""
    from pvfc.analysis.analyze import AnalysisError
    from pvfc.analysis.tune import Objective, parse_bounds, tune
    from pvfc.cli_render import print_tune, tune_progress
    from pvfc.io.folder import default_out

    runtime.configure()
    s, _ = _load(scenario, sets, duration=duration)
    with _input_errors(AnalysisError, ValueError, FloatingPointError):
        bounds, objective = parse_bounds(bound or ()), Objective.parse(weight or (), window)
        out_file = out_file or default_out(s) / "tune.json"
        bar, progress = tune_progress(steps, quiet)
        with bar, warnings.catch_warnings():
            warnings.simplefilter("ignore")
            res = tune(s, vary, objective=objective, bounds=bounds or None, steps=steps,
                       learning_rate=lr, mode=mode, holdout_seed=holdout_seed, out=out_file,
                       progress=progress, inputs=[scenario])  # fmt: skip
    print_tune(s.name, res, out_file)


@app.command("export-mjcf")
def export_mjcf(
    scenario: Annotated[str, typer.Argument(help="Preset name, scenario file, or RESULT.nc.")],
    out_file: Annotated[Path, typer.Option("--out", "-o", help="FILE.xml")],
    sets: Sets = None,
):
    """Write the scenario's MuJoCo model (MJCF), placed at its initial state, for
    MuJoCo's viewer: ``python -m mujoco.viewer --mjcf FILE.xml`` (any ``plant.type``;
    the settings are those of ``plant.mujoco``)."""
    from pvfc.scenarios.export import export_mjcf as write_mjcf

    runtime.configure()
    s, _ = _load(scenario, sets)
    with _input_errors():
        write_mjcf(s, out_file, inputs=[scenario])
    out.print(f"written: {_e(out_file)}", highlight=False)


@app.command()
def sweep(
    study: Annotated[str | None, typer.Argument(
        help="Study file (.yaml/.toml) or study preset.")] = None,
    out_dir: Annotated[Path | None, typer.Option(
        "--out", "-o", help="Output folder (resumed if it holds this study).")] = None,
    workers: Annotated[int | None, typer.Option(
        help="Local Dask worker processes (default: one per core; 0: no Dask).")] = None,
    scheduler: Annotated[str | None, typer.Option(
        help="Address of a running Dask scheduler (tcp://host:8786).")] = None,
    force: Annotated[bool, typer.Option(
        help="Discard another study's results in --out and start again.")] = False,
    report: Annotated[Path | None, typer.Option(
        "--report", help="Print the summary of the study in this folder.")] = None,
    figures: Annotated[bool, typer.Option(
        help="With --report: write the figures into the folder.")] = True,
    html: Annotated[bool, typer.Option(
        "--html", help="With --report: write DIR/report.html (interactive, offline).")] = False,
    quiet: Quiet = False,
):  # fmt: skip
    """Run a study (a grid and/or Monte Carlo samples of a scenario) on Dask, resumably.

    Each finished chunk of variants is saved at once; the same command after a crash or
    Ctrl-C goes on with the unfinished chunks. The results: DIR/metrics.parquet.
    """
    if report is not None:
        if study is not None or out_dir is not None:
            _fail("--report DIR: give no STUDY and no --out")
        from pvfc.study.report import report_text, study_figures

        with _input_errors():
            out.print(plain(report_text(report), newlines=True), highlight=False, markup=False)
            for f in study_figures(report) if figures else ():
                out.print(f"written: {_e(f)}", highlight=False)
            if html:
                from pvfc.study.html import study_html_report

                page = study_html_report(report, report / "report.html")
                out.print(f"written: {_e(page)}", highlight=False)
        return
    if study is None or out_dir is None:
        _fail("sweep needs STUDY and --out DIR (or --report DIR)")
    from pvfc.cli_render import sweep_progress
    from pvfc.study import sweep as run_sweep

    bar, progress = sweep_progress(quiet)
    log = None if quiet else lambda msg: err.print(_e(msg), highlight=False)
    try:
        with _input_errors(), runtime.terminate_cleanly(), bar:
            res = run_sweep(study, out_dir, workers=workers, scheduler=scheduler, force=force,
                            progress=progress, log=log)  # fmt: skip
    except KeyboardInterrupt:
        err.print(f"[bold]interrupted[/]: the finished chunks are kept in {_e(out_dir)}; "
                  "the same command resumes", highlight=False)  # fmt: skip
        raise typer.Exit(130) from None
    out.print(f"{res.n_variants} variants ({len(res.computed_chunks)} of {res.n_chunks} chunks "
              f"computed now) in {res.wall_time_s:.1f} s: {_e(res.table_path)}",
              highlight=False)  # fmt: skip


@app.command("sweep-rerun")
def sweep_rerun(
    study_dir: Annotated[Path, typer.Argument(help="A study's output folder.")],
    variant: Annotated[int, typer.Argument(help="The variant's id (its row in metrics.parquet).")],
    out_dir: OutFolder,
    figures: Figures = True,
):
    """Re-run one variant of a study exactly, with all its arrays (result.nc, summary.json)."""
    from pvfc.cli_render import print_summary
    from pvfc.study.run import rerun_to_folder

    with _input_errors(), runtime.terminate_cleanly():
        res = rerun_to_folder(study_dir, variant, out_dir, figures=figures)
    print_summary(res, out_dir)


def _write_from_result(result: Path, out_file: Path | None, suffix: str, write) -> None:
    """:func:`pvfc.io.folder.write_beside`; exit 2 on a bad input or output."""
    from pvfc.io.folder import write_beside

    with _input_errors():
        target = write_beside(result, out_file, suffix, write)
    out.print(f"written: {_e(target)}", highlight=False)


@app.command("export")
def export_cmd(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    fmt: Annotated[str, typer.Option("--format", help="mcap (ROS 2 messages; docs/export.md).")] = "mcap",
    out_file: Annotated[Path | None, typer.Option("--out", "-o", help="FILE.mcap")] = None,
):
    """Export a result for Foxglove and ROS 2 tools (MCAP of ROS 2 messages)."""
    from pvfc.io.ros2_mcap import export_mcap

    if fmt != "mcap":
        _fail(f"--format must be mcap, got {fmt!r}")
    _write_from_result(result, out_file, ".mcap", export_mcap)


@app.command("report")
def report_cmd(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    out_file: Annotated[Path | None, typer.Option("--out", "-o", help="FILE.html")] = None,
):
    """One self-contained interactive HTML report of a result (works offline)."""
    from pvfc.viz.report import html_report

    _write_from_result(result, out_file, ".html", html_report)


@app.command("identify")
def identify_cmd(log: Annotated[Path, typer.Argument(help="LOG.nc")],
                 out_file: Annotated[Path | None, typer.Option("--out", "-o", help="model.yaml")] = None):
    """Identify the robots' parameters and odometry from their logs (docs/identification.md)."""
    from pvfc.identify import identify_to_file

    with _input_errors(ValueError):
        report = identify_to_file(log, out_file)  # lines escaped each, the breaks kept
        out.print("\n".join(map(_e, report.splitlines())), highlight=False)

from pvfc.deploy.cli import plant, robot  # noqa: E402  (Typer only: the library loads per command)

app.command("plant")(plant)
app.command("robot")(robot)


def main() -> None:
    """The ``pvfc`` script (and ``python -m pvfc``): :data:`app` run by
    :func:`pvfc.runtime.run_script` (rare full collections; once the command is done
    and no other thread runs, a prompt exit without the interpreter's teardown, with
    the command's exit code)."""
    runtime.run_script(lambda: app(prog_name="pvfc"))


if __name__ == "__main__":
    main()
