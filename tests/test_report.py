"""The HTML reports (pvfc.viz.report, pvfc.study.html) opened in a real browser:
Debian's headless Chromium, with every host name unresolvable, loads each page with
no console error and no request, every plot holds the traces it should (read from the
DOM), a screenshot is not blank, and the display reduction keeps every trace's
extremes. How long a page takes to open is measured by benchmarks/report_open.py, not
asserted here (a load time is the machine's as much as the page's).

``PVFC_DOCS_FIGURES=1`` also copies the screenshot into docs/figures/report.png
(the README's pictures, under "What it can do")."""

from __future__ import annotations

import dataclasses
import html
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import pvfc
from browser import CHROMIUM, assert_not_blank, probe, screenshot
from pvfc.cli import app
from pvfc.study import sweep
from pvfc.viz.report import BINS, html_report, run_figures
from report_pages import STUDY, long_run_page, study_1000_page

needs_browser = pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
DOCS = Path(__file__).resolve().parent.parent / "docs" / "figures"


def _expected_traces(res) -> dict:
    """The traces each plot of a 2-robot run with estimates holds, by its meaning."""
    n = res.n_robots
    return {
        "plot-trajectories": 1 + 1 + 2 * n,  # contour, object, each robot true + estimate
        "plot-orientation": 2 + n,  # φ, φ_d, φ measured by each robot
        "plot-energy": n + 2,  # each robot's energy, two works
        "plot-errors": 2,  # contour, orientation
        "plot-forces": 4 * n,  # x, y, true and measured, per robot
        "plot-torques": 2 * n,  # right, left per robot
        "plot-estimates": 2 * n,  # x, y estimation errors per robot
    }


@pytest.fixture(scope="module")
def run10(tmp_path_factory):
    """A 10 s paper run (5000 samples: more than the reduction keeps) read from its file."""
    folder = tmp_path_factory.mktemp("report")
    run = pvfc.simulate(pvfc.load_scenario("paper", duration=10.0))
    run.save(folder / "result.nc")
    run.write_summary(folder / "summary.json")
    return run, pvfc.load_result(folder / "result.nc"), folder


def test_the_reduction_keeps_each_traces_extremes_and_ends(run10):
    _, res, _ = run10
    d, t = res.data, res.time
    figs = run_figures(res)
    source = {
        ("forces", "λ_x, robot 0 (true)"): d["force_x"][:, 0],
        ("forces", "λ_y, robot 1 (measured, filtered)"): d["force_meas_y"][:, 1],
        ("torques", "τ_R, robot 0"): d["torque_right"][:, 0],
        ("energy", "energy, robot 1"): d["energy"][:, 1],
        ("orientation", "φ (object)"): d["object_phi"],
    }
    for (fig, name), y in source.items():
        (tr,) = [tr for tr in figs[fig].data if tr.name == name]
        ty, tx = np.asarray(tr.y), np.asarray(tr.x)
        assert len(t) > 4 * BINS >= len(ty)
        assert ty.min() == y.min() and ty.max() == y.max(), name
        idx = np.searchsorted(t, tx)  # a subsequence of the samples, at their own times
        assert np.array_equal(t[idx], tx) and np.array_equal(y[idx], ty), name
        assert idx[0] == 0 and idx[-1] == len(t) - 1


@needs_browser
def test_the_run_report_in_a_real_browser(run10, tmp_path):
    run, res, _ = run10
    page = html_report(res, tmp_path / "report.html", summary=run.summary())
    text = page.read_text(encoding="utf-8")
    # offline: no script, style or frame is fetched from anywhere
    assert not re.search(r"<(script|link|iframe|img)[^>]+(src|href)=", text)
    assert text.count("Plotly.newPlot(") == len(run_figures(res))
    r = probe(page, tmp_path)
    assert r["errors"] == [] and r["resources"] == 0
    figs = run_figures(res)
    assert {k: len(v) for k, v in r["plots"].items()} == _expected_traces(res)
    for k, traces in r["plots"].items():
        want = [tr.name for tr in figs[k.removeprefix("plot-")].data]
        assert [name for name, _, _ in traces] == want
        assert all(n_points > 0 for _, _, n_points in traces), k
    img = screenshot(page, tmp_path / "report.png", tmp_path)
    assert_not_blank(img)
    if os.environ.get("PVFC_DOCS_FIGURES") == "1":
        shutil.copy(tmp_path / "report.png", DOCS / "report.png")


