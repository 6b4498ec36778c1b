"""Results as self-describing NetCDF-4 files (h5netcdf), written atomically."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import yaml

from pvfc.io.atomic import atomic_path
from pvfc.scenarios.build import build_payload, build_robots
from pvfc.scenarios.load import ScenarioError, scenario_yaml, validate
from pvfc.sim.result import Result
from pvfc.sim.variables import variable
from pvfc.version import __version__


def to_dataset(result):
    """An ``xarray.Dataset`` of a :class:`Result`: units and long names from the
    variable registry, the resolved scenario and the run's status as attributes."""
    import xarray as xr  # start-up time: xarray costs ~0.4 s to import

    coords = {
        "time": ("time", result.time, {"units": "s", "long_name": "sample instant"}),
        "robot": ("robot", np.arange(result.n_robots), {"long_name": "robot index"}),
    }
    data_vars = {}
    for name, arr in result.data.items():
        v = variable(name)  # an unknown name is an error, never an empty unit
        data_vars[name] = (v.dims, np.asarray(arr), {"units": v.units, "long_name": v.long_name})
    attrs = {
        "scenario": scenario_yaml(result.scenario),
        "pvfc_version": __version__,
        "seed": int(getattr(result.scenario, "seed", 0)),
        "created": result.created,
        "status": result.status,
        "diverged_at": np.nan if result.diverged_at is None else float(result.diverged_at),
        "reason": result.reason or "",
    }
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def save_result(result, path) -> Path:
    """Write a :class:`Result` as NetCDF-4 (h5netcdf) atomically; returns the path."""
    path = Path(path)
    ds = to_dataset(result)
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf")
    return path


def load_result(path):
    """A :class:`pvfc.sim.result.Result` from a file written by :meth:`Result.save`."""
    import xarray as xr  # start-up time: xarray costs ~0.4 s to import

    path = Path(path)
    if not path.is_file():
        raise ScenarioError(f"result file not found: {str(path)!r}")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds.load()
            data = {k: np.asarray(v.values) for k, v in ds.data_vars.items()}
            time = np.asarray(ds["time"].values)
            attrs = dict(ds.attrs)
    except (OSError, ValueError) as e:
        raise ScenarioError(f"{path}: not a pvfc result file ({e})") from None
    if "scenario" not in attrs:
        raise ScenarioError(f"{path}: no embedded scenario (not written by pvfc)")
    scenario = validate(yaml.safe_load(attrs["scenario"]))
    da = attrs.get("diverged_at", np.nan)
    robots, attachments = _geometry(scenario)
    return Result(
        time=time,
        data=data,
        scenario=scenario,
        status=str(attrs.get("status", "ok")),
        diverged_at=None if (da is None or np.isnan(da)) else float(da),
        reason=str(attrs.get("reason", "")) or None,
        created=str(attrs.get("created", "")),
        robots=robots,
        attachments=attachments,
    )


def _geometry(scenario):
    """The robots' parameters and the attachment points, rebuilt from the scenario."""
    try:
        robots = [dataclasses.asdict(r) for r in build_robots(scenario)]
        attachments = np.asarray(build_payload(scenario).attachments, dtype=float)
    except ValueError:
        return [], None
    return robots, attachments
