"""Results as self-describing NetCDF-4 files (h5netcdf), written atomically.

Every file carries ``content_sha256``, a digest of its embedded scenario text, status
and arrays (:func:`content_digest`): a re-run from the file (``pvfc run RESULT.nc``)
tells a file changed after it was written from one its scenario reproduces.
:func:`load_result` reads a file it did not write as an input error, never a crash:
missing variables, a foreign or damaged file, a bad ``scenario`` attribute.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from pathlib import Path

import numpy as np

from pvfc.io.atomic import atomic_path
from pvfc.io.render import clip, quote
from pvfc.scenarios.load import ScenarioError, parse_yaml, scenario_yaml, validate
from pvfc.scenarios.schema import n_robots
from pvfc.sim.result import Result
from pvfc.sim.variables import REGISTRY, variable
from pvfc.version import __version__

#: NetCDF attribute holding :func:`content_digest`
DIGEST_ATTR = "content_sha256"
#: the coordinates' attributes, in both writers (:func:`to_dataset`, :func:`write_coordinates`)
COORD_ATTRS = {
    "time": {"units": "s", "long_name": "sample instant"},
    "robot": {"long_name": "robot index"},
}


def content_digest(time, data: dict, scenario_text: str, status: str, diverged_at, reason) -> str:
    """SHA-256 of what a result file asserts: scenario text, status, time and arrays.

    NaN payload bits are normalised (one NaN), so that the digest does not depend on
    how a NaN was produced or stored.

    Parameters
    ----------
    time : (T,) array
        Sample instants (s).
    data : dict of str to array
        The recorded variables by name (hashed in sorted order, with dtype and shape).
    scenario_text : str
        The resolved scenario as YAML text.
    status : str
        The run's status (e.g. ``ok``, ``diverged``).
    diverged_at : float or None
        Time of divergence (s); ``None`` or NaN when the run did not diverge.
    reason : str or None
        Why the run stopped early, if it did.

    Returns
    -------
    str
        The hexadecimal SHA-256 digest (64 characters).
    """
    h = hashlib.sha256()
    h.update(b"pvfc-result-1\0")
    da = (
        ""
        if diverged_at is None or not math.isfinite(float(diverged_at))
        else repr(float(diverged_at))
    )
    for text in (scenario_text, str(status), da, str(reason or "")):
        b = text.encode("utf-8", "surrogatepass")
        h.update(len(b).to_bytes(8, "little") + b)
    # one variable at a time: ``data`` may read each from a file (a streamed result)
    for name in ["time", *sorted(data)]:
        a = np.ascontiguousarray(time if name == "time" else data[name])
        if a.dtype.kind == "f":
            a = np.where(np.isnan(a), np.nan, a).astype(a.dtype)
        head = f"{name}|{a.dtype.str}|{a.shape}".encode()
        h.update(len(head).to_bytes(8, "little") + head + a.tobytes())
    return h.hexdigest()


def to_dataset(result):
    """An ``xarray.Dataset`` of a :class:`Result`: units and long names from the
    variable registry (an unknown name is an error), the resolved scenario, the status
    and the content digest as attributes.

    Parameters
    ----------
    result : Result
        The run.
    """
    import xarray as xr  # start-up time: xarray costs ~0.4 s to import

    coords = {
        "time": ("time", result.time, dict(COORD_ATTRS["time"])),
        "robot": ("robot", np.arange(result.n_robots), dict(COORD_ATTRS["robot"])),
    }
    data_vars = {}
    for name, arr in result.data.items():
        v = variable(name)  # an unknown name is an error, never an empty unit
        data_vars[name] = (v.dims, np.asarray(arr), {"units": v.units, "long_name": v.long_name})
    return xr.Dataset(data_vars, coords=coords, attrs=result_attrs(result))


def result_attrs(result) -> dict:
    """The global attributes of a result file: the resolved scenario as YAML, the pvfc
    version, seed, time stamp, status and the :data:`DIGEST_ATTR` content digest.

    Parameters
    ----------
    result : Result
        The run.

    Returns
    -------
    dict
    """
    text = scenario_yaml(result.scenario)
    return {
        "scenario": text,
        "pvfc_version": __version__,
        "seed": int(getattr(result.scenario, "seed", 0)),
        "created": result.created,
        "status": result.status,
        "diverged_at": np.nan if result.diverged_at is None else float(result.diverged_at),
        "reason": result.reason or "",
        DIGEST_ATTR: content_digest(
            result.time, result.data, text, result.status, result.diverged_at, result.reason
        ),
    }


def define_variables(f, data: dict, *, chunks: int | None = None) -> list[str]:
    """Create one NetCDF variable per result variable in an open ``h5netcdf.File``, with
    the registry's dimensions, units and long name (an unknown name is an error).

    Dimensions other than ``time`` are created at the size of the first array that has
    them; an array whose size disagrees with an existing dimension is an error that
    names both. The writers of :func:`save_result` and :class:`pvfc.io.stream.ResultStream`
    share this, so both files hold the same variables with the same metadata.

    Parameters
    ----------
    f : h5netcdf.File
        Open for writing; its ``time`` dimension must exist.
    data : dict of str to array
        Name → ``(T, …)`` array (its dtype and trailing shape define the variable; with
        ``chunks=None`` the values are written too).
    chunks : int, optional
        Samples per HDF5 chunk along ``time``: the variables are created empty and
        resizable with ``time`` (a stream). ``None``: contiguous, written at once.

    Returns
    -------
    list of str
        The variable names, in the order created.
    """
    names = []
    for name, arr in data.items():
        v = variable(name)  # an unknown name is an error, never an empty unit
        a = np.asarray(arr)
        if a.ndim != len(v.dims):
            raise ValueError(f"variable {name!r}: {a.ndim}-D array, expected dims {v.dims}")
        for dim, size in zip(v.dims[1:], a.shape[1:], strict=True):
            if dim not in f.dimensions:
                f.dimensions[dim] = size
            elif f.dimensions[dim].size != size:
                raise ValueError(
                    f"variable {name!r}: dimension {dim!r} has size {size}, "
                    f"but {f.dimensions[dim].size} in an earlier variable"
                )
        if chunks is None:
            var = f.create_variable(name, v.dims, data=a)
        else:
            var = f.create_variable(name, v.dims, dtype=a.dtype, chunks=(chunks, *a.shape[1:]))
        var.attrs["units"] = v.units
        var.attrs["long_name"] = v.long_name
        names.append(name)
    return names


def write_coordinates(f, result) -> None:
    """Write the ``time`` and ``robot`` coordinates and :func:`result_attrs`' global
    attributes into an open ``h5netcdf.File`` (the last step of both writers).

    Parameters
    ----------
    f : h5netcdf.File
        Open for writing, its variables written.
    result : Result
        The run.
    """
    if "robot" not in f.dimensions:
        f.dimensions["robot"] = result.n_robots
    coords = {"time": np.asarray(result.time, dtype=float), "robot": np.arange(result.n_robots)}
    for name, values in coords.items():
        var = f.create_variable(name, (name,), data=values)
        for k, v in COORD_ATTRS[name].items():
            var.attrs[k] = v
    for k, v in result_attrs(result).items():
        f.attrs[k] = v


def save_result(result, path) -> Path:
    """Write a :class:`pvfc.sim.result.Result` as NetCDF-4 (``h5netcdf``), atomically.

    The file holds the variables with their units (SI, rad) and long names, the
    ``time`` and ``robot`` coordinates, the resolved scenario and the
    :data:`DIGEST_ATTR` content digest: what :func:`to_dataset` holds, written through
    h5netcdf directly (xarray's import and first dataset cost ~1 s of a
    ``pvfc run``; issue 15). ``xarray.open_dataset`` and :func:`load_result` read it.

    Parameters
    ----------
    result : Result
        The run.
    path : str or os.PathLike
        The file to write (usually ``result.nc``); replaced only once written in full.

    Returns
    -------
    Path
        ``path``.
    """
    import h5netcdf  # start-up time: imported by the writers only

    path = Path(path)
    src = result.extra.get("file") if isinstance(result.extra, dict) else None
    if src is not None and getattr(result.data, "path", None) == Path(src):
        # streamed (pvfc.io.stream): the file is the result; a copy is that file
        if Path(src).resolve() == path.resolve():
            return path
        import shutil

        with atomic_path(path) as tmp:
            shutil.copyfile(src, tmp)
        return path
    with atomic_path(path) as tmp, h5netcdf.File(tmp, "w") as f:
        f.dimensions["time"] = len(result.time)
        define_variables(f, result.data)
        write_coordinates(f, result)
    return path


def load_result(path, *, geometry: bool = True):
    """A :class:`pvfc.sim.result.Result` from a file written by :meth:`Result.save`.

    Everything is read into memory before this returns (a later write to the same path
    cannot change it). ``result.extra`` holds ``scenario_text`` (the attribute as
    stored) and ``digest_ok``: ``True``/``False`` whether the file's
    ``content_sha256`` matches its content, ``None`` for a file without one.

    Parameters
    ----------
    path : str or path-like
        The ``RESULT.nc`` file.
    geometry : bool
        Rebuild the robots' parameters and the attachment points from the scenario
        (``result.robots``, ``result.attachments``; the figures need them). ``False``
        leaves them empty and imports no JAX (``pvfc validate RESULT.nc``).

    Returns
    -------
    Result

    Raises
    ------
    ScenarioError
        Not a readable pvfc result: not found, not NetCDF-4/HDF5, ``time`` or a
        variable missing or of the wrong shape, no samples, a ``scenario`` attribute
        that is not valid scenario YAML, a ``status`` or ``diverged_at`` of the wrong
        kind.
    """
    import xarray as xr  # start-up time: xarray costs ~0.4 s to import

    where = quote(str(path))
    try:
        path = Path(path)
        found = path.is_file()
    except (ValueError, OSError):
        found = False
    if not found:
        raise ScenarioError(f"result file not found: {where}")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds.load()
            data = {str(k): np.asarray(v.values) for k, v in ds.data_vars.items()}
            dims = {str(k): tuple(str(d) for d in v.dims) for k, v in ds.data_vars.items()}
            time = np.asarray(ds["time"].values) if "time" in ds.variables else None
            attrs = dict(ds.attrs)
    except Exception as e:  # h5py and xarray raise many kinds for a foreign file
        raise ScenarioError(
            f"{where}: not a pvfc result file ({type(e).__name__}: {clip(str(e), 200)})"
        ) from None
    if time is None:
        raise ScenarioError(f"{where}: no 'time' coordinate (not a pvfc result file)")
    if time.ndim != 1 or time.dtype.kind not in "fiu":
        raise ScenarioError(f"{where}: 'time' must be a 1-D numeric array")
    if len(time) == 0:
        raise ScenarioError(f"{where}: the result has no samples")
    # the registry's variables: the required ones must be there, the optional ones
    # (estimates) may be; each present one must have its dims and one value per sample
    required = {v.name: v.dims for v in REGISTRY if not v.optional}
    present = {v.name: v.dims for v in REGISTRY if v.name in data}
    missing = [k for k in required if k not in data]
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise ScenarioError(f"{where}: variables missing: {', '.join(missing[:5])}{more}")
    for k, want in present.items():
        a = data[k]
        if dims[k] != want or a.dtype.kind not in "fiu" or a.shape[0] != len(time):
            raise ScenarioError(
                f"{where}: variable {k!r} must be numeric over {want} with one value per "
                f"sample, got dims {dims[k]}, shape {a.shape}, dtype {a.dtype}"
            )
    text = attrs.get("scenario")
    if text is None:
        raise ScenarioError(f"{where}: no embedded scenario (not written by pvfc)")
    if not isinstance(text, str):
        raise ScenarioError(
            f"{where}: the 'scenario' attribute must be text, got {type(text).__name__}"
        )
    raw = parse_yaml(text, f"{where} (scenario attribute)")
    if not isinstance(raw, dict):
        raise ScenarioError(f"{where}: the embedded scenario is not a mapping")
    try:
        scenario = validate(raw)
    except ScenarioError as e:
        raise ScenarioError(f"{where}: embedded scenario: {e}") from None
    if data["robot_x"].shape[1:] != (n_robots(scenario),):
        raise ScenarioError(
            f"{where}: the arrays hold {data['robot_x'].shape[1:]} robots, its scenario "
            f"{n_robots(scenario)}"
        )
    for k, want in present.items():
        if want == ("time", "robot") and data[k].shape != data["robot_x"].shape:
            raise ScenarioError(f"{where}: variable {k!r} has shape {data[k].shape}")
    status = attrs.get("status", "ok")
    if status not in ("ok", "diverged"):
        raise ScenarioError(
            f"{where}: attribute 'status' must be 'ok' or 'diverged', got {quote(status)}"
        )
    da = attrs.get("diverged_at", np.nan)
    if isinstance(da, np.ndarray) and da.size == 1:
        da = da.reshape(()).item()
    if isinstance(da, bool | np.bool_) or not isinstance(da, int | float | np.number):
        raise ScenarioError(f"{where}: attribute 'diverged_at' must be a number, got {quote(da)}")
    da = float(da)
    reason = attrs.get("reason", "")
    reason = reason if isinstance(reason, str) else str(reason)
    robots, attachments = _geometry(scenario) if geometry else ([], None)
    digest = attrs.get(DIGEST_ATTR)
    ok = None
    if digest is not None:
        da_or_none = None if math.isnan(da) else da
        ok = str(digest) == content_digest(time, data, text, status, da_or_none, reason or None)
    return Result(
        time=time,
        data=data,
        scenario=scenario,
        status=str(status),
        diverged_at=None if math.isnan(da) else da,
        reason=reason or None,
        created=str(attrs.get("created", "")),
        robots=robots,
        attachments=attachments,
        extra={"scenario_text": text, "digest_ok": ok},
    )


def _geometry(scenario):
    """The robots' parameters and the attachment points, rebuilt from the scenario."""
    # start-up time: the builders import JAX (~2 s), which reading a file's scenario
    # (`pvfc validate RESULT.nc`) does not need
    from pvfc.scenarios.build import build_payload, build_robots

    try:
        robots = [dataclasses.asdict(r) for r in build_robots(scenario)]
        attachments = np.asarray(build_payload(scenario).attachments, dtype=float)
    except ValueError:
        return [], None
    return robots, attachments


