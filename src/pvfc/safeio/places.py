"""Output places checked before any work: one check for every command that writes.

:func:`check_file` (a single output file: ``--out FILE.gif``, ``--json``, ``tune
--out``) and :func:`check_folder` (a folder written file by file: ``pvfc plot``'s
figures, a study) refuse, before anything is computed and without creating anything,
a place the output cannot go: a NUL or empty name, a folder where a file should be
(or the other way round), a device or FIFO, one of the command's own inputs, a folder
above it that cannot be written, and a device with less free space than the output's
estimate. Result folders written as a set use the same pieces
(:class:`pvfc.io.output.OutputSet`). The layer is the bottom one so that the library
functions of every layer (``scenarios.export``, ``analysis.tune``) check their own
output first.
"""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

from pvfc.safeio.render import quote

__all__ = [
    "SPACE_MARGIN",
    "OutputError",
    "check_file",
    "check_folder",
    "why_not_written",
    "written",
]

#: room kept free beyond an output's estimate (bytes): metadata, the figures' files
SPACE_MARGIN = 16 * 2**20


class OutputError(ValueError):
    """An output place cannot take the output; the message says why."""


def _writable_folder(p: Path) -> bool:
    return os.access(p, os.W_OK | os.X_OK)


def _nearest_existing(p: Path) -> Path:
    while not os.path.lexists(p) and p.parent != p:
        p = p.parent
    return p


def _need_space(where: Path, need_bytes: int, shown: str, option: str) -> None:
    """Refuse when the file system of ``where`` has less free space than the output's
    estimate (``need_bytes``) plus :data:`SPACE_MARGIN`."""
    if need_bytes <= 0:
        return
    try:
        free = shutil.disk_usage(where).free
    except OSError:
        return  # no figure to compare with: the write itself reports a full disk
    if free < need_bytes + SPACE_MARGIN:
        raise OutputError(
            f"{option} {shown}: the output needs about {_mb(need_bytes)} (and "
            f"{_mb(SPACE_MARGIN)} to spare); {_mb(free)} is free on that device"
        )


def _mb(n: float) -> str:
    if n < 2**20:
        return f"{n / 2**10:.0f} kB"
    return f"{n / 2**20:.0f} MB" if n < 2**30 else f"{n / 2**30:.1f} GB"


def _contains(folder: Path, path: os.PathLike | str) -> bool:
    try:
        p = Path(os.path.realpath(path))
    except (OSError, ValueError):
        return False
    return p == folder or folder in p.parents


def _checked_text(path: os.PathLike | str, option: str) -> str:
    text = os.fspath(path)
    if "\0" in text:
        raise OutputError(f"{option} contains a NUL character")
    if not text.strip():
        raise OutputError(f"{option} is empty")
    return text


def check_file(
    path: os.PathLike | str,
    option: str = "--out",
    *,
    suffixes: Iterable[str] = (),
    inputs: Iterable[os.PathLike | str] = (),
    need_bytes: int = 0,
) -> Path:
    """Check a single output file's place before any work (nothing is created).

    Parameters
    ----------
    path : str or path-like
        The file to write (atomically: a temporary sibling, then a rename).
    option : str
        The option that named it, for messages.
    suffixes : iterable of str
        Allowed endings (``".gif"``); empty: any.
    inputs : iterable of str or path-like
        The command's inputs (a name that is no file, a preset's, is skipped): the
        output may not be one of them.
    need_bytes : int
        The output's estimated size (refused when the device has less free space).

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        A NUL or empty name, a wrong ending, a folder or a non-regular file (a device,
        a FIFO) in its place, an input of the command, a folder above it that is not a
        folder or cannot be written, too little space.
    """
    text = _checked_text(path, option)
    p = Path(text)
    shown = quote(text)
    sfx = tuple(s.lower() for s in suffixes)
    if p.is_dir():
        want = f" ending in {' or '.join(sfx)}" if sfx else ""
        raise OutputError(f"{option} {shown} is a folder; give a file name{want}")
    if sfx and p.suffix.lower() not in sfx:
        raise OutputError(f"{option} must end in {' or '.join(sfx)}, got {quote(p.name)}")
    if os.path.lexists(p) and not (p.is_file() or p.is_symlink()):
        raise OutputError(f"{option} {shown} exists and is not a regular file")
    real = Path(os.path.realpath(text))
    for i in inputs:  # a preset's name among them is no file: nothing to replace
        if os.path.lexists(i) and _contains(real, i):
            raise OutputError(
                f"{option} {shown} is {quote(os.fspath(i))}, an input of this command; "
                "choose another name"
            )
    anc = _nearest_existing(real.parent)
    if not anc.is_dir():
        raise OutputError(f"{option} {shown}: {quote(str(anc))} is not a folder")
    if not _writable_folder(anc):
        raise OutputError(f"{option} {shown}: cannot write into {quote(str(anc))}")
    _need_space(anc, need_bytes, shown, option)
    return p


