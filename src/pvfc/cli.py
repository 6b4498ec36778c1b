"""The ``pvfc`` command line: a thin Typer layer over the library.

Exit codes
----------
0
    Done.
1
    The run diverged; its results are kept (``status: diverged`` in ``summary.json``).
2
    Invalid input or an unusable output location; the message names the key or the
    option, the value and what is allowed. Nothing is written: scenarios, options,
    result files read, the memory a run needs and the output folder are all checked
    before anything is compiled or simulated.
3
    ``pvfc run RESULT.nc`` re-ran the file's scenario and the result differs from the
    file (an array, the status, or the file was changed after pvfc wrote it: its
    ``content_sha256`` does not match). The differences are listed. A re-run never
    replaces the file it was run from unless it is reproduced bit for bit or
    ``--force`` is given.

Every result folder is written as a set (:mod:`pvfc.io.output`): all files into a
temporary sibling folder, then put in place in one step. User strings (scenario names,
keys, values, paths) are printed as text, never as Rich markup.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import warnings
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pvfc.runtime import (
    configure,
    distinct_warnings,
    pin_to_xla_core,
    recorded_warnings,
    run_script,
    terminate_cleanly,
)

app = typer.Typer(
    name="pvfc",
    help="Passive Velocity Field Control of cooperative mobile robots.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
err = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)

EXIT_OK, EXIT_DIVERGED, EXIT_INPUT, EXIT_DIFFERS = 0, 1, 2, 3


def _e(value) -> str:
    """A user string for a Rich console: printed as is, never read as markup."""
    return escape(str(value))


def _fail(message: str, code: int = EXIT_INPUT):
    err.print(f"[bold red]error:[/] {_e(message)}", highlight=False)
    raise typer.Exit(code)


def _warn(message: str, prefix: str = "warning") -> None:
    err.print(f"[yellow]{_e(prefix)}:[/] {_e(message)}", highlight=False)


def _print_warnings(caught, prefix: str = "warning") -> None:
    """Each distinct warning once, with its count (:func:`pvfc.runtime.distinct_warnings`)."""
    for text in distinct_warnings(caught):
        _warn(text, prefix)


@functools.cache
def _cache_usable() -> None:
    """:func:`pvfc.configure` (float64, the compilation cache, XLA's threads) with its
    one warning, if the cache cannot be written, printed as the CLI prints warnings
    (JAX would otherwise warn for every program it compiles)."""
    with recorded_warnings() as caught:
        configure()
    _print_warnings(caught, "warning")


def _load_result(path, geometry: bool = True):
    from pvfc.io.netcdf import load_result
    from pvfc.scenarios.load import ScenarioError

    try:
        return load_result(path, geometry=geometry)
    except ScenarioError as e:
        _fail(str(e))


def _is_result_path(source) -> bool:
    return str(source).lower().endswith(".nc")


def _load(
    source: str,
    sets: list[str] | None,
    duration: float | None = None,
    seed: int | None = None,
    geometry: bool = True,
):
    """The scenario of ``source`` with the overrides (and, for a ``RESULT.nc``, the
    result it was read from: arrays and all, read before anything is written; without
    its ``geometry``, which imports JAX, for ``validate``)."""
    from pvfc.scenarios.load import ScenarioError, load_scenario

    old = _load_result(source, geometry) if _is_result_path(source) else None
    try:
        kw = {}
        if duration is not None:
            kw["duration"] = duration
        if seed is not None:
            kw["seed"] = seed
        s = load_scenario(old.scenario if old else source, *(sets or []), **kw)
    except ScenarioError as e:
        _fail(str(e))
    return s, old


def _limits(s, streamed: bool = False) -> None:
    """Refuse, before anything is built, a run this machine cannot hold."""
    from pvfc.scenarios.limits import check_limits
    from pvfc.scenarios.load import ScenarioError

    try:
        check_limits(s, streamed)
    except ScenarioError as e:
        _fail(str(e))


def _prepare_output(destination: Path, subfolders=()):
    from pvfc.io.output import OutputError, OutputSet

    try:
        return OutputSet.prepare(destination, subfolders)
    except OutputError as e:
        _fail(str(e))




def _simulate(s, quiet: bool, prefix: str = "warning", stream_to: Path | None = None):
    from pvfc.scenarios.load import ScenarioError
    from pvfc.scenarios.run import simulate_scenario

    _cache_usable()
    pin_to_xla_core()  # after the figure process started, which keeps every core
    bar, cb = _progress()
    stream = contextlib.nullcontext()
    if stream_to is not None:
        from pvfc.io.stream import ResultStream

        stream = ResultStream(stream_to)  # discarded unless committed (an error, Ctrl-C)
    with stream as sink, recorded_warnings() as caught:
        try:
            if quiet:
                res = simulate_scenario(s, sink=sink)
            else:
                with bar:
                    res = simulate_scenario(s, progress=cb, sink=sink)
            if sink is not None:
                sink.commit(res)
        except ScenarioError as e:
            _print_warnings(caught, prefix)
            _fail(str(e))
    _print_warnings(caught, prefix)
    return res


def _write_run(res, folder: Path, figures: bool, painter=None) -> None:
    """A run's files into ``folder`` (the staging folder of its set); the figures by
    ``painter`` (:class:`pvfc.viz.painter.Painter`) while this process writes the rest,
    or here."""
    from pvfc.io.output import summary_json
    from pvfc.safeio.atomic import write_text

    figures = figures and len(res.time) > 1
    if figures and painter is not None:
        painter.draw(res, folder)
    try:
        res.save(folder / "result.nc")
        write_text(folder / "summary.json", summary_json(res.summary()))
        why = painter.finish() if figures and painter is not None else None
        if why is not None:
            err.print(f"[dim]figures drawn in this process ({_e(why[-300:])})[/]")
        if figures and (painter is None or why is not None):
            res.plot(folder)
    except OSError as e:  # a full disk, say: the checks up front cannot foresee it
        _fail(f"cannot write the results ({e.strerror or e}); nothing was written")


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


def _inside(path, folder: Path) -> bool:
    """Whether ``path`` lies inside ``folder`` (which a result set would replace)."""
    try:
        p = Path(os.path.realpath(path))
        f = Path(os.path.realpath(folder))
    except (ValueError, OSError):
        return False
    return f in p.parents


@app.command()
def run(
    scenario: Annotated[
        str, typer.Argument(help="Preset name, scenario file, or RESULT.nc to re-run.")
    ],
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Output folder (default runs/NAME), replaced as a whole."),
    ] = None,
    sets: Sets = None,
    duration: Annotated[float | None, typer.Option(help="Simulated time (s).")] = None,
    seed: Annotated[int | None, typer.Option(help="Random seed.")] = None,
    figures: Annotated[bool, typer.Option(help="Write the figures.")] = True,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
    force: Annotated[
        bool,
        typer.Option(help="Replace the RESULT.nc re-run even when the re-run differs from it."),
    ] = False,
    stream: Annotated[
        bool | None,
        typer.Option(
            "--stream/--no-stream",
            help="Write the log into result.nc as the run goes (memory that does not grow "
            "with the duration); default: when the log would exceed 64 MB.",
        ),
    ] = None,
):
    """Run a scenario; write result.nc, summary.json and the figures.

    With a RESULT.nc and no changes (--set, --duration, --seed) it is a re-run: the
    file is read first and compared bit for bit; exit code 3 when they differ.
    """
    from pvfc.io.netcdf import differences
    from pvfc.io.output import OutputError, safe_component

    s, old = _load(scenario, sets, duration, seed)
    if stream is None:
        from pvfc.scenarios.limits import STREAM_AUTO_BYTES, log_bytes

        stream = log_bytes(s) > STREAM_AUTO_BYTES and s.plant.type == "minimal"
    _limits(s, streamed=stream)
    if out_dir is None:
        # the name comes from the file: one harmless path component, under runs/
        out_dir = Path("runs") / safe_component(s.name)
    rerun = old is not None and not sets and duration is None and seed is None
    replaces_source = old is not None and _inside(scenario, out_dir)
    if replaces_source and not rerun and not force:
        _fail(
            f"--out {out_dir} holds {scenario}, which this changed run would replace; "
            "choose another --out, or --force"
        )
    painter, stop = None, contextlib.nullcontext()
    if figures:
        from pvfc.viz.painter import Painter  # start-up: the figures' process starts now

        # stopped on every way out (an error, Ctrl-C, a re-run refused)
        painter = Painter()
        stop = contextlib.closing(painter)
    with terminate_cleanly(), _prepare_output(out_dir) as oset, stop:
        res = _simulate(s, quiet, stream_to=oset.staging / "result.nc" if stream else None)
        diffs = differences(old, res) if rerun else []
        if diffs and replaces_source and not force:
            oset.discard()
            _report_rerun(scenario, diffs)
            err.print(
                f"[bold red]not written:[/] {_e(out_dir)} holds {_e(scenario)}; the re-run "
                "differs from it and would replace it (--force replaces it)",
                highlight=False,
            )
            raise typer.Exit(EXIT_DIFFERS)
        _write_run(res, oset.staging, figures, painter)
        try:
            oset.commit()
        except (OutputError, OSError) as e:
            _fail(str(e))
    if rerun:
        _report_rerun(scenario, diffs)
    _print_summary(res, out_dir)
    if diffs:
        raise typer.Exit(EXIT_DIFFERS)
    if res.status == "diverged":
        err.print(
            f"[bold red]diverged[/] at t = {res.diverged_at:.3f} s ({_e(res.reason)}); "
            f"results kept in {_e(out_dir)}",
            highlight=False,
        )
        raise typer.Exit(EXIT_DIVERGED)


def _report_rerun(source, diffs: list[str]) -> None:
    if not diffs:
        out.print(f"re-run of {_e(source)}: arrays identical (bit for bit)", highlight=False)
        return
    out.print(f"re-run of {_e(source)}: arrays DIFFER", highlight=False)
    for d in diffs[:12]:
        out.print(f"  {_e(d)}", highlight=False)
    if len(diffs) > 12:
        out.print(f"  … and {len(diffs) - 12} more", highlight=False)


def _num(v, spec: str = ".4g") -> str:
    """A metric for a table: ``—`` for a missing or non-numeric value."""
    if isinstance(v, bool) or not isinstance(v, int | float):
        try:
            v = float(v)
        except (TypeError, ValueError):
            return "—"
    return format(v, spec)


def _print_summary(res, out_dir):
    m = res.metrics
    t = Table(title=f"{_e(res.scenario.name)}: {_e(res.status)}", show_header=True)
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
            t.add_row(k, _num(m[k]))
    if "energy_drift" in m:
        t.add_row(
            "energy_drift",
            ", ".join("n/a" if v is None else _num(v, "+.3%") for v in m["energy_drift"]),
        )
    for k in ("peak_contact_force", "environment_energy", "controller_energy", "recovery_time"):
        v = m.get(k)
        if v is not None and (k != "peak_contact_force" or (isinstance(v, float) and v > 0)):
            t.add_row(k, _num(v))
    t.add_row("wall_time_s", f"{res.wall_time_s:.3f} (+ compile {res.compile_time_s:.2f})")
    t.add_row("realtime_factor", f"{res.realtime_factor:.0f}×")
    out.print(t)
    # what the run breaks of the method's promises although it did not diverge
    for w in getattr(res, "warnings", None) or []:
        _warn(w, "warning (run)")
    out.print(f"written: {_e(out_dir)}/result.nc, summary.json", highlight=False)


@app.command("validate")
def validate_cmd(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset.")], sets: Sets = None
):
    """Validate a scenario file against the schema (and the limits a run checks)."""
    s, _ = _load(scenario, sets, geometry=False)
    _limits(s)
    out.print(
        f"[green]valid[/]: {_e(s.name)} ({_e(s.payload.type)}, {_e(s.field.type)} field, "
        f"{_e(s.controller.type)})",
        highlight=False,
    )


@app.command()
def check(
    scenario: Annotated[str, typer.Argument(help="Scenario file or preset.")], sets: Sets = None
):
    """All pre-run checks and the stability margins (MODEL.md §7), without running."""
    from pvfc.scenarios.build import build
    from pvfc.scenarios.checks import run_checks

    _cache_usable()
    s, _ = _load(scenario, sets)
    _limits(s)
    try:
        findings, m = run_checks(build(s))
    except ValueError as e:
        _fail(str(e))
    t = Table(title=f"force-loop margins (μ = {m.mu:g}, {_e(m.mode)})")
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
        err.print(f"[{colour}]{f.level}[/] {_e(f.check)}: {_e(f.message)}", highlight=False)
    if errors:
        raise typer.Exit(EXIT_INPUT)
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
        t.add_row(_e(n), _e(desc))
    out.print(t)


@app.command()
def schema():
    """Print the scenario JSON Schema."""
    from pvfc.scenarios.schema import Scenario

    typer.echo(json.dumps(Scenario.model_json_schema(), indent=2))


def _writable_folder_or_fail(folder: Path, option: str = "--out") -> None:
    """``folder`` exists as a folder (created if missing) and can be written."""
    try:
        if folder.exists() and not folder.is_dir():
            _fail(f"{option} {folder} exists and is not a folder")
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as e:
        _fail(f"{option} {folder}: cannot create it ({getattr(e, 'strerror', None) or e})")
    if not os.access(folder, os.W_OK | os.X_OK):
        _fail(f"{option} {folder}: the folder is not writable")


@app.command()
def plot(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Folder for the figures (default: the result's folder)."),
    ] = None,
):
    """Draw the figures of a result file."""
    res = _load_result(result)
    folder = out_dir or result.parent
    _writable_folder_or_fail(folder)
    if len(res.time) < 2:
        _fail(f"{result}: one sample only; nothing to draw")
    try:
        paths = res.plot(folder)
    except OSError as e:
        _fail(f"--out {folder}: cannot write the figures ({e.strerror or e})")
    for p in paths.values():
        out.print(f"written: {_e(p)}", highlight=False)


@app.command()
def animate(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    out_file: Annotated[Path, typer.Option("--out", "-o", help="FILE.gif or FILE.mp4")],
    fps: Annotated[int, typer.Option(help="Frames per second (1 to 120).")] = 20,
    speedup: Annotated[float, typer.Option(help="Simulated seconds per video second.")] = 4.0,
    max_frames: Annotated[int | None, typer.Option(help="Cap the frame count (≥ 1).")] = None,
    renderer: Annotated[
        str,
        typer.Option(
            help="matplotlib (the default: robots, castors, payload, joint forces, contour, "
            "clock) or mujoco (MuJoCo's offscreen renderer, EGL or OSMesa; falls back to "
            "matplotlib with a message where it cannot start)."
        ),
    ] = "matplotlib",
):
    """Animate a result (robots, castors, payload, joint forces, contour, clock)."""
    if renderer not in ("matplotlib", "mujoco"):
        _fail(f"--renderer must be matplotlib or mujoco, got {renderer!r}")
    if not 1 <= fps <= 120:
        _fail(f"--fps must be an integer from 1 to 120, got {fps}")
    if not (math.isfinite(speedup) and speedup > 0):
        _fail(f"--speedup must be a finite number > 0, got {speedup}")
    if max_frames is not None and max_frames < 1:
        _fail(f"--max-frames must be ≥ 1, got {max_frames}")
    if out_file.suffix.lower() not in (".gif", ".mp4"):
        _fail(f"--out must end in .gif or .mp4, got {out_file.name!r}")
    if out_file.is_dir():
        _fail(f"--out {out_file} is a folder; give a file name ending in .gif or .mp4")
    res = _load_result(result)
    if len(res.time) < 2:
        _fail(f"{result}: one sample only; nothing to animate")
    _writable_folder_or_fail(out_file.parent)
    try:
        if renderer == "mujoco":
            from pvfc.viz.mujoco_render import RendererUnavailableError, render_mujoco

            try:
                configure()
                render_mujoco(res, out_file, fps=fps, speedup=speedup, max_frames=max_frames)
                out.print(f"written: {_e(out_file)}", highlight=False)
                return
            except RendererUnavailableError as e:
                err.print(f"[yellow]note:[/] {_e(str(e))}; drawing the matplotlib animation "
                          "instead", highlight=False)  # fmt: skip
        res.animate(out_file, fps=fps, speedup=speedup, max_frames=max_frames)
    except OSError as e:
        _fail(f"--out {out_file}: cannot write it ({e.strerror or e})")
    out.print(f"written: {_e(out_file)}", highlight=False)


@app.command()
def compare(
    results: Annotated[list[Path] | None, typer.Argument(help="RESULT.nc files")] = None,
    out_dir: Annotated[
        Path, typer.Option("--out", "-o", help="Output folder, replaced as a whole.")
    ] = Path("compare"),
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
    from pvfc.io.output import OutputError, finite_or_none
    from pvfc.safeio.atomic import write_text
    from pvfc.scenarios.run import scenario_metrics
    from pvfc.scenarios.schema import n_robots
    from pvfc.viz.figures import compare_figures

    _cache_usable()

    # everything is read and validated before anything runs or is written
    entries = [(p, _load_result(p)) for p in results or []]  # (file, Result)
    planned = []  # (controller type, Scenario)
    if run_preset is not None:
        ctypes = [c.strip() for c in controllers.split(",") if c.strip()]
        if not ctypes:
            _fail("--controllers is empty; e.g. decentralized,centralized,tracking")
        twice = sorted({c for c in ctypes if ctypes.count(c) > 1})
        if twice:
            _fail(f"--controllers names {', '.join(twice)} more than once")
        for ctype in ctypes:
            s, _ = _load(run_preset, [*(sets or []), f"controller.type={ctype}"])
            _limits(s)
            planned.append((ctype, s))
    if not entries and not planned:
        _fail("give RESULT.nc files or --run SCENARIO")
    counts = [(str(p), r.n_robots) for p, r in entries]
    counts += [(f"--run {run_preset} ({c})", n_robots(s)) for c, s in planned]
    if len({n for _, n in counts}) > 1:
        _fail(
            "compare needs results with the same number of robots; got "
            + ", ".join(f"{n} in {name}" for name, n in counts)
        )
    for p, r in entries:  # files: their metrics computed anew
        try:
            r.metrics = scenario_metrics(r)
        except ValueError as e:
            _fail(f"{p}: {e}")
    with terminate_cleanly(), _prepare_output(out_dir, [c for c, _ in planned]) as oset:
        for ctype, s in planned:
            res = _simulate(s, quiet=True, prefix=f"warning ({ctype})")
            _write_run(res, oset.staging / ctype, figures=False)
            entries.append((out_dir / ctype / "result.nc", res))
        labels = []
        rows = []
        for p, r in entries:
            label = f"{r.scenario.name} ({r.scenario.controller.type})"
            if label in labels:
                label = f"{label} [{len(labels) + 1}]"
            labels.append(label)
            rows.append({"label": label, "file": str(p), "status": r.status, **r.metrics})
        write_text(
            oset.staging / "compare.json",
            json.dumps(finite_or_none(rows), indent=2, allow_nan=False) + "\n",
        )
        figs = compare_figures([r for _, r in entries], labels, oset.staging)
        try:
            oset.commit()
        except (OutputError, OSError) as e:
            _fail(str(e))
    cols = ("contour_error_rms", "contour_error_max", "orientation_error_rms", "speed_ratio",
            "internal_force_rms", "max_torque")  # fmt: skip
    # one row per metric, one column per result: readable in a narrow terminal
    t = Table(title="comparison")
    t.add_column("metric")
    for i in range(len(rows)):
        t.add_column(f"[{i + 1}]", justify="right")
    t.add_row("status", *(_e(r["status"]) for r in rows))
    for c in cols:
        t.add_row(c, *(_num(r.get(c, float("nan"))) for r in rows))
    t.add_row(
        "energy_drift",
        *(
            ", ".join("n/a" if v is None else _num(v, "+.2%") for v in r.get("energy_drift", []))
            for r in rows
        ),
    )
    for c in ("peak_contact_force", "environment_energy", "controller_energy", "recovery_time"):
        t.add_row(c, *("—" if r.get(c) is None else _num(r[c]) for r in rows))
    out.print(t)
    for i, r in enumerate(rows):
        out.print(f"[{i + 1}] {_e(r['label'])}: {_e(r['file'])}", highlight=False)
    for name in figs:
        out.print(f"written: {_e(out_dir / name)}", highlight=False)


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
    from pvfc.safeio.atomic import write_text

    configure()
    s, _ = _load(scenario, sets)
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
    s, _ = _load(scenario, sets, duration)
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

    from pvfc.plants.mjcf import generate_mjcf
    from pvfc.safeio.atomic import write_text
    from pvfc.scenarios.build import mjcf_options
    from pvfc.scenarios.load import ScenarioError
    from pvfc.scenarios.run import build_checked

    configure()
    s, _ = _load(scenario, sets)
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


# -- studies (issue 17): appended here, the commands above unchanged -----------------------


@app.command()
def sweep(
    study: Annotated[
        str | None, typer.Argument(help="Study file (.yaml/.toml) or study preset.")
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", "-o", help="Output folder (resumed if it holds this study)."),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="Local Dask worker processes (default: one per core; 0: no Dask)."),
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Address of a running Dask scheduler (tcp://host:8786).")
    ] = None,
    force: Annotated[
        bool, typer.Option(help="Discard another study's results in --out and start again.")
    ] = False,
    report: Annotated[
        Path | None, typer.Option("--report", help="Print the summary of the study in this folder.")
    ] = None,
    figures: Annotated[
        bool, typer.Option(help="With --report: write the figures into the folder.")
    ] = True,
    html: Annotated[
        bool, typer.Option("--html", help="With --report: write DIR/report.html (interactive, offline).")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress display.")] = False,
):
    """Run a study (a grid and/or Monte Carlo samples of a scenario) on Dask, resumably.

    Each finished chunk of variants is saved at once; the same command after a crash or
    Ctrl-C goes on with the unfinished chunks. The results: DIR/metrics.parquet.
    """
    from pvfc.scenarios.load import ScenarioError

    if report is not None:
        if study is not None or out_dir is not None:
            _fail("--report DIR: give no STUDY and no --out")
        from pvfc.study.report import report_text, study_figures

        try:
            out.print(report_text(report), highlight=False, markup=False)
            if figures:
                for f in study_figures(report):
                    out.print(f"written: {_e(f)}", highlight=False)
            if html:
                from pvfc.study.html import study_html_report

                page = study_html_report(report, report / "report.html")
                out.print(f"written: {_e(page)}", highlight=False)
        except ScenarioError as e:
            _fail(str(e))
        return
    if study is None or out_dir is None:
        _fail("sweep needs STUDY and --out DIR (or --report DIR)")
    if workers is not None and scheduler is not None:
        _fail("--workers and --scheduler: give one of them, not both")
    if workers is not None and workers < 0:
        _fail(f"--workers: expected an integer >= 0, got {workers}")
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    from pvfc.study import sweep as run_sweep

    bar = Progress(
        TextColumn("[bold]variants"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        console=err,
        disable=quiet,
    )
    state: dict = {}

    def cb(done, total):
        import time

        now = time.perf_counter()
        if "task" not in state:
            state.update(
                task=bar.add_task("", total=total, completed=done, rate=""), t0=now, d0=done
            )
            return
        dt = now - state["t0"]
        rate = f"{(done - state['d0']) / dt:.2f} variants/s" if dt > 0 else ""
        bar.update(state["task"], completed=done, rate=rate)

    def log(msg):
        if not quiet:
            err.print(_e(msg), highlight=False)

    try:
        with terminate_cleanly(), bar:
            res = run_sweep(study, out_dir, workers=workers, scheduler=scheduler, force=force,
                            progress=cb, log=log)  # fmt: skip
    except ScenarioError as e:
        _fail(str(e))
    except KeyboardInterrupt:
        err.print(
            f"[bold]interrupted[/]: the finished chunks are kept in {_e(out_dir)}; "
            "the same command resumes",
            highlight=False,
        )
        raise typer.Exit(130) from None
    out.print(
        f"{res.n_variants} variants ({len(res.computed_chunks)} of {res.n_chunks} chunks computed "
        f"now) in {res.wall_time_s:.1f} s: {_e(res.table_path)}",
        highlight=False,
    )


@app.command("sweep-rerun")
def sweep_rerun(
    study_dir: Annotated[Path, typer.Argument(help="A study's output folder.")],
    variant: Annotated[int, typer.Argument(help="The variant's id (its row in metrics.parquet).")],
    out_dir: Annotated[
        Path, typer.Option("--out", "-o", help="Output folder, replaced as a whole.")
    ],
    figures: Annotated[bool, typer.Option(help="Write the figures.")] = True,
):
    """Re-run one variant of a study exactly, with all its arrays (result.nc, summary.json)."""
    from pvfc.io.output import OutputError
    from pvfc.scenarios.load import ScenarioError
    from pvfc.study.run import rerun_variant

    if _inside(study_dir / "manifest.json", out_dir):
        _fail(f"--out {out_dir} would replace the study folder {study_dir}; choose another --out")
    try:
        res = rerun_variant(study_dir, variant, check_only=True)
    except ScenarioError as e:
        _fail(str(e))
    with terminate_cleanly(), _prepare_output(out_dir) as oset:
        try:
            res = rerun_variant(study_dir, variant)
        except ScenarioError as e:
            _fail(str(e))
        _write_run(res, oset.staging, figures)
        try:
            oset.commit()
        except (OutputError, OSError) as e:
            _fail(str(e))
    _print_summary(res, out_dir)



def _output_file(result: Path, out_file: Path | None, suffix: str) -> Path:
    """``--out FILE`` (default: the result's name with ``suffix``), its folder writable."""
    target = out_file or result.with_suffix(suffix)
    if target.is_dir():
        _fail(f"--out {target} is a folder; give a file name ending in {suffix}")
    _writable_folder_or_fail(target.parent)
    return target


@app.command("export")
def export_cmd(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    fmt: Annotated[str, typer.Option("--format", help="mcap (ROS 2 messages; docs/export.md).")] = "mcap",
    out_file: Annotated[Path | None, typer.Option("--out", "-o", help="FILE.mcap")] = None,
):
    """Export a result for Foxglove and ROS 2 tools (MCAP of ROS 2 messages)."""
    from pvfc.io.ros2_mcap import export_mcap, summary_beside

    if fmt != "mcap":
        _fail(f"--format must be mcap, got {fmt!r}")
    res = _load_result(result)
    target = _output_file(result, out_file, ".mcap")
    try:
        export_mcap(res, target, summary=summary_beside(result))
    except OSError as e:
        _fail(f"--out {target}: cannot write it ({e.strerror or e})")
    out.print(f"written: {_e(target)}", highlight=False)


@app.command("report")
def report_cmd(
    result: Annotated[Path, typer.Argument(help="RESULT.nc")],
    out_file: Annotated[Path | None, typer.Option("--out", "-o", help="FILE.html")] = None,
):
    """One self-contained interactive HTML report of a result (works offline)."""
    from pvfc.io.ros2_mcap import summary_beside
    from pvfc.viz.report import html_report

    res = _load_result(result)
    target = _output_file(result, out_file, ".html")
    try:
        html_report(res, target, summary=summary_beside(result))
    except OSError as e:
        _fail(f"--out {target}: cannot write it ({e.strerror or e})")
    out.print(f"written: {_e(target)}", highlight=False)


def main() -> None:
    """The ``pvfc`` script (and ``python -m pvfc``): :data:`app` run by
    :func:`pvfc.runtime.run_script` (rare full collections; once the command is done
    and no other thread runs, a prompt exit without the interpreter's teardown, with
    the command's exit code)."""
    run_script(lambda: app(prog_name="pvfc"))


if __name__ == "__main__":
    main()
