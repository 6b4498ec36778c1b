"""Atomic file writes: a temporary name in the same folder, then ``os.replace``."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def temp_beside(path: Path, tag: str = "tmp") -> str:
    """A new empty file beside ``path`` (``.STEM.XXXX.TAG.EXT``), with the permissions
    of an ordinary file: the temporary name that :func:`atomic_path` (and a result file
    streamed over a whole run, :mod:`pvfc.io.stream`) renames onto ``path``.

    Parameters
    ----------
    path : Path
        The final file; its folder must exist.
    tag : str
        Marks the temporary name (before the real extension).

    Returns
    -------
    str
        The temporary file's path.
    """
    # keep the real extension last: writers such as ffmpeg choose the format by it
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.stem}.", suffix=f".{tag}{path.suffix}", dir=path.parent
    )
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file ordinary permissions
    return tmp


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left untouched, so
    an interrupted write never leaves a partial file under the final name.

    Parameters
    ----------
    path : str or os.PathLike
        The final file; its parent folders are created.

    Yields
    ------
    str
        The temporary file's path (same folder, same extension) to write to.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_beside(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` as UTF-8, atomically (:func:`atomic_path`).

    Parameters
    ----------
    path : str or os.PathLike
        The file to (over)write; its parent folders are created.
    text : str
        The whole content.
    """
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (one owned by another user counts):
    the owner test of abandoned temporary files (staging folders, a batch's shared
    files).

    Parameters
    ----------
    pid : int
        A process id.

    Returns
    -------
    bool
    """
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # PermissionError: exists, owned by someone else
        return True
    return True
