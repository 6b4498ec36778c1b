"""Animation of a run: robots with wheels, heading and castor, the payload, joint
forces as arrows, the desired contour and a clock. GIF (Pillow) or MP4 (imageio-ffmpeg)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np

from pvfc.viz.figures import contour_xy
from pvfc.viz.frames import frame_indices, write_video
from pvfc.viz.style import new_figure, plt


def _robot_params(result):
    """The robots' geometry the result carries (``Result.robots``)."""
    if not result.robots:
        raise ValueError("the result carries no robot parameters (Result.robots is empty)")
    return [SimpleNamespace(**r) for r in result.robots]


def _payload_outline(result):
    if result.attachments is None:
        raise ValueError("the result carries no attachment points (Result.attachments)")
    a = np.asarray(result.attachments)
    if len(a) == 2:
        return a
    ang = np.arctan2(a[:, 1] - a[:, 1].mean(), a[:, 0] - a[:, 0].mean())
    a = a[np.argsort(ang)]
    return np.vstack([a, a[:1]])


def _rot(t):
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s], [s, c]])


def animate(
    result,
    path,
    fps: int = 20,
    speedup: float = 4.0,
    max_frames: int | None = None,
    dpi: int = 80,
    force_scale: float | None = None,
) -> Path:
    """Render ``result`` to ``path`` (``.gif`` or ``.mp4``), written atomically.

    Parameters
    ----------
    result
        The :class:`~pvfc.sim.result.Result` (at least 2 samples).
    path
        Target file; its suffix ``.gif`` or ``.mp4`` picks the format.
    fps
        Frames per second of the video.
    speedup
        Simulated seconds per video second.
    max_frames
        Cap on the number of frames (e.g. for a quick preview).
    dpi
        Resolution of the rendered frames (dots per inch).
    force_scale
        Arrow length per newton of joint force (m/N); by default the largest force of
        the run is drawn 0.3 m long.

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in (".gif", ".mp4"):
        raise ValueError(f"animation path must end in .gif or .mp4, got {path.name!r}")
    d, t = result.data, result.time
    if len(t) < 2:
        raise ValueError("the result has fewer than 2 samples: nothing to animate")
    idx = frame_indices(t, fps, speedup, max_frames)
    if force_scale is None:
        fmax = np.nanmax(np.hypot(d["force_x"], d["force_y"]))
        force_scale = 0.3 / fmax if np.isfinite(fmax) and fmax > 0 else 0.0
    robots = _robot_params(result)
    outline = _payload_outline(result)
    cxy = contour_xy(result.scenario)
    allx = np.concatenate([d["robot_x"].ravel(), d["object_x"], cxy[:, 0]])
    ally = np.concatenate([d["robot_y"].ravel(), d["object_y"], cxy[:, 1]])
    pad = 0.4
    lim = (
        np.nanmin(allx) - pad,
        np.nanmax(allx) + pad,
        np.nanmin(ally) - pad,
        np.nanmax(ally) + pad,
    )
    fig, ax = new_figure(figsize=(6, 6), constrained_layout=False)
    frames = []
    for k in idx:
        ax.clear()
        ax.plot(cxy[:, 0], cxy[:, 1], "k--", lw=0.8)
        ax.plot(d["object_x"][: k + 1], d["object_y"][: k + 1], color="C0", lw=1)
        phi = d["object_phi"][k]
        xo = np.array([d["object_x"][k], d["object_y"][k]])
        pts = xo + outline @ _rot(phi).T
        ax.plot(pts[:, 0], pts[:, 1], color="saddlebrown", lw=4, solid_capstyle="round")
        for i, p in enumerate(robots):
            th = d["robot_theta"][k, i]
            Q = np.array([d["robot_x"][k, i], d["robot_y"][k, i]])
            f = np.array([-np.sin(th), np.cos(th)])
            g = np.array([np.cos(th), np.sin(th)])
            body = np.array(
                [
                    Q + 0.2 * f + 0.2 * g,
                    Q + 0.2 * f - 0.2 * g,
                    Q - 0.2 * f - 0.2 * g,
                    Q - 0.2 * f + 0.2 * g,
                ]
            )
            ax.fill(body[:, 0], body[:, 1], color=f"C{i + 1}", alpha=0.35)
            for side in (1, -1):
                w = Q + side * p.b * g
                ax.plot(*np.stack([w - p.r_w * f, w + p.r_w * f]).T, color="k", lw=3)
            ax.annotate(
                "", xy=Q + 0.25 * f, xytext=Q, arrowprops={"arrowstyle": "->", "color": "k"}
            )
            be = d["robot_beta"][k, i]
            S = Q - p.L * f
            C = S + p.d * (-np.cos(be) * f + np.sin(be) * g)
            ax.plot(*np.stack([S, C]).T, color="gray", lw=2)
            ax.plot(*C, "o", color="gray", ms=3)
            J = Q - p.h * f
            ax.plot(*J, "ko", ms=4)
            F = np.array([d["force_x"][k, i], d["force_y"][k, i]])
            if np.all(np.isfinite(F)) and np.linalg.norm(F) > 1e-9:
                ax.annotate(
                    "",
                    xy=J + force_scale * F,
                    xytext=J,
                    arrowprops={"arrowstyle": "->", "color": "red"},
                )
        ax.set_xlim(lim[0], lim[1])
        ax.set_ylim(lim[2], lim[3])
        ax.set_aspect("equal")
        ax.set_title(f"{result.scenario.name}   t = {t[k]:6.2f} s", parse_math=False)
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()
        frames.append(buf)
    plt.close(fig)
    return write_video(path, frames, fps)
