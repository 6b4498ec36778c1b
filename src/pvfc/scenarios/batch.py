"""Many variants of one scenario as one ``vmap``-ed computation."""

from __future__ import annotations

import datetime as _dt
import json
import time as _time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np

from pvfc.fields.check import check_field
from pvfc.io.atomic import write_text
from pvfc.scenarios.checks import field_region, run_checks
from pvfc.scenarios.load import ScenarioError, load_scenario
from pvfc.scenarios.run import build_checked, result_of
from pvfc.sim.loop import RunOutput
from pvfc.sim.result import Result

#: variants per vmap call: per-run cost flattens out by 64 (benchmarks/results.md), and
#: a chunk of 64 paper-length runs keeps its logs under ~0.7 GB
DEFAULT_CHUNK = 64

#: scenario sections that are structure (compiled in), not values (passed as arguments)
STRUCTURE = ("field", "sensors", "timing", "plant", "duration", "metrics")


@dataclass
class BatchResult:
    """One :class:`Result` per variant and a metrics table (one row per variant).

    Attributes
    ----------
    results : list of Result
        One per variant, in the order given.
    overrides : list of dict
        Each variant's ``{"key.path": value}`` overrides.
    wall_time_s : float
        Wall time of all the runs after compilation (s).
    compile_time_s : float
        Compilation time of the one shared loop (s).
    chunk_size : int
        Variants per ``vmap`` call actually used.
    table : list of dict
        One row per variant: its index, overrides, status and scalar metrics
        (``energy_drift_<robot>`` per robot).
    """

    results: list[Result]
    overrides: list[dict]
    wall_time_s: float
    compile_time_s: float
    chunk_size: int
    table: list[dict] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.results)

    def __getitem__(self, i: int) -> Result:
        return self.results[i]

    def to_dataframe(self):
        """The metrics table as a ``pandas.DataFrame`` (energy drift per robot split)."""
        import pandas as pd  # an optional dependency: imported only when asked for

        return pd.DataFrame(self.table)

    def write_table(self, path) -> None:
        """Write the metrics table as JSON, atomically.

        Parameters
        ----------
        path : str or path-like
            Target file.
        """
        write_text(path, json.dumps(self.table, indent=2, default=float) + "\n")


def _variants(overrides) -> list[dict]:
    if isinstance(overrides, Mapping):
        keys = list(overrides)
        lengths = {k: len(v) for k, v in overrides.items()}
        if len(set(lengths.values())) > 1:
            raise ScenarioError(f"overrides: every list must have the same length, got {lengths}")
        n = next(iter(lengths.values()), 0)
        return [{k: overrides[k][i] for k in keys} for i in range(n)]
    if isinstance(overrides, Sequence) and not isinstance(overrides, str):
        out = [dict(o) for o in overrides]
        return out
    raise ScenarioError(
        "overrides must be a list of {key.path: value} or a {key.path: [values]} mapping"
    )


def _structure(s) -> dict:
    d = s.model_dump(mode="json")
    out = {k: d[k] for k in STRUCTURE}
    out["controller.type"] = d["controller"]["type"]
    out["controller.v_I"] = d["controller"]["v_I"]
    out["payload.type"] = d["payload"]["type"]
    return out


