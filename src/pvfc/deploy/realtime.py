"""What a process does to keep a wall-clock period (issue 30; docs/deploy.md "Real time
on a virtual machine").

Three measures, each switched on only once the process's set-up (the build, XLA's
compilation, the zenoh session) is done:

* :func:`real_time_priority`: ``SCHED_FIFO`` for every thread the process has by then.
  Applied before the set-up it starved the set-up: two robot processes under
  ``SCHED_FIFO`` spun on both cores (one in OpenBLAS waiting for its worker thread during
  ``scipy.linalg.expm``, one in zenoh's connect waiting for the plant) while the plant,
  at the same priority, never ran; the run hung for 10 minutes until killed (the stacks
  read once in session 13 with ``py-spy dump``; the same hang was seen once in session
  12; none in the 14 runs since the change, though it was not reproduced on demand).
* :func:`keep_awake`: one spinning process per core at ``SCHED_IDLE``, the user-space
  form of the kernel's ``idle=poll``: a virtual CPU that idles halts, and the host takes
  its time to wake it. On this project's 2-core VM (haltpoll with
  ``guest_halt_poll_ns=0``), ``paper`` for 60 s in real time was 29.5 % and 86.9 % on time
  without them and 94.2 % and 95.4 % with them started from the shell, nothing else
  changed (session 13; docs/deploy.md has the table). They take only time no other
  thread wants: ``SCHED_IDLE`` runs when nothing else can.
* :func:`paused_gc`: the cyclic garbage collector paused for the loop (its full
  collections walk every object the process holds, and the plant's record grows by a row
  a period); the loop makes no cyclic garbage the collector would have freed (the count
  :func:`paused_gc` reports after the loop; 0 in the runs of docs/deploy.md).
"""

from __future__ import annotations

import contextlib
import gc
import os
import subprocess
import sys

__all__ = ["check_priority", "keep_awake", "paused_gc", "real_time_priority"]

# the spinner: idle class, then spin until its parent is gone (killed or done); the
# parent's pid comes as an argument (read in the spinner, a parent killed before it
# started would leave it polling for its new parent, init, forever)
_SPIN = (
    "import os, sys\n"
    "os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\n"
    "p = int(sys.argv[1])\n"
    "while os.getppid() == p:\n"
    "    for _ in range(100000):\n"
    "        pass\n"
)


def check_priority(priority: int) -> None:
    """Refuse a ``SCHED_FIFO`` priority before any work: out of range, or one the
    system will not grant (tried on this thread and undone at once).

    Parameters
    ----------
    priority : int
        1–99, or 0 (none).

    Raises
    ------
    ValueError
        Naming ``--rt-priority``, the value and what is allowed, or why the system refused.
    """
    if not priority:
        return
    if not (isinstance(priority, int) and 1 <= priority <= 99):
        raise ValueError(f"--rt-priority must be in 1..99, got {priority!r}")
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as e:
        raise ValueError(f"--rt-priority {priority}: the system refused SCHED_FIFO ({e})") from None
    os.sched_setscheduler(0, before[0], before[1])


def real_time_priority(priority: int) -> None:
    """Every thread of this process (and those it starts from now on) under
    ``SCHED_FIFO`` at ``priority`` (the module docstring says why only after the
    set-up); 0: unchanged.

    Parameters
    ----------
    priority : int
        1–99, or 0.

    Raises
    ------
    ValueError
        As :func:`check_priority`.
    """
    check_priority(priority)
    if not priority:
        return
    param = os.sched_param(priority)
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:  # no procfs: this thread only (threads started later inherit it)
        tids = [0]
    for tid in tids:
        with contextlib.suppress(ProcessLookupError):  # a thread that ended meanwhile
            os.sched_setscheduler(tid, os.SCHED_FIFO, param)


@contextlib.contextmanager
def keep_awake(enabled: bool = True):
    """One ``SCHED_IDLE`` spinner per core this process may run on, for the block.

    Parameters
    ----------
    enabled : bool
        ``False``: nothing started.

    Yields
    ------
    int
        The spinners started.

    Notes
    -----
    Each spinner exits when the block ends, and on its own when this process is gone
    (it polls its parent), so a killed plant leaves none behind. Where ``SCHED_IDLE``
    is not available the spinners are not started.
    """
    procs: list[subprocess.Popen] = []
    if enabled and hasattr(os, "SCHED_IDLE"):
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
        for _ in range(cores):
            procs.append(subprocess.Popen(
                [sys.executable, "-c", _SPIN, str(os.getpid())], stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))  # fmt: skip
    try:
        yield len(procs)
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


class paused_gc(contextlib.ContextDecorator):  # noqa: N801 (a context manager, named as one)
    """The cyclic garbage collector paused for the block: what was alive before moved
    out of its sight (``gc.freeze``), collections off; afterwards on again and one
    collection run, whose count of unreachable objects is :attr:`collected`."""

    def __enter__(self):
        self.was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        self.collected = 0
        return self

    def __exit__(self, *exc):
        gc.unfreeze()
        if self.was_enabled:
            gc.enable()
        self.collected = gc.collect()
        return False
