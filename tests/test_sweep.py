"""Studies (issue 17): every row as a single run would give it, on a real Dask cluster;
a study killed with SIGKILL resumes with the unfinished chunks only; a killed worker's
chunk is computed again and the study completes."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
import warnings

import numpy as np
import pytest
from typer.testing import CliRunner

import pvfc
from pvfc.cli import app
from pvfc.scenarios.load import ScenarioError
from pvfc.study import plan, read_table, sweep
from pvfc.study.run import StudyChangedError, _cluster_env, rerun_variant
from pvfc.study.spec import variant_scenario

distributed = pytest.importorskip("distributed")

#: 8 short variants of the paper, one per chunk: compiled once per process
STUDY = {
    "name": "tiny",
    "base": "paper",
    "set": {"duration": 0.5, "metrics.last": 0.5},
    "grid": {"controller.mu": [1.0, 2.0], "robots.each.1.m_b": [23.0, 24.0, 25.0, 26.0]},
    "chunk_size": 1,
}


def _same(a, b) -> bool:
    if a is None or b is None:
        return (a is None and b is None) or (
            (isinstance(a, float) and math.isnan(a)) or (isinstance(b, float) and math.isnan(b))
        )
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return a == b


@pytest.fixture(scope="module")
def cluster():
    c = distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
        env=_cluster_env(), silence_logs=40,
    )  # fmt: skip
    yield c
    c.close()


@pytest.fixture(scope="module")
def reference(cluster, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "study"
    res = sweep(STUDY, out, scheduler=cluster.scheduler_address)
    return out, res


def test_study_validation_names_the_key(tmp_path):
    with pytest.raises(ScenarioError, match="did you mean 'grid'"):
        plan({**STUDY, "grids": {}})
    with pytest.raises(ScenarioError, match=r"controller\.muu"):
        plan({**STUDY, "grid": {"controller.muu": [1.0]}})
    with pytest.raises(ScenarioError, match="samples"):
        plan({**STUDY, "random": {"seed": {"type": "choice", "values": [1, 2]}}})
    p = plan({**STUDY, "random": {"controller.Kp": {"type": "uniform", "low": 0.5,
              "high": 1.5, "relative": True}}, "samples": 3})  # fmt: skip
    assert len(p.variants) == 24 and all(1.0 <= v["controller.Kp"] <= 3.0 for v in p.variants)
    # the structure decides the groups: two filter types, two groups, each compiled once;
    # two bandwidths are values of one (a traced parameter)
    p = plan({**STUDY, "grid": {"sensors.force.filter": ["first_order", "ideal"],
                                "controller.mu": [1, 2]}, "chunk_size": 4})  # fmt: skip
    assert len(p.groups) == 2 and sorted(len(c) for c in p.chunks.values()) == [2, 2]
    p = plan({**STUDY, "grid": {"sensors.force.bandwidth": [10.0, 20.0], "controller.mu": [1, 2]},
              "chunk_size": 4})  # fmt: skip
    assert len(p.groups) == 1 and [len(c) for c in p.chunks.values()] == [4]
    f = tmp_path / "bad.yaml"
    f.write_text("base: paper\ngrid: {controller.mu: [1.0, -1.0]}\n")
    r = CliRunner().invoke(app, ["sweep", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "variant 1" in r.output and "mu" in r.output
    assert not (tmp_path / "o").exists()


def test_rows_equal_single_runs_bit_for_bit(reference):
    out, res = reference
    assert res.n_variants == 8 and len(res.computed_chunks) == 8
    df = read_table(out)
    assert list(df["id"]) == list(range(8))
    for _, row in df.iterrows():
        s = pvfc.load_scenario(
            "paper", f"controller.mu={row['controller.mu']}",
            f"robots.each.1.m_b={row['robots.each.1.m_b']}", duration=0.5,
        )  # fmt: skip
        s = pvfc.load_scenario(s, "metrics.last=0.5")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the margins' findings: in the row as well
            single = pvfc.simulate(s)
        assert row["status"] == single.status
        flat = {}
        for k, v in single.metrics.items():
            if k == "window":
                continue
            if isinstance(v, list):
                flat.update({f"{k}_{i}": x for i, x in enumerate(v)})
            else:
                flat[k] = v
        for k, v in flat.items():
            assert _same(row[k], None if v is None else float(v)), (k, row[k], v)
    # the CLI re-runs one variant exactly, with its arrays
    r = CliRunner().invoke(app, ["sweep-rerun", str(out), "5", "--out",
                                 str(out.parent / "v5"), "--no-figures"])  # fmt: skip
    assert r.exit_code == 0, r.output
    summ = json.loads((out.parent / "v5" / "summary.json").read_text())
    assert summ["metrics"]["contour_error_rms"] == df.loc[5, "contour_error_rms"]
    r = CliRunner().invoke(app, ["sweep", "--report", str(out), "--no-figures"])
    assert r.exit_code == 0 and "8 of 8 variants done" in r.output


def test_sigkill_then_resume_computes_only_the_missing_chunks(cluster, reference, tmp_path):
    out = tmp_path / "killed"
    script = textwrap.dedent(f"""
        import json, time
        from pvfc.study import sweep
        sweep(json.loads({json.dumps(json.dumps(STUDY))}), {str(out)!r},
              scheduler={cluster.scheduler_address!r},
              progress=lambda done, total: time.sleep(0.4))
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], env={**os.environ, **_cluster_env()})
    manifest = out / "manifest.json"
    deadline = time.monotonic() + 120
    done = {}
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            done = json.loads(manifest.read_text())["done"]
        except (OSError, ValueError):
            done = {}
        if len(done) >= 2:
            break
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 2 <= len(done) < 8, done
    kept = {f.name: f.stat().st_mtime_ns for f in (out / "chunks").glob("*.parquet")}
    assert not (out / "metrics.parquet").exists()
    # a changed study is refused for this folder
    with pytest.raises(StudyChangedError, match="--force"):
        sweep({**STUDY, "seed": 1}, out, scheduler=cluster.scheduler_address)
    res = sweep(STUDY, out, scheduler=cluster.scheduler_address)
    assert set(res.computed_chunks).isdisjoint(n[:-8] for n in kept)
    assert len(res.computed_chunks) == 8 - len(kept)
    for name, mtime in kept.items():
        assert (out / "chunks" / name).stat().st_mtime_ns == mtime
    assert read_table(out).equals(read_table(reference[0]))


