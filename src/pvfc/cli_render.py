"""What the ``pvfc`` command prints: its consoles, tables, progress bars, and its
errors (a message and an exit code, :mod:`pvfc.cli`'s docstring).

CLI-only (the library returns objects and raises; :mod:`pvfc.cli` hands them here).
User strings (scenario names, keys, values, paths) are printed as text, never as Rich
markup (:func:`text`).
"""

from __future__ import annotations

import contextlib
import functools
import math
import time

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from pvfc.runtime import configure, distinct_warnings, recorded_warnings
from pvfc.safeio.render import plain

#: the command's exit codes: done, diverged, invalid input (or output), a differing re-run
EXIT_OK, EXIT_DIVERGED, EXIT_INPUT, EXIT_DIFFERS = 0, 1, 2, 3

#: the command's standard error (messages, progress) and standard output (results)
err = Console(stderr=True, soft_wrap=True)
out = Console(soft_wrap=True)

#: the metrics a summary or a comparison shows first, in this order
HEADLINE = ("contour_error_rms", "contour_error_max", "orientation_error_rms", "speed_ratio",
            "internal_force_rms", "max_torque")  # fmt: skip
#: the metrics of disturbed runs, shown after the energy drift
DISTURBED = ("peak_contact_force", "environment_energy", "controller_energy", "recovery_time")


def text(value) -> str:
    """A user string for a Rich console: printed as is, never read as markup, its
    control characters escaped (:func:`plain`).

    Parameters
    ----------
    value
        Anything; its ``str``.

    Returns
    -------
    str
    """
    return escape(plain(value))


def message(value) -> str:
    """A message of one or more lines for a Rich console: as :func:`text`, but each
    line break kept and the lines after the first indented, so that no user string in
    it can begin a line that looks like the program's own (``error: …``).

    Parameters
    ----------
    value
        The message.

    Returns
    -------
    str
    """
    return escape(plain(value, newlines=True).replace("\n", "\n  "))


def check_number(value: float | None, option: str, lo: float, hi: float,
                 low_open: bool = False) -> None:  # fmt: skip
    """Refuse an option's number that is not finite or lies outside ``[lo, hi]``
    (``(lo, hi]`` with ``low_open``); ``None`` (not given) passes.

    Parameters
    ----------
    value : float or None
        The option's value.
    option : str
        Its name, for the message.
    lo, hi : float
        The allowed range.
    low_open : bool
        ``lo`` itself is not allowed.

    Raises
    ------
    ScenarioError
        Naming the option, the value and the range.
    """
    from pvfc.scenarios.load import ScenarioError  # start-up: with the command that needs it

    if value is None:
        return
    ok = math.isfinite(value) and (lo < value if low_open else lo <= value) and value <= hi
    if not ok:
        left = "(" if low_open else "["
        raise ScenarioError(f"{option} must be a finite number in {left}{lo:g}, {hi:g}], "
                            f"got {value}")  # fmt: skip


_message = message  # the parameters named ``message`` below hide the function


_FLAGS = ("", "0", "1", "true", "false", "yes", "no")


def check_environment(env=None) -> None:
    """Refuse pvfc's environment variables set to what they cannot mean, before a
    command starts (a bad value would otherwise surface deep in a run as a traceback).

    Parameters
    ----------
    env : mapping, optional
        The environment (default ``os.environ``).

    Raises
    ------
    typer.Exit
        Code 2 after the message naming the variable, its value and what is allowed.
    """
    import os

    # start-up: the library's modules load with the command that needs them
    from pvfc.safeio.render import quote
    from pvfc.scenarios import limits
    from pvfc.scenarios.load import ScenarioError  # start-up, as above

    env = os.environ if env is None else env

    def value(name: str) -> str:
        return env.get(name, "").strip()

    def bad(name: str, allowed: str) -> None:
        fail(f"{name} = {quote(value(name)[:100])}: expected {allowed}")

    if value("PVFC_XLA_THREADS").lower() not in ("", "one", "all"):
        bad("PVFC_XLA_THREADS", "one or all")
    for name in ("PVFC_LOOP_KERNEL", "PVFC_NO_CACHE", "PVFC_FMA"):
        if value(name).lower() not in _FLAGS:
            bad(name, "0 or 1")
    cpu = value("PVFC_CPU")
    if cpu:
        cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
        if not (cpu.isdigit() and len(cpu) < 6 and (not cores or int(cpu) in cores)):
            bad("PVFC_CPU", f"one of this process's cores ({', '.join(map(str, cores))})")
    try:
        limits.memory_limit()
        limits.check_env_ints()
    except ScenarioError as e:
        fail(str(e))


