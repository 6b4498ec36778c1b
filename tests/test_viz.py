"""The figures: the data reduction covers what was computed; the figures' process
draws what the process itself draws, and never outlives its parent."""

import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import pvfc
from conftest import preset_run
from pvfc.io.folder import write_run
from pvfc.viz.figures import envelope
from pvfc.viz.painter import Painter


@given(
    st.integers(1, 30000), st.integers(1, 300), st.integers(0, 2**32 - 1),
    st.sampled_from(["noise", "steps", "const", "nan"]),
)  # fmt: skip
def test_envelope_keeps_each_intervals_extremes_and_ends(n, bins, seed, kind):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.0, 1.0, n))
    y = {
        "noise": rng.normal(size=n),
        "steps": np.floor(rng.uniform(0, 3, n)),
        "const": np.full(n, 2.5),
        "nan": np.where(rng.uniform(size=n) < 0.1, np.nan, rng.normal(size=n)),
    }[kind]
    te, ye = envelope(t, y, bins=bins)
    ok = np.isfinite(y)
    tf, yf = t[ok], y[ok]
    # a subsequence of the finite samples, in time order, first and last included
    idx = np.searchsorted(tf, te)
    assert np.array_equal(tf[idx], te) and np.array_equal(yf[idx], ye)
    assert np.all(np.diff(idx) > 0)
    if len(tf):
        assert idx[0] == 0 and idx[-1] == len(tf) - 1
    if len(tf) <= 4 * bins or len(tf) < 2 or tf[-1] <= tf[0]:
        assert len(te) == len(tf)
        return
    assert len(te) <= 4 * bins
    # every interval's smallest and largest value is drawn, at its own time
    b = np.minimum(((tf - tf[0]) / (tf[-1] - tf[0]) * bins).astype(int), bins - 1)
    be = np.minimum(((te - tf[0]) / (tf[-1] - tf[0]) * bins).astype(int), bins - 1)
    for k in np.unique(b)[:: max(1, len(np.unique(b)) // 50)]:
        assert yf[b == k].min() == ye[be == k].min()
        assert yf[b == k].max() == ye[be == k].max()


# -- the figures' process ---------------------------------------------------------------


@pytest.fixture(scope="module")
def short_run():
    return pvfc.simulate(pvfc.load_scenario("paper", duration=0.5))


@pytest.mark.parametrize("preset", [
    "paper", pytest.param("corridor", marks=pytest.mark.xdist_group("preset-corridor")),
])  # corridor: JAX-drawn outlines; the preset's whole run, shared (conftest.preset_run)
def test_the_painter_draws_what_the_process_itself_draws(short_run, tmp_path, preset):
    run = short_run if preset == "paper" else preset_run(preset)
    a, b = tmp_path / "child", tmp_path / "here"
    a.mkdir()
    p = Painter()
    p.draw(run, a)
    assert p.finish() is None
    p.close()
    run.plot(b)
    names = sorted(x.name for x in b.iterdir())
    assert names == sorted(x.name for x in a.iterdir()) and len(names) == 4
    for n in names:  # the same figures, byte for byte
        assert (a / n).read_bytes() == (b / n).read_bytes(), n


def test_a_failing_painter_says_why_and_the_figures_are_drawn_here(short_run, tmp_path, capsys):
    p = Painter()
    p.draw(dataclasses.replace(short_run, data={}), tmp_path)  # no variables to draw
    why = p.finish()
    assert why is not None and "KeyError" in why
    out = tmp_path / "run"
    out.mkdir()

    class Broken:
        def draw(self, res, folder):
            pass

        def finish(self):
            return "the figure process exited with 1"

    assert write_run(short_run, out, True, Broken()) == "the figure process exited with 1"
    assert {x.name for x in out.iterdir()} >= {"result.nc", "summary.json", "fig_energy.png"}


def _gone(pid: int, within: float = 10.0) -> bool:
    end = time.monotonic() + within
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        # a zombie of an orphan is reaped by init; treat it as gone
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except OSError:
            return True
        time.sleep(0.05)
    return False


@pytest.mark.parametrize("how", ["exits", "killed"])
def test_the_painter_dies_with_its_parent(tmp_path, how):
    """A parent that exits without sending a result (EOF), or is killed (SIGKILL: the
    child's parent-death signal), leaves no figure process writing into its folder."""
    code = (
        "import os, sys, time\n"
        "from pvfc.viz.painter import Painter\n"
        "p = Painter()\n"
        "print(p.proc.pid, flush=True)\n"
        + ("os._exit(0)\n" if how == "exits" else "time.sleep(60)\n")
    )
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    if how == "killed":
        time.sleep(0.5)
        parent.send_signal(signal.SIGKILL)
    parent.wait(timeout=30)
    assert _gone(child), f"figure process {child} still runs after its parent {how}"


@given(
    st.lists(st.sampled_from(["fig_trajectories.png", "fig_orientation.png", "fig_energy.png",
                              "fig_estimates.png", "fig_other.png"]), unique=True),
    st.integers(1, 5),
)  # fmt: skip
def test_figure_shares_partition_the_figures_and_balance_their_cost(names, n):
    """Every figure is drawn by exactly one process, in the given order, and the shares'
    costs differ by at most one figure's cost (greedy to the least loaded share)."""
    from pvfc.viz.figures import FIGURE_COST, share_figures

    shares = [share_figures(names, k, n) for k in range(n)]
    flat = [m for sh in shares for m in sh]
    assert sorted(flat) == sorted(names) and len(flat) == len(set(flat))
    for sh in shares:
        assert sh == [m for m in names if m in sh]
    load = [sum(FIGURE_COST.get(m, 1.0) for m in sh) for sh in shares]
    if names:
        assert max(load) - min(load) <= max(FIGURE_COST.get(m, 1.0) for m in names) + 1e-12
    with pytest.raises(ValueError, match="share k = 5 of n = 5"):
        share_figures(names, 5, 5)