@needs_browser
def test_user_text_is_escaped(run10, tmp_path):
    """A scenario text with markup is shown as text: no element, no script runs."""
    run, res, _ = run10
    evil = "name: x\ndescription: '</pre><script>window.__pwned=1</script><b>&amp;'\n"
    res2 = dataclasses.replace(res, extra={**res.extra, "scenario_text": evil})
    summary = {**run.summary(), "warnings": ["<img src=x onerror='window.__pwned=1'>"]}
    page = html_report(res2, tmp_path / "evil.html", summary=summary)
    text = page.read_text(encoding="utf-8")
    assert "<script>window.__pwned" not in text and "<img src=x" not in text
    assert html.escape(evil, quote=True) in text
    r = probe(page, tmp_path)
    assert r["pwned"] is False and r["errors"] == []


def test_cli_report(run10, tmp_path):
    _, _, folder = run10
    runner = CliRunner()
    out = tmp_path / "r.html"
    r = runner.invoke(app, ["report", str(folder / "result.nc"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    text = out.read_text(encoding="utf-8")
    assert "Margins (MODEL.md §7)" in text and "mu_suggested" in text  # from summary.json
    r = runner.invoke(app, ["report", str(tmp_path / "missing.nc")])
    assert r.exit_code == 2
    r = runner.invoke(app, ["report", str(folder / "result.nc"), "--out", str(tmp_path)])
    assert r.exit_code == 2 and "folder" in r.output


@needs_browser
def test_the_study_report_in_a_real_browser(tmp_path):
    out = tmp_path / "study"
    sweep(STUDY, out, workers=0)
    r = CliRunner().invoke(app, ["sweep", "--report", str(out), "--html", "--no-figures"])
    assert r.exit_code == 0, r.output
    page = out / "report.html"
    assert page.is_file()
    p = probe(page, tmp_path)
    assert p["errors"] == [] and p["resources"] == 0
    # one heat map (two grid keys, no third): the metric and the failed cells; histograms
    # of the headline metrics that are columns of the table
    assert [t[1] for t in p["plots"]["plot-heatmap_0"]] == ["heatmap", "scatter"]
    assert {t[1] for t in p["plots"]["plot-histograms"]} == {"histogram"}
    assert len(p["plots"]) == 2
    assert p["rows"] == 8 and p["first_after_sort"] == "7"  # sorted by id, descending
    assert sorted(p["commands"]) == sorted(f"pvfc sweep-rerun {out} {i} --out rerun-{i}"
                                           for i in range(8))  # fmt: skip
    assert_not_blank(screenshot(page, tmp_path / "study.png", tmp_path, size=(1280, 1600)))


@pytest.mark.slow
@needs_browser
def test_a_600_s_run_report_is_small(tmp_path):
    """Issue 34's page of a 10-minute run: at most 15 MB, every trace reduced to at most
    4 × BINS points, no error. Its opening time is measured by benchmarks/report_open.py
    (a timing is not asserted in a test: CI's machine loaded it in 5.7–8.4 s, this one in
    well under 5 s)."""
    run, page = long_run_page(tmp_path)
    size = page.stat().st_size
    assert size <= 15e6, size
    r = probe(page, tmp_path)
    assert r["errors"] == [] and r["resources"] == 0
    assert {k: len(v) for k, v in r["plots"].items()} == _expected_traces(run)
    assert max(n for v in r["plots"].values() for _, _, n in v) <= 4 * BINS


def _foxglove_style_page(mcap_path: Path, page: Path) -> dict:
    """A Foxglove-style view built from the MCAP file alone (mcap-ros2-support's
    decoder with the embedded definitions): the topic list, a top view of the scene at
    the last sample (the markers placed by /tf, the frames' trails) and a plot panel."""
    import plotly.graph_objects as go
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from plotly.subplots import make_subplots

    series, counts, types = {}, {}, {}
    with open(mcap_path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for cid, n in summary.statistics.channel_message_counts.items():
            channel = summary.channels[cid]
            counts[channel.topic] = n
            types[channel.topic] = summary.schemas[channel.schema_id].name
        shown = ["/tf", "/markers", "/robot_0/energy", "/robot_1/energy", "/errors/contour"]
        for _, channel, message, msg in reader.iter_decoded_messages(topics=shown):
            series.setdefault(channel.topic, []).append((message.log_time * 1e-9, msg))

    def place(tf, pts):
        yaw = 2 * np.arctan2(tf.transform.rotation.z, tf.transform.rotation.w)
        c, s = np.cos(yaw), np.sin(yaw)
        x0, y0 = tf.transform.translation.x, tf.transform.translation.y
        return np.array([[x0 + c * x - s * y, y0 + s * x + c * y] for x, y in pts])

    fig = make_subplots(rows=1, cols=2, column_widths=[0.55, 0.45],
                        subplot_titles=("3D panel (top view, fixed frame world)",
                                        "Plot panel"))  # fmt: skip
    last = {t.child_frame_id: t for t in series["/tf"][-1][1].transforms}
    for child in last:
        trail = np.array([[t.transform.translation.x, t.transform.translation.y]
                          for _, m in series["/tf"] for t in m.transforms
                          if t.child_frame_id == child])  # fmt: skip
        fig.add_trace(go.Scatter(x=trail[::10, 0], y=trail[::10, 1], mode="lines",
                                 name=f"{child} (trail)", line={"width": 1}), row=1, col=1)  # fmt: skip
    for mk in series["/markers"][0][1].markers:
        pts = [(p.x, p.y) for p in mk.points]
        if not pts:
            continue
        frame = mk.header.frame_id
        xy = np.array(pts) if frame == "world" else place(last[frame], pts)
        if mk.type == 5:  # LINE_LIST: pairs of points, drawn as separate segments
            xy = np.insert(xy, range(2, len(xy), 2), np.nan, axis=0)
        color = f"rgb({mk.color.r * 255:.0f},{mk.color.g * 255:.0f},{mk.color.b * 255:.0f})"
        fig.add_trace(go.Scatter(x=xy[:, 0], y=xy[:, 1], mode="lines", name=f"{mk.ns}/{mk.id}",
                                 line={"color": color, "width": 1 + 40 * mk.scale.x}),
                      row=1, col=1)  # fmt: skip
    for topic in ("/robot_0/energy", "/robot_1/energy", "/errors/contour"):
        t = [x for x, _ in series[topic]]
        fig.add_trace(go.Scatter(x=t, y=[m.data for _, m in series[topic]], name=f"{topic}.data"),
                      row=1, col=2)  # fmt: skip
    fig.update_yaxes(scaleanchor="x", scaleratio=1, row=1, col=1)
    fig.update_layout(height=620, template="plotly_dark", margin={"t": 40, "l": 40, "r": 10})
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{html.escape(types[k])}</td>"
                   f"<td>{counts[k]}</td></tr>" for k in sorted(counts))  # fmt: skip
    page.write_text(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><style>body{background:#111;"
        "color:#ddd;font:11px sans-serif;display:flex;margin:0}#topics{width:560px;"
        "padding:8px}td{padding:0 5px}</style></head><body><div id=\"topics\"><b>"
        f"{html.escape(mcap_path.name)}: {len(counts)} topics</b><table>{rows}</table></div>"
        f"<div style=\"flex:1\">{fig.to_html(full_html=False, include_plotlyjs=True)}</div>"
        "</body></html>", encoding="utf-8")  # fmt: skip
    return {"counts": counts, "traces": len(fig.data)}


@needs_browser
def test_a_foxglove_style_view_of_the_mcap_file(run10, tmp_path):
    from pvfc.io.ros2_mcap import export_mcap

    run, res, _ = run10
    # the first 4 s: the view needs no more, and the export costs ~1 ms per sample
    res = dataclasses.replace(res, time=res.time[:2000],
                              data={k: v[:2000] for k, v in res.data.items()})  # fmt: skip
    mcap = export_mcap(res, tmp_path / "result.mcap", summary=run.summary())
    page = tmp_path / "mcap_view.html"
    view = _foxglove_style_page(mcap, page)
    assert view["counts"]["/tf"] == len(res.time) and view["counts"]["/markers"] == 1
    r = probe(page, tmp_path)
    assert r["errors"] == [] and r["resources"] == 0
    (traces,) = r["plots"].values()
    assert len(traces) == view["traces"]
    img = screenshot(page, tmp_path / "mcap_view.png", tmp_path, size=(1600, 640))
    assert_not_blank(img)
    if os.environ.get("PVFC_DOCS_FIGURES") == "1":
        shutil.copy(tmp_path / "mcap_view.png", DOCS / "mcap_view.png")


@pytest.mark.slow
@needs_browser
def test_a_1000_variant_study_report_is_small(tmp_path):
    """A 1000-variant study's page (see ``report_pages.study_1000_page``): at most 15 MB,
    every row in its table, sortable, no error, nothing fetched. Its opening time is
    measured by benchmarks/report_open.py."""
    page = study_1000_page(tmp_path)
    assert page.stat().st_size <= 15e6
    r = probe(page, tmp_path)
    assert r["errors"] == [] and r["resources"] == 0 and r["rows"] == 1000
    assert r["first_after_sort"] == "999"
    assert [t[1] for t in r["plots"]["plot-heatmap_0"]] == ["heatmap", "scatter"]
