"""Interactive HTML reports: one self-contained file per run, offline.

:func:`html_report` draws a run's trajectories (true and estimated), orientation,
energies, errors, joint forces and wheel torques as zoomable plotly figures, with the
margins (MODEL.md §7), the metrics, the warnings and the scenario text.
The study report (:func:`pvfc.study.html.study_html_report`) is built of the same
page (:func:`_page`).

plotly's script is embedded once, so the file opens with no network. Long series are
reduced per trace by :func:`pvfc.viz.figures.envelope` (the first, last, smallest and
largest sample of each of :data:`BINS` time intervals), which keeps every extreme a
plot of that width can show; a 600 s run at 500 Hz gives a file of a few megabytes.
Every text from a user (scenario, names, warnings) is HTML-escaped.
"""

from __future__ import annotations

import html
from pathlib import Path

import numpy as np
import plotly.graph_objects as go
import plotly.io as pio
from plotly.offline import get_plotlyjs

from pvfc.safeio.atomic import write_text
from pvfc.viz.figures import contour_xy, envelope, obstacle_outlines
from pvfc.viz.signals import contour_error, orientation_error

__all__ = ["BINS", "MAX_PATH_POINTS", "html_report", "run_figures"]

#: time intervals of the display reduction of each time series (≥ a plot's pixel width)
BINS = 1000
#: the most points of a drawn path (x–y plots: a uniform stride, the last point kept)
MAX_PATH_POINTS = 4000

_STYLE = """
body{font-family:system-ui,sans-serif;margin:1.5em auto;max-width:1200px;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;font-size:.85em}td,th{border:1px solid #ddd;padding:2px 6px}
th{background:#f3f3f3;cursor:pointer;user-select:none}
pre{background:#f7f7f7;padding:.8em;overflow:auto;max-height:30em;font-size:.8em}
code{white-space:nowrap}.warn{color:#a40}.ok{color:#070}.bad{color:#b00}.plot{margin:.5em 0}
"""

# click a header to sort by that column (numbers numerically, a second click reverses)
_SORT_JS = """
document.querySelectorAll('table.sortable th').forEach(function(th, col){
  th.addEventListener('click', function(){
    var body = th.closest('table').tBodies[0];
    var rows = Array.prototype.slice.call(body.rows);
    var asc = th.dataset.asc !== '1'; th.dataset.asc = asc ? '1' : '0';
    rows.sort(function(a, b){
      var x = a.cells[col].dataset.v, y = b.cells[col].dataset.v;
      var nx = parseFloat(x), ny = parseFloat(y);
      var c = (isNaN(nx) || isNaN(ny)) ? String(x).localeCompare(String(y)) : nx - ny;
      return asc ? c : -c;
    });
    rows.forEach(function(r){ body.appendChild(r); });
  });
});
document.querySelectorAll('.js-plotly-plot').forEach(function(p){
  if (p.on) p.on('plotly_click', function(ev){
    var id = ev.points[0].customdata;
    var row = (id !== undefined) && document.getElementById('variant-' + id);
    if (row) { row.scrollIntoView({block: 'center'}); row.style.background = '#ffd'; }
  });
});
"""


def _e(v) -> str:
    return html.escape(str(v), quote=True)


