"""Result folders written as one set: all of a run's files, or none of them.

A run writes ``result.nc``, ``summary.json`` and its figures. Written one by one into
the final folder, two runs into one ``--out`` could leave the files of both, and a run
killed half-way a folder that looks finished. :class:`OutputSet` instead

1. checks the destination before anything is computed (:meth:`OutputSet.prepare`): a
   file in the way, a folder that cannot be written, a NUL in the name, too little free
   space for the estimated output, an input of the command inside it, and any file that
   pvfc did not write or that changed since (never deleted: the call fails, naming
   them);
2. lets the run write every file into a temporary sibling folder
   (``.NAME.pvfc-tmp.HOST.PID.RANDOM``, :attr:`OutputSet.staging`);
3. puts that folder in place in one step (:meth:`OutputSet.commit`): a rename onto an
   absent or empty destination, else an atomic exchange (Linux ``renameat2``; elsewhere
   two renames) after which the previous set is deleted.

Ownership is recorded, not guessed from names: every set carries a manifest
(:data:`MANIFEST`: each file's path, size and SHA-256, written with the set), and a
folder is replaced only when every file in it is listed there, unchanged
(:func:`unowned_entries`). A file pvfc adds later to a set's folder (``pvfc plot``'s
figures, an export beside ``result.nc``) is added to its manifest (:func:`record`).

Single files (``--out FILE``, ``--json FILE``) are checked the same way before any work
by :func:`check_file`, folders written into file by file by :func:`check_folder`.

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
import hashlib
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

from pvfc.safeio.atomic import pid_alive, write_text
from pvfc.safeio.places import (
    OutputError,
    _checked_text,
    _contains,
    _need_space,
    _writable_folder,
    check_file,
    check_folder,
)
from pvfc.safeio.render import quote

__all__ = [
    "MANIFEST",
    "OutputError",
    "OutputSet",
    "check_file",
    "check_folder",
    "clean_stale",
    "file_sha256",
    "finite_or_none",
    "foreign_files",
    "read_manifest",
    "record",
    "safe_component",
    "summary_json",
    "unowned_entries",
    "write_manifest",
]

#: age after which a staging folder of another host counts as abandoned (s)
STALE_AGE_S = 24 * 3600
#: the manifest of a set: every file pvfc wrote into the folder, its size and SHA-256
MANIFEST = ".pvfc-manifest.json"
#: most entries of a destination examined (a larger folder is refused as not a set)
MAX_ENTRIES = 10_000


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


def file_sha256(path: os.PathLike | str) -> str:
    """The SHA-256 of a file's bytes (hex), read in 1 MiB blocks.

    Parameters
    ----------
    path : str or path-like
        A regular file.

    Returns
    -------
    str
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(2**20), b""):
            h.update(block)
    return h.hexdigest()


def _files_under(folder: Path) -> list[str]:
    """Relative paths of the regular files under ``folder`` (the manifest left out)."""
    out = []
    for dirpath, _dirs, files in os.walk(folder):
        for name in files:
            rel = os.path.relpath(os.path.join(dirpath, name), folder)
            if rel != MANIFEST:
                out.append(rel.replace(os.sep, "/"))
    return sorted(out)


def _entry(path: Path) -> dict:
    return {"size": os.stat(path).st_size, "sha256": file_sha256(path)}


def write_manifest(folder: os.PathLike | str) -> dict:
    """Write ``folder``'s :data:`MANIFEST`: every file under it (sub-folders included),
    its size and SHA-256, so that a later write into the same place can tell pvfc's
    files from the user's.

    Parameters
    ----------
    folder : str or path-like
        A set's staging folder, complete.

    Returns
    -------
    dict
        The manifest's ``files``: relative path (``/``-separated) to size and digest.
    """
    folder = Path(folder)
    files = {rel: _entry(folder / rel) for rel in _files_under(folder)}
    write_text(folder / MANIFEST, json.dumps({"pvfc_manifest": 1, "files": files}, indent=1))
    return files


def read_manifest(folder: os.PathLike | str) -> dict | None:
    """The ``files`` of ``folder``'s :data:`MANIFEST`, or ``None`` where it has none
    (or one that is not a manifest: damaged, edited, a symlink).

    Parameters
    ----------
    folder : str or path-like
        A folder.

    Returns
    -------
    dict or None
    """
    p = Path(folder) / MANIFEST
    try:
        if p.is_symlink() or not p.is_file() or p.stat().st_size > 64 * 2**20:
            return None
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("pvfc_manifest") != 1:
        return None
    files = doc.get("files")
    if not isinstance(files, dict):
        return None
    ok = all(
        isinstance(v, dict) and isinstance(v.get("size"), int) and isinstance(v.get("sha256"), str)
        for v in files.values()
    )
    return files if ok else None


