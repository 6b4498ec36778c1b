"""Result folders written as one set: all of a run's files, or none of them.

A run writes ``result.nc``, ``summary.json`` and its figures. Written one by one into
the final folder, two runs into one ``--out`` could leave the files of both, and a run
killed half-way a folder that looks finished. :class:`OutputSet` instead

1. checks the destination before anything is computed (:meth:`OutputSet.prepare`): a
   file in the way, a folder that cannot be written, a NUL in the name, files that are
   not a pvfc result (never deleted: the call fails, naming them);
2. lets the run write every file into a temporary sibling folder
   (``.NAME.pvfc-tmp.HOST.PID.RANDOM``, :attr:`OutputSet.staging`);
3. puts that folder in place in one step (:meth:`OutputSet.commit`): a rename onto an
   absent or empty destination, else an atomic exchange (Linux ``renameat2``; elsewhere
   two renames) after which the previous set is deleted.

So the destination always holds one complete set or none. A staging folder left by a
killed run is removed by the next run into the same destination once its writer is
dead (same host) or it is older than :data:`STALE_AGE_S` (written from another host).

:func:`summary_json` writes a summary as standard JSON: non-finite numbers become
``null`` (JSON has no NaN or Infinity; JavaScript's ``JSON.parse`` refuses them).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fnmatch
import json
import math
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from pvfc.safeio.atomic import pid_alive

#: age after which a staging folder of another host counts as abandoned (s)
STALE_AGE_S = 24 * 3600
#: file names a result folder may hold (anything else is the user's and is kept)
SET_FILES = ("result.nc", "summary.json", "compare.json", "fig_*.png", "compare_*.png")
_TMP_FILE = ".*.tmp*"  # safeio.atomic's temporary files


class OutputError(ValueError):
    """The destination cannot take a result set; the message says why."""


def _host() -> str:
    return (
        "".join(c if c.isalnum() or c == "-" else "_" for c in socket.gethostname())[:40] or "host"
    )


def safe_component(name: str, default: str = "scenario", limit: int = 80) -> str:
    """``name`` as one harmless path component: letters, digits, ``.``, ``_``, ``-``.

    Other characters (``/``, ``\\``, NUL, spaces, …) become ``_``; leading and trailing
    dots and underscores are dropped (no ``..``, no hidden name); empty becomes
    ``default``.

    Parameters
    ----------
    name
        E.g. a scenario's ``name``, which comes from a file the user may not have
        written.
    default
        The component for a name with nothing usable.
    limit
        Longest component (characters).
    """
    out = []
    for c in name[: 4 * limit]:
        out.append(c if (c.isalnum() and c.isprintable()) or c in "._-" else "_")
    text = "".join(out)
    while "__" in text:
        text = text.replace("__", "_")
    text = text.strip("._")[:limit].strip("._")
    return text or default


def _is_set_file(name: str) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in (*SET_FILES, _TMP_FILE))


def foreign_entries(folder: Path, subfolders: Iterable[str] = ()) -> list[str]:
    """Entries of ``folder`` that are not part of a pvfc result set.

    Parameters
    ----------
    folder
        An existing folder.
    subfolders
        Names of sub-folders a set may hold (``pvfc compare --run``: one per
        controller), themselves holding only set files.
    """
    allowed_dirs = set(subfolders)
    bad = []
    with os.scandir(folder) as it:
        for e in it:
            if e.is_symlink():
                bad.append(e.name)
            elif e.is_dir():
                if e.name not in allowed_dirs or foreign_entries(Path(e.path)):
                    bad.append(e.name + "/")
            elif not (e.is_file() and _is_set_file(e.name)):
                bad.append(e.name)
    return sorted(bad)


def _writable_folder(p: Path) -> bool:
    return os.access(p, os.W_OK | os.X_OK)


def clean_stale(parent: Path, name: str) -> list[Path]:
    """Remove the abandoned staging folders of destination ``parent / name``.

    Parameters
    ----------
    parent : Path
        The folder that holds the destination and its staging siblings.
    name : str
        The destination folder's name.

    Returns
    -------
    list of Path
        What was removed.
    """
    removed = []
    host, now = _host(), time.time()
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return removed
    for e in entries:
        for kind in ("pvfc-tmp", "pvfc-old"):
            prefix = f".{name}.{kind}."
            if not e.name.startswith(prefix):
                continue
            parts = e.name[len(prefix) :].split(".")
            try:
                e_host, pid = parts[0], int(parts[1])
                age = now - e.stat(follow_symlinks=False).st_mtime
            except (IndexError, ValueError, OSError):
                continue
            dead = (e_host == host and not pid_alive(pid)) or (
                e_host != host and age > STALE_AGE_S
            )
            if not (dead and e.is_dir(follow_symlinks=False)):
                continue
            kept = Path(e.path) / "set"
            if kind == "pvfc-old" and kept.is_dir() and not (parent / name).exists():
                # killed between the two renames of a non-atomic exchange: restore
                with contextlib.suppress(OSError):
                    os.rename(kept, parent / name)
            shutil.rmtree(e.path, ignore_errors=True)
            removed.append(Path(e.path))
    return removed


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); ``False`` where
    the system or the file system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    r = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    if r == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


class OutputSet:
    """A result folder written as a whole (see the module docstring).

    Use :meth:`prepare` before the work, write into :attr:`staging`, then
    :meth:`commit`; :meth:`discard` (or leaving the ``with`` block by an exception)
    removes the staging folder and any parent folders :meth:`prepare` created.

    Parameters
    ----------
    final : Path
        The destination, symlinks resolved (where the set is put).
    shown : Path
        The destination as given (``--out``), for messages.
    staging : Path
        The temporary sibling folder the run writes into.
    created : list of Path
        Parent folders :meth:`prepare` created (removed again by :meth:`discard`).
    subfolders : iterable of str
        Sub-folder names the set itself writes (see :func:`foreign_entries`).
    """

    def __init__(self, final: Path, shown: Path, staging: Path, created: list[Path], subfolders):
        self.final = final
        self.shown = shown
        self.staging = staging
        self._created = created
        self._subfolders = tuple(subfolders)
        self.committed = False

    @classmethod
    def prepare(cls, destination: os.PathLike | str, subfolders: Iterable[str] = ()) -> OutputSet:
        """Check ``destination`` and create the staging folder beside it.

        Parameters
        ----------
        destination
            The result folder (``--out``).
        subfolders
            Sub-folder names the set itself writes (see :func:`foreign_entries`).

        Raises
        ------
        OutputError
            Naming the problem: a NUL in the name, a file where the folder should be, a
            folder that cannot be written or replaced, files that are not a pvfc result.
        """
        shown = Path(destination)
        text = os.fspath(destination)
        if "\0" in text:
            raise OutputError("--out contains a NUL character")
        if not text.strip():
            raise OutputError("--out is empty")
        final = Path(os.path.realpath(text))  # through symlinks: write where they point
        if final.parent == final:
            raise OutputError(f"--out {shown}: the root folder cannot be a result folder")
        cwd = Path(os.path.realpath(os.getcwd()))
        if final == cwd or final in cwd.parents:
            raise OutputError(
                f"--out {shown} is the current folder or contains it; a result folder is "
                "replaced as a whole: choose a new or empty sub-folder"
            )
        try:
            st = os.stat(final)
        except FileNotFoundError:
            st = None
        except OSError as e:
            raise OutputError(f"--out {shown}: {e.strerror}") from None
        if st is not None:
            if not final.is_dir():
                raise OutputError(f"--out {shown} exists and is not a folder")
            if os.path.ismount(final):
                raise OutputError(f"--out {shown} is a mount point; use a folder inside it")
            if not _writable_folder(final):
                raise OutputError(f"--out {shown}: the folder is not writable")
            bad = foreign_entries(final, subfolders)
            if bad:
                more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
                raise OutputError(
                    f"--out {shown} holds files that are not part of a pvfc result "
                    f"({', '.join(bad[:5])}{more}); a result folder is replaced as a "
                    "whole: move them or choose another --out"
                )
        created: list[Path] = []
        parent = final.parent
        missing = []
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        if not parent.is_dir():
            raise OutputError(f"--out {shown}: {parent} is not a folder")
        try:
            for p in reversed(missing):
                p.mkdir()
                created.append(p)
            if not _writable_folder(final.parent):
                raise OutputError(f"--out {shown}: cannot write into {final.parent}")
            clean_stale(final.parent, final.name)
            staging = Path(
                tempfile.mkdtemp(
                    prefix=f".{final.name}.pvfc-tmp.{_host()}.{os.getpid()}.",
                    dir=final.parent,
                )
            )
        except OSError as e:
            _remove_created(created)
            raise OutputError(f"--out {shown}: cannot create it ({e.strerror or e})") from None
        except OutputError:
            _remove_created(created)
            raise
        return cls(final, shown, staging, created, subfolders)

    def commit(self) -> Path:
        """Put the staged set in place of the destination (one step; see the module
        docstring) and delete the previous set.

        Raises
        ------
        OutputError
            Files that are not a pvfc result appeared in the destination meanwhile (the
            new set stays in :attr:`staging`, named in the message).
        """
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(self.staging, 0o777 & ~umask)  # mkdtemp makes 0700
        final = self.final
        try:
            os.rename(self.staging, final)  # absent or empty: one rename
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
            bad = foreign_entries(final, self._subfolders)
            if bad:
                raise OutputError(
                    f"--out {self.shown}: {', '.join(bad[:5])} appeared during the run; "
                    f"nothing replaced, the new results are in {self.staging}"
                ) from None
            old = self.staging
            if not _exchange(self.staging, final):
                old = Path(
                    tempfile.mkdtemp(
                        prefix=f".{final.name}.pvfc-old.{_host()}.{os.getpid()}.",
                        dir=final.parent,
                    )
                )
                os.rename(final, old / "set")
                os.rename(self.staging, final)
            shutil.rmtree(old, ignore_errors=True)
        self.committed = True
        return final

    def discard(self) -> None:
        """Remove the staging folder and the parent folders :meth:`prepare` created."""
        if not self.committed:
            shutil.rmtree(self.staging, ignore_errors=True)
            _remove_created(self._created)

    def __enter__(self) -> OutputSet:
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is not None:
            self.discard()


def _remove_created(created: list[Path]) -> None:
    for p in reversed(created):
        with contextlib.suppress(OSError):
            p.rmdir()  # only if still empty


def finite_or_none(obj: Any) -> Any:
    """``obj`` with every NaN and ±inf replaced by ``None`` (recursively; NumPy scalars
    and arrays become Python numbers and lists).

    Parameters
    ----------
    obj : Any
        A float, dict, list, tuple, NumPy scalar or array, or anything else (returned
        as is).

    Returns
    -------
    Any
        The same structure, JSON-safe: lists for sequences and arrays, ``None`` for
        non-finite numbers.
    """
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [finite_or_none(v) for v in obj]
    if hasattr(obj, "tolist") and callable(obj.tolist):  # NumPy scalar or array
        return finite_or_none(obj.tolist())
    return obj


def summary_json(summary: dict) -> str:
    """``summary`` as standard JSON text: a non-finite number is written ``null``.

    A metric is ``null`` where the run gives it no finite value: after a divergence the
    internal-force or orientation statistics can be infinite or NaN, and a drift is
    undefined for a zero initial energy.

    Parameters
    ----------
    summary : dict
        A run's summary metrics (SI units, rad), possibly holding NumPy values.

    Returns
    -------
    str
        Indented JSON text ending in a newline.
    """
    return json.dumps(finite_or_none(summary), indent=2, allow_nan=False) + "\n"