def warn(message: str, prefix: str = "warning") -> None:
    """One warning on standard error, ``PREFIX: message``.

    Parameters
    ----------
    message : str
        The warning.
    prefix : str
        What it is (``"warning"``, ``"warning (run)"``, ``"warning (tracking)"``).
    """
    err.print(f"[yellow]{text(prefix)}:[/] {_message(message)}", highlight=False)


def print_warnings(caught, prefix: str = "warning") -> None:
    """Each distinct warning of ``caught`` once, with its count
    (:func:`pvfc.runtime.distinct_warnings`).

    Parameters
    ----------
    caught
        Recorded warnings.
    prefix : str
        As :func:`warn`.
    """
    for t in distinct_warnings(caught):
        warn(t, prefix)


def fail(message: str, code: int = EXIT_INPUT):
    """Print ``error: message`` on standard error and end the command with ``code``.

    Parameters
    ----------
    message : str
        What is wrong (printed as text).
    code : int
        The exit code (default :data:`EXIT_INPUT`).

    Raises
    ------
    typer.Exit
        Always.
    """
    err.print(f"[bold red]error:[/] {_message(message)}", highlight=False)
    raise typer.Exit(code)


@contextlib.contextmanager
def input_errors(*more: type[Exception]):
    """Within the block, the library's errors of the input and of the output folder
    (:class:`~pvfc.scenarios.load.ScenarioError`, :class:`~pvfc.io.output.OutputError`,
    and ``more``) end the command by :func:`fail`: their message, exit code 2.

    Parameters
    ----------
    *more : type
        Further exception types that mean bad input for this command.
    """
    # start-up: the library's modules load with the command that needs them
    from pvfc.io.output import OutputError
    from pvfc.scenarios.load import ScenarioError

    try:
        yield
    except (ScenarioError, OutputError, *more) as e:
        fail(str(e))


@contextlib.contextmanager
def printed_warnings(prefix: str = "warning"):
    """The block's warnings, each distinct one once, printed when it ends (by an error
    too: before the error's message).

    Parameters
    ----------
    prefix : str
        As :func:`warn`.
    """
    with recorded_warnings() as caught:
        try:
            yield
        finally:
            print_warnings(caught, prefix)


@functools.cache
def configure_once() -> None:
    """:func:`pvfc.configure`, its warning that the compilation cache cannot be written
    printed once as the command prints warnings (JAX would warn for every program)."""
    with recorded_warnings() as caught:
        configure()
    print_warnings(caught, "warning")


def num(v, spec: str = ".4g") -> str:
    """A metric for a table: ``—`` for a missing or non-numeric value.

    Parameters
    ----------
    v
        The value.
    spec : str
        Its format.

    Returns
    -------
    str
    """
    if isinstance(v, bool) or not isinstance(v, int | float):
        try:
            v = float(v)
        except (TypeError, ValueError):
            return "—"
    return format(v, spec)


