"""Sizes a run needs, estimated from the scenario before anything is built or compiled.

A scenario of a few bytes can ask for more than any machine holds (``duration: 1e9``,
a polygon of 100 000 robots); found after the compilation, that is a crash of the
compiler or of the machine, not a message. :func:`check_limits` refuses such a
scenario up front, naming the figure and the limit.

* Memory. The compiled loop keeps its whole log: ``duration / (period · log_every)``
  samples of ``14 + 25 N`` float64 values (``N`` robots, :data:`ROW`); the chunks'
  outputs joined into one log, the result's arrays and the file written from them
  bring the peak to about :data:`PEAK_FACTOR` times that. The limit is half of the machine's physical memory,
  or ``PVFC_MAX_MEMORY`` (bytes, or with a suffix ``K``, ``M``, ``G``, ``T``: binary
  multiples).
* Robots. The set-up and the pre-run checks work robot by robot; :data:`MAX_ROBOTS`
  robots take some ten seconds to set up.
"""

from __future__ import annotations

import math
import os
import re

from pvfc.scenarios.load import ScenarioError
from pvfc.scenarios.schema import PolygonSpec, Scenario, n_robots

#: most robots a scenario may have
MAX_ROBOTS = 1000
#: float64 values of one log row: fixed, and per robot. The paper's loop logs
#: ``11 + 20 N`` values and the derived signals computed in the loop ``3 + 5 N``; a plant
#: with more state logs more (``slippery``: 80 values for two robots, against 64)
ROW = (14, 25)
#: peak memory of a run over the size of its log (the chunks' outputs and their join,
#: the result, the file); measured: the paper over 600 s peaks 297 MB above a 1 s run,
#: its log 154 MB
PEAK_FACTOR = 2.5
#: share of the physical memory a run may use when ``PVFC_MAX_MEMORY`` is not set
MEMORY_SHARE = 0.5
#: float64 values per sample and robot (and fixed) that a streamed run holds at once:
#: the metrics read a few variables whole (measured: 1 h of the paper at full rate,
#: 1.8 M samples, peaks 873 MB against 496 MB for 10 min)
STREAMED_PER_SAMPLE = (16, 8)
#: a log above this size (bytes) is streamed into its file by ``pvfc run`` by default
STREAM_AUTO_BYTES = 64 * 1024**2

#: most integrator steps of a run (``duration / period · substeps``): the paper's 60 s
#: are 60 000; this bound is half an hour of a run. ``PVFC_MAX_STEPS`` raises it
MAX_STEPS = 2_000_000_000
#: integrator steps per second of wall time, for the estimate in a refusal (measured:
#: the paper preset, two robots, one core: about 1e6 steps/s once compiled)
STEPS_PER_S = 1e6
#: most Adam steps of ``pvfc tune`` (each a gradient through a whole run)
MAX_TUNE_STEPS = 100_000
#: longest warm-up of ``pvfc analyze --settle`` (simulated s), and a range check's bound
MAX_SETTLE_S = 3600.0

#: most variants a study may expand to (each is validated and planned, about 1 ms: 10 s
#: at this bound, and each run costs seconds); ``PVFC_MAX_VARIANTS`` raises it
MAX_VARIANTS = 10_000
#: local Dask workers per core at most (``PVFC_MAX_WORKERS`` sets the count itself)
WORKERS_PER_CORE = 4

_UNITS = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}


def samples(scenario: Scenario) -> float:
    """Number of logged samples of a run (a float: it may be astronomically large).

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (``duration`` (s), ``timing.period`` (s), ``log_every``).

    Returns
    -------
    float
        ``floor(duration / (period · log_every)) + 1``.
    """
    t = scenario.timing
    return math.floor(scenario.duration / (t.period * t.log_every)) + 1.0


def log_bytes(scenario: Scenario) -> float:
    """Size of a run's log (bytes): ``samples · (14 + 25 N) · 8`` (:data:`ROW`).

    Parameters
    ----------
    scenario
        A validated scenario.

    Returns
    -------
    float
    """
    a, b = ROW
    return samples(scenario) * (a + b * n_robots(scenario)) * 8.0


def estimate_memory(scenario: Scenario, streamed: bool = False) -> float:
    """Estimated peak memory of a run of ``scenario`` (bytes) beyond the fixed cost of
    JAX and the compiled program.

    Parameters
    ----------
    scenario
        A validated scenario.
    streamed
        The log is written into the result file as the run goes
        (``pvfc.simulate(stream_to=…)``, ``pvfc run --stream``).

    Returns
    -------
    float
        ``PEAK_FACTOR · samples · (14 + 25 N) · 8`` in memory;
        ``samples · (16 + 8 N) · 8`` streamed (the metrics' working set). A float: it
        may exceed any int.
    """
    if streamed:
        a, b = STREAMED_PER_SAMPLE
        return samples(scenario) * (a + b * n_robots(scenario)) * 8.0
    return PEAK_FACTOR * log_bytes(scenario)


