import functools
import gc
import os
import subprocess
import sys
import warnings

os.environ.setdefault("MPLBACKEND", "Agg")

# Python's cyclic collector, at its default thresholds (700, 10, 10), ran ~2400 times
# and took 1.6–2.1 s of ~55 s in test_sim.py, test_control.py and test_tasks.py (one
# process, empty cache; that tracing's many short-lived objects set it off is a guess).
# With these thresholds it ran 10 times (0.2 s) and the three modules took 3–6 % less
# CPU (issue 37, session 21). Reference counting still frees everything without a cycle
# at once.
if os.environ.get("PVFC_TEST_GC", "1") != "0":
    gc.set_threshold(70_000, 20, 20)

import pytest
from hypothesis import Phase, settings

import pvfc


def pytest_configure(config):
    """float64, the compilation cache, XLA's threads (what the CLI does), in every
    process that runs tests.

    Not in pytest-xdist's controller, which runs none: its configure claimed a core
    (:func:`pvfc.runtime.claim_core`), so of two workers on two cores one found every core
    held and placed its XLA threads on the core it happened to be on, often the other
    worker's. Then both workers' XLA threads shared one core: a clean-clone `.ci/run`
    at 16a6fa9 ran its suites at 112 % CPU (the default suite 29:23; both workers' XLA
    threads seen pinned to core 1 in a run of test_core.py), against 190 % for the
    profiled run of the same suite an hour before (21:38), issue 37."""
    if getattr(config.option, "numprocesses", None) and not os.environ.get(
        "PYTEST_XDIST_WORKER"
    ):
        return
    pvfc.configure()


settings.register_profile("pvfc", max_examples=40, deadline=None, derandomize=True)
# tools/mutation_check.py: report a failure at once, without shrinking it
settings.register_profile(
    "mutation", max_examples=40, deadline=None, derandomize=True,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
)  # fmt: skip
settings.load_profile("pvfc")

# The ideal closed loop of MODEL.md §5 ("exact signals"): continuous-time control with the
# algebraic loops in λ and φ̈ solved exactly, unfiltered force, exact φ̇/φ̈, true poses.
# One definition for test_control.py and test_compare.py (`from conftest import IDEAL`).
IDEAL = (
    "timing.mode=continuous",
    "sensors.force.filter=ideal",
    "sensors.observer.type=exact",
    "sensors.dead_reckoning=false",
)


@functools.cache
def preset_run(name: str):
    """The preset ``name`` run once per test process, as ``pvfc.simulate(name)`` returns
    it (its warnings kept on the result, not raised). Tests of one preset share it and
    carry ``pytest.mark.xdist_group(f"preset-{name}")``, so that ``--dist loadgroup``
    (pyproject's addopts) runs them on one worker: each preset's loop is traced,
    compiled and run once a suite, not once a test (issue 37: the `corridor` preset was
    compiled three times, 48 + 45 + 31 s). Treat the result as read-only."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pvfc.simulate(name)


def walk_eqns(jaxpr):
    """Every equation of ``jaxpr`` and of the jaxprs in its parameters (scan, while,
    cond, pjit, custom rules): test_batch.py, test_lanes.py
    (`from conftest import walk_eqns`)."""
    import jax  # the jaxpr types; conftest itself needs no JAX at import

    for eqn in jaxpr.eqns:
        yield eqn
        for v in eqn.params.values():
            for sub in v if isinstance(v, tuple | list) else (v,):
                if isinstance(sub, jax.extend.core.ClosedJaxpr):
                    yield from walk_eqns(sub.jaxpr)
                elif isinstance(sub, jax.extend.core.Jaxpr):
                    yield from walk_eqns(sub)


def rk4_step(rate, dt):
    """One classical RK4 step of ``ẏ = rate(y)`` as a ``lax.scan`` body, written out
    here: an oracle independent of :mod:`pvfc.integrators` (test_selfpaced.py,
    test_tasks.py: `from conftest import rk4_step`)."""

    def step(y, _):
        k1 = rate(y)
        k2 = rate(y + 0.5 * dt * k1)
        k3 = rate(y + 0.5 * dt * k2)
        k4 = rate(y + dt * k3)
        yn = y + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return yn, yn

    return step


def dead_pid() -> int:
    """The pid of a process that has exited (the owner test of abandoned temporary
    files: test_hostile.py's staging folders, test_sim.py's batch files)."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _refuse(*args, **kwargs):
    raise AssertionError("a closed loop was compiled or run: the input should have been "
                         "refused before any work")  # fmt: skip


@pytest.fixture
def no_simulation(monkeypatch):
    """Fail the test if the closed loop is compiled or run in this process.

    The "refused before work" tests assert this instead of a wall-clock bound, which a
    slower or busier machine breaks (the project's rule: no timing assertions in tests).
    Every loop program goes through ``aot.compiled_chunk`` (single runs, streams and
    batches), and every run through ``Compiled.run``/``run_chunks``."""
    from pvfc.sim import aot, compiled

    monkeypatch.setattr(aot, "compiled_chunk", _refuse)
    for name in ("run", "run_chunks", "_compiled_chunk"):
        monkeypatch.setattr(compiled.Compiled, name, _refuse)


# -- where the suite's time goes (issue 37): PVFC_TEST_PROFILE=FILE writes, per worker,
# each test's wall and CPU seconds, its subprocesses' CPU seconds and JAX's compile and
# trace seconds (from jax.monitoring; compile seconds also by program name, under
# ``compile:NAME``) to FILE.<worker>.json; tools/suite_profile.py
# tabulates them. CPU and compile seconds, unlike wall time, hardly move with the load.
_PROFILE = os.environ.get("PVFC_TEST_PROFILE")
_EVENTS: dict[str, float] = {}
_ROWS: list[dict] = []

if _PROFILE:
    import json
    import resource
    import time

    from jax import monitoring

    def _on_duration(event: str, seconds: float, **kwargs) -> None:
        _EVENTS[event] = _EVENTS.get(event, 0.0) + seconds
        _EVENTS[event + "#n"] = _EVENTS.get(event + "#n", 0.0) + 1
        if event.endswith("backend_compile_duration"):  # which programs: by name
            key = "compile:" + str(kwargs.get("fun_name", "?"))
            _EVENTS[key] = _EVENTS.get(key, 0.0) + seconds

    monitoring.register_event_duration_secs_listener(_on_duration)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _EVENTS.clear()
        ch0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0, c0 = time.perf_counter(), time.process_time()
        yield
        ch1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        _ROWS.append({
            "test": item.nodeid, "wall": time.perf_counter() - w0,
            "cpu": time.process_time() - c0,
            "children_cpu": (ch1.ru_utime + ch1.ru_stime) - (ch0.ru_utime + ch0.ru_stime),
            "events": dict(_EVENTS),
        })  # fmt: skip

    def pytest_sessionfinish(session):
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        with open(f"{_PROFILE}.{worker}.json", "w") as f:
            json.dump(_ROWS, f)
