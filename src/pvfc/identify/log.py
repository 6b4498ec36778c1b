"""The identification log: what robots and a tape measure give, one netCDF file
(docs/identification.md, "The log").

Groups ``robot<i>/floor`` and ``robot<i>/lifted`` (dimension ``time``): ``time`` (s),
``counts_right``, ``counts_left`` (wheel encoder counts, int64), ``torque_right``,
``torque_left`` (commanded wheel torques, N m, held from each timestamp on); group
``robot<i>/odometry``: ``cw_x``, ``cw_y``, ``ccw_x``, ``ccw_y`` (UMBmark return
positions, m, start frame: x ahead, y left; dimension ``run``) and the attributes
``straight`` (the straight run's measured length, m), ``straight_nominal``, ``side``,
``r_w``, ``b`` (the odometry that drove them), ``tape_std``. Optional group
``attached`` (dimensions ``robot``, ``time``): ``counts_right``, ``counts_left``,
``joint_counts`` (of ``φ − θ_i``), ``force_x``, ``force_y`` (the force sensor, robot
frame: x along the axle towards the right wheel, y forward; N), ``torque_right``,
``torque_left``, with the attributes ``bandwidth`` (the force filter's ``ω_f``, rad/s),
``attachments`` (the joints ``a_i`` in the object frame, flattened, m) and ``h`` (each
robot's joint offset, m): measured geometry. Root attributes:
``robots``, ``counts_per_rev``, ``period``, ``coulomb_smoothing``, ``believed`` (the
nominal model's preset name).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from pvfc.safeio.render import clip
from pvfc.scenarios.limits import MAX_ROBOTS

__all__ = ["read_log", "write_log"]

_WHEELS = ("right", "left")


def write_log(path: str | Path, log: dict) -> Path:
    """Write a log (:func:`pvfc.identify.simulate_log`'s dict) as netCDF.

    Parameters
    ----------
    path : str or Path
        The ``.nc`` file.
    log : dict
        ``attrs`` and ``robots``: one dict per robot with ``floor``, ``lifted``
        (``time``, ``counts``, ``torque``) and ``odometry`` (:func:`pvfc.identify.runs.odometry_records`
        plus ``side``, ``straight_nominal``).

    Returns
    -------
    Path
    """
    path = Path(path)
    xr.Dataset(attrs={k: v for k, v in log["attrs"].items()}).to_netcdf(path, engine="h5netcdf")
    for i, r in enumerate(log["robots"]):
        for run in ("floor", "lifted"):
            rec = r[run]
            data = {}
            for j, w in enumerate(_WHEELS):
                data[f"counts_{w}"] = ("time", np.asarray(rec["counts"])[:, j])
                data[f"torque_{w}"] = ("time", np.asarray(rec["torque"])[:, j])
            ds = xr.Dataset(data, coords={"time": np.asarray(rec["time"])})
            ds.to_netcdf(path, mode="a", group=f"robot{i}/{run}", engine="h5netcdf")
        o = r["odometry"]
        data = {f"{k}_{c}": ("run", np.asarray(o[k])[:, j]) for k in ("cw", "ccw")
                for j, c in enumerate("xy")}
        attrs = {k: o[k] for k in o if k not in ("cw", "ccw")}
        xr.Dataset(data, attrs=attrs).to_netcdf(path, mode="a", group=f"robot{i}/odometry",
                                                engine="h5netcdf")
    if "attached" in log:
        a = log["attached"]
        data = {}
        for j, w in enumerate(_WHEELS):
            data[f"counts_{w}"] = (("robot", "time"), np.asarray(a["counts"])[..., j])
            data[f"torque_{w}"] = (("robot", "time"), np.asarray(a["torque"])[..., j])
        for j, c in enumerate("xy"):
            data[f"force_{c}"] = (("robot", "time"), np.asarray(a["force"])[..., j])
        data["joint_counts"] = (("robot", "time"), np.asarray(a["joint_counts"]))
        attrs = {"bandwidth": float(a["bandwidth"]), "h": np.asarray(a["h"], float),
                 "attachments": np.asarray(a["attachments"], float).ravel()}
        xr.Dataset(data, coords={"time": np.asarray(a["time"])}, attrs=attrs).to_netcdf(
            path, mode="a", group="attached", engine="h5netcdf")
    return path


def _read_attached(path) -> dict | None:
    """The ``attached`` group, or ``None`` when the log has none."""
    try:
        ds = xr.open_dataset(path, group="attached", engine="h5netcdf")
    except OSError:
        return None
    with ds:
        return {
            "time": ds["time"].values,
            "counts": np.stack([ds[f"counts_{w}"].values for w in _WHEELS], axis=-1),
            "torque": np.stack([ds[f"torque_{w}"].values for w in _WHEELS], axis=-1),
            "force": np.stack([ds[f"force_{c}"].values for c in "xy"], axis=-1),
            "joint_counts": ds["joint_counts"].values,
            "bandwidth": float(ds.attrs["bandwidth"]),
            "h": np.atleast_1d(ds.attrs["h"]),
            "attachments": np.asarray(ds.attrs["attachments"]).reshape(-1, 2),
        }


def read_log(path: str | Path) -> dict:
    """Read a log written by :func:`write_log` (or by a robot, in the same layout).

    Parameters
    ----------
    path : str or Path
        The ``.nc`` file.

    Returns
    -------
    dict
        The form :func:`write_log` takes.

    Raises
    ------
    KeyError, OSError
        A group, variable or attribute of the layout is missing.
    ValueError
        Its ``robots`` attribute is not an integer from 1 to ``MAX_ROBOTS``.
    """
    with xr.open_dataset(path, engine="h5netcdf") as root:
        attrs = dict(root.attrs)
    n = shown = attrs["robots"]
    shown = shown.tolist() if hasattr(shown, "tolist") else shown  # not np.int64(…)
    try:
        n = int(n) if float(n) == int(n) else None
    except (TypeError, ValueError, OverflowError):
        n = None
    if n is None or not 1 <= n <= MAX_ROBOTS:
        raise ValueError(
            f"its attribute 'robots' is {clip(repr(shown), 80)}; expected an "
            f"integer from 1 to {MAX_ROBOTS}"
        )
    robots = []
    for i in range(n):
        r = {}
        for run in ("floor", "lifted"):
            with xr.open_dataset(path, group=f"robot{i}/{run}", engine="h5netcdf") as ds:
                r[run] = {
                    "time": ds["time"].values,
                    "counts": np.stack([ds[f"counts_{w}"].values for w in _WHEELS], axis=1),
                    "torque": np.stack([ds[f"torque_{w}"].values for w in _WHEELS], axis=1),
                }
        with xr.open_dataset(path, group=f"robot{i}/odometry", engine="h5netcdf") as ds:
            o = {k: v.item() if hasattr(v, "item") else v for k, v in ds.attrs.items()}
            for k in ("cw", "ccw"):
                o[k] = np.stack([ds[f"{k}_x"].values, ds[f"{k}_y"].values], axis=1)
        r["odometry"] = o
        robots.append(r)
    out = {"attrs": attrs, "robots": robots}
    attached = _read_attached(path)
    if attached is not None:
        out["attached"] = attached
    return out