def test_a_killed_worker_is_retried_and_the_study_completes(cluster, reference, tmp_path):
    out = tmp_path / "worker"
    client = distributed.Client(cluster)
    pids = list(client.run(os.getpid).values())
    state = {"killed": False}
    errors = []

    def progress(done, total):
        if done >= 1 and not state["killed"]:
            os.kill(pids[0], signal.SIGKILL)  # the other worker may be mid-chunk too
            state["killed"] = True

    def go():
        try:
            state["res"] = sweep(STUDY, out, scheduler=cluster.scheduler_address,
                                 progress=progress)  # fmt: skip
        except BaseException as e:  # reported by the test below
            errors.append(e)

    t = threading.Thread(target=go)
    t.start()
    t.join(240)
    client.close()
    assert not errors and state["killed"]
    assert read_table(out).equals(read_table(reference[0]))


def test_padded_chunks_and_rerun_reproduce_each_row_bit_for_bit(tmp_path):
    # 5 variants in chunks of 3: the second chunk (2 variants) runs padded to 3 lanes,
    # so both chunks run one program; sweep-rerun runs that program again
    st = {**STUDY, "grid": {"controller.mu": [1.0, 1.5, 2.0, 2.5, 3.0]}, "chunk_size": 3}
    p = plan(st)
    assert sorted(len(c) for c in p.chunks.values()) == [2, 3]
    out = tmp_path / "padded"
    sweep(st, out, workers=0)
    df = read_table(out)
    for vid in (1, 4):  # one variant of each chunk
        again = rerun_variant(out, vid)
        for k in ("contour_error_rms", "speed_ratio", "orientation_error_rms"):
            assert df.loc[vid, k] == again.metrics[k], k
        # the one-lane program rounds differently, by ~1e-15 (simulate_batch's `pad`)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            single = pvfc.simulate(variant_scenario(p, vid))
        for name in ("object_phi", "energy", "torque_right"):
            a, b = np.asarray(again[name]), np.asarray(single[name])
            assert np.max(np.abs(a - b)) < 1e-10 * (1 + np.max(np.abs(b))), name