def run_progress(quiet: bool = False):
    """A run's progress display and its callback ``(stage, done, total)``
    (:meth:`pvfc.sim.loop.ClosedLoop.run`): "compiling", then "simulating" with the
    simulated time.

    Parameters
    ----------
    quiet : bool
        No display: the callback is ``None`` (the run is then not asked for progress).

    Returns
    -------
    (Progress, callable or None)
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(), console=err, transient=False, disable=quiet,
    )  # fmt: skip
    state: dict = {}

    def cb(stage, done, total):
        if stage == "compile":
            state["c"] = bar.add_task("compiling", total=None, info="")
            return
        if "c" in state:
            bar.update(state.pop("c"), total=1, completed=1, description="compiled")
        if "r" not in state:
            state["r"] = bar.add_task("simulating", total=total, info="")
        bar.update(state["r"], completed=done, info=f"t = {done:7.2f} / {total:.2f} s")

    return bar, None if quiet else cb


def sweep_progress(quiet: bool = False):
    """A study's progress display (variants done, their rate, the time left) and its
    callback ``(done, total)`` (:func:`pvfc.study.sweep`).

    Parameters
    ----------
    quiet : bool
        No display.

    Returns
    -------
    (Progress, callable)
    """
    from rich import progress as rp

    bar = rp.Progress(
        rp.TextColumn("[bold]variants"), rp.BarColumn(), rp.MofNCompleteColumn(),
        rp.TextColumn("{task.fields[rate]}"), rp.TimeElapsedColumn(), rp.TextColumn("ETA"),
        rp.TimeRemainingColumn(), console=err, disable=quiet,
    )  # fmt: skip
    state: dict = {}

    def cb(done, total):
        now = time.perf_counter()
        if "task" not in state:
            task = bar.add_task("", total=total, completed=done, rate="")
            state.update(task=task, t0=now, d0=done)
            return
        dt = now - state["t0"]
        rate = f"{(done - state['d0']) / dt:.2f} variants/s" if dt > 0 else ""
        bar.update(state["task"], completed=done, rate=rate)

    return bar, cb


def tune_progress(steps: int, quiet: bool = False):
    """The tuning's progress display and its callback ``(step, steps, objective)``
    (:func:`pvfc.analysis.tune`).

    Parameters
    ----------
    steps : int
        Adam steps.
    quiet : bool
        No display.

    Returns
    -------
    (Progress, callable)
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(
        TextColumn("[bold]tuning"), BarColumn(), TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(), console=err, disable=quiet,
    )  # fmt: skip
    task = bar.add_task("tune", total=steps, info="compiling")

    def cb(i, n, J):
        bar.update(task, completed=i, info=f"step {i}/{n}  J = {J:.6g}")

    return bar, cb


def _drift(values, spec: str) -> str:
    return ", ".join("n/a" if v is None else num(v, spec) for v in values)


def print_summary(res, out_dir) -> None:
    """A run's metrics, timing and warnings, and where its files are.

    Parameters
    ----------
    res : Result
        The run.
    out_dir
        Its result folder.
    """
    m = res.metrics
    t = Table(title=f"{text(res.scenario.name)}: {text(res.status)}", show_header=True)
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k in HEADLINE:
        if k in m:
            t.add_row(k, num(m[k]))
    if "energy_drift" in m:
        t.add_row("energy_drift", _drift(m["energy_drift"], "+.3%"))
    for k in DISTURBED:
        v = m.get(k)
        if v is not None and (k != "peak_contact_force" or (isinstance(v, float) and v > 0)):
            t.add_row(k, num(v))
    t.add_row("wall_time_s", f"{res.wall_time_s:.3f} (+ compile {res.compile_time_s:.2f})")
    t.add_row("realtime_factor", f"{res.realtime_factor:.0f}×")
    out.print(t)
    # what the run breaks of the method's promises although it did not diverge
    for w in res.warnings or []:
        warn(w, "warning (run)")
    out.print(f"written: {text(out_dir)}/result.nc, summary.json", highlight=False)


def print_rerun(source, diffs: list[str]) -> None:
    """Whether a re-run reproduced its result file, and how it differs.

    Parameters
    ----------
    source
        The result file re-run.
    diffs : list of str
        :func:`pvfc.io.netcdf.differences` (empty: identical).
    """
    if not diffs:
        out.print(f"re-run of {text(source)}: arrays identical (bit for bit)", highlight=False)
        return
    out.print(f"re-run of {text(source)}: arrays DIFFER", highlight=False)
    for d in diffs[:12]:
        out.print(f"  {text(d)}", highlight=False)
    if len(diffs) > 12:
        out.print(f"  … and {len(diffs) - 12} more", highlight=False)


