"""A run's result folder: the library side of ``pvfc run`` (and of ``pvfc compare``'s
and ``pvfc sweep-rerun``'s runs).

:func:`run_to_folder` runs a scenario, or re-runs a result file's scenario, into a
folder written as one set (:class:`~pvfc.io.output.OutputSet`): ``result.nc``,
``summary.json`` and the figures. It is two steps, which the CLI calls apart:

1. :func:`prepare_run` reads and checks everything before anything is built or
   written (the scenario and its overrides, the result file re-run, the limits of
   this machine, the output folder's place), and returns a :class:`RunPlan`;
2. :meth:`RunPlan.execute` simulates and writes the set (the figures drawn by a
   :class:`~pvfc.viz.painter.Painter` when given one, while this process writes the
   rest); the CLI starts the painter and places its own thread between the two.

A re-run (``RESULT.nc`` and no change of the scenario) is compared with the file bit
for bit (:func:`pvfc.io.netcdf.differences`); it never replaces the file it was run
from unless it reproduces it or ``force`` is given.

Errors are :class:`~pvfc.scenarios.load.ScenarioError` (the input) and
:class:`~pvfc.io.output.OutputError` (the output folder, or a write that failed: a
full disk), each naming the key or option, the value and what is allowed.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pvfc.io.output import OutputError, OutputSet, safe_component, summary_json
from pvfc.registry import PARTS
from pvfc.runtime import configure
from pvfc.safeio.atomic import write_text
from pvfc.safeio.places import why_not_written
from pvfc.scenarios import limits
from pvfc.scenarios.load import ScenarioError, load_scenario
from pvfc.viz.painter import Painter

if TYPE_CHECKING:
    from pvfc.scenarios.schema import Scenario
    from pvfc.sim.result import Result

__all__ = [
    "RunOutcome",
    "RunPlan",
    "default_out",
    "inside",
    "is_result_path",
    "load_source",
    "prepare_run",
    "run_to_folder",
    "simulate_to",
    "validate_source",
    "writable_folder",
    "write_beside",
    "write_run",
]


def is_result_path(source) -> bool:
    """Whether ``source`` names a result file (``.nc``) rather than a scenario.

    Parameters
    ----------
    source : str or path-like
        A preset name, a scenario file or a result file.

    Returns
    -------
    bool
    """
    return str(source).lower().endswith(".nc")


def load_source(
    source,
    sets: Iterable[str] = (),
    *,
    duration: float | None = None,
    seed: int | None = None,
    geometry: bool = True,
) -> tuple[Scenario, Result | None]:
    """The scenario of ``source`` with the overrides, and the result it was read from.

    Parameters
    ----------
    source : str or path-like
        A preset name, a scenario file (YAML/TOML) or a ``RESULT.nc`` (its embedded
        scenario; the file is read whole, arrays and all, before anything is written).
    sets : iterable of str
        ``key.path=value`` overrides (``--set``).
    duration : float, optional
        Override of the simulated time (s).
    seed : int, optional
        Override of the random seed.
    geometry : bool
        Read a result file's robot geometry too (it imports JAX; ``pvfc validate``
        does without).

    Returns
    -------
    (Scenario, Result or None)
        The validated scenario, and the result file's :class:`~pvfc.sim.result.Result`
        (``None`` for a preset or scenario file).

    Raises
    ------
    ScenarioError
        An invalid scenario, override or result file.
    """
    from pvfc.io.netcdf import load_result  # start-up: the reader's imports for a .nc only

    old = load_result(source, geometry=geometry) if is_result_path(source) else None
    kw = {k: v for k, v in (("duration", duration), ("seed", seed)) if v is not None}
    return load_scenario(old.scenario if old else source, *sets, **kw), old


def validate_source(source, sets: Iterable[str] = ()) -> Scenario:
    """Everything ``pvfc run`` checks before it starts, without running: ``pvfc
    validate``. A result file's digest too (a file changed since pvfc wrote it is
    refused), the limits of this machine, and the pre-run checks
    (:func:`pvfc.scenarios.run.check_scenario`: the same refusals as a run's).

    Parameters
    ----------
    source : str or path-like
        A preset name, a scenario file or a ``RESULT.nc``.
    sets : iterable of str
        ``key.path=value`` overrides.

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        What a run would refuse, or a result file whose ``content_sha256`` is missing
        or does not match.
    """
    s, old = load_source(source, sets, geometry=False)
    if old is not None:
        from pvfc.io.netcdf import check_integrity  # start-up: the reader's imports

        check_integrity(old, source)
    limits.check_limits(s)
    # start-up: JAX, with the checks, once the file and the limits have passed (a
    # refused file is answered without importing it)
    from pvfc.scenarios.run import check_scenario

    configure()
    check_scenario(s)
    return s


def write_beside(result, out=None, suffix: str = ".html", write: Callable | None = None) -> Path:
    """``write(res, target, summary=…)`` of a result file's ``Result`` and the
    ``summary.json`` beside it (``pvfc export``, ``pvfc report``), the target checked
    first (:func:`pvfc.io.output.check_file`) and recorded in the set's manifest when
    it lies in the result's folder.

    Parameters
    ----------
    result : str or path-like
        The ``RESULT.nc``.
    out : str or path-like, optional
        The file to write (default: the result's name with ``suffix``).
    suffix : str
        The ending the file must have.
    write : callable
        ``write(res, target, summary=dict or None)``, writing atomically.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ScenarioError
        An unreadable result file.
    OutputError
        The target cannot be written (checked before the file is read).
    """
    from pvfc.io.netcdf import load_result  # start-up: the reader's imports
    from pvfc.io.output import check_file, record
    from pvfc.io.ros2_mcap import summary_beside

    result = Path(result)
    target = Path(out) if out is not None else result.with_suffix(suffix)
    check_file(target, suffixes=(suffix,), inputs=[result])
    res = load_result(result)
    try:
        write(res, target, summary=summary_beside(result))
        record(target.parent, [target])  # beside result.nc in its set: pvfc's file too
    except OSError as e:
        raise OutputError(f"--out {target}: cannot write it ({e.strerror or e})") from None
    return target


def inside(path, folder) -> bool:
    """Whether ``path`` lies inside ``folder`` (which a result set would replace).

    Parameters
    ----------
    path, folder : str or path-like
        Compared with symlinks resolved.

    Returns
    -------
    bool
    """
    try:
        p = Path(os.path.realpath(path))
        f = Path(os.path.realpath(folder))
    except (ValueError, OSError):
        return False
    return f in p.parents


def writable_folder(folder, option: str = "--out") -> None:
    """Make sure ``folder`` exists as a folder (created if missing) and can be written.

    Parameters
    ----------
    folder : str or path-like
        The folder.
    option : str
        The option that named it, for the message.

    Raises
    ------
    OutputError
        A file in its place, a folder that cannot be created or written.
    """
    folder = Path(folder)
    try:
        if folder.exists() and not folder.is_dir():
            raise OutputError(f"{option} {folder} exists and is not a folder")
        folder.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as e:
        if isinstance(e, OutputError):
            raise
        why = getattr(e, "strerror", None) or e
        raise OutputError(f"{option} {folder}: cannot create it ({why})") from None
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {folder}: the folder is not writable")


def default_out(scenario: Scenario) -> Path:
    """``runs/NAME``: the scenario's name as one harmless path component under ``runs``.

    Parameters
    ----------
    scenario : Scenario
        The scenario run.

    Returns
    -------
    Path
    """
    return Path("runs") / safe_component(scenario.name)


def simulate_to(
    scenario: Scenario, stream_to: Path | None = None, progress: Callable | None = None
) -> Result:
    """Run ``scenario`` (its pre-run checks first), the log in memory or streamed.

    Parameters
    ----------
    scenario : Scenario
        The scenario to run.
    stream_to : Path, optional
        A ``result.nc`` the log is written into as the run goes
        (:class:`pvfc.io.stream.ResultStream`); complete when this returns, discarded
        if the run fails.
    progress : callable, optional
        ``(stage, done, total)`` (:meth:`pvfc.sim.loop.ClosedLoop.run`).

    Returns
    -------
    Result
    """
    # start-up: JAX and the loop load with the first run, not with ``pvfc validate``
    from pvfc.scenarios.run import simulate_scenario

    configure()  # float64 and the compilation cache, whoever calls
    if stream_to is None:
        return simulate_scenario(scenario, progress=progress)
    from pvfc.io.stream import ResultStream  # start-up, as above

    try:
        with ResultStream(stream_to) as sink:  # discarded unless committed (an error, Ctrl-C)
            res = simulate_scenario(scenario, progress=progress, sink=sink)
            sink.commit(res)
    except OSError as e:  # a full disk, a folder made read-only during the run
        raise OutputError(
            f"cannot write the streamed result ({why_not_written(e)}); nothing was written"
        ) from None
    return res


def write_run(
    res: Result, folder: Path, figures: bool = True, painter: Painter | None = None
) -> str | None:
    """A run's files into ``folder`` (the staging folder of its set): ``result.nc``,
    ``summary.json`` and, with ``figures``, the paper's figures.

    Parameters
    ----------
    res : Result
        The run.
    folder : Path
        An existing folder.
    figures : bool
        Draw the figures (not for a single sample).
    painter : Painter, optional
        A started :class:`~pvfc.viz.painter.Painter`: it draws the figures in its own
        process while this one writes the rest. Without one, or if it fails, they are
        drawn here.

    Returns
    -------
    str or None
        Why the painter failed (the figures were then drawn in this process), if it did.

    Raises
    ------
    OutputError
        A file could not be written (a full disk, say: the checks up front cannot
        foresee it); the caller discards the set.
    """
    figures = figures and len(res.time) > 1
    if figures and painter is not None:
        painter.draw(res, folder)
    try:
        res.save(folder / "result.nc")
        write_text(folder / "summary.json", summary_json(res.summary()))
        why = painter.finish() if figures and painter is not None else None
        if figures and (painter is None or why is not None):
            res.plot(folder)
    except OSError as e:
        raise OutputError(
            f"cannot write the results ({why_not_written(e)}); nothing was written"
        ) from None
    return why


def _commit(oset: OutputSet) -> None:
    try:
        oset.commit()
    except OSError as e:
        raise OutputError(str(e)) from None


@dataclass
class RunOutcome:
    """What :meth:`RunPlan.execute` did.

    Attributes
    ----------
    result : Result
        The run.
    out : Path
        The result folder (as given).
    rerun : bool
        The run was a re-run of a result file, compared with it.
    differences : list of str
        How the re-run differs from the file (empty: identical bit for bit, or no re-run).
    written : bool
        The set was put in place; ``False`` when a differing re-run would have replaced
        the file it was run from (without ``force``): then nothing was written.
    figures_note : str or None
        Why the figure process failed (the figures were drawn in this one), if it did.
    """

    result: Result
    out: Path
    rerun: bool = False
    differences: list = field(default_factory=list)
    written: bool = True
    figures_note: str | None = None


@dataclass
class RunPlan:
    """A run into a result folder, checked and not yet started (:func:`prepare_run`).

    Attributes
    ----------
    scenario : Scenario
        The scenario to run.
    source : str
        What it came from (a preset, a file, a ``RESULT.nc``), for messages.
    old : Result or None
        The result file re-run, if any.
    out : Path
        The result folder (replaced as a whole).
    stream : bool
        Stream the log into ``result.nc`` as the run goes.
    rerun : bool
        A re-run of ``old`` unchanged: compared with it bit for bit.
    replaces_source : bool
        ``out`` holds the result file run from.
    figures : bool
        Draw the figures.
    force : bool
        Replace the result file run from even when the re-run differs from it.
    need_bytes : int
        The set's estimated size (the log's bytes; :func:`pvfc.scenarios.limits.log_bytes`).
    """

    scenario: Scenario
    source: str
    old: Result | None
    out: Path
    stream: bool
    rerun: bool
    replaces_source: bool
    figures: bool = True
    force: bool = False
    need_bytes: int = 0

    def execute(
        self, painter: Painter | None = None, progress: Callable | None = None
    ) -> RunOutcome:
        """Simulate and write the set (or, for a differing re-run that would replace its
        own file without ``force``, write nothing).

        Parameters
        ----------
        painter : Painter, optional
            A started figure process (:func:`write_run`); stopped here before the set
            is put in place or discarded (a painter still drawing never writes into a
            removed staging folder).
        progress : callable, optional
            ``(stage, done, total)`` (:meth:`pvfc.sim.loop.ClosedLoop.run`).

        Returns
        -------
        RunOutcome

        Raises
        ------
        ScenarioError
            The pre-run checks refused the scenario.
        OutputError
            The folder cannot be prepared or written.
        """
        from pvfc.io.netcdf import differences  # start-up: the reader's imports

        stop = contextlib.closing(painter) if painter is not None else contextlib.nullcontext()
        try:
            oset = OutputSet.prepare(self.out, need_bytes=self.need_bytes,
                                     rerun_of=self.source if self.old else None)  # fmt: skip
        except BaseException:
            if painter is not None:
                painter.close()
            raise
        with oset, stop:
            staged = oset.staging / "result.nc" if self.stream else None
            res = simulate_to(self.scenario, staged, progress)
            diffs = differences(self.old, res) if self.rerun else []
            if diffs and self.replaces_source and not self.force:
                oset.discard()
                return RunOutcome(res, self.out, True, diffs, written=False)
            note = write_run(res, oset.staging, self.figures, painter)
            _commit(oset)
        return RunOutcome(res, self.out, self.rerun, diffs, True, note)


def prepare_run(
    source,
    out=None,
    *,
    sets: Iterable[str] = (),
    duration: float | None = None,
    seed: int | None = None,
    figures: bool = True,
    force: bool = False,
    stream: bool | None = None,
) -> RunPlan:
    """Read and check a run into a result folder, before anything is built or written.

    Parameters
    ----------
    source : str or path-like
        A preset name, a scenario file, or a ``RESULT.nc`` to re-run.
    out : str or path-like, optional
        The result folder (default ``runs/NAME``, :func:`default_out`).
    sets : iterable of str
        ``key.path=value`` overrides; with a ``RESULT.nc``, any override (or
        ``duration``, ``seed``) makes the run a new one, not a re-run.
    duration : float, optional
        Override of the simulated time (s).
    seed : int, optional
        Override of the random seed.
    figures : bool
        Draw the figures.
    force : bool
        Let the run replace the ``RESULT.nc`` it was run from even when it differs.
    stream : bool, optional
        Stream the log into ``result.nc`` as the run goes; default: when the log
        would exceed :data:`pvfc.scenarios.limits.STREAM_AUTO_BYTES` (minimal plant).

    Returns
    -------
    RunPlan

    Raises
    ------
    ScenarioError
        An invalid input, a run this machine cannot hold (:func:`check_limits`), or a
        changed run whose ``out`` holds the file it was run from (without ``force``).
    """
    sets = list(sets)
    s, old = load_source(source, sets, duration=duration, seed=seed)
    if stream is None:
        # the threshold read when called (a test or a user may lower it)
        traced = PARTS.part("plant", s.plant.type).traced  # a log streamed from the loop
        stream = limits.log_bytes(s) > limits.STREAM_AUTO_BYTES and traced
    limits.check_limits(s, stream)
    out = Path(out) if out is not None else default_out(s)
    rerun = old is not None and not sets and duration is None and seed is None
    replaces_source = old is not None and inside(source, out)
    if replaces_source and not rerun and not force:
        raise ScenarioError(
            f"--out {out} holds {source}, which this changed run would replace; "
            "choose another --out, or --force"
        )
    plan = RunPlan(s, str(source), old, out, stream, rerun, replaces_source, figures, force,
                   limits.log_bytes(s))  # fmt: skip
    # the folder's place checked now, before anything is built (prepared again to write)
    OutputSet.prepare(out, need_bytes=plan.need_bytes,
                      rerun_of=source if old else None).discard()  # fmt: skip
    return plan


def run_to_folder(
    source,
    out=None,
    *,
    sets: Iterable[str] = (),
    duration: float | None = None,
    seed: int | None = None,
    figures: bool = True,
    force: bool = False,
    stream: bool | None = None,
    progress: Callable | None = None,
) -> RunOutcome:
    """Run a scenario (or re-run a result file) into a result folder: ``pvfc run``.

    :func:`prepare_run`, then :meth:`RunPlan.execute` with the figures drawn by a
    :class:`~pvfc.viz.painter.Painter` process while this one writes the rest.

    Parameters
    ----------
    source : str or path-like
        A preset name, a scenario file, or a ``RESULT.nc`` to re-run.
    out : str or path-like, optional
        The result folder (default ``runs/NAME``), replaced as a whole.
    sets : iterable of str
        ``key.path=value`` overrides.
    duration : float, optional
        Override of the simulated time (s).
    seed : int, optional
        Override of the random seed.
    figures : bool
        Draw the figures.
    force : bool
        Replace the ``RESULT.nc`` run from even when the re-run differs from it.
    stream : bool, optional
        Stream the log into ``result.nc`` (default: for a log above 64 MB).
    progress : callable, optional
        ``(stage, done, total)``.

    Returns
    -------
    RunOutcome
        ``outcome.result.status`` says whether the run diverged (its files are kept);
        ``outcome.differences`` whether a re-run differs from its file.

    Raises
    ------
    ScenarioError, OutputError
        As :func:`prepare_run` and :meth:`RunPlan.execute`.
    """
    plan = prepare_run(source, out, sets=sets, duration=duration, seed=seed,
                       figures=figures, force=force, stream=stream)  # fmt: skip
    return plan.execute(Painter() if figures else None, progress)
