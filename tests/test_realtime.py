"""pvfc.deploy.realtime: the measures a real-time process takes once its set-up is done
(issue 30; docs/deploy.md "Real time on a virtual machine").

Whatever changes a scheduling policy runs in a subprocess of its own, so the test worker
keeps its own.
"""

from __future__ import annotations

import gc
import os
import subprocess
import sys
import textwrap
import time

import pytest

from pvfc.deploy.realtime import check_priority, keep_awake, paused_gc

linux_sched = pytest.mark.skipif(
    not hasattr(os, "SCHED_IDLE") or not os.path.isdir("/proc/self/task"),
    reason="needs Linux scheduling classes and /proc",
)


def _fifo_allowed() -> bool:
    code = "import os; os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))"
    return subprocess.run([sys.executable, "-c", code], capture_output=True).returncode == 0


def _policy(pid: int) -> int | None:
    try:
        return os.sched_getscheduler(pid)
    except ProcessLookupError:
        return None


@linux_sched
def test_keep_awake_starts_one_idle_class_spinner_per_core_and_stops_them():
    cores = len(os.sched_getaffinity(0))
    before = set(_children())
    with keep_awake() as n:
        assert n == cores
        kids = set(_children()) - before
        assert len(kids) == cores
        deadline = time.monotonic() + 10
        # each sets its own class as its first statement: wait for it
        while time.monotonic() < deadline and any(_policy(k) != os.SCHED_IDLE for k in kids):
            time.sleep(0.01)
        assert all(_policy(k) == os.SCHED_IDLE for k in kids)
    assert not set(_children()) & kids  # killed and reaped at the block's end
    with keep_awake(False) as n:
        assert n == 0 and set(_children()) == before


@linux_sched
def test_spinners_exit_on_their_own_when_their_process_is_killed():
    code = textwrap.dedent(
        """
        import os, sys, time
        from pvfc.deploy.realtime import keep_awake
        with keep_awake():
            print(" ".join(open(f"/proc/self/task/{os.getpid()}/children").read().split()),
                  flush=True)
            time.sleep(600)
        """
    )
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        kids = [int(x) for x in p.stdout.readline().split()]
        assert len(kids) == len(os.sched_getaffinity(0))
        p.kill()  # SIGKILL: no finally runs in the parent
        p.wait()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.05)
        assert not any(_alive(k) for k in kids)
    finally:
        p.kill()


def _children() -> list[int]:
    path = f"/proc/self/task/{os.getpid()}/children"
    return [int(x) for x in open(path).read().split()]


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[1][0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("value", [-1, 100, 1000, 2.5])
def test_a_priority_out_of_range_is_refused_naming_the_option(value):
    with pytest.raises(ValueError, match=r"--rt-priority must be in 1\.\.99, got"):
        check_priority(value)


@linux_sched
def test_real_time_priority_reaches_every_thread_and_only_after_the_set_up():
    if not _fifo_allowed():
        pytest.skip("SCHED_FIFO not permitted here")
    code = textwrap.dedent(
        """
        import os, threading
        from pvfc.deploy.realtime import check_priority, real_time_priority
        ev = threading.Event()
        ts = [threading.Thread(target=ev.wait) for _ in range(3)]
        for t in ts:
            t.start()
        check_priority(7)  # the probe leaves the policy as it was
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
        real_time_priority(7)
        tids = [int(t) for t in os.listdir("/proc/self/task")]
        pol = {tid: (os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority)
               for tid in tids}
        ev.set()
        print(len(tids), sorted(set(pol.values())))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    n, policies = out.stdout.split(" ", 1)
    assert int(n) >= 4
    assert policies.strip() == f"[({os.SCHED_FIFO}, 7)]"


@linux_sched
def test_the_robot_process_opens_its_session_before_it_takes_its_priority():
    # the order that removed the set-up's hang (pvfc.deploy.realtime's docstring): the
    # build and the session open under the normal policy
    if not _fifo_allowed():
        pytest.skip("SCHED_FIFO not permitted here")
    code = textwrap.dedent(
        """
        import os
        import pvfc.deploy.processes as p
        class Opened(Exception):
            pass
        def fake_open(**kw):
            raise Opened(os.sched_getscheduler(0))
        p.open_session = fake_open
        try:
            p.run_robot("paper", 0, duration=0.01, priority=7)
        except Opened as e:
            print(e.args[0])
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(out.stdout) == os.SCHED_OTHER


def test_paused_gc_pauses_the_collector_and_counts_the_cycles_made_meanwhile():
    assert gc.isenabled()
    with paused_gc() as g:
        assert not gc.isenabled()
        for _ in range(5):  # five unreachable two-object cycles
            a, b = [], []
            a.append(b)
            b.append(a)
        del a, b
    assert gc.isenabled()
    assert g.collected >= 10
    gc.disable()
    try:
        with paused_gc():
            pass
        assert not gc.isenabled()  # a collector off before stays off
    finally:
        gc.enable()
