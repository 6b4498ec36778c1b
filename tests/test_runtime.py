"""pvfc.configure()'s one-kernel loops (pvfc.runtime): what it sets, what it leaves alone,
and that the loop it compiles computes the run of XLA's default build to rounding."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from pvfc import runtime as config

_CHILD = r"""
import json, sys
import numpy as np
import pvfc
state = pvfc.configure(cache=False)
import jax
from pvfc.scenarios.build import build
loop = build(pvfc.load_scenario("paper", duration=2.0)).loop
_, per = loop.chunking()
p = loop.params(); c = loop.initial_carry(p, loop.initial)
text = jax.jit(loop.build(per)).lower(p, c, jax.numpy.asarray(0)).compile().as_text()
r = pvfc.simulate("paper", duration=2.0)
np.savez(sys.argv[1], x=r["object_x"], y=r["object_y"], phi=r["object_phi"], E=r["energy"])
print(json.dumps({"state": state["loop_kernel"], "kernels": text.count("xla_cpu_small_call"),
                  "flags": __import__("os").environ.get("XLA_FLAGS", "")}))
"""


def _child(tmp_path, name, **env):
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PVFC_LOOP_KERNEL")}
    out = tmp_path / f"{name}.npz"
    proc = subprocess.run(
        [sys.executable, "-c", _CHILD, str(out)], capture_output=True, text=True,
        env={**base, **env}, timeout=600,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1]), np.load(out)


def test_the_one_kernel_loop_computes_the_default_builds_run_to_rounding(tmp_path):
    """The default: the chunk is one kernel (XLA's small-call), and XLA_FLAGS says why;
    ``PVFC_LOOP_KERNEL=0``: XLA's kernel-by-kernel build. Same arithmetic, rounded
    differently once LLVM sees the whole period: the object's pose and the virtual
    energy agree to 5e-13 over 2 s (measured 1.4e-15 m, 3.7e-14 rad, 3.9e-14 J)."""
    on, a = _child(tmp_path, "on")
    off, b = _child(tmp_path, "off", PVFC_LOOP_KERNEL="0")
    assert on["state"] == "one kernel" and on["kernels"] >= 1
    assert f"{config.LOOP_KERNEL_OPTION}={config.LOOP_KERNEL_BYTES}" in on["flags"]
    assert off["state"] == "off" and off["kernels"] == 0 and off["flags"] == ""
    for k in ("x", "y", "phi", "E"):
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=5e-13)


@pytest.mark.parametrize(
    "flags, want",
    [
        ("", f"--xla_backend_extra_options={config.LOOP_KERNEL_OPTION}=1073741824"),
        ("--xla_dump_to=/tmp/x", "--xla_dump_to=/tmp/x --xla_backend_extra_options="
         f"{config.LOOP_KERNEL_OPTION}=1073741824"),
        ("--xla_backend_extra_options=a=1 --xla_dump_to=/tmp/x",
         f"--xla_backend_extra_options=a=1,{config.LOOP_KERNEL_OPTION}=1073741824 "
         "--xla_dump_to=/tmp/x"),
    ],
)  # fmt: skip
def test_the_option_joins_the_callers_xla_flags(monkeypatch, flags, want):
    """XLA reads one ``--xla_backend_extra_options``: the caller's is extended, not
    replaced, and every other flag is kept."""
    monkeypatch.setattr(config, "_backends_initialized", lambda jax: False)
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert config._loop_kernel(None, True) == "one kernel"
    assert os.environ["XLA_FLAGS"] == want


def test_a_threshold_the_caller_set_is_left_alone(monkeypatch):
    monkeypatch.setattr(config, "_backends_initialized", lambda jax: False)
    mine = f"--xla_backend_extra_options={config.LOOP_KERNEL_OPTION}=0"
    monkeypatch.setenv("XLA_FLAGS", mine)
    assert config._loop_kernel(None, True) == "XLA_FLAGS"
    assert os.environ["XLA_FLAGS"] == mine


def test_too_late_once_jax_has_its_cpu_client():
    """XLA reads XLA_FLAGS when the CPU client is created: afterwards configure() says
    so and changes nothing (a flag in the environment would only mislabel the cache)."""
    code = (
        "import os, jax; jax.devices(); import pvfc\n"
        "print(pvfc.configure(cache=False)['loop_kernel'], repr(os.environ.get('XLA_FLAGS')))"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PVFC_LOOP_KERNEL")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["unchanged", "None"]


_HOLDER = r"""
import fcntl, os, sys
fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o600)
fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("held", flush=True)
sys.stdin.readline()
"""


def test_each_process_claims_a_core_no_other_holds_and_a_dead_ones_is_free(tmp_path, monkeypatch):
    """pvfc.runtime.claim_core: a core another process holds is passed over; a process's
    own claim is kept; with every core held there is none; a process that ended (here
    killed) holds nothing."""
    monkeypatch.setattr(config, "core_lock_folder", lambda: tmp_path)
    monkeypatch.setattr(config, "_HELD", {})
    other = subprocess.Popen([sys.executable, "-c", _HOLDER, str(tmp_path / "core0.lock")],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert other.stdout.readline().strip() == "held"
        assert config.claim_core({0, 1}, first=0) == 1  # core 0 is the other's
        assert config.claim_core({0, 1}, first=0) == 1  # this process's own claim
        assert config.claim_core({0}, first=0) is None  # every core held
        other.kill()
        other.wait(timeout=30)
        assert config.claim_core({0}, first=0) == 0  # the killed process let it go
        assert sorted(config._HELD) == [0, 1]
    finally:
        if other.poll() is None:
            other.kill()
        for fd in config._HELD.values():
            os.close(fd)


def test_two_processes_configured_at_once_get_two_cores(tmp_path):
    if not hasattr(os, "sched_getaffinity") or (os.cpu_count() or 1) < 2:
        pytest.skip("needs two cores")
    # the children inherit this thread's affinity, which an in-process `pvfc run` of an
    # earlier test pinned to one core (the command pins its own thread: pvfc.cli)
    was = os.sched_getaffinity(0)
    try:
        os.sched_setaffinity(0, set(range(os.cpu_count())))
    except OSError:
        pytest.skip("this process may not use two cores")
    code = ("import sys, pvfc; print(pvfc.configure(cache=False)['threads'], flush=True); "
            "sys.stdin.readline()")  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k not in ("PVFC_CPU", "PVFC_XLA_THREADS")}
    env["TMPDIR"] = str(tmp_path)  # the lock folder of these two alone
    procs = [subprocess.Popen([sys.executable, "-c", code], env=env, text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)
             for _ in range(2)]  # fmt: skip
    try:
        got = [p.stdout.readline().strip() for p in procs]
    finally:
        for p in procs:
            p.communicate("\n", timeout=60)
        os.sched_setaffinity(0, was)
    assert all(g.startswith("core ") for g in got) and got[0] != got[1], got


def test_on_xla_core_pins_the_thread_for_the_block_and_restores_it(monkeypatch):
    if not hasattr(os, "sched_getaffinity"):
        pytest.skip("Linux only")
    was = os.sched_getaffinity(0)
    core = max(was)
    monkeypatch.setitem(config._STATE, "threads", f"core {core}")
    with config.on_xla_core():
        assert os.sched_getaffinity(0) == {core}
    assert os.sched_getaffinity(0) == was
    monkeypatch.setitem(config._STATE, "threads", "default")
    with config.on_xla_core():  # threads not placed: nothing changes
        assert os.sched_getaffinity(0) == was
