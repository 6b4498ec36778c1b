"""A study's results for people: a summary table, a heat map, histograms.

For two grid keys the heat map shows a metric per cell with the diverged cells marked
and the boundary that MODEL.md §7's margins predict (each row's ``predicted_stable``)
drawn over them; the report lists the cells where prediction and simulation disagree.
For random keys: the fraction of runs that stayed stable, quantiles of the metrics and
Spearman rank correlations between each varied key and each metric (which parameters
matter most).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from pvfc.safeio.atomic import write_text
from pvfc.scenarios.load import ScenarioError
from pvfc.study.run import MANIFEST, _read_manifest, read_table

#: the metrics a report summarises (energy drift per robot as energy_drift_<i>)
HEADLINE = ("contour_error_rms", "orientation_error_rms", "energy_drift_0", "energy_drift_1")
QUANTILES = (0.05, 0.5, 0.95)


def _manifest(out: Path) -> dict:
    m = _read_manifest(out)
    if m is None:
        raise ScenarioError(f"{out}: not a study folder (no {MANIFEST})")
    return m


def _numeric(df, key: str) -> np.ndarray | None:
    if key not in df:
        return None
    try:
        return df[key].to_numpy(dtype=float, na_value=np.nan)
    except (TypeError, ValueError):
        return None


def _rank(x: np.ndarray) -> np.ndarray:
    from scipy.stats import rankdata

    return rankdata(x)


def rank_correlations(df, keys: list[str], metrics=HEADLINE) -> dict:
    """Spearman rank correlation of each varied key with each metric (stable runs).

    Parameters
    ----------
    df : pandas.DataFrame
        The study table.
    keys : list of str
        The varied keys.
    metrics : sequence of str
        The metric columns.

    Returns
    -------
    dict
        ``{key: {metric: rho}}`` (NaN where a column is constant or not numeric).
    """
    ok = (df["status"] == "ok").to_numpy()
    out = {}
    for k in keys:
        x = _numeric(df, k)
        if x is None:
            continue
        out[k] = {}
        for mname in metrics:
            y = _numeric(df, mname)
            if y is None:
                continue
            sel = ok & np.isfinite(x) & np.isfinite(y)
            if sel.sum() < 3 or np.ptp(x[sel]) == 0 or np.ptp(y[sel]) == 0:
                out[k][mname] = float("nan")
                continue
            out[k][mname] = float(np.corrcoef(_rank(x[sel]), _rank(y[sel]))[0, 1])
    return out


def _lost(r) -> bool:
    """The run stayed finite but its object spun away from the reference (the run's
    ``orientation lost`` warning, pvfc.sim.metrics)."""
    w = r.get("warnings") if hasattr(r, "get") else None
    return isinstance(w, str) and "orientation lost" in w


def simulated_outcome(r) -> str:
    """``ok``, ``orientation lost`` or the run's status (``diverged``, …) of one row.

    Parameters
    ----------
    r : pandas.Series
        One row of the study table.

    Returns
    -------
    str
    """
    if r["status"] != "ok":
        return str(r["status"])
    return "orientation lost" if _lost(r) else "ok"


def disagreements(df) -> list[dict]:
    """Rows where the margins' prediction and the simulation disagree.

    Parameters
    ----------
    df : pandas.DataFrame
        The study table (with ``predicted_stable`` and ``status``).

    Returns
    -------
    list of dict
        ``{"id", "predicted", "simulated"}`` per disagreeing row. A run counts as
        stable when its status is ``ok`` and its orientation was not lost (MODEL.md
        §7's margins include the orientation loop, whose instability keeps the states
        bounded: the object spins).
    """
    if "predicted_stable" not in df:
        return []
    out = []
    for _, r in df.iterrows():
        pred = bool(r["predicted_stable"])
        sim = simulated_outcome(r)
        if pred != (sim == "ok"):
            out.append({"id": int(r["id"]), "predicted": "stable" if pred else "unstable",
                        "simulated": sim})  # fmt: skip
    return out


def summary(out: str | Path) -> dict:
    """The numbers of a study's report.

    Parameters
    ----------
    out : str or path-like
        The study's output folder.

    Returns
    -------
    dict
        Counts per status, fraction ok, quantiles of the headline metrics (stable
        runs), rank correlations (random studies), disagreements with the margins.
    """
    out = Path(out)
    m = _manifest(out)
    df = read_table(out)
    n = len(m["variants"])
    counts = {str(k): int(v) for k, v in df["status"].value_counts().items()}
    ok = df["status"] == "ok"
    q = {}
    for name in HEADLINE:
        y = _numeric(df, name)
        if y is None:
            continue
        y = y[ok.to_numpy() & np.isfinite(y)]
        if len(y):
            q[name] = {f"q{int(p * 100):02d}": float(np.quantile(y, p)) for p in QUANTILES}
    study = m["study"]
    res = {
        "name": study.get("name"),
        "variants": n,
        "done": len(df),
        "status": counts,
        "fraction_ok": float(ok.mean()) if len(df) else float("nan"),
        "orientation_lost": int(sum(_lost(r) for _, r in df[ok].iterrows())),
        "quantiles": q,
        "disagreements": disagreements(df),
        "predicted_stable": int(df["predicted_stable"].sum()) if "predicted_stable" in df else None,
    }
    if study.get("random"):
        res["rank_correlations"] = rank_correlations(df, list(study["random"]))
    return res


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else f"{v:.4g}"
    return str(v)


def report_text(out: str | Path) -> str:
    """The report of a study as plain text (what ``pvfc sweep --report`` prints).

    Parameters
    ----------
    out : str or path-like
        The study's output folder.

    Returns
    -------
    str
    """
    out = Path(out)
    s = summary(out)
    m = _manifest(out)
    # the name is the user's: a line break in it would begin a line of its own (a forged
    # "error: …" under ``pvfc sweep --report``, which keeps the report's line breaks)
    name = str(s["name"]).replace("\n", "\\n")
    lines = [f"study {name}: {s['done']} of {s['variants']} variants done"]
    lines.append("status: " + ", ".join(f"{k} {v}" for k, v in sorted(s["status"].items())))
    lines.append(f"fraction ok: {s['fraction_ok']:.3f}"
                 + (f" (of them {s['orientation_lost']} with the orientation lost)"
                    if s["orientation_lost"] else ""))  # fmt: skip
    if s["quantiles"]:
        lines.append("")
        lines.append(f"{'metric (ok runs)':28s} {'5 %':>11s} {'median':>11s} {'95 %':>11s}")
        for k, q in s["quantiles"].items():
            lines.append(f"{k:28s} " + " ".join(f"{_fmt(v):>11s}" for v in q.values()))
    if s["predicted_stable"] is not None:
        lines.append("")
        n_dis = len(s["disagreements"])
        lines.append(
            f"margins (MODEL.md §7): {s['predicted_stable']} predicted stable; "
            f"{s['done'] - n_dis} of {s['done']} agree with the simulation, {n_dis} disagree"
        )
        df = read_table(out)
        keys = m["keys"]
        for d in s["disagreements"][:30]:
            row = df[df["id"] == d["id"]].iloc[0]
            vals = ", ".join(f"{k}={_fmt(row[k])}" for k in keys)
            lines.append(f"  variant {d['id']} ({vals}): predicted {d['predicted']}, "
                         f"simulated {d['simulated']}")  # fmt: skip
    rc = s.get("rank_correlations")
    if rc:
        metrics = sorted({k for v in rc.values() for k in v}, key=list(HEADLINE).index)
        lines.append("")
        lines.append("Spearman rank correlation (ok runs)")
        lines.append(f"{'key':28s} " + " ".join(f"{x[:14]:>14s}" for x in metrics))
        order = sorted(rc, key=lambda k: -np.nanmax([abs(v) for v in rc[k].values()] or [0]))
        for k in order:
            lines.append(f"{k:28s} " + " ".join(f"{_fmt(rc[k].get(x)):>14s}" for x in metrics))
    return "\n".join(lines)


def study_figures(out: str | Path, metric: str = "contour_error_rms") -> list[Path]:
    """Write the study's figures into ``out/figures``.

    Parameters
    ----------
    out : str or path-like
        The study's output folder.
    metric : str
        The heat map's metric.

    Returns
    -------
    list of Path
        The files written: ``heatmap.png`` (two or more grid keys: the first two),
        ``histograms.png`` (random keys).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pvfc.viz.style import plain_text  # start-up: matplotlib with the figures only

    out = Path(out)
    m = _manifest(out)
    df = read_table(out)
    study = m["study"]
    folder = out / "figures"
    folder.mkdir(exist_ok=True)
    written = []
    grid = list(study.get("grid") or {})
    if len(grid) >= 2:
        p = folder / "heatmap.png"
        _heatmaps(df, study, grid, metric, p)
        written.append(p)
    if study.get("random"):
        names = [k for k in HEADLINE if _numeric(df, k) is not None]
        ok = (df["status"] == "ok").to_numpy()
        fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names), 3.0))
        for ax, name in zip(np.atleast_1d(axes), names, strict=True):
            y = _numeric(df, name)
            y = y[ok & np.isfinite(y)]
            if len(y):
                ax.hist(y, bins=30, color="#4477aa")
                for p_ in QUANTILES:
                    ax.axvline(np.quantile(y, p_), color="k", ls=":" if p_ != 0.5 else "-")
            ax.set_xlabel(name)
        fig.suptitle(f"{study.get('name')}: {ok.sum()} of {len(ok)} ok "
                     f"({ok.mean():.1%}); lines: 5 %, median, 95 %")  # fmt: skip
        fig.tight_layout()
        p = folder / "histograms.png"
        plain_text(fig)  # a study's name and keys are the user's strings, not mathtext
        fig.savefig(p, dpi=120)
        plt.close(fig)
        written.append(p)
    write_text(folder / "summary.json", json.dumps(summary(out), indent=1, default=str) + "\n")
    written.append(folder / "summary.json")
    return written