def check_folder(
    folder: os.PathLike | str,
    option: str = "--out",
    *,
    inputs: Iterable[os.PathLike | str] = (),
    need_bytes: int = 0,
) -> Path:
    """Check a folder that files are written into one by one (the figures of ``pvfc
    plot``, a study's folder) before any work; nothing is created.

    Parameters
    ----------
    folder : str or path-like
        The folder (created when missing, by the writer).
    option : str
        The option that named it, for messages.
    inputs : iterable of str or path-like
        The command's inputs: the folder may be the one holding them, but may not be
        one of them.
    need_bytes : int
        The output's estimated size.

    Returns
    -------
    Path
        ``folder``.

    Raises
    ------
    OutputError
        A NUL or empty name, a file in its place, a folder that cannot be written or
        created, too little space.
    """
    text = _checked_text(folder, option)
    p, shown = Path(text), quote(text)
    real = Path(os.path.realpath(text))
    for i in inputs:
        if Path(os.path.realpath(i)) == real:
            raise OutputError(f"{option} {shown} is {quote(os.fspath(i))}, an input")
    if os.path.lexists(p) and not p.is_dir():
        raise OutputError(f"{option} {shown} exists and is not a folder")
    anc = _nearest_existing(real)
    if not anc.is_dir():
        raise OutputError(f"{option} {shown}: {quote(str(anc))} is not a folder")
    if not _writable_folder(anc):
        raise OutputError(f"{option} {shown}: the folder is not writable")
    _need_space(anc, need_bytes, shown, option)
    return p


@contextlib.contextmanager
def written(path: os.PathLike | str, option: str = "--out"):
    """Within the block, a failed write of ``path`` (a full disk, a folder made
    read-only meanwhile) is an :class:`OutputError` naming ``option``, the place and the
    system's reason, so that every command reports it as exit 2, in one line.

    Parameters
    ----------
    path : str or path-like
        The output the block writes (an atomic write leaves nothing under its name).
    option : str
        The option that named it.

    Raises
    ------
    OutputError
        From any ``OSError`` in the block.
    """
    try:
        yield
    except OSError as e:
        raise OutputError(
            f"{option} {quote(os.fspath(path))}: cannot write it ({why_not_written(e)}); "
            "nothing was written"
        ) from None


def why_not_written(e: OSError) -> str:
    """A failed write's reason in a few words (``No space left on device``): the
    system's text for its ``errno``, also where h5py puts the number inside a long
    HDF5 message of its own.

    Parameters
    ----------
    e : OSError
        The error.

    Returns
    -------
    str
    """
    import re

    num = e.errno
    if num is None:
        m = re.search(r"errno = ([0-9]{1,4})", str(e))
        num = int(m.group(1)) if m else None
    if num:
        return os.strerror(num)
    return e.strerror or quote(str(e), 200)
