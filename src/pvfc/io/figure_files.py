"""A result file's figures and animation written to files: ``pvfc plot`` and
``pvfc animate`` as library functions.

Both read the ``RESULT.nc`` first, check every option and the target folder before
drawing, and raise :class:`~pvfc.scenarios.load.ScenarioError` (the input: a file, an
option) or :class:`~pvfc.io.output.OutputError` (the target), naming the option, the
value and what is allowed.
"""

from __future__ import annotations

import contextlib
import math
import os
from pathlib import Path

from pvfc.io.folder import writable_folder
from pvfc.io.netcdf import load_result
from pvfc.io.output import OutputError, check_file, check_folder, foreign_files, record
from pvfc.runtime import configure
from pvfc.safeio.render import quote
from pvfc.scenarios.load import ScenarioError
from pvfc.viz.frames import frame_indices

#: the renderers of :func:`animate_file`
RENDERERS = ("matplotlib", "mujoco")
#: most frames of an animation without an explicit ``--max-frames`` (each frame is held
#: as an image of about 1 MB until the video is written, and drawn in about 40 ms)
MAX_FRAMES = 1000

__all__ = ["MAX_FRAMES", "RENDERERS", "animate_file", "check_animation", "plot_file"]


def plot_file(result, out=None) -> list[Path]:
    """Draw the paper's figures of a result file (:meth:`pvfc.sim.result.Result.plot`).

    Parameters
    ----------
    result : str or path-like
        The ``RESULT.nc``.
    out : str or path-like, optional
        The folder for the figures (created if missing; default: the result's folder).

    Returns
    -------
    list of Path
        The figures written.

    Raises
    ------
    ScenarioError
        An unreadable result file, or one with a single sample.
    OutputError
        The folder cannot be created or written.
    """
    result = Path(result)
    folder = check_folder(out if out is not None else result.parent, inputs=[result])
    res = load_result(result)
    if len(res.time) < 2:
        raise ScenarioError(f"{result}: one sample only; nothing to draw")
    from pvfc.viz.figures import paper_figure_names  # start-up: matplotlib once drawing

    names = paper_figure_names(res)
    theirs = foreign_files(folder, names)
    if theirs:  # a figure of the same name that pvfc did not write is the user's
        raise OutputError(
            f"--out {quote(str(folder))} holds {', '.join(map(quote, theirs))}, not written "
            "by pvfc (or changed since), which the figures would replace: move them or "
            "choose another --out"
        )
    made = not os.path.lexists(folder)
    new = [n for n in names if not os.path.lexists(folder / n)]
    writable_folder(folder)
    try:
        paths = res.plot(folder)
    except OSError as e:  # a full disk: the figures drawn so far and the folder made go
        for p in [*(folder / n for n in new), *([folder] if made else [])]:
            with contextlib.suppress(OSError):
                p.rmdir() if p == folder else p.unlink()
        raise OutputError(f"--out {folder}: cannot write the figures ({e.strerror or e})") from None
    written = [Path(p) for p in paths.values()]
    record(folder, written)  # a set's folder: the figures are pvfc's too
    return written


def check_animation(
    out, fps: int = 20, speedup: float = 4.0, max_frames: int | None = None,
    renderer: str = "matplotlib",
) -> None:  # fmt: skip
    """Refuse, before anything is read, the options of an animation that cannot be made.

    Parameters
    ----------
    out : str or path-like
        The target ``.gif`` or ``.mp4``.
    fps : int
        Frames per second (1 to 120).
    speedup : float
        Simulated seconds per video second (finite, > 0).
    max_frames : int, optional
        A cap on the frame count (≥ 1).
    renderer : str
        One of :data:`RENDERERS`.

    Raises
    ------
    ScenarioError
        Naming the option, the value and what is allowed.
    OutputError
        ``out`` cannot be a new file (:func:`pvfc.io.output.check_file`).
    """
    out = Path(out)
    if renderer not in RENDERERS:
        raise ScenarioError(f"--renderer must be matplotlib or mujoco, got {quote(renderer)}")
    if not 1 <= fps <= 120:
        raise ScenarioError(f"--fps must be an integer from 1 to 120, got {fps}")
    if not (math.isfinite(speedup) and speedup > 0):
        raise ScenarioError(f"--speedup must be a finite number > 0, got {speedup}")
    if max_frames is not None and max_frames < 1:
        raise ScenarioError(f"--max-frames must be ≥ 1, got {max_frames}")
    check_file(out, suffixes=(".gif", ".mp4"))


def animate_file(
    result, out, *, fps: int = 20, speedup: float = 4.0, max_frames: int | None = None,
    renderer: str = "matplotlib",
) -> tuple[Path, str | None]:  # fmt: skip
    """Animate a result file (robots, castors, payload, joint forces, contour, clock).

    Parameters
    ----------
    result : str or path-like
        The ``RESULT.nc``.
    out : str or path-like
        The target ``.gif`` or ``.mp4`` (written atomically; its folder created).
    fps : int
        Frames per second (1 to 120).
    speedup : float
        Simulated seconds per video second.
    max_frames : int, optional
        A cap on the frame count.
    renderer : str
        ``"matplotlib"`` (:func:`pvfc.viz.animation.animate`) or ``"mujoco"``
        (:func:`pvfc.viz.mujoco_render.render_mujoco`, MuJoCo's offscreen renderer;
        where it cannot start, the matplotlib animation is drawn instead).

    Returns
    -------
    (Path, str or None)
        The file written, and why MuJoCo's renderer could not be used (``None`` when
        the renderer asked for drew it).

    Raises
    ------
    ScenarioError
        An invalid option (:func:`check_animation`), an unreadable result file, or one
        with a single sample.
    OutputError
        The target cannot be written.
    """
    out = Path(out)
    check_animation(out, fps, speedup, max_frames, renderer)
    check_file(out, suffixes=(".gif", ".mp4"), inputs=[result])
    res = load_result(result)
    if len(res.time) < 2:
        raise ScenarioError(f"{result}: one sample only; nothing to animate")
    n = len(frame_indices(res.time, fps, speedup, max_frames))
    if max_frames is None and n > MAX_FRAMES:
        raise ScenarioError(
            f"--speedup {speedup:g} at --fps {fps} makes {n} frames of this "
            f"{float(res.time[-1] - res.time[0]):g} s result (about {n} MB held and "
            f"{n / 25:.0f} s to draw); at most {MAX_FRAMES} unless --max-frames is given: "
            "raise --speedup, lower --fps, or give --max-frames"
        )
    # the space for the frames (about 16 kB each, GIF or MP4) before drawing
    check_file(out, suffixes=(".gif", ".mp4"), inputs=[result], need_bytes=n * 2**14)
    writable_folder(out.parent)
    kw = dict(fps=fps, speedup=speedup, max_frames=max_frames)
    fallback = None
    try:
        if renderer == "mujoco":
            # start-up: MuJoCo's renderer loads only when asked for
            from pvfc.viz.mujoco_render import RendererUnavailableError, render_mujoco

            try:
                configure()
                render_mujoco(res, out, **kw)
                record(out.parent, [out])
                return out, None
            except RendererUnavailableError as e:
                fallback = str(e)
        res.animate(out, **kw)
    except OSError as e:
        raise OutputError(f"--out {out}: cannot write it ({e.strerror or e})") from None
    record(out.parent, [out])
    return out, fallback
