"""A log streamed into its result file (issue 15, pvfc.io.stream): the same run as in
memory, a file that reads back with its digest, bounded chunks, nothing left behind by a
failed run."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

import pvfc
import pvfc.sim.streams as streams_module
from pvfc.cli import app
from pvfc.io.netcdf import load_result
from pvfc.io.stream import FileData, ResultStream
from pvfc.scenarios.load import ScenarioError
from pvfc.scenarios.run import simulate_scenario


def _run(*sets, duration=2.0, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return pvfc.simulate(pvfc.load_scenario("paper", *sets, duration=duration), **kw)


def test_streamed_run_is_the_in_memory_run_bit_for_bit(tmp_path, monkeypatch):
    # chunks of 300 samples and a remainder (1000 = 3·300 + 100): four writes
    monkeypatch.setattr(streams_module, "STREAM_CHUNK", 300)
    a = _run()
    f = tmp_path / "result.nc"
    b = _run(stream_to=f)
    assert isinstance(b.data, FileData) and b.extra["file"] == str(f)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.nc"]  # no temp file left
    assert set(a.data) == set(b.data) and np.array_equal(a.time, b.time)
    for k in a.data:
        assert np.array_equal(np.asarray(a.data[k]), b.data[k]), k
    assert a.metrics == b.metrics and a.warnings == b.warnings and a.status == b.status
    r = load_result(f)
    assert r.extra["digest_ok"] is True
    # the same digest as the in-memory result saved the usual way
    a.save(tmp_path / "a.nc")
    ra = load_result(tmp_path / "a.nc")
    assert all(np.array_equal(r.data[k], ra.data[k]) for k in ra.data)
    # saving a streamed result elsewhere copies its file
    b.save(tmp_path / "copy.nc")
    assert (tmp_path / "copy.nc").read_bytes() == f.read_bytes()


def test_a_diverged_streamed_run_is_truncated_like_the_in_memory_one(tmp_path, monkeypatch):
    monkeypatch.setattr(streams_module, "STREAM_CHUNK", 700)
    sets = ("robots.overrides.I_b=1.0", "controller.mu=1.0")
    a = _run(*sets, duration=6.0)
    b = _run(*sets, duration=6.0, stream_to=tmp_path / "r.nc")
    assert a.status == b.status == "diverged" and a.diverged_at == b.diverged_at
    assert len(b.time) == len(a.time) < 3000 and np.array_equal(a.time, b.time)
    # the derived variables too: they are computed in blocks of one length
    # (pvfc.sim.loop.DERIVE_BLOCK), so the chunking does not change their bits
    for k in a.data:
        assert np.array_equal(np.asarray(a.data[k]), b.data[k], equal_nan=True), k
    assert load_result(tmp_path / "r.nc").extra["digest_ok"] is True


class _Spy:
    """A sink that checks the contract: in order, bounded chunks."""

    def __init__(self):
        self.chunks, self.n, self.kept = [], 0, None
        self.store = {}

    def write(self, start, data):
        assert start == self.n
        n = len(next(iter(data.values())))
        self.chunks.append(n)
        for k, v in data.items():
            self.store.setdefault(k, []).append(np.array(v))
        self.n += n

    def truncate(self, n):
        self.kept = n

    def data(self):
        return {k: np.concatenate(v)[: self.kept] for k, v in self.store.items()}


def test_the_sink_gets_chunks_of_at_most_stream_chunk_samples(monkeypatch):
    monkeypatch.setattr(streams_module, "STREAM_CHUNK", 128)
    spy = _Spy()
    s = pvfc.load_scenario("paper", duration=1.0)
    pvfc.configure()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = simulate_scenario(s, sink=spy)
    assert spy.chunks == [128] * 3 + [500 - 384] and spy.kept == 500 == len(res.time)


def test_a_failed_streamed_run_leaves_nothing(tmp_path):
    def stop(stage, done, total):
        if stage == "run":
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        _run(stream_to=tmp_path / "r.nc", progress=stop)
    assert list(tmp_path.iterdir()) == []
    st = ResultStream(tmp_path / "x.nc")
    st.discard()
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="out of order"):
        st2 = ResultStream(tmp_path / "y.nc")
        try:
            st2.write(5, {"object_x": np.zeros(3)})
        finally:
            st2.discard()
    assert list(tmp_path.iterdir()) == []


def test_cli_stream_writes_a_valid_result(tmp_path):
    r = CliRunner().invoke(app, ["run", "paper", "--duration", "1", "--stream", "--no-figures",
                                 "-q", "--out", str(tmp_path / "o")])  # fmt: skip
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in (tmp_path / "o").iterdir())
    assert names == [".pvfc-manifest.json", "result.nc", "summary.json"]
    assert load_result(tmp_path / "o" / "result.nc").extra["digest_ok"] is True


def test_streaming_needs_the_compiled_loop(tmp_path):
    pytest.importorskip("mujoco")
    with pytest.raises(ScenarioError, match=r"plant\.type = mujoco"):
        _run("plant.type=mujoco", duration=0.1, stream_to=tmp_path / "r.nc")
    assert list(tmp_path.iterdir()) == []


def test_pvfc_run_streams_by_itself_above_the_threshold(tmp_path, monkeypatch):
    import pvfc.io.stream as stream_module
    import pvfc.scenarios.limits as limits

    made = []

    class Spy(stream_module.ResultStream):
        def __init__(self, path):
            made.append(path)
            super().__init__(path)

    monkeypatch.setattr(stream_module, "ResultStream", Spy)
    # a 1 s paper log is 50 kB: below the default threshold it stays in memory ...
    args = ["run", "paper", "--duration", "1", "--no-figures", "-q"]
    assert CliRunner().invoke(app, [*args, "--out", str(tmp_path / "a")]).exit_code == 0
    assert made == []
    # ... above it (here 1 kB) it is streamed into the staging folder's result.nc
    monkeypatch.setattr(limits, "STREAM_AUTO_BYTES", 1024)
    r = CliRunner().invoke(app, [*args, "--out", str(tmp_path / "b")])
    assert r.exit_code == 0, r.output
    assert len(made) == 1 and made[0].name == "result.nc"
    assert load_result(tmp_path / "b" / "result.nc").extra["digest_ok"] is True
    # --no-stream wins over the threshold
    assert CliRunner().invoke(app, [*args, "--no-stream", "--out", str(tmp_path / "c")]).exit_code == 0
    assert len(made) == 1


def test_the_h5netcdf_writer_writes_what_xarray_writes(tmp_path):
    """``Result.save`` (h5netcdf directly, issue 15) against xarray's writer of
    ``to_dataset``: the same variables, dimensions, values, units and attributes."""
    import xarray as xr

    from pvfc.sim.result_file import to_dataset

    r = _run(duration=0.5)
    r.save(tmp_path / "h5.nc")
    to_dataset(r).to_netcdf(tmp_path / "xr.nc", engine="h5netcdf")
    with (
        xr.open_dataset(tmp_path / "h5.nc", engine="h5netcdf") as a,
        xr.open_dataset(tmp_path / "xr.nc", engine="h5netcdf") as b,
    ):
        assert a.identical(b.load())
        assert list(a.data_vars) == list(r.data)
    back = load_result(tmp_path / "h5.nc")
    assert back.extra["digest_ok"] is True
    for k, v in r.data.items():
        assert np.asarray(v).tobytes() == back.data[k].tobytes(), k