def print_run(source, outcome) -> int:
    """What ``pvfc run`` did (:class:`~pvfc.io.folder.RunOutcome`), and its exit code.

    Parameters
    ----------
    source
        What was run (a preset, a scenario file, the ``RESULT.nc`` re-run).
    outcome : RunOutcome
        :meth:`pvfc.io.folder.RunPlan.execute`'s result.

    Returns
    -------
    int
        :data:`EXIT_DIFFERS` for a re-run that differs from its file (written or not),
        :data:`EXIT_DIVERGED` for a run that diverged (its files kept), else
        :data:`EXIT_OK`.
    """
    res, out_dir = outcome.result, outcome.out
    if outcome.figures_note is not None:
        err.print(f"[dim]figures drawn in this process ({text(outcome.figures_note[-300:])})[/]")
    if outcome.rerun:
        print_rerun(source, outcome.differences)
    if not outcome.written:
        err.print(
            f"[bold red]not written:[/] {text(out_dir)} holds {text(source)}; the re-run "
            "differs from it and would replace it (--force replaces it)",
            highlight=False,
        )
        return EXIT_DIFFERS
    print_summary(res, out_dir)
    if outcome.differences:
        return EXIT_DIFFERS
    if res.status == "diverged":
        err.print(
            f"[bold red]diverged[/] at t = {res.diverged_at:.3f} s ({text(res.reason)}); "
            f"results kept in {text(out_dir)}",
            highlight=False,
        )
        return EXIT_DIVERGED
    return EXIT_OK


def print_presets() -> None:
    """The packaged presets with the first sentence of each one's description."""
    import yaml

    from pvfc.scenarios.load import preset_names, preset_text  # start-up, as above

    t = Table(title="presets")
    t.add_column("name")
    t.add_column("description")
    for n in preset_names():
        desc = (yaml.safe_load(preset_text(n)).get("description") or "").strip().split(". ")[0]
        t.add_row(text(n), text(desc))
    out.print(t)


def print_checks(findings, m) -> int:
    """The force-loop margins (MODEL.md §7) and the pre-run checks' findings.

    Parameters
    ----------
    findings : list of Finding
        :func:`pvfc.scenarios.checks.run_checks`' findings.
    m : Margins
        Its margins.

    Returns
    -------
    int
        :data:`EXIT_INPUT` when a finding is an error, else :data:`EXIT_OK` (after
        "checks passed").
    """
    t = Table(title=f"force-loop margins (μ = {m.mu:g}, {text(m.mode)})")
    for col in ("robot", "m_app fwd", "m_app side", "pole fwd", "pole side", "stable"):
        t.add_column(col, justify="right")
    for r in m.robots:
        t.add_row(
            str(r.robot), f"{r.apparent_mass_forward:.3g}", f"{r.apparent_mass_sideways:.3g}",
            f"{r.pole_forward:+.3f}", f"{r.pole_sideways:+.3f}", "yes" if r.stable else "[red]NO[/]",
        )  # fmt: skip
    out.print(t)
    out.print(f"φ̈ loop gain {m.phi_loop_gain:.3f} (< 1 is benign)")
    for f in findings:
        colour = "red" if f.level == "error" else "yellow"
        err.print(f"[{colour}]{f.level}[/] {text(f.check)}: {text(f.message)}", highlight=False)
    if any(f.level == "error" for f in findings):
        return EXIT_INPUT
    out.print("[green]checks passed[/]" + (" with warnings" if findings else ""))
    return EXIT_OK


