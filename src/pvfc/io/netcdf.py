"""Results as self-describing NetCDF-4 files (h5netcdf), written atomically."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pvfc.io.atomic import atomic_path


def to_dataset(result):
    import xarray as xr

    from pvfc import __version__
    from pvfc.scenarios.load import scenario_yaml
    from pvfc.sim.result import VARIABLES

    coords = {
        "time": ("time", result.time, {"units": "s", "long_name": "sample instant"}),
        "robot": ("robot", np.arange(result.n_robots), {"long_name": "robot index"}),
    }
    data_vars = {}
    for name, arr in result.data.items():
        dims, units, long = VARIABLES.get(
            name, (("time",) if arr.ndim == 1 else ("time", "robot"), "", name)
        )
        data_vars[name] = (dims, np.asarray(arr), {"units": units, "long_name": long})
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
    path = Path(path)
    ds = to_dataset(result)
    with atomic_path(path) as tmp:
        ds.to_netcdf(tmp, engine="h5netcdf")
    return path


def load_result(path):
    """A :class:`pvfc.sim.result.Result` from a file written by :meth:`Result.save`."""
    import xarray as xr
    import yaml

    from pvfc.scenarios.load import ScenarioError, validate
    from pvfc.sim.result import Result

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
    return Result(
        time=time,
        data=data,
        scenario=scenario,
        status=str(attrs.get("status", "ok")),
        diverged_at=None if (da is None or np.isnan(da)) else float(da),
        reason=str(attrs.get("reason", "")) or None,
        created=str(attrs.get("created", "")),
    )
