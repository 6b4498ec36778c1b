"""A study's interactive HTML report: one self-contained file, offline.

:func:`study_html_report` draws the study's heat maps of a metric over the first two
grid keys (one per combination of the other grid keys' values, the diverged cells and
those whose orientation was lost marked), histograms of the headline metrics (random
keys), the text report (:func:`pvfc.study.report.report_text`) and a table of every
variant sortable by any column, each row with the command that re-runs it
(``pvfc sweep-rerun``); clicking a heat map's cell finds its row. The page is the run
report's (:mod:`pvfc.viz.report`: plotly's script embedded once, texts escaped).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from pvfc.safeio.atomic import write_text
from pvfc.study.report import HEADLINE, _manifest, _numeric, _py, report_text, simulated_outcome
from pvfc.study.run import read_table
from pvfc.viz.report import _e, _fmt, _layout, _page

__all__ = ["study_figures", "study_html_report"]


def study_figures(study_dir, metric: str = "contour_error_rms") -> dict:
    """The study report's plotly figures, by id.

    Parameters
    ----------
    study_dir : str or path-like
        The study's output folder.
    metric : str
        The heat maps' metric.

    Returns
    -------
    dict of str to plotly.graph_objects.Figure
        ``heatmap_<k>`` per combination of the grid keys after the first two (two or
        more grid keys), ``histograms`` (random keys).
    """
    out = Path(study_dir)
    study = _manifest(out)["study"]
    df = read_table(out)
    figs = {}
    grid = list(study.get("grid") or {})
    if len(grid) >= 2:
        kx, ky = grid[1], grid[0]
        xs, ys = study["grid"][kx], study["grid"][ky]
        rest = grid[2:]
        for p, values in enumerate(itertools.product(*(study["grid"][k] for k in rest))):
            sel = np.ones(len(df), dtype=bool)
            for k, v in zip(rest, values, strict=True):
                sel &= np.array([_py(x) == v for x in df[k]])
            cells: dict = {}
            ids = np.full((len(ys), len(xs)), -1)
            bad_x, bad_y, bad_id, bad_text = [], [], [], []
            for _, r in df[sel].iterrows():
                a, b = ys.index(_py(r[ky])), xs.index(_py(r[kx]))
                if ids[a, b] < 0:
                    ids[a, b] = int(r["id"])
                outcome = simulated_outcome(r)
                v = r.get(metric)
                if outcome == "ok" and v is not None and np.isfinite(float(v)):
                    cells.setdefault((a, b), []).append(float(v))
                elif outcome != "ok":
                    bad_x.append(str(xs[b]))
                    bad_y.append(str(ys[a]))
                    bad_id.append(int(r["id"]))
                    bad_text.append(outcome)
            # random draws per grid point: the cell shows the median of its ok runs
            z = np.full((len(ys), len(xs)), np.nan)
            for (a, b), vals in cells.items():
                z[a, b] = float(np.median(vals))
            f = go.Figure(go.Heatmap(z=z, x=[str(v) for v in xs], y=[str(v) for v in ys],
                                     customdata=ids, colorscale="Viridis",
                                     colorbar={"title": metric}, name=metric,
                                     hovertemplate=f"{kx}=%{{x}}<br>{ky}=%{{y}}<br>{metric}="
                                     "%{z:.4g}<br>variant %{customdata}<extra></extra>"))  # fmt: skip
            f.add_trace(go.Scatter(x=bad_x, y=bad_y, mode="markers", customdata=bad_id,
                                   text=bad_text, name="diverged or orientation lost",
                                   marker={"symbol": "x", "size": 12, "color": "red"},
                                   hovertemplate="variant %{customdata}: %{text}<extra></extra>"))  # fmt: skip
            where = ", ".join(f"{k} = {v}" for k, v in zip(rest, values, strict=True))
            _layout(f, f"{metric}" + (f" ({where})" if where else ""), ky, kx, height=480)
            f.update_xaxes(type="category")
            f.update_yaxes(type="category")
            figs[f"heatmap_{p}"] = f
    if study.get("random"):
        names = [k for k in HEADLINE if _numeric(df, k) is not None]
        ok = (df["status"] == "ok").to_numpy()
        f = make_subplots(rows=1, cols=max(1, len(names)), subplot_titles=names)
        for c, name in enumerate(names, start=1):
            y = _numeric(df, name)
            f.add_trace(go.Histogram(x=y[ok & np.isfinite(y)], name=name, nbinsx=30,
                                     showlegend=False), row=1, col=c)  # fmt: skip
        _layout(f, f"headline metrics of the {int(ok.sum())} ok runs of {len(ok)}", "runs", "")
        figs["histograms"] = f
    return figs


def study_html_report(study_dir, path, metric: str = "contour_error_rms") -> Path:
    """Write the interactive HTML report of a study.

    Parameters
    ----------
    study_dir : str or path-like
        The study's output folder (``pvfc sweep --out``).
    path : str or path-like
        Target ``.html`` file, written atomically.
    metric : str
        The heat maps' metric.

    Returns
    -------
    Path
        The file written.
    """
    out = Path(study_dir)
    m = _manifest(out)
    df = read_table(out)
    figs = study_figures(out, metric)
    keys = list(m["keys"])
    cols = ["id", "outcome", *keys, *(k for k in HEADLINE if k in df)]
    rows = []
    for _, r in df.iterrows():
        vid = int(r["id"])
        vals = {"id": vid, "outcome": simulated_outcome(r)}
        vals.update({k: _py_value(r[k]) for k in cols[2:]})
        cmd = f"pvfc sweep-rerun {out} {vid} --out rerun-{vid}"
        cells = "".join(f"<td data-v=\"{_e(_fmt(vals[c]))}\">{_e(_fmt(vals[c]))}</td>"
                        for c in cols)  # fmt: skip
        rows.append(f"<tr id=\"variant-{vid}\">{cells}<td data-v=\"{vid}\"><code>{_e(cmd)}"
                    "</code></td></tr>")  # fmt: skip
    head = "".join(f"<th>{_e(c)}</th>" for c in [*cols, "re-run"])
    name = m["study"].get("name")
    sections = [
        f"<h1>pvfc study: {_e(name)}</h1>",
        f"<pre id=\"summary\">{_e(report_text(out))}</pre>",
        *("{plot_" + k + "}" for k in figs),
        f"<h2>Variants ({len(df)})</h2><p>Click a column's header to sort; click a heat "
        "map's cell to find its row.</p>"
        f"<table class=\"sortable\" id=\"variants\"><thead><tr>{head}</tr></thead><tbody>"
        + "".join(rows) + "</tbody></table>",
        f"<h2>Study</h2><pre id=\"study\">{_e(json.dumps(m['study'], indent=1, default=str))}</pre>",
    ]  # fmt: skip
    path = Path(path)
    write_text(path, _page(f"pvfc study {name}", sections, figs))
    return path


def _py_value(v):
    v = v.item() if hasattr(v, "item") else v
    return float(v) if isinstance(v, float) else v