def memory_limit() -> float:
    """The most memory a run may be estimated to need (bytes).

    Raises
    ------
    ScenarioError
        ``PVFC_MAX_MEMORY`` is set to something that is not a size.
    """
    text = os.environ.get("PVFC_MAX_MEMORY", "").strip()
    if text:
        m = re.fullmatch(r"([0-9]+(?:\.[0-9]*)?)\s*([KMGT]?)i?B?", text, re.IGNORECASE)
        if not m:
            raise ScenarioError(
                f"PVFC_MAX_MEMORY = {text[:40]!r} is not a size (bytes, or e.g. 4G, 512M)"
            )
        return float(m.group(1)) * _UNITS[m.group(2).upper()]
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not POSIX: assume a small machine
        total = 8 * 1024**3
    return MEMORY_SHARE * total


def _size(b: float) -> str:
    for unit, k in (("TB", 1024**4), ("GB", 1024**3), ("MB", 1024**2)):
        if b >= k:
            return f"{b / k:.3g} {unit}"
    return f"{b / 1024:.3g} kB"


def check_limits(scenario: Scenario, streamed: bool = False) -> None:
    """Refuse a scenario that cannot run on this machine (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    streamed : bool
        The log is streamed into the result file (:func:`estimate_memory`).

    Raises
    ------
    ScenarioError
        Naming the key, the estimate and the limit.
    """
    n = n_robots(scenario)
    if n > MAX_ROBOTS:
        key = "payload.n" if isinstance(scenario.payload, PolygonSpec) else "payload.attachments"
        raise ScenarioError(f"{key}: {n} robots; at most {MAX_ROBOTS} are supported")
    t = scenario.timing
    need, limit = estimate_memory(scenario, streamed), memory_limit()
    if need > limit:
        raise ScenarioError(
            f"duration: a run of {scenario.duration:g} s with {n} robots logs "
            f"{samples(scenario):.3g} samples (period {t.period:g} s, log_every "
            f"{t.log_every}) and needs about {_size(need)} of memory; the limit is "
            f"{_size(limit)} (half the machine's memory, or PVFC_MAX_MEMORY). "
            "Shorten the run or raise timing.log_every"
            + ("" if streamed else ", or stream the log into its file (pvfc run --stream)")
        )
    steps = math.floor(scenario.duration / t.period) * float(t.n_substeps)
    most = _env_int("PVFC_MAX_STEPS", MAX_STEPS)
    if steps > most:
        raise ScenarioError(
            f"timing: {scenario.duration:g} s at period {t.period:g} s with "
            f"{t.n_substeps} substeps is {steps:.3g} integrator steps (about "
            f"{steps / STEPS_PER_S / 3600:.3g} h); at most {most:.3g} (PVFC_MAX_STEPS raises it)"
        )


def _env_int(name: str, default: int) -> int:
    """A positive integer from the environment variable ``name`` (else ``default``).

    Raises
    ------
    ScenarioError
        Set to something that is not a positive integer.
    """
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    if not re.fullmatch(r"[0-9]{1,12}", text) or int(text) < 1:
        raise ScenarioError(f"{name} = {text[:40]!r} is not a positive integer")
    return int(text)


def check_env_ints() -> None:
    """Refuse a ``PVFC_MAX_STEPS``, ``PVFC_MAX_VARIANTS`` or ``PVFC_MAX_WORKERS`` that
    is not a positive integer (before a command starts).

    Raises
    ------
    ScenarioError
    """
    for name in ("PVFC_MAX_STEPS", "PVFC_MAX_VARIANTS", "PVFC_MAX_WORKERS"):
        _env_int(name, 1)


def max_variants() -> int:
    """The most variants a study may have: :data:`MAX_VARIANTS`, or ``PVFC_MAX_VARIANTS``.

    Returns
    -------
    int
    """
    return _env_int("PVFC_MAX_VARIANTS", MAX_VARIANTS)


def max_workers() -> int:
    """The most local Dask workers: :data:`WORKERS_PER_CORE` per core, or
    ``PVFC_MAX_WORKERS``.

    Returns
    -------
    int
    """
    return _env_int("PVFC_MAX_WORKERS", WORKERS_PER_CORE * (os.cpu_count() or 1))


def check_variants(n: float, what: str = "study") -> None:
    """Refuse a study of more than :func:`max_variants` variants, before any is made.

    Parameters
    ----------
    n : float
        The variant count (grid points × samples; a float, it may be huge).
    what : str
        Where the count comes from, for the message.

    Raises
    ------
    ScenarioError
        With the count, the planning time it would take and the limit.
    """
    limit = max_variants()
    if n > limit:
        raise ScenarioError(
            f"{what}: {n:.3g} variants (about {n * 1e-3:.3g} s to plan, and a run each); "
            f"at most {limit} (PVFC_MAX_VARIANTS raises it)"
        )
