"""The paper's figures drawn in a second process, beside the one that writes the result.

``pvfc run`` starts a :class:`Painter` before it simulates: the child imports Matplotlib
and the figure code on the other core while the run imports JAX and simulates, then
waits for the result on its standard input; the parent sends it when the run is done
and writes ``result.nc`` while the child draws. On the 2-core machine this takes the
figures (≈ 1 s with their imports) off the command's critical path (README, "Speed").

Once the result has arrived, the child forks (:data:`PROCESSES` in all, on POSIX), and
each process draws its share of the figures (:func:`pvfc.viz.figures.share_figures`):
the run is over, so both cores are free, and the fork costs no second import. (Two
children importing Matplotlib during the run took the run's own core: its loop took
0.8 s instead of 0.45 s to load, benchmarks/results.md.)

The child runs at the lowest priority (Linux: ``nice 19``), so that on a busy machine
it takes no time from simulations. It writes only into the folder it is given (the
run's staging folder), and dies with its parent (Linux: ``PR_SET_PDEATHSIG``), so a
killed run leaves nothing behind; without a result (the parent exits first) it exits at
end of input. If the child fails, :meth:`Painter.finish` says so and the caller draws in
its own process. It imports no JAX unless a figure needs it (a path's or obstacles'
outline), and then in float64 as the parent (``JAX_ENABLE_X64=1``).

Run as ``python -m pvfc.viz.painter [N]``: reads one pickled ``(Result, folder)`` and
draws its figures in ``N`` processes (default 1).
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import pickle
import signal
import subprocess
import sys
from pathlib import Path


def _die_with_parent() -> None:  # pragma: no cover - runs in the child before exec
    with contextlib.suppress(OSError):
        os.nice(19)  # only a core nothing else needs (another run's loop, say)
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


#: processes that draw one result's figures side by side (the child and its forks)
PROCESSES = 2


class Painter:
    """A child process that draws one result's figures (in ``processes`` processes).

    Parameters
    ----------
    processes : int
        The child and its forks, each drawing a share (:data:`PROCESSES`; 1 where
        ``os.fork`` is missing).
    """

    def __init__(self, processes: int = PROCESSES):
        if processes < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        if not hasattr(os, "fork"):
            processes = 1
        kw = {"preexec_fn": _die_with_parent} if sys.platform.startswith("linux") else {}
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "pvfc.viz.painter", str(processes)],
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            env={**os.environ, "JAX_ENABLE_X64": "1"}, **kw,
        )  # fmt: skip
        self.sent = False
        self.done = False

    def draw(self, result, folder: Path) -> None:
        """Send the result; the child writes its figures into ``folder``.

        Parameters
        ----------
        result : Result
            The run.
        folder : Path
            Where the PNG files go.
        """
        # the final carry holds JAX arrays (unpickling them imports JAX); no figure uses it
        light = dataclasses.replace(result, final_state=None)
        try:
            pickle.dump((light, str(folder)), self.proc.stdin, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.close()
            self.proc.stdin = None  # closed: communicate() must not flush it
            self.sent = True
        except (BrokenPipeError, OSError):
            self.sent = False

    def finish(self) -> str | None:
        """Wait for the child; ``None`` when it drew the figures, else why not.

        Returns
        -------
        str or None
        """
        if not self.sent:
            self.close()
            return "the figure process was not running"
        _, errs = self.proc.communicate()
        self.done = True
        if self.proc.returncode != 0:
            return (errs or b"").decode(errors="replace").strip()[-2000:] or (
                f"the figure process exited with {self.proc.returncode}"
            )
        return None

    def close(self) -> None:
        """Stop the child if it still runs (no figures wanted, or an error)."""
        if self.done:
            return
        self.done = True
        if self.proc.poll() is None:
            self.proc.kill()
        for f in (self.proc.stdin, self.proc.stderr):
            try:
                if f is not None:
                    f.close()
            except OSError:
                pass
        self.proc.wait()


def _draw_share(result, folder, k: int, n: int) -> None:
    from pvfc.viz.figures import paper_figure_names, paper_figures, share_figures  # start-up

    paper_figures(result, folder, only=share_figures(paper_figure_names(result), k, n))


def main(argv=None) -> int:
    """The child: import the figure code, read ``(Result, folder)``, draw in ``N``
    processes (``argv[0]``, default 1: this one and ``N - 1`` forks), exit.

    A fork dies with this process (``PR_SET_PDEATHSIG``); this process waits for every
    fork and exits with 1 when one failed (its traceback is on the shared stderr).

    Parameters
    ----------
    argv : list of str, optional
        ``[N]``; default ``sys.argv[1:]``.

    Returns
    -------
    int
        The exit status.
    """
    # start-up: the figure code, and what unpickling the result needs, are imported
    # before the result arrives (the point of this process); none of it imports JAX
    import pvfc.scenarios.schema  # start-up (unpickling needs it)
    import pvfc.sim.result  # start-up (unpickling needs it)
    import pvfc.viz.figures  # noqa: F401 - start-up

    argv = sys.argv[1:] if argv is None else argv
    n = int(argv[0]) if argv else 1
    try:
        result, folder = pickle.load(sys.stdin.buffer)
    except EOFError:
        return 0  # the parent needed no figures, or is gone
    forks = []
    for k in range(1, n):
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # pragma: no cover - runs in the fork, which exits through os._exit
            code = 1
            try:
                ppid = os.getppid()
                _die_with_parent()
                if os.getppid() == ppid:  # the parent did not die before the signal was set
                    _draw_share(result, folder, k, n)
                    code = 0
            except BaseException:
                import traceback

                traceback.print_exc()
            finally:
                sys.stderr.flush()
                os._exit(code)
        forks.append(pid)
    failed = False
    try:
        _draw_share(result, folder, 0, n)
    finally:
        for pid in forks:
            _, status = os.waitpid(pid, 0)
            failed = failed or os.waitstatus_to_exitcode(status) != 0
    return 1 if failed else 0


if __name__ == "__main__":
    code = main()
    # the figures are written and closed: skip the interpreter's teardown of Matplotlib
    # and the result (0.2 s, for which the parent waits)
    sys.stderr.flush()
    os._exit(code)