def record(folder: os.PathLike | str, paths: Iterable[os.PathLike | str]) -> None:
    """Add files pvfc just wrote into an existing set's folder to its manifest (nothing
    where ``folder`` holds no set: a folder of the user's stays the user's).

    Parameters
    ----------
    folder : str or path-like
        The folder written into.
    paths : iterable of str or path-like
        The files written (those outside ``folder`` are ignored).
    """
    folder = Path(os.path.realpath(folder))
    files = read_manifest(folder)
    if files is None:
        return
    for p in paths:
        rp = Path(os.path.realpath(p))
        if folder in rp.parents and rp.is_file():
            files[rp.relative_to(folder).as_posix()] = _entry(rp)
    write_text(folder / MANIFEST, json.dumps({"pvfc_manifest": 1, "files": files}, indent=1))


def foreign_files(folder: os.PathLike | str, names: Iterable[str]) -> list[str]:
    """Those of ``names`` that exist in ``folder`` and are not pvfc's (not listed in
    its :data:`MANIFEST` with their present size and SHA-256, or not a regular file):
    files a command writing these names into the folder would replace.

    Parameters
    ----------
    folder : str or path-like
        The folder written into.
    names : iterable of str
        The files' names in it.

    Returns
    -------
    list of str
        In the order of ``names``; empty when each may be written.
    """
    folder = Path(folder)
    files = read_manifest(folder) if folder.is_dir() else None
    bad = []
    for name in names:
        p = folder / name
        if not os.path.lexists(p):
            continue
        entry = (files or {}).get(name)
        if p.is_symlink() or not p.is_file() or entry is None:
            bad.append(name)
        elif p.stat().st_size != entry["size"] or file_sha256(p) != entry["sha256"]:
            bad.append(f"{name} (changed)")
    return bad


def unowned_entries(folder: Path) -> list[str]:
    """Entries of ``folder`` that pvfc did not write, or that changed since it did.

    An entry is pvfc's when :data:`MANIFEST` lists it with its present size and
    SHA-256; anything else (a file it does not list, a changed file, a symlink, a
    FIFO, an empty sub-folder it did not make, a damaged manifest) is the user's. The
    name of a file says nothing: ``fig_vacation.png`` is the user's unless listed.

    Parameters
    ----------
    folder : Path
        An existing folder.

    Returns
    -------
    list of str
        Relative paths (a sub-folder with ``/``, a changed file with `` (changed)``),
        sorted; empty when the folder may be replaced.
    """
    files = read_manifest(folder) or {}
    owned_dirs = {str(Path(rel).parent) for rel in files}
    owned_dirs |= {str(p) for rel in owned_dirs for p in Path(rel).parents}
    bad: list[str] = []
    seen = 0

    def walk(d: Path, rel: str) -> None:
        nonlocal seen
        with os.scandir(d) as it:
            for e in it:
                seen += 1
                if seen > MAX_ENTRIES:
                    raise OutputError(
                        f"{quote(str(folder))} holds more than {MAX_ENTRIES} entries; "
                        "not a pvfc result folder"
                    )
                r = f"{rel}{e.name}"
                if r == MANIFEST and files:
                    continue
                if e.is_symlink():
                    bad.append(r)
                elif e.is_dir():
                    if r not in owned_dirs:
                        bad.append(r + "/")
                    else:
                        walk(Path(e.path), r + "/")
                elif not e.is_file() or r not in files:
                    bad.append(r)
                elif e.stat().st_size != files[r]["size"] or file_sha256(e.path) != files[r]["sha256"]:
                    bad.append(f"{r} (changed)")

    walk(folder, "")
    return sorted(bad)


def _unowned(final: Path, rerun_of) -> list[str]:
    """:func:`unowned_entries`, a re-run's own result file allowed to have changed."""
    bad = unowned_entries(final)
    if rerun_of is not None and _contains(final, rerun_of):
        own = Path(os.path.realpath(rerun_of)).relative_to(final).as_posix()
        bad = [b for b in bad if b != f"{own} (changed)"]
    return bad


def _listed(bad: list[str]) -> str:
    more = f" and {len(bad) - 5} more" if len(bad) > 5 else ""
    return ", ".join(quote(b) for b in bad[:5]) + more