def simulate_batch(
    scenario,
    overrides,
    chunk_size: int = DEFAULT_CHUNK,
    check: bool = True,
    progress=None,
) -> BatchResult:
    """Run variants of one scenario as one ``vmap``-ed computation.

    Parameters
    ----------
    scenario
        Base scenario (preset name, file or :class:`Scenario`).
    overrides
        Either a list of ``{"key.path": value}`` (one mapping per variant) or a mapping
        ``{"key.path": [values…]}`` of equal-length lists. Any value may vary
        (robots, payload mass/inertia/size, gains, ``rho``, initial state, seed), but
        not the structure: ``field``, ``sensors``, ``timing``, ``plant``,
        ``duration``, the controller type and ``v_I``.
    chunk_size
        Variants per ``vmap`` call (the last chunk is padded, so one compilation
        serves them all).
    check
        Pre-run checks per variant (the field once): errors raise, warnings warn.
    progress
        Optional ``(done_variants, total)`` callback.

    Returns
    -------
    BatchResult
    """
    if not (isinstance(chunk_size, int) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size!r}")
    base = load_scenario(scenario) if not hasattr(scenario, "model_dump") else scenario
    variants = _variants(overrides)
    if not variants:
        raise ScenarioError("overrides: no variants given")
    scenarios = []
    for i, o in enumerate(variants):
        try:
            scenarios.append(load_scenario(base, *(f"{k}={json.dumps(v)}" for k, v in o.items())))
        except ScenarioError as e:
            raise ScenarioError(f"variant {i} ({o}): {e}") from None
    ref = _structure(scenarios[0])
    for i, s in enumerate(scenarios[1:], start=1):
        st = _structure(s)
        for k in ref:
            if st[k] != ref[k]:
                raise ScenarioError(
                    f"variant {i}: {k} differs from variant 0 ({st[k]!r} vs {ref[k]!r}); "
                    "a batch varies values, not structure: run such variants separately"
                )
    builts = [build_checked(s) for s in scenarios]
    n_rob = {b.loop.n for b in builts}
    castor = {b.loop.plant.model.castor for b in builts}
    if len(n_rob) > 1 or len(castor) > 1:
        raise ScenarioError("variants differ in the number of robots or in castor dynamics")
    loops = [b.loop for b in builts]
    vmax = check_field(builts[0].field, field_region(builts[0]), n=25).max_speed
    margins = []
    for i, b in enumerate(builts):
        findings, m = run_checks(b, field_speed=vmax)
        margins.append(m)
        if check:
            errors = [f for f in findings if f.level == "error"]
            if errors:
                raise ScenarioError(
                    f"variant {i}: " + "; ".join(f"{f.check}: {f.message}" for f in errors)
                )
            for f in findings:
                warnings.warn(f"variant {i}: {f.check}: {f.message}", UserWarning, stacklevel=2)
    e0 = loops[0]
    _, per = e0.chunking()
    fn = jax.jit(jax.vmap(e0.build(per), in_axes=(0, 0, None)))
    B = min(chunk_size, len(loops))
    t_compile = 0.0
    compiled = None
    rows_all: list[np.ndarray] = []
    carries = []
    t_start = _time.perf_counter()
    for g0 in range(0, len(loops), B):
        group = loops[g0 : g0 + B]
        pad = B - len(group)
        group = group + [group[-1]] * pad
        # stacked in numpy: an eager jnp.stack compiles once per leaf shape (~0.5 s in all)
        params = jax.tree.map(lambda *xs: jnp.asarray(np.stack(xs)), *[e.params() for e in group])
        c = jax.tree.map(
            lambda *xs: jnp.asarray(np.stack(xs)),
            *[e0.initial_carry(e.params(), e.initial) for e in group],
        )
        if compiled is None:
            t0 = _time.perf_counter()
            compiled = fn.lower(params, c, jnp.asarray(0)).compile()
            t_compile = _time.perf_counter() - t0
        c, rows = e0.run_chunks(compiled, params, c)
        c_host = jax.tree.map(np.asarray, c)
        for j in range(B - pad):
            rows_all.append(rows[j])
            carries.append(jax.tree.map(lambda x, j=j: x[j], c_host))
        if progress:
            progress(min(g0 + B, len(loops)), len(loops))
    wall = _time.perf_counter() - t_start - t_compile
    created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    results, table = [], []
    timings = {"compile_s": t_compile, "run_s": wall / len(loops)}
    for i, (loop, b, rows, cK) in enumerate(zip(loops, builts, rows_all, carries, strict=True)):
        times, logs, status = loop.finish(loop.unpack(rows), cK)
        data = e0.derive(logs, loop.params())  # one compiled derive for the batch
        res = result_of(
            RunOutput(times, data, cK, status, timings), b, margins[i].to_dict(), created=created
        )
        # the batch's wall time is shared: simulated time of all variants per second
        res.realtime_factor = (float(times[-1]) if len(times) else 0.0) * len(loops) / max(wall, 1e-12)
        results.append(res)
        row = {"variant": i, **variants[i], "status": res.status, "diverged_at": res.diverged_at}
        for k, v in res.metrics.items():
            if k == "energy_drift":
                row.update({f"energy_drift_{r}": d for r, d in enumerate(v)})
            elif k != "window":
                row[k] = v
        table.append(row)
    return BatchResult(results, variants, wall, t_compile, B, table)
