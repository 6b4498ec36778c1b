"""Reading result files back: :func:`load_result` and the re-run's :func:`differences`.

The writer is :mod:`pvfc.sim.result_file` (what a file holds needs the variable
registry only, so :meth:`Result.save` writes without importing this layer); reading
validates the embedded scenario (:mod:`pvfc.scenarios.load`), which is why the reader
sits above the scenarios layer. :func:`load_result` reads a file it did not write as an
input error, never a crash: missing variables, a foreign or damaged file, a bad
``scenario`` attribute; it checks the file's ``content_sha256``
(:func:`pvfc.sim.result_file.content_digest`).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from pvfc.safeio.render import clip, quote
from pvfc.scenarios.load import ScenarioError, parse_yaml, validate
from pvfc.scenarios.schema import n_robots
from pvfc.sim.result import Result
from pvfc.sim.result_file import DIGEST_ATTR, content_digest
from pvfc.sim.variables import REGISTRY

__all__ = ["check_integrity", "differences", "load_result"]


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
        _check_declared_size(path, where)  # a small file may declare huge arrays
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds.load()
            data = {str(k): np.asarray(v.values) for k, v in ds.data_vars.items()}
            dims = {str(k): tuple(str(d) for d in v.dims) for k, v in ds.data_vars.items()}
            time = np.asarray(ds["time"].values) if "time" in ds.variables else None
            coords = {str(k): np.asarray(v.values) for k, v in ds.coords.items()}
            attrs = dict(ds.attrs)
    except ScenarioError:
        raise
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
        ok = str(digest) == content_digest(time, data, text, status, da_or_none, reason or None,
                                           coords=coords, attrs=attrs)  # fmt: skip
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


def _check_declared_size(path: Path, where: str) -> None:
    """Refuse a file whose variables, as declared, exceed the memory a run may use
    (:func:`pvfc.scenarios.limits.memory_limit`), before any of them is read (xarray
    would read a dimension coordinate whole to index it)."""
    import h5py  # start-up: with the reader only

    from pvfc.scenarios.limits import memory_limit

    # h5py, not h5netcdf: a damaged file makes h5netcdf's half-built File print an
    # "Exception ignored" traceback from its finaliser
    shapes: list = []
    with h5py.File(path, "r") as f:
        f.visititems(lambda _name, obj: shapes.append((obj.shape, obj.dtype.itemsize))
                     if isinstance(obj, h5py.Dataset) else None)  # fmt: skip
    need = float(sum(float(np.prod(s or (), dtype=float)) * size for s, size in shapes))
    limit = memory_limit()
    if need > limit:
        raise ScenarioError(
            f"{where}: its arrays are declared at {need / 2**30:.3g} GB, more than the "
            f"{limit / 2**30:.3g} GB limit (half the machine's memory, or PVFC_MAX_MEMORY)"
        )


def check_integrity(result, where) -> None:
    """Refuse a result whose file does not carry a matching ``content_sha256``
    (``pvfc validate RESULT.nc``).

    Parameters
    ----------
    result : Result
        Read by :func:`load_result`.
    where : str or path-like
        The file, for the message.

    Raises
    ------
    ScenarioError
        No digest, or one that does not match the file's content.
    """
    ok = result.extra.get("digest_ok")
    if ok is not True:
        why = "has no content_sha256" if ok is None else "does not match its content_sha256"
        raise ScenarioError(f"{quote(str(where))} {why}: changed after pvfc wrote it")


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
    of any array, coordinate, attribute or the embedded scenario after writing; a
    missing digest is a difference too),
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
    elif old.extra.get("digest_ok") is None:  # removed with an edit, or never pvfc's
        out.append("the file has no content_sha256 (changed after pvfc wrote it, or not pvfc's)")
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