def _stage_name(name: str) -> str:
    """The destination's name in its staging siblings' names: a long name is cut and
    tagged with its digest, so that a 240-character ``--out`` still leaves room."""
    if len(name) <= 60:
        return name
    return f"{name[:48]}~{hashlib.sha256(os.fsencode(name)).hexdigest()[:10]}"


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
            prefix = f".{_stage_name(name)}.{kind}."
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
    """

    def __init__(self, final: Path, shown: Path, staging: Path, created: list[Path]):
        self.final = final
        self.shown = shown
        self.staging = staging
        self._created = created
        self.committed = False
        self.rerun_of: os.PathLike | str | None = None

    @classmethod
    def prepare(
        cls,
        destination: os.PathLike | str,
        *,
        inputs: Iterable[os.PathLike | str] = (),
        need_bytes: int = 0,
        rerun_of: os.PathLike | str | None = None,
    ) -> OutputSet:
        """Check ``destination`` and create the staging folder beside it.

        Parameters
        ----------
        destination
            The result folder (``--out``).
        inputs
            The command's input files: none may lie inside the destination, which the
            set replaces as a whole.
        need_bytes
            The set's estimated size (bytes): refused when its device has less free.
        rerun_of
            The result file a re-run reads (``pvfc run RESULT.nc``): when it lies in the
            destination it may have changed since pvfc wrote it (a re-run compares it
            and replaces it only when reproduced, or with ``--force``).

        Raises
        ------
        OutputError
            Naming the problem: a NUL in the name, a file where the folder should be, a
            folder that cannot be written or replaced, an input inside it, too little
            space, files that pvfc did not write or that changed since
            (:func:`unowned_entries`).
        """
        shown = Path(destination)
        text = _checked_text(destination, "--out")
        final = Path(os.path.realpath(text))  # through symlinks: write where they point
        if final.parent == final:
            raise OutputError(f"--out {shown}: the root folder cannot be a result folder")
        cwd = Path(os.path.realpath(os.getcwd()))
        if final == cwd or final in cwd.parents:
            raise OutputError(
                f"--out {shown} is the current folder or contains it; a result folder is "
                "replaced as a whole: choose a new or empty sub-folder"
            )
        for i in inputs:
            if _contains(final, i):
                raise OutputError(
                    f"--out {shown} holds {quote(os.fspath(i))}, an input of this command, "
                    "which the new set would replace: choose another --out"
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
            bad = _unowned(final, rerun_of)
            if bad:
                raise OutputError(
                    f"--out {shown} holds files that pvfc did not write or that changed "
                    f"since ({_listed(bad)}); a result folder is replaced as a whole: "
                    "move them or choose another --out"
                )
        created: list[Path] = []
        parent = final.parent
        missing = []
        while not parent.exists():
            missing.append(parent)
            parent = parent.parent
        if not parent.is_dir():
            raise OutputError(f"--out {shown}: {parent} is not a folder")
        if not _writable_folder(parent):  # read-only, or no permission: before the space
            raise OutputError(f"--out {shown}: cannot write into {parent}")
        _need_space(parent, need_bytes, str(shown), "--out")
        try:
            for p in reversed(missing):
                p.mkdir()
                created.append(p)
            if not _writable_folder(final.parent):
                raise OutputError(f"--out {shown}: cannot write into {final.parent}")
            clean_stale(final.parent, final.name)
            staging = Path(
                tempfile.mkdtemp(
                    prefix=f".{_stage_name(final.name)}.pvfc-tmp.{_host()}.{os.getpid()}.",
                    dir=final.parent,
                )
            )
        except OSError as e:
            _remove_created(created)
            raise OutputError(f"--out {shown}: cannot create it ({e.strerror or e})") from None
        except OutputError:
            _remove_created(created)
            raise
        oset = cls(final, shown, staging, created)
        oset.rerun_of = rerun_of
        return oset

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
        write_manifest(self.staging)  # last: it lists every file of the set
        final = self.final
        try:
            os.rename(self.staging, final)  # absent or empty: one rename
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                raise
            bad = _unowned(final, self.rerun_of)
            if bad:
                raise OutputError(
                    f"--out {self.shown}: {_listed(bad)} appeared during the run; "
                    f"nothing replaced, the new results are in {self.staging}"
                ) from None
            old = self.staging
            if not _exchange(self.staging, final):
                old = Path(
                    tempfile.mkdtemp(
                        prefix=f".{_stage_name(final.name)}.pvfc-old.{_host()}.{os.getpid()}.",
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