def _modes_table(name: str, m, modes: int) -> Table:
    title = f"{text(name)}: modes of the sampled loop ({m.size} states, T = {m.period:g} s)"
    t = Table(title=title)
    for col in ("multiplier", "|λ|", "τ (s)", "f (Hz)", "lives in"):
        t.add_column(col, justify="left" if col == "lives in" else "right")
    for md in m.modes[:modes]:
        z = md.multiplier
        mod = f"{md.modulus:.6f}"
        t.add_row(
            f"{z.real:+.6f}{z.imag:+.6f}j", f"[red]{mod}[/]" if md.modulus >= 1 else mod,
            f"{md.time_constant_s:.4g}", f"{md.frequency_hz:.3g}", ", ".join(md.lives_in()),
        )  # fmt: skip
    return t


def print_analysis(name: str, a, modes: int = 8) -> None:
    """The steady motion, the slowest modes, the symmetry multipliers and the verdict
    of an :class:`~pvfc.analysis.analyze.Analysis`.

    Parameters
    ----------
    name : str
        The scenario's name.
    a : Analysis
        :func:`pvfc.analysis.analyze`'s result.
    modes : int
        Modes to list.
    """
    ss, m, st = a.steady, a.multipliers, a.steady_summary
    out.print(
        f"steady motion: r = {st['radius_m']:.9g} m, v = {st['speed_m_s']:.6g} m/s, "
        f"φ − φ_d = {st['phi_minus_phi_d_rad']:+.2e} rad; Newton residual {ss.residual:.2e} "
        f"after {ss.iterations} iterations (warm-up {ss.settle_s:g} s from {ss.start}"
        + (f", continued in {ss.continuation} parameter step(s)" if ss.continuation else "")
        + ")"
    )
    out.print(_modes_table(name, m, modes))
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


def print_tune(name: str, res, out_file) -> None:
    """The tuning's objective, terms and values at the start and at the best step.

    Parameters
    ----------
    name : str
        The scenario's name.
    res : TuneResult
        :func:`pvfc.analysis.tune`'s result.
    out_file
        The JSON file written.
    """
    st = res.settings
    t = Table(title=f"{text(name)}: tuning ({st['mode']} gradients, {st['steps']} steps)")
    t.add_column("")
    t.add_column("initial", justify="right")
    t.add_column(f"best (step {res.best['step']})", justify="right")
    ini, best = res.initial, res.best
    t.add_row("objective", f"{ini['objective']:.6g}", f"{best['objective']:.6g}")
    for k in ini["terms"]:
        t.add_row(k, f"{ini['terms'][k]:.4g}", f"{best['terms'][k]:.4g}")
    for k in res.vary:
        t.add_row(k, f"{ini['values'][k]:.5g}", f"{best['values'][k]:.5g}")
    if res.holdout:
        h = res.holdout
        t.add_row(f"objective, seed {h['seed']}", f"{h['initial']['objective']:.6g}",
                  f"{h['best']['objective']:.6g}")  # fmt: skip
    out.print(t)
    out.print(
        f"improvement {res.improvement:.1%}; wall time {res.wall_s:.1f} s "
        f"(compile {res.compile_s:.1f} s)"
    )
    out.print("use: " + " ".join(f"--set {o}" for o in res.overrides()))
    out.print(f"written: {out_file}")


def print_comparison(c) -> None:
    """One row per metric, one column per result (readable in a narrow terminal), the
    results' labels and files, and the figures written.

    Parameters
    ----------
    c : Comparison
        :func:`pvfc.compare`'s result.
    """
    rows = c.rows
    t = Table(title="comparison")
    t.add_column("metric")
    for i in range(len(rows)):
        t.add_column(f"[{i + 1}]", justify="right")
    t.add_row("status", *(text(r["status"]) for r in rows))
    for k in HEADLINE:
        t.add_row(k, *(num(r.get(k, float("nan"))) for r in rows))
    t.add_row("energy_drift", *(_drift(r.get("energy_drift", []), "+.2%") for r in rows))
    for k in DISTURBED:
        t.add_row(k, *("—" if r.get(k) is None else num(r[k]) for r in rows))
    out.print(t)
    for i, r in enumerate(rows):
        out.print(f"[{i + 1}] {text(r['label'])}: {text(r['file'])}", highlight=False)
    for f in c.figures:
        out.print(f"written: {text(f)}", highlight=False)