def differences(old, new) -> list[str]:
    """How a re-run ``new`` differs from the result ``old`` it was run from.

    Compared: whether ``old``'s file still matches its ``content_sha256`` (a change
    of any array, attribute of the status or the embedded scenario after writing),
    the status, ``diverged_at``, the time axis and every variable (names, dtype, shape
    and bytes, bit for bit).

    Parameters
    ----------
    old : Result
        The result read from a file (:func:`load_result`; its ``extra["digest_ok"]`` is
        used).
    new : Result
        The re-run of ``old``'s scenario.

    Returns
    -------
    list of str
        One line per difference; empty when the re-run reproduced the file.
    """
    out = []
    if old.extra.get("digest_ok") is False:
        out.append("the file was changed after pvfc wrote it (content_sha256 does not match)")
    if old.status != new.status:
        out.append(f"status {old.status} → {new.status}")
    if old.diverged_at != new.diverged_at:
        out.append(f"diverged_at {old.diverged_at} → {new.diverged_at}")
    pairs = [("time", np.asarray(old.time), np.asarray(new.time))]
    for k in sorted(set(old.data) | set(new.data)):
        if k not in new.data:
            out.append(f"{k}: only in the file")
        elif k not in old.data:
            out.append(f"{k}: missing from the file")
        else:
            pairs.append((k, np.asarray(old.data[k]), np.asarray(new.data[k])))
    for k, a, b in pairs:
        if a.dtype != b.dtype or a.shape != b.shape:
            out.append(f"{k}: {a.dtype}{list(a.shape)} → {b.dtype}{list(b.shape)}")
        elif a.tobytes() != b.tobytes():
            if a.dtype.kind == "f":
                n = int(np.sum(~((a == b) | (np.isnan(a) & np.isnan(b)))))
                what = f"{n} of {a.size} values differ" if n else "the bits of NaN values differ"
            else:
                what = "values differ"
            out.append(f"{k}: {what}")
    return out
