"""What the two animation renderers share: which samples become frames, and writing
the frames as a GIF or an MP4, atomically (:mod:`pvfc.viz.animation`,
:mod:`pvfc.viz.mujoco_render`)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from pvfc.safeio.atomic import atomic_path


def frame_indices(time: np.ndarray, fps: int, speedup: float, max_frames: int | None):
    """Sample indices of the frames: one every ``speedup / fps`` simulated seconds.

    Parameters
    ----------
    time : (T,) ndarray
        The result's sample times (s), uniform, at least 2.
    fps : int
        Frames per second of the video.
    speedup : float
        Simulated seconds per video second.
    max_frames : int, optional
        Cap on the number of frames.

    Returns
    -------
    ndarray of int
    """
    dt = float(time[1] - time[0])
    idx = np.arange(0, len(time), max(1, round(speedup / (fps * dt))))
    return idx if max_frames is None else idx[:max_frames]


def write_video(path: Path, frames: list, fps: int) -> Path:
    """Write RGB ``frames`` to ``path``: a looping GIF, or an H.264 MP4 (even sizes).

    Parameters
    ----------
    path : Path
        Target ``.gif`` or ``.mp4``; replaced only once written in full.
    frames : list of (H, W, 3) uint8 arrays
        The frames.
    fps : int
        Frames per second.

    Returns
    -------
    Path
        ``path``.
    """
    import imageio.v2 as imageio  # start-up time: only an animation needs it

    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".gif":
            # encoded in memory, written by this process: a full disk is one OSError here
            # (Pillow's writer, left open by it, raised again from its finaliser)
            data = imageio.mimsave("<bytes>", frames, format="GIF", duration=1.0 / fps, loop=0)
            with open(tmp, "wb") as f:
                f.write(data)
        else:
            h, w = frames[0].shape[:2]
            frames = [f[: h - h % 2, : w - w % 2] for f in frames]
            imageio.mimsave(
                tmp, frames, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=1
            )
            _check_mp4(tmp)
    return path


def _check_mp4(path: str) -> None:
    """Raise ``OSError`` when ffmpeg left ``path`` unfinished: it reports a full disk
    on its own output and exits, and imageio returns as if the video were written (an
    empty or truncated file, no ``moov`` index at its end)."""
    import errno
    import shutil

    size = os.path.getsize(path)
    with open(path, "rb") as f:
        f.seek(max(0, size - 2**22))
        tail = f.read()
    if b"moov" not in tail:
        full = shutil.disk_usage(os.path.dirname(os.path.abspath(path))).free < 2**20
        raise OSError(errno.ENOSPC if full else errno.EIO,
                      "No space left on device" if full else "ffmpeg did not finish the video")