def _heatmaps(df, study: dict, grid: list[str], metric: str, path: Path) -> None:
    """Heat maps of ``metric`` over the first two grid keys: one panel per combination
    of the other grid keys' values (a third key such as the force filter's bandwidth
    gives a row of maps), the diverged cells marked, MODEL.md §7's predicted boundary
    drawn and the cells where it disagrees with the simulation circled."""
    import itertools

    import matplotlib.pyplot as plt

    from pvfc.viz.style import plain_text  # start-up: matplotlib with the figures only

    kx, ky = grid[1], grid[0]
    xs, ys = study["grid"][kx], study["grid"][ky]
    rest = grid[2:]
    panels = list(itertools.product(*(study["grid"][k] for k in rest)))
    fig, axes = plt.subplots(1, len(panels), figsize=(5.0 * len(panels) + 1.5, 5.4),
                             squeeze=False, layout="constrained")  # fmt: skip
    okv = _numeric(df, metric)
    okv = okv[(df["status"] == "ok").to_numpy() & np.isfinite(okv)] if okv is not None else []
    lims = (float(np.min(okv)), float(np.max(okv))) if len(okv) else (None, None)
    im = None
    for ax, values in zip(axes[0], panels, strict=True):
        sel = np.ones(len(df), dtype=bool)
        for k, v in zip(rest, values, strict=True):
            sel &= np.array([_py(x) == v for x in df[k]])
        z = np.full((len(ys), len(xs)), np.nan)
        div = np.zeros_like(z, dtype=bool)
        lost = np.zeros_like(z, dtype=bool)
        pred = np.full_like(z, np.nan)
        have = np.zeros_like(z, dtype=bool)
        for _, r in df[sel].iterrows():
            i = ys.index(_py(r[ky]))
            j = xs.index(_py(r[kx]))
            have[i, j] = True
            v = r.get(metric)
            z[i, j] = v if r["status"] == "ok" and v is not None else np.nan
            div[i, j] = r["status"] != "ok"
            lost[i, j] = r["status"] == "ok" and _lost(r)
            if "predicted_stable" in r and r["predicted_stable"] is not None:
                pred[i, j] = float(bool(r["predicted_stable"]))
        z[lost] = np.nan  # a spinning object's contour error is not the map's colour
        im = ax.imshow(z, origin="lower", cmap="viridis", aspect="auto",
                       vmin=lims[0], vmax=lims[1])  # fmt: skip
        yy, xx = np.nonzero(div & have)
        ax.scatter(xx, yy, marker="x", s=80, c="red", label="diverged (simulated)")
        yy, xx = np.nonzero(lost & have)
        ax.scatter(xx, yy, marker="^", s=70, c="magenta", label="orientation lost (simulated)")
        if np.isfinite(pred).any() and np.nanmin(pred) != np.nanmax(pred):
            ax.contour(np.nan_to_num(pred, nan=0.5), levels=[0.5], colors="black",
                       linewidths=2.0, linestyles="--")  # fmt: skip
            ax.plot([], [], "k--", label="predicted boundary (MODEL.md §7)")
        ax.set_xticks(range(len(xs)), [_fmt(x) for x in xs], rotation=45)
        ax.set_yticks(range(len(ys)), [_fmt(y) for y in ys])
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        ax.set_facecolor("#dddddd")
        dis = have & np.isfinite(pred) & ((pred > 0.5) == (div | lost))
        yy, xx = np.nonzero(dis)
        ax.scatter(xx, yy, marker="o", s=260, facecolors="none", edgecolors="orange",
                   linewidths=2, label="prediction ≠ simulation")  # fmt: skip
        n_dis, n_have = int(dis.sum()), int((have & np.isfinite(pred)).sum())
        where = ", ".join(f"{k} = {_fmt(v)}" for k, v in zip(rest, values, strict=True))
        ax.set_title((where + "\n" if where else "") + f"{n_dis} of {n_have} cells disagree",
                     fontsize=9)  # fmt: skip
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.colorbar(im, ax=list(axes[0]), label=f"{metric} (ok runs)")
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(f"{study.get('name')}: {metric}")
    plain_text(fig)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _py(v):
    return v.item() if hasattr(v, "item") else v
