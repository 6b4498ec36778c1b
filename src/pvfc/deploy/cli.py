"""The ``pvfc plant`` and ``pvfc robot`` commands (registered by :mod:`pvfc.cli`):
thin wrappers over :func:`pvfc.deploy.processes.run_plant` and
:func:`~pvfc.deploy.processes.run_robot`. Exit codes: 0 done, 1 the run diverged
(plant), 2 invalid input, 4 the other side went silent (robot: the plant, it stopped
commanding; plant: a robot never answered).

The module imports Typer only: the library is imported when a command runs (the
command line's start-up time, as :mod:`pvfc.cli`).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

__all__ = ["commands", "plant", "robot"]

Endpoint = "tcp/127.0.0.1:7447"

#: the two commands as a Typer app of their own (``pvfc.cli`` adds them to ``pvfc``)
commands = typer.Typer(name="pvfc-deploy", add_completion=False)


@commands.command("plant")
def plant(
    scenario: Annotated[str, typer.Argument(help="Preset name or scenario file.")],
    out_dir: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("runs/plant"),
    duration: Annotated[float | None, typer.Option(help="Simulated time (s).")] = None,
    realtime: Annotated[bool, typer.Option(
        "--realtime/--lockstep", help="Wall-clock periods, or wait for every command.")] = False,
    late: Annotated[str, typer.Option(help="Real time: a late command is 'hold' or 'drop'.")] = "hold",
    deadline: Annotated[float, typer.Option(
        help="Real time: a command's deadline after its sample (s).")] = 0.0017,
    listen: Annotated[str, typer.Option(help="zenoh endpoint the robots connect to.")] = Endpoint,
    prefix: Annotated[str, typer.Option(help="Key expressions' prefix.")] = "pvfc",
    rt_priority: Annotated[int, typer.Option(help="SCHED_FIFO priority 1-99 (0: none).")] = 0,
    keep_awake: Annotated[bool | None, typer.Option(
        "--keep-awake/--no-keep-awake",
        help="Keep every core awake for the run (default: in real time).")] = None,
):  # fmt: skip
    """Run a scenario's plant against robot processes (docs/deploy.md); write result.nc."""
    # start-up time: the library (JAX, zenoh) only once the command runs
    from pvfc.deploy.processes import run_plant

    try:
        r = run_plant(scenario, out_dir, duration=duration, listen=listen, prefix=prefix,
                      mode="realtime" if realtime else "lockstep", late=late, deadline=deadline,
                      priority=rt_priority, awake=keep_awake)  # fmt: skip
    except ValueError as e:
        _error(e, 2)
    except RuntimeError as e:  # robots that never answered
        _error(e, 4)
    net = r.extra["network"]
    # a run where no command came in time has no latency to report (None), not a crash
    median = net["latency_ms"]["median"]
    latency = "no command in time" if median is None else f"latency median {median:.3f} ms"
    head = r.status if r.status == "ok" else f"{r.status} ({r.message})"
    print(f"{head}: {net['periods']} periods, {100 * net['on_time']:.2f} % on time, "
          f"{latency}; {_text(out_dir / 'result.nc')}")  # fmt: skip
    raise typer.Exit(0 if r.status == "ok" else 1)


@commands.command("robot")
def robot(
    scenario: Annotated[str, typer.Argument(help="Preset name or scenario file.")],
    index: Annotated[int, typer.Option("--robot", "-r", help="The robot's index i.")],
    duration: Annotated[float | None, typer.Option(help="Simulated time (s).")] = None,
    connect: Annotated[str, typer.Option(help="The plant's zenoh endpoint.")] = Endpoint,
    prefix: Annotated[str, typer.Option(help="Key expressions' prefix.")] = "pvfc",
    timeout: Annotated[float, typer.Option(help="Stop after this long without a sample (s).")] = 5.0,
    rt_priority: Annotated[int, typer.Option(help="SCHED_FIFO priority 1-99 (0: none).")] = 0,
    keep_awake: Annotated[bool, typer.Option(
        "--keep-awake", help="Keep every core awake (a robot on a machine of its own).")] = False,
):  # fmt: skip
    """Run robot i's controller against the plant's sensor messages (docs/deploy.md)."""
    # start-up time: as plant
    from pvfc.deploy.hardware import PlantSilentError
    from pvfc.deploy.processes import run_robot

    try:
        n = run_robot(scenario, index, duration=duration, connect=connect, prefix=prefix,
                      timeout=timeout, priority=rt_priority, awake=keep_awake)  # fmt: skip
    except ValueError as e:
        _error(e, 2)
    except PlantSilentError as e:
        print(str(e), file=sys.stderr)
        raise typer.Exit(4) from None
    print(f"robot {index}: answered {n} samples")


def _text(value) -> str:
    """A user string (a path, a message quoting values) with the characters a terminal
    acts on escaped (:func:`pvfc.safeio.render.plain`)."""
    from pvfc.safeio.render import plain  # start-up: as the commands, once one runs

    return plain(str(value))


def _error(e: Exception, code: int):
    """``error: MESSAGE`` on standard error (escaped, the further lines indented), exit
    ``code``."""
    from pvfc.safeio.render import plain  # start-up: as the commands, once one runs

    text = "\n  ".join(plain(line) for line in str(e).splitlines()) or type(e).__name__
    print(f"error: {text}", file=sys.stderr)
    raise typer.Exit(code) from None

