"""pvfc: Passive Velocity Field Control of cooperative mobile robots.

Importing the package changes no global state: JAX's float64, the compilation cache and
the placement of XLA's threads are set by :func:`configure`, which the CLI and every
public entry point call on first use (:func:`simulate`, :func:`simulate_batch`, the
fields, :mod:`pvfc.core`, the analysis, the study: :func:`pvfc.runtime.ensure_x64`).

Quick tour::

    import pvfc
    s = pvfc.load_scenario("paper", controller__mu=1.0)
    r = pvfc.simulate(s)           # -> Result (r.status, r.success, r.message)
    r.metrics, r.plot("out"), r.save("out/result.nc")
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from pvfc.runtime import configure
from pvfc.version import __version__

if TYPE_CHECKING:  # the heavy modules load on first use (start-up time of the CLI)
    from pvfc.scenarios.batch import BatchResult
    from pvfc.scenarios.schema import Scenario
    from pvfc.sim.result import Result


_LAZY = {
    "PVFC": "pvfc.core",
    "MechanicalSystem": "pvfc.core",
    "self_paced": "pvfc.core",
    "CircleField": "pvfc.fields",
    "FunctionField": "pvfc.fields",
    "LevelSetField": "pvfc.fields",
    "check_field": "pvfc.fields",
    "ellipse_field": "pvfc.fields",
    # the CLI's commands as library functions (pvfc.cli is a thin layer over them)
    "compare": "pvfc.study.compare",
    "run_to_folder": "pvfc.io.folder",
    # part types from outside the package (pvfc.registry, docs/extending.md)
    "register_controller": "pvfc.registry",
    "register_plant": "pvfc.registry",
    "register_reference": "pvfc.registry",
    "register_sensor": "pvfc.registry",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'pvfc' has no attribute {name!r}")


def simulate(
    scenario: Scenario | str | Path,
    *,
    duration: float | None = None,
    progress=False,
    check: bool = True,
    stream_to: str | Path | None = None,
) -> Result:
    """Run a cooperative scenario to its end (or to divergence).

    Calls :func:`configure` first. The general-system simulator (one mechanical system
    under PVFC) is :func:`pvfc.core.simulate`.

    Parameters
    ----------
    scenario
        A :class:`~pvfc.scenarios.schema.Scenario`, a preset name or a file path.
    duration
        Override of the simulated time (s).
    progress
        ``False``, or a callback ``(stage, done, total)`` (see
        :meth:`pvfc.sim.loop.ClosedLoop.run`).
    check
        Run the pre-run checks: errors raise
        :class:`~pvfc.scenarios.load.ScenarioError`, findings are issued as warnings.
    stream_to
        A result file (``result.nc``) that the log is written into as the run goes
        (:mod:`pvfc.io.stream`): the memory stays that of a few chunks whatever the
        duration, and the result's arrays are read from the file when asked for. The
        file is complete, with its digest, when this returns; nothing is left under
        its name if the run fails.

    Returns
    -------
    Result
        With ``status``, ``success``, ``message``, the arrays, metrics and margins.
    """
    configure()
    from pvfc.scenarios.run import simulate_scenario

    if stream_to is None:
        return simulate_scenario(
            scenario, duration=duration, progress=progress or None, check=check
        )
    from pvfc.io.stream import ResultStream

    with ResultStream(stream_to) as stream:
        res = simulate_scenario(
            scenario, duration=duration, progress=progress or None, check=check, sink=stream
        )
        stream.commit(res)
    return res


def simulate_batch(scenario, overrides, *, chunk_size: int = 64, check: bool = True,
                   progress=None, workers: int | None = 1) -> BatchResult:
    """Variants of one scenario as one ``vmap``-ed computation (calls :func:`configure`).

    Parameters
    ----------
    scenario : Scenario, str or path
        Base scenario: a :class:`~pvfc.scenarios.schema.Scenario`, a preset name or a
        file path.
    overrides : list of dict or dict of list
        ``[{"key.path": value}, ...]`` (one mapping per variant) or
        ``{"key.path": [values...]}`` of equal-length lists; only values vary, not the
        structure (see :func:`pvfc.scenarios.batch.simulate_batch`).
    chunk_size : int
        Variants per ``vmap`` call (the last chunk is padded).
    check : bool
        Run the pre-run checks per variant: errors raise, warnings warn.
    progress : callable, optional
        ``(done_variants, total)`` callback.
    workers : int, optional
        Worker processes, one core each, at most one per chunk (``None``: one per core;
        default 1: this process). Spawned: a script needs the ``__main__`` guard.

    Returns
    -------
    BatchResult
    """
    configure()
    from pvfc.scenarios.batch import simulate_batch as _batch

    return _batch(
        scenario, overrides, chunk_size=chunk_size, check=check, progress=progress,
        workers=workers,
    )


def load_scenario(source, *assignments: str, **overrides) -> Scenario:
    """A validated scenario (see :func:`pvfc.scenarios.load.load_scenario`).

    Parameters
    ----------
    source : str, path or Scenario
        Preset name (``"paper"``), path to a YAML/TOML file, or a ``Scenario``.
    *assignments : str
        ``"key.path=value"`` strings, as with ``pvfc run --set``.
    **overrides
        Keyword overrides; nested keys with ``__`` (``controller__mu=60``) or a mapping
        for a section (``controller={"mu": 60}``).

    Returns
    -------
    Scenario

    Raises
    ------
    ScenarioError
        Naming the key, the value and what is allowed.
    """
    from pvfc.scenarios.load import load_scenario as _load

    return _load(source, *assignments, **overrides)


def load_result(path) -> Result:
    """A result file written by :meth:`Result.save` (see :func:`pvfc.io.netcdf.load_result`).

    Parameters
    ----------
    path : str or path-like
        The ``RESULT.nc`` file.

    Returns
    -------
    Result
    """
    from pvfc.io.netcdf import load_result as _load

    return _load(path)


__all__ = [
    "PVFC",
    "CircleField",
    "FunctionField",
    "LevelSetField",
    "MechanicalSystem",
    "__version__",
    "check_field",
    "compare",
    "configure",
    "ellipse_field",
    "load_result",
    "load_scenario",
    "register_controller",
    "register_plant",
    "register_reference",
    "register_sensor",
    "run_to_folder",
    "self_paced",
    "simulate",
    "simulate_batch",
]
