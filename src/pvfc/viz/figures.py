"""The paper's figures, drawn from a :class:`Result` (Figs. 5–7)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pvfc.viz.style import new_figure, save


def contour_xy(scenario, n: int = 400) -> np.ndarray:
    """Points of the field's target contour for plotting: circle, ellipse, path (the
    spline), line (±2 m about its point), point (the goal), figure eight (the curve
    ``q_d(s)``); obstacles: their field's
    (:func:`obstacle_outlines` draws the obstacles).

    Parameters
    ----------
    scenario : Scenario
        The validated scenario whose ``field`` is drawn.
    n : int
        Number of points (the point field gives one).

    Returns
    -------
    (n, 2) ndarray
        Points of the contour (m), world frame; (1, 2) for a point field.
    """
    f = scenario.field
    if f.type == "obstacles":
        f = f.field
    if f.type in ("path", "line", "point"):
        return _contour_of_spec(f, n)
    s = np.linspace(0, 2 * np.pi, n)
    c = np.asarray(f.center)
    if f.type == "circle":
        return c + f.radius * np.stack([np.cos(s), np.sin(s)], axis=1)
    a, b = f.semi_axes
    if f.type == "figure_eight":  # the lemniscate of Gerono in its own frame
        u, v = a * np.sin(s), b * np.sin(2 * s)
    else:  # the ellipse
        u, v = a * np.cos(s), b * np.sin(s)
    ca, sa = np.cos(f.angle), np.sin(f.angle)
    return c + np.stack([ca * u - sa * v, sa * u + ca * v], axis=1)


def _contour_of_spec(f, n: int) -> np.ndarray:
    """The path's spline, a stretch of the line, or the goal, (n, 2) or (1, 2)."""
    if f.type == "path":
        from pvfc.fields.paths import PathField  # start-up: JAX only for a path field

        return PathField(f.points, f.closed).polyline(n)
    if f.type == "line":
        t = np.array([np.cos(f.angle), np.sin(f.angle)])
        return np.asarray(f.point) + np.linspace(-2.0, 2.0, n)[:, None] * t
    return np.asarray(f.goal, dtype=float)[None]


def obstacle_outlines(scenario, n: int = 100) -> list[np.ndarray]:
    """Each obstacle's real (uninflated) boundary, (n + 1, 2) closed polygons.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario; only an ``obstacles`` field has outlines.
    n : int
        Points per outline before closing.

    Returns
    -------
    list of (n + 1, 2) ndarray
        One closed outline (m) per obstacle; empty without obstacles.
    """
    f = scenario.field
    if f.type != "obstacles":
        return []
    out = []
    for o in f.obstacles:
        axes = (o.radius, o.radius) if o.type == "circle" else getattr(
            o, "half_sizes", getattr(o, "semi_axes", None))  # fmt: skip
        from pvfc.fields.obstacles import Superquadric  # start-up: JAX only for obstacles

        q = Superquadric(o.center, axes, getattr(o, "angle", 0.0),
                         getattr(o, "exponent", 1))  # fmt: skip
        b = q.boundary(n, inflated=False)
        out.append(np.vstack([b, b[:1]]))
    return out


def _axes(ax):
    """``(fig or None, ax)``: a new figure unless the caller gives the axes."""
    if ax is None:
        return new_figure()
    return None, ax


def _finish(ax, xlabel, ylabel, title, fig, legend_loc="best"):
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(loc=legend_loc, fontsize=8)
    ax.set_title(title)
    return fig or ax.figure


