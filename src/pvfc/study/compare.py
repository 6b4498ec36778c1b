"""Several results side by side: ``pvfc compare`` as a library function.

:func:`compare` reads result files and/or runs one scenario with each of several
controller types, then writes one folder as a set (:class:`~pvfc.io.output.OutputSet`):
``compare.json`` (one row of metrics per result, recomputed from each file's arrays by
its own scenario: :func:`pvfc.scenarios.run.scenario_metrics`), the overlaid figures
(:func:`pvfc.viz.figures.compare_figures`) and, for the runs, one sub-folder per
controller type with its ``result.nc`` and ``summary.json``. Everything is read and
validated before anything runs or is written.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from pvfc.io.folder import simulate_to, write_run
from pvfc.io.netcdf import load_result
from pvfc.io.output import OutputError, OutputSet, finite_or_none
from pvfc.registry import PARTS
from pvfc.runtime import recorded_warnings
from pvfc.safeio.atomic import write_text
from pvfc.safeio.places import written
from pvfc.scenarios.limits import check_limits
from pvfc.scenarios.load import ScenarioError, load_scenario
from pvfc.scenarios.run import scenario_metrics
from pvfc.scenarios.schema import n_robots
from pvfc.viz.figures import compare_figures

__all__ = ["Comparison", "compare", "controller_types"]


@dataclass
class Comparison:
    """What :func:`compare` wrote.

    Attributes
    ----------
    out : Path
        The folder (as given).
    rows : list of dict
        One per result, in order: ``label``, ``file``, ``status`` and its metrics (as
        in ``compare.json``, where non-finite numbers are ``null``).
    results : list of Result
        The results compared (the files' with their metrics recomputed, then the runs).
    figures : list of Path
        The figures written (``out/compare_*.png``).
    """

    out: Path
    rows: list = field(default_factory=list)
    results: list = field(default_factory=list)
    figures: list = field(default_factory=list)


def controller_types(controllers: str | Iterable[str] | None) -> list[str]:
    """The controller types of ``--controllers``: each once, in order.

    Parameters
    ----------
    controllers : str or iterable of str, optional
        ``"decentralized,centralized"`` or a sequence of types; ``None``: every
        registered type (:data:`pvfc.registry.PARTS`, the plugins' included).

    Returns
    -------
    list of str

    Raises
    ------
    ScenarioError
        None given, or one named twice.
    """
    if controllers is None:
        PARTS.load_plugins()
        controllers = PARTS.names("controller")
    parts = controllers.split(",") if isinstance(controllers, str) else list(controllers)
    types = [c.strip() for c in parts if c.strip()]
    if not types:
        raise ScenarioError("--controllers is empty; e.g. " + ",".join(PARTS.names("controller")))
    twice = sorted({c for c in types if types.count(c) > 1})
    if twice:
        raise ScenarioError(f"--controllers names {', '.join(twice)} more than once")
    return types


def _reissue(label: str, caught) -> None:
    for w in caught:
        warnings.warn(f"{label}: {w.message}", w.category, stacklevel=3)


def _run(s, label: str, on_warnings) -> object:
    """``s`` run with its warnings handed to ``on_warnings`` once it is done (also when
    its checks refuse it)."""
    error = None
    with recorded_warnings() as caught:
        try:
            res = simulate_to(s)
        except ScenarioError as e:
            error = e
    (on_warnings or _reissue)(label, caught)
    if error is not None:
        raise error
    return res


def _labelled_rows(entries) -> list[dict]:
    labels, rows = [], []
    for p, r in entries:
        label = f"{r.scenario.name} ({r.scenario.controller.type})"
        if label in labels:
            label = f"{label} [{len(labels) + 1}]"
        labels.append(label)
        rows.append({"label": label, "file": str(p), "status": r.status, **r.metrics})
    return rows


def _read(results, run, controllers, sets) -> tuple[list, list]:
    """The files read (their metrics recomputed) and the runs planned, all checked."""
    entries = [(Path(p), load_result(p)) for p in results]
    planned = []  # (controller type, Scenario)
    if run is not None:
        for ctype in controller_types(controllers):
            s = load_scenario(run, *sets, f"controller.type={ctype}")
            check_limits(s)
            planned.append((ctype, s))
    if not entries and not planned:
        raise ScenarioError("give RESULT.nc files or --run SCENARIO")
    counts = [(str(p), r.n_robots) for p, r in entries]
    counts += [(f"--run {run} ({c})", n_robots(s)) for c, s in planned]
    if len({n for _, n in counts}) > 1:
        raise ScenarioError(
            "compare needs results with the same number of robots; got "
            + ", ".join(f"{n} in {name}" for name, n in counts)
        )
    for p, r in entries:
        try:
            r.metrics = scenario_metrics(r)
        except ValueError as e:
            raise ScenarioError(f"{p}: {e}") from None
    return entries, planned


def compare(
    results: Iterable = (),
    out="compare",
    *,
    run: str | None = None,
    controllers: str | Iterable[str] | None = None,
    sets: Iterable[str] = (),
    on_warnings: Callable[[str, list], None] | None = None,
) -> Comparison:
    """The metrics and overlaid figures of several results: ``pvfc compare``.

    Parameters
    ----------
    results : iterable of str or path-like
        ``RESULT.nc`` files; their metrics are computed anew from their arrays.
    out : str or path-like
        The output folder, replaced as a whole (default ``compare``).
    run : str, optional
        A preset or scenario file to run first with each of ``controllers``
        (``controller.type``), each into ``out/TYPE``.
    controllers : str or iterable of str, optional
        The controller types for ``run`` (``"decentralized,centralized"`` or a list;
        default: every registered type).
    sets : iterable of str
        ``key.path=value`` overrides of ``run``'s scenario.
    on_warnings : callable, optional
        ``(controller type, recorded warnings)`` after each run (also one its checks
        refuse); default: each re-issued as a warning, its message prefixed with the
        type.

    Returns
    -------
    Comparison

    Raises
    ------
    ScenarioError
        An unreadable file, an invalid scenario or controller list, results with
        different numbers of robots, a run its checks refuse.
    OutputError
        ``out`` cannot be prepared or written.
    """
    entries, planned = _read(list(results), run, controllers, list(sets))
    out = Path(out)
    with OutputSet.prepare(out, inputs=[p for p, _ in entries]) as oset:
        for ctype, s in planned:
            res = _run(s, ctype, on_warnings)
            with written(out):  # a full disk: exit 2, the staging folder removed
                write_run(res, oset.staging / ctype, figures=False)
            entries.append((out / ctype / "result.nc", res))
        rows = _labelled_rows(entries)
        with written(out):
            write_text(
                oset.staging / "compare.json",
                json.dumps(finite_or_none(rows), indent=2, allow_nan=False) + "\n",
            )
            names = compare_figures([r for _, r in entries], [r["label"] for r in rows],
                                    oset.staging)  # fmt: skip
        try:
            oset.commit()
        except OSError as e:
            raise OutputError(str(e)) from None
    return Comparison(out, rows, [r for _, r in entries], [out / n for n in names])