def _path(x, y):
    """A drawn x–y path: at most :data:`MAX_PATH_POINTS` points, the ends kept."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    idx = np.unique(np.linspace(0, len(x) - 1, min(len(x), MAX_PATH_POINTS)).round())
    return x[idx.astype(int)], y[idx.astype(int)]


def _series(t, y, name, **kw):
    te, ye = envelope(t, y, bins=BINS)
    return go.Scatter(x=te, y=ye, name=name, mode="lines", **kw)


def _layout(fig, title, ytitle, xtitle="t (s)", height=380):
    fig.update_layout(title=title, height=height, margin={"l": 60, "r": 20, "t": 50, "b": 45},
                      xaxis_title=xtitle, yaxis_title=ytitle, legend={"font": {"size": 10}},
                      template="plotly_white")  # fmt: skip
    return fig


def run_figures(result) -> dict:
    """The report's plotly figures of a run, by id.

    Parameters
    ----------
    result : Result
        The run.

    Returns
    -------
    dict of str to plotly.graph_objects.Figure
        ``trajectories``, ``orientation``, ``energy``, ``errors``, ``forces``,
        ``torques`` (and ``estimates`` for a run with the robots' estimates).
    """
    d, t, n = result.data, np.asarray(result.time, float), result.n_robots
    figs = {}
    f = go.Figure()
    cxy = contour_xy(result.scenario)
    f.add_trace(go.Scatter(x=cxy[:, 0], y=cxy[:, 1], name="desired contour" if len(cxy) > 1
                           else "goal", mode="lines" if len(cxy) > 1 else "markers",
                           line={"dash": "dash", "color": "black", "width": 1}))  # fmt: skip
    for k, b in enumerate(obstacle_outlines(result.scenario)):
        f.add_trace(go.Scatter(x=b[:, 0], y=b[:, 1], fill="toself", name=f"obstacle {k}",
                               line={"color": "gray"}))  # fmt: skip
    f.add_trace(go.Scatter(x=_path(d["object_x"], d["object_y"])[0],
                             y=_path(d["object_x"], d["object_y"])[1], name="object centre",
                             mode="lines", line={"width": 3}))  # fmt: skip
    for i in range(n):
        x, y = _path(d["robot_x"][:, i], d["robot_y"][:, i])
        f.add_trace(go.Scatter(x=x, y=y, name=f"robot {i} (true)", mode="lines"))
        if "robot_x_est" in d:
            x, y = _path(d["robot_x_est"][:, i], d["robot_y_est"][:, i])
            f.add_trace(go.Scatter(x=x, y=y, name=f"robot {i} (estimate)", mode="lines",
                                     line={"dash": "dot"}))  # fmt: skip
    _layout(f, "trajectories (world frame)", "y (m)", "x (m)", height=560)
    f.update_yaxes(scaleanchor="x", scaleratio=1)
    figs["trajectories"] = f

    f = go.Figure([_series(t, d["object_phi"], "φ (object)"),
                   _series(t, d["phi_desired"], "φ_d (desired)")])  # fmt: skip
    for i in range(n):
        if "phi_meas" in d:
            f.add_trace(_series(t, d["phi_meas"][:, i], f"φ measured by robot {i}"))
    figs["orientation"] = _layout(f, "object orientation", "rad")

    f = go.Figure([_series(t, d["energy"][:, i], f"energy, robot {i}") for i in range(n)])
    f.add_trace(_series(t, d["env_work"], "work of the environment"))
    f.add_trace(_series(t, d["actuator_work"], "work of the wheel torques"))
    figs["energy"] = _layout(f, "virtual energies and work", "J")

    f = go.Figure([_series(t, contour_error(result), "contour error (m)"),
                   _series(t, orientation_error(result), "orientation error φ_d − φ (rad)")])  # fmt: skip
    figs["errors"] = _layout(f, "errors", "m, rad")

    f = go.Figure()
    for i in range(n):
        for c in ("x", "y"):
            f.add_trace(_series(t, d[f"force_{c}"][:, i], f"λ_{c}, robot {i} (true)"))
            f.add_trace(_series(t, d[f"force_meas_{c}"][:, i],
                                f"λ_{c}, robot {i} (measured, filtered)", line={"dash": "dot"}))  # fmt: skip
    figs["forces"] = _layout(f, "joint forces on the object (world frame)", "N")

    f = go.Figure()
    for i in range(n):
        f.add_trace(_series(t, d["torque_right"][:, i], f"τ_R, robot {i}"))
        f.add_trace(_series(t, d["torque_left"][:, i], f"τ_L, robot {i}"))
    figs["torques"] = _layout(f, "wheel torques", "N m")

    if "object_x_est" in d:
        f = go.Figure()
        for i in range(n):
            f.add_trace(_series(t, d["object_x_est"][:, i] - d["object_x"],
                                f"x̂_o − x_o, robot {i}"))  # fmt: skip
            f.add_trace(_series(t, d["object_y_est"][:, i] - d["object_y"],
                                f"ŷ_o − y_o, robot {i}"))  # fmt: skip
        figs["estimates"] = _layout(f, "estimation errors of the object centre", "m")
    return figs


def _table(rows: list[tuple], head: tuple | None = None) -> str:
    h = "<tr>" + "".join(f"<th>{_e(c)}</th>" for c in head) + "</tr>" if head else ""
    body = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in r) + "</tr>" for r in rows)
    return f"<table>{h}{body}</table>"


def _fmt(v) -> str:
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else f"{v:.6g}"
    if isinstance(v, list):
        return ", ".join(_fmt(x) for x in v)
    return str(v)


def _page(title: str, sections: list[str], figs: dict) -> str:
    """The whole document: plotly's script once, then the sections and the figures."""
    divs = {
        k: pio.to_html(f, full_html=False, include_plotlyjs=False, div_id=f"plot-{k}",
                       config={"displaylogo": False, "responsive": True})
        for k, f in figs.items()
    }  # fmt: skip
    body = "\n".join(s.format(**{f"plot_{k}": v for k, v in divs.items()}) if "{plot_" in s
                     else s for s in sections)  # fmt: skip
    return (
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
        f"<title>{_e(title)}</title><style>{_STYLE}</style>"
        f"<script type=\"text/javascript\">{get_plotlyjs()}</script></head><body>\n"
        f"{body}\n<script>{_SORT_JS}</script></body></html>\n"
    )


def html_report(result, path, *, summary: dict | None = None) -> Path:
    """Write the interactive HTML report of a run.

    Parameters
    ----------
    result : Result
        The run (read back with :func:`pvfc.load_result` or just simulated).
    path : str or path-like
        Target ``.html`` file, written atomically.
    summary : dict, optional
        The run's ``summary.json`` content (metrics, margins, warnings) for a result
        read from a file, which carries none of them; default :meth:`Result.summary`.

    Returns
    -------
    Path
        The file written.
    """
    summary = summary if summary is not None else result.summary()
    name = getattr(result.scenario, "name", "")
    figs = run_figures(result)
    status = "ok" if result.status == "ok" else "bad"
    warns = summary.get("warnings") or []
    metrics = summary.get("metrics") or {}
    margins = summary.get("margins") or {}
    robots_m = margins.get("robots") or []
    sections = [
        f"<h1>pvfc run: {_e(name)}</h1>",
        f"<p class=\"{status}\" id=\"status\">{_e(result.message)}</p>",
        "<h2>Warnings</h2>" + ("<ul id=\"warnings\">" + "".join(
            f"<li class=\"warn\">{_e(w)}</li>" for w in warns) + "</ul>"
            if warns else "<p id=\"warnings\">none</p>"),
        *("{plot_" + k + "}" for k in figs),
        "<h2>Metrics</h2>" + _table([(k, _fmt(v)) for k, v in metrics.items()]),
        "<h2>Margins (MODEL.md §7)</h2>"
        + _table([(k, _fmt(v)) for k, v in margins.items() if k != "robots"])
        + (_table([tuple(_fmt(v) for v in r.values()) for r in robots_m],
                  tuple(robots_m[0])) if robots_m else ""),
        "<h2>Scenario</h2><pre id=\"scenario\">"
        + _e(result.extra.get("scenario_text") or _scenario_text(result.scenario)) + "</pre>",
    ]  # fmt: skip
    path = Path(path)
    write_text(path, _page(f"pvfc {name}", sections, figs))
    return path


def _scenario_text(scenario) -> str:
    try:
        import yaml

        return yaml.safe_dump(scenario.model_dump(mode="json"), sort_keys=False)
    except AttributeError:
        return str(scenario)
