"""What a result file holds, and its writer: a :class:`~pvfc.sim.result.Result` as a
self-describing NetCDF-4 file (h5netcdf) or an ``xarray.Dataset``, written atomically.

The encoding needs the variable registry (:data:`pvfc.sim.variables.REGISTRY`: dims,
units, long names) and the bottom floor (:mod:`pvfc.safeio`), nothing above this
layer, so :meth:`Result.save` and :meth:`Result.to_xarray` call it without an upward
import; reading a file back validates its embedded scenario, which is the scenarios
layer's business, so the reader is :func:`pvfc.io.netcdf.load_result` (layer ``io``).

Every file carries ``content_sha256``, a digest of its embedded scenario text, status,
arrays, coordinates and attributes (:func:`content_digest`): a re-run from the file (``pvfc run RESULT.nc``)
tells a file changed after it was written from one its scenario reproduces.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

from pvfc.safeio import safe_yaml
from pvfc.safeio.atomic import atomic_path
from pvfc.sim.variables import variable
from pvfc.version import __version__

__all__ = [
    "COORD_ATTRS",
    "DIGEST_ATTR",
    "content_digest",
    "define_variables",
    "embedded_scenario",
    "result_attrs",
    "save_result",
    "to_dataset",
    "write_coordinates",
]

#: NetCDF attribute holding :func:`content_digest`
DIGEST_ATTR = "content_sha256"
#: the coordinates' attributes, in both writers (:func:`to_dataset`, :func:`write_coordinates`)
COORD_ATTRS = {
    "time": {"units": "s", "long_name": "sample instant"},
    "robot": {"long_name": "robot index"},
}


#: global attributes :func:`content_digest` hashes as its own fields (not again with the rest)
_OWN_ATTRS = ("scenario", "status", "diverged_at", "reason", DIGEST_ATTR)


def _attr_text(value) -> str:
    """An attribute's value as text that does not depend on how NetCDF returns it
    (``str``, NumPy scalar or array; an ``int`` written is an ``int64`` read)."""
    if isinstance(value, bytes):
        value = value.decode("utf-8", "surrogateescape")
    if isinstance(value, str):
        return "s:" + value
    a = np.asarray(value)
    if a.dtype.kind in "USO":
        return "s:" + "|".join(str(x) for x in a.ravel())
    if a.dtype.kind in "biu":
        return f"i{list(a.shape)}:" + ",".join(str(int(x)) for x in a.ravel())
    if a.dtype.kind == "f":
        return f"f{list(a.shape)}:" + ",".join(repr(float(x)) for x in a.ravel())
    return f"{a.dtype.str}:{a.tobytes().hex()}"


def content_digest(
    time, data: dict, scenario_text: str, status: str, diverged_at, reason,
    coords: dict | None = None, attrs: dict | None = None,
) -> str:  # fmt: skip
    """SHA-256 of what a result file asserts: scenario text, status, time, every
    variable, every coordinate and every global attribute.

    NaN payload bits are normalised (one NaN), so that the digest does not depend on
    how a NaN was produced or stored. A file's meaning depends on all of it: the
    ``robot`` coordinate says which column is which robot, an added coordinate or
    attribute is something a reader may act on; only the digest attribute itself is
    left out.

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
    coords : dict of str to array, optional
        The coordinates other than ``time`` (a pvfc file: ``robot``).
    attrs : dict, optional
        The global attributes (those above and the digest's own are skipped).

    Returns
    -------
    str
        The hexadecimal SHA-256 digest (64 characters).
    """
    h = hashlib.sha256()
    h.update(b"pvfc-result-2\0")
    stopped = diverged_at is not None and math.isfinite(float(diverged_at))
    da = repr(float(diverged_at)) if stopped else ""
    for text in (scenario_text, str(status), da, str(reason or "")):
        _framed(h, text.encode("utf-8", "surrogatepass"))
    # one variable at a time: ``data`` may read each from a file (a streamed result)
    named = [("", "time", time)] + [("", k, None) for k in sorted(data)]
    named += [("coord:", k, v) for k, v in sorted((coords or {}).items()) if k != "time"]
    for prefix, name, values in named:
        a = np.ascontiguousarray(data[name] if values is None else values)
        if a.dtype.kind == "f":
            a = np.where(np.isnan(a), np.nan, a).astype(a.dtype)
        head = f"{prefix}{name}|{a.dtype.str}|{a.shape}".encode()
        h.update(len(head).to_bytes(8, "little") + head + a.tobytes())
    for k in sorted(str(k) for k in (attrs or {})):
        if k not in _OWN_ATTRS:
            _framed(h, f"attr:{k}={_attr_text(attrs[k])}".encode("utf-8", "surrogatepass"))
    return h.hexdigest()


def _framed(h, b: bytes) -> None:
    """``b`` into the digest ``h`` after its length (8 bytes, little-endian), so that
    no two sequences of fields hash alike."""
    h.update(len(b).to_bytes(8, "little") + b)


def to_dataset(result):
    """An ``xarray.Dataset`` of a :class:`Result`: units and long names from the
    variable registry (an unknown name is an error), the resolved scenario, the status
    and the content digest as attributes.

    Parameters
    ----------
    result : Result
        The run.

    Returns
    -------
    xarray.Dataset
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


def embedded_scenario(scenario) -> str:
    """The resolved scenario as the YAML text a result file embeds (what
    :func:`pvfc.scenarios.load.scenario_yaml` gives: its JSON-mode dump, by
    :func:`pvfc.safeio.safe_yaml.dump`).

    Parameters
    ----------
    scenario : Scenario
        The validated scenario (any pydantic model: ``model_dump(mode="json")``).

    Returns
    -------
    str
    """
    return safe_yaml.dump(scenario.model_dump(mode="json"))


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
    text = embedded_scenario(result.scenario)
    attrs = {
        "scenario": text,
        "pvfc_version": __version__,
        "seed": int(getattr(result.scenario, "seed", 0)),
        "created": result.created,
        "status": result.status,
        "diverged_at": np.nan if result.diverged_at is None else float(result.diverged_at),
        "reason": result.reason or "",
    }
    attrs[DIGEST_ATTR] = content_digest(
        result.time, result.data, text, result.status, result.diverged_at, result.reason,
        coords={"robot": np.arange(result.n_robots)}, attrs=attrs,
    )  # fmt: skip
    return attrs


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
    ``pvfc run``; issue 15). ``xarray.open_dataset`` and :func:`pvfc.io.netcdf.load_result` read it.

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