def test_random_variants_draw_their_own_noise_seed():
    rand = {"controller.Kp": {"type": "uniform", "low": 0.5, "high": 1.5, "relative": True}}
    p = plan({**STUDY, "grid": {}, "random": rand, "samples": 50})
    seeds = [v["seed"] for v in p.variants]
    assert "seed" in p.keys and len(set(seeds)) == 50 and all(0 <= s < 2**31 for s in seeds)
    # the seed column is a stream of its own: the key's draws are those of a shared study
    q = plan({**STUDY, "grid": {}, "random": rand, "samples": 50, "noise_seed": "shared"})
    assert "seed" not in q.keys and all("seed" not in v for v in q.variants)
    assert [v["controller.Kp"] for v in p.variants] == [v["controller.Kp"] for v in q.variants]
    # a seed the study gives itself is kept; grid-only studies share the base's seed
    r = plan({**STUDY, "grid": {}, "random": rand, "samples": 4, "set": {"seed": 7}})
    assert all("seed" not in v for v in r.variants) and r.base.seed == 7
    assert all("seed" not in v for v in plan(STUDY).variants)
    with pytest.raises(ScenarioError, match="noise_seed"):
        plan({**STUDY, "noise_seed": "each"})


def test_a_second_sweep_on_the_same_folder_is_refused(tmp_path):
    import fcntl

    out = tmp_path / "locked"
    out.mkdir()
    fd = os.open(out, os.O_RDONLY)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running sweep holds it
    try:
        with pytest.raises(ScenarioError, match="another pvfc sweep is running"):
            sweep(STUDY, out, workers=0)
        r = CliRunner().invoke(app, ["sweep", "stability_map", "--out", str(out)])
        assert r.exit_code == 2 and "another pvfc sweep" in r.output
        assert list(out.iterdir()) == []  # nothing written
    finally:
        os.close(fd)
    # the lock goes with its holder: the folder is usable at once
    res = sweep({**STUDY, "grid": {"controller.mu": [1.0]}}, out, workers=0)
    assert res.n_variants == 1


def test_a_study_over_the_force_bandwidth_compiles_one_program(tmp_path, monkeypatch):
    """The filter's bandwidth is a traced parameter (issue 27): a study over 6 values is
    one structure group, and its chunks (one worker: this process) obtain one compiled
    loop (counted at the compile cache, pvfc.sim.aot.compiled_chunk); each row is the
    single run of its value, and the values do reach the program (the rows differ)."""
    from pvfc.scenarios import batch
    from pvfc.sim import aot

    values = [4.0, 6.0, 8.0, 10.0, 12.0, 16.0]
    st = {**STUDY, "grid": {"sensors.force.bandwidth": values}, "chunk_size": 3}
    p = plan(st)
    assert len(p.groups) == 1 and len(p.chunks) == 2
    calls = []
    inner = aot.compiled_chunk

    def counted(structure, length, args, lower):
        calls.append(structure)
        return inner(structure, length, args, lower)

    monkeypatch.setattr(aot, "compiled_chunk", counted)
    batch._COMPILED.clear()
    sweep(st, tmp_path / "bw", workers=0)
    assert len(calls) == 1
    df = read_table(tmp_path / "bw")
    assert len(set(df["contour_error_rms"])) == len(values)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for vid in (0, 4):
            single = pvfc.simulate(variant_scenario(p, vid))
            for k in ("contour_error_rms", "orientation_error_rms"):
                a, b = df.loc[vid, k], single.metrics[k]
                assert abs(a - b) <= 1e-9 * abs(b), (vid, k)