def fig_trajectories(result, ax=None, label: str | None = None, desired: bool = True):
    """Fig. 5: the desired contour, the object centre and every robot's path.

    Parameters
    ----------
    result : Result
        The run.
    ax : matplotlib.axes.Axes, optional
        Draw there (for overlays); default a new figure.
    label : str, optional
        Label of the object's path; with a label the robots' paths are not drawn.
    desired : bool
        Also draw the desired contour.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = new_figure(figsize=(6.4, 6.0)) if ax is None else (None, ax)
    d = result.data
    if desired:
        cxy = contour_xy(result.scenario)
        if len(cxy) == 1:
            ax.plot(cxy[:, 0], cxy[:, 1], "k*", ms=10, label="goal")
        else:
            ax.plot(cxy[:, 0], cxy[:, 1], "k--", lw=1, label="desired contour")
        for k, b in enumerate(obstacle_outlines(result.scenario)):
            ax.fill(b[:, 0], b[:, 1], color="0.6", alpha=0.6, label="obstacle" if k == 0 else None)
    ax.plot(d["object_x"], d["object_y"], lw=1.8, label=label or "object centre")
    if label is None:
        est = "robot_x_est" in d and _differs(d["robot_x_est"], d["robot_x"], d["robot_y_est"],
                                               d["robot_y"])  # fmt: skip
        for i in range(result.n_robots):
            line = ax.plot(
                d["robot_x"][:, i], d["robot_y"][:, i], lw=0.9, alpha=0.8, label=f"robot {i + 1}"
            )[0]
            if est:
                ax.plot(
                    d["robot_x_est"][:, i], d["robot_y_est"][:, i], ":", lw=0.9,
                    color=line.get_color(), label=f"robot {i + 1}, dead-reckoned",
                )  # fmt: skip
        ax.plot(d["object_x"][0], d["object_y"][0], "ko", ms=4, label="start")
    ax.set_aspect("equal")
    return _finish(
        ax, "x (m)", "y (m)", f"{result.scenario.name}: trajectories", fig, "upper right"
    )


def _differs(xe, x, ye, y, tol: float = 1e-3) -> bool:
    """Whether the dead-reckoned paths are visibly apart from the true ones (m)."""
    return bool(np.nanmax(np.hypot(xe - x, ye - y)) > tol) if len(x) else False


def envelope(t: np.ndarray, y: np.ndarray, bins: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """The M4 reduction of a time series for drawing: in each of ``bins`` equal time
    intervals keep the first, last, smallest and largest sample, in time order.

    A line through these points covers the same pixels as the whole series in any plot
    at most ``bins`` pixels wide (Jugel et al., "M4: a visualization-oriented time
    series data aggregation", VLDB 2014). Noisy estimation errors of 30 000 samples are
    drawn from ~8 000 points this way: the estimates figure took 0.58 s, now 0.38 s.

    Parameters
    ----------
    t : (K,) ndarray
        Sample times, non-decreasing.
    y : (K,) ndarray
        Values; NaN samples are dropped.
    bins : int
        Time intervals (≥ the plot's width in pixels).

    Returns
    -------
    (t, y) : ndarrays
        A subsequence of the finite samples (the whole of them when short).
    """
    t, y = np.asarray(t, float), np.asarray(y, float)
    ok = np.isfinite(y)
    t, y = t[ok], y[ok]
    if len(t) <= 4 * bins or t[-1] <= t[0]:
        return t, y
    b = np.minimum(((t - t[0]) / (t[-1] - t[0]) * bins).astype(np.int64), bins - 1)
    starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
    ends = np.r_[starts[1:], len(t)] - 1
    order = np.argsort(y, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(y))
    lo = np.minimum.reduceat(rank, starts)
    hi = np.maximum.reduceat(rank, starts)
    keep = np.unique(np.concatenate([starts, ends, order[lo], order[hi]]))
    return t[keep], y[keep]


def fig_estimates(result, ax=None):
    """Estimation errors against time: each robot's dead-reckoned position and heading,
    its estimate of the object centre, the observer's ``φ̂̇`` error, and the internal
    force ``λ_I`` (raw and low-passed at 1 Hz) with its power spectrum over the run's
    second half: a squeeze is quasi-static (power below 1 Hz), chatter sits near the
    sampling's Nyquist frequency.

    Parameters
    ----------
    result : Result
        A run with the estimate variables (``robot_x_est``, ``object_x_est``, …).
    ax : None
        Unused (the figure has six panels of its own); for the figures' common signature.
    """
    d, t = result.data, result.time
    fig, axes = new_figure(2, 3, figsize=(15, 6.5))
    (a, b, f), (c, e, g) = axes
    for i in range(result.n_robots):
        lab = f"robot {i + 1}"
        dr = np.hypot(d["robot_x_est"][:, i] - d["robot_x"][:, i],
                      d["robot_y_est"][:, i] - d["robot_y"][:, i])  # fmt: skip
        a.plot(*envelope(t, dr), lw=1, label=lab)
        dth = np.angle(np.exp(1j * (d["robot_theta_est"][:, i] - d["robot_theta"][:, i])))
        b.plot(*envelope(t, dth), lw=1, label=lab)
        do = np.hypot(d["object_x_est"][:, i] - d["object_x"],
                      d["object_y_est"][:, i] - d["object_y"])  # fmt: skip
        c.plot(*envelope(t, do), lw=1, label=lab)
        err = d["phi_dot_est"][:, i] - d["object_omega"]
        e.plot(*envelope(t, err), lw=0.6, alpha=0.8, label=lab)
    _internal_force_panels(result, f, g)
    for ax_, yl, title in (
        (a, "m", "dead-reckoned position error"), (b, "rad", "dead-reckoned heading error"),
        (c, "m", "object-centre estimate error"), (e, "rad/s", "observer φ̂̇ − φ̇"),
    ):  # fmt: skip
        ax_.set_ylabel(yl)
        ax_.set_title(title, fontsize=10)
        ax_.grid(alpha=0.3)
        ax_.legend(fontsize=8)
    c.set_xlabel("t (s)")
    e.set_xlabel("t (s)")
    fig.suptitle(f"{result.scenario.name}: estimation errors")
    return fig


def _internal_force_panels(result, f, g) -> None:
    """``λ_I`` (pvfc.sim.metrics' squeeze projection) against time, raw and low-passed
    at 1 Hz (2nd-order Butterworth, zero phase), and its Welch spectrum (N²/Hz) over
    the second half of the run."""
    from scipy import signal  # start-up time: SciPy's signal only for this figure

    from pvfc.scenarios.build import build_payload  # start-up: JAX only for this panel
    from pvfc.sim.metrics import _internal_force  # start-up: as above

    d, t = result.data, np.asarray(result.time)
    lam = _internal_force(d, np.ones(len(t), bool), build_payload(result.scenario).attachments)
    fs = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    f.plot(*envelope(t, lam), lw=0.5, alpha=0.6, label="λ_I")
    if len(t) > 32 and fs > 2.0:
        sos = signal.butter(2, 1.0, fs=fs, output="sos")
        f.plot(t, signal.sosfiltfilt(sos, lam), lw=1.4, label="low-passed at 1 Hz")
        half = lam[len(lam) // 2 :]
        nu, P = signal.welch(half - half.mean(), fs=fs, nperseg=min(1024, len(half)))
        g.loglog(nu[1:], P[1:], lw=1)
        from matplotlib.ticker import FuncFormatter

        for axis in (g.xaxis, g.yaxis):  # plain tick labels (the saved texts are plain)
            axis.set_major_formatter(FuncFormatter(lambda x, _: f"{x:g}"))
    f.set_title("internal force λ_I (v_I = 0: chatter or squeeze)", fontsize=10)
    f.set_ylabel("N")
    f.set_xlabel("t (s)")
    f.legend(fontsize=8)
    g.set_title("λ_I power spectrum (second half)", fontsize=10)
    g.set_ylabel("N²/Hz")
    g.set_xlabel("Hz")
    for ax_ in (f, g):
        ax_.grid(alpha=0.3)


def fig_orientation(result, ax=None, label: str | None = None):
    """The φ figure: ``φ`` and ``φ_d`` against time.

    Parameters
    ----------
    result : Result
        The run.
    ax : matplotlib.axes.Axes, optional
        Draw there; default a new figure.
    label : str, optional
        Suffix of the legend entries (for overlays).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = _axes(ax)
    d, t = result.data, result.time
    ax.plot(t, d["phi_desired"], "k--", lw=1, label="φ_d" if label is None else f"φ_d ({label})")
    ax.plot(t, d["object_phi"], lw=1.4, label="φ" if label is None else f"φ ({label})")
    return _finish(ax, "t (s)", "rad", f"{result.scenario.name}: object orientation", fig)


def fig_energy(result, ax=None, label: str | None = None):
    """Each robot's virtual energy ``E_i`` against time.

    Parameters
    ----------
    result : Result
        The run.
    ax : matplotlib.axes.Axes, optional
        Draw there; default a new figure.
    label : str, optional
        Prefix of the legend entries (for overlays).

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = _axes(ax)
    d, t = result.data, result.time
    for i in range(result.n_robots):
        name = f"robot {i + 1}" if label is None else f"{label}, robot {i + 1}"
        ax.plot(t, d["energy"][:, i], lw=1.2, label=name)
    return _finish(ax, "t (s)", "E_i (J)", f"{result.scenario.name}: virtual energy", fig)


#: the paper figures' drawing times relative to one another (measured: the estimates
#: 0.42 s, each of the others 0.13-0.24 s), for :func:`share_figures`
FIGURE_COST = {"fig_estimates.png": 3.0}


def paper_figure_names(result) -> list[str]:
    """The file names :func:`paper_figures` draws for ``result``, in its order.

    Parameters
    ----------
    result : Result
        The run.

    Returns
    -------
    list of str
    """
    names = ["fig_trajectories.png", "fig_orientation.png", "fig_energy.png"]
    if "robot_x_est" in result.data and "object_x_est" in result.data:
        names.append("fig_estimates.png")
    return names


def share_figures(names, k: int, n: int) -> list[str]:
    """Share ``k`` of ``n`` (``0 <= k < n``): the figures split into ``n`` shares of about
    equal drawing time (:data:`FIGURE_COST`; the costliest first, each to the share with
    the least so far), so that ``n`` processes draw them side by side. The shares are a
    partition of ``names``, the same in every process.

    Parameters
    ----------
    names : sequence of str
        Figure file names.
    k, n : int
        Which share, of how many.

    Returns
    -------
    list of str
        Share ``k``, in the order of ``names``.
    """
    if not 0 <= k < n:
        raise ValueError(f"share k = {k} of n = {n}: need 0 <= k < n")
    load = [0.0] * n
    owner = {}
    for name in sorted(names, key=lambda m: -FIGURE_COST.get(m, 1.0)):  # stable: ties keep order
        j = min(range(n), key=lambda i: load[i])
        owner[name] = j
        load[j] += FIGURE_COST.get(name, 1.0)
    return [m for m in names if owner[m] == k]


def paper_figures(result, out_dir=None, only=None) -> dict:
    """The paper's three figures, and the estimation errors where the result has the
    estimates; saved as PNG under ``out_dir`` when given.

    Parameters
    ----------
    result : Result
        The run.
    out_dir : path or None
        Folder for the PNG files; ``None``: return the figures.
    only : collection of str, optional
        Draw only these of :func:`paper_figure_names` (a process's share,
        :func:`share_figures`); ``None``: all.

    Returns
    -------
    dict
        File name → path (saved) or figure (not saved).
    """
    draw = {
        "fig_trajectories.png": fig_trajectories,
        "fig_orientation.png": fig_orientation,
        "fig_energy.png": fig_energy,
        "fig_estimates.png": fig_estimates,
    }
    names = paper_figure_names(result)
    if only is not None:
        unknown = sorted(set(only) - set(draw))
        if unknown:
            raise ValueError(f"only: unknown figures {unknown}; the paper's are {sorted(draw)}")
        names = [m for m in names if m in set(only)]
    figs = {name: draw[name](result) for name in names}
    if out_dir is not None:
        out = Path(out_dir)
        paths = {}
        for name, fig in figs.items():
            save(fig, out / name)
            paths[name] = out / name
        return paths
    return figs


def compare_figures(results, labels, out_dir) -> dict:
    """Overlaid trajectories, orientations and energies of several results.

    Parameters
    ----------
    results : sequence of Result
        The runs (the first one's contour is drawn).
    labels : sequence of str
        One legend label per result.
    out_dir : str or path-like
        Folder for the ``compare_*.png`` files (plus ``compare_contact.png`` when some
        run has an external force).

    Returns
    -------
    dict
        File name → path written.
    """
    out = Path(out_dir)
    fig, ax = new_figure(figsize=(6.4, 6.0))
    for k, (r, lab) in enumerate(zip(results, labels, strict=True)):
        fig_trajectories(r, ax=ax, label=lab, desired=k == 0)
    paths = {"compare_trajectories.png": out / "compare_trajectories.png"}
    save(fig, paths["compare_trajectories.png"])
    fig, ax = new_figure()
    for r, lab in zip(results, labels, strict=True):
        fig_orientation(r, ax=ax, label=lab)
    paths["compare_orientation.png"] = out / "compare_orientation.png"
    save(fig, paths["compare_orientation.png"])
    fig, ax = new_figure()
    for r, lab in zip(results, labels, strict=True):
        fig_energy(r, ax=ax, label=lab)
    paths["compare_energy.png"] = out / "compare_energy.png"
    save(fig, paths["compare_energy.png"])
    if all("wrench_x" in r.data for r in results) and any(
        np.any(r.data["wrench_x"] != 0) or np.any(r.data["wrench_y"] != 0) for r in results
    ):
        paths["compare_contact.png"] = out / "compare_contact.png"
        save(fig_contact(results, labels), paths["compare_contact.png"])
    return paths


def fig_contact(results, labels, ax=None):
    """External force on the object and each controller's virtual energy minus the
    environment's work (constant for a passive controller) against time.

    Parameters
    ----------
    results : sequence of Result
        The runs (each with the ``wrench_*`` and ``env_work`` variables).
    labels : sequence of str
        One legend label per result.
    ax : optional
        Unused: the figure always has its own two panels.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, (a1, a2) = new_figure(2, 1, figsize=(7, 6), sharex=True)
    for r, lab in zip(results, labels, strict=True):
        d = r.data
        a1.plot(r.time, np.hypot(d["wrench_x"], d["wrench_y"]), lw=1.2, label=lab)
        a2.plot(r.time, d["energy"].sum(axis=1) - d["env_work"], lw=1.2, label=lab)
    a1.set_ylabel("|F_ext| (N)")
    a1.grid(alpha=0.3)
    a1.legend(fontsize=8)
    a1.set_title(f"{results[0].scenario.name}: contact force and passivity")
    a2.set_ylabel("Σ E_i − ∫F_ext·v (J)")
    a2.set_xlabel("t (s)")
    a2.grid(alpha=0.3)
    return fig
