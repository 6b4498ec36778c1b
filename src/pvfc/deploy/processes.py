"""``pvfc plant`` and ``pvfc robot``: the library functions the two commands wrap
(issue 30; docs/deploy.md).

:func:`run_plant` runs a scenario's plant half (:class:`~pvfc.deploy.lockstep.PlantSide`)
against robot processes over zenoh (:class:`~pvfc.deploy.network.Wire`) and writes
``result.nc`` (the simulation's variables, and the network's record: ``net_latency``,
``net_late``, ``net_zero_torque``, ``tick_jitter``), ``summary.json`` and, in real time,
``net_timing.png`` (the latency and jitter histograms). :func:`run_robot` is one robot's
process (:func:`~pvfc.deploy.hardware.drive` over a :class:`~pvfc.deploy.hardware.PlantLink`).
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from pvfc.deploy.controller import RobotController
from pvfc.deploy.hardware import PlantLink, drive
from pvfc.deploy.lockstep import PlantSide, robot_entries, run_split, split_loop
from pvfc.deploy.network import ENDPOINT, Wire, check_endpoint, open_session
from pvfc.deploy.realtime import check_priority, keep_awake, paused_gc, real_time_priority
from pvfc.io.output import OutputSet, summary_json
from pvfc.runtime import configure
from pvfc.safeio.places import written
from pvfc.safeio.render import quote
from pvfc.scenarios.checks import run_checks
from pvfc.scenarios.limits import log_bytes
from pvfc.scenarios.run import result_of

__all__ = ["network_summary", "run_plant", "run_robot", "timing_figure"]


def run_plant(scenario, out_dir, *, duration: float | None = None, mode: str = "lockstep",
              listen: str = ENDPOINT, prefix: str = "pvfc", deadline: float = 0.0017,
              late: str = "hold", robot_timeout: float = 2.0, priority: int = 0,
              awake: bool | None = None):  # fmt: skip
    """The plant's process: the scenario's plant stepped against the robots' commands
    over the network, its result written to ``out_dir``.

    Parameters
    ----------
    scenario : str, path or Scenario
        The scenario (its robots' controllers must be deployable).
    out_dir : path
        Where ``result.nc``, ``summary.json`` (and ``net_timing.png`` in real time) go.
    duration : float, optional
        Override of the simulated time (s).
    mode : ``"lockstep"`` or ``"realtime"``
        The timing mode (:class:`~pvfc.deploy.network.Wire`).
    listen : str
        The zenoh endpoint the robots connect to.
    prefix : str
        The key expressions' prefix.
    deadline : float
        Real time: how long after its sample a command may come (s).
    late : ``"hold"`` or ``"drop"``
        Real time: what a late command becomes.
    robot_timeout : float
        Lockstep: seconds a sample waits for a silent robot before zero torque.
    priority : int
        A real-time scheduling priority (``SCHED_FIFO``, 1–99) for this process's
        threads once its set-up is done (:mod:`pvfc.deploy.realtime`); 0 (the default)
        leaves the scheduling as it is.
    awake : bool, optional
        Keep every core awake for the run (:func:`~pvfc.deploy.realtime.keep_awake`);
        default: in real time only.

    Returns
    -------
    Result
        Its ``extra["network"]`` holds :func:`network_summary`.
    """
    check_plant_options(mode, late, deadline, robot_timeout, listen)  # before any work
    check_priority(priority)
    awake = mode == "realtime" if awake is None else bool(awake)
    built, _ = split_loop(scenario, duration, controllers=False)
    loop = built.loop
    # the output folder checked before the robots are waited for (a set, as ``pvfc run``)
    oset = OutputSet.prepare(out_dir, need_bytes=log_bytes(built.scenario))
    with oset:
        result = _serve(built, loop, listen, prefix, mode, deadline, late, robot_timeout,
                        priority, awake)  # fmt: skip
        with written(out_dir):
            result.save(oset.staging / "result.nc")
            # standard JSON, as pvfc run's (a NaN metric is null, not NaN)
            (oset.staging / "summary.json").write_text(summary_json(
                {"status": result.status, "metrics": result.metrics,
                 "network": result.extra["network"]}))  # fmt: skip
            if mode == "realtime":
                timing_figure(result.data, oset.staging / "net_timing.png")
            oset.commit()
    return result


def check_plant_options(mode: str, late: str, deadline: float, robot_timeout: float,
                        listen: str) -> None:  # fmt: skip
    """Refuse :func:`run_plant`'s options before any work.

    Parameters
    ----------
    mode, late : str
        As :func:`run_plant`'s.
    deadline, robot_timeout : float
        Seconds, finite, in ``(0, MAX_WAIT_S]``.
    listen : str
        The zenoh endpoint (:func:`~pvfc.deploy.network.check_endpoint`).

    Raises
    ------
    ValueError
        Naming the option, the value and what is allowed.
    """
    if mode not in ("lockstep", "realtime"):
        raise ValueError(f"mode must be lockstep or realtime, got {quote(mode)}")
    if late not in ("hold", "drop"):
        raise ValueError(f"--late must be hold or drop, got {quote(late)}")
    _seconds(deadline, "--deadline", MAX_WAIT_S)
    _seconds(robot_timeout, "robot_timeout", MAX_WAIT_S)
    check_endpoint(listen, "--listen")


#: the longest deadline or silence a process waits for (s)
MAX_WAIT_S = 3600.0


def _seconds(value: float, option: str, most: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 < value <= most):
        raise ValueError(f"{option} must be a number of seconds in (0, {most:g}], got {value!r}")


def _serve(built, loop, listen, prefix, mode, deadline, late, robot_timeout, priority, awake):
    """The plant's run against the robots, and its result."""
    plant = PlantSide(loop)
    width = sum(int(np.prod(loop.layout[n][1:])) for n in robot_entries(loop))
    session = open_session(listen=listen)
    try:
        wire = Wire(session, loop.n, width, prefix, mode=mode, period=loop.timing.period,
                    deadline=deadline, late=late, robot_timeout=robot_timeout)  # fmt: skip
        # the set-up done: only now the measures of pvfc.deploy.realtime
        with keep_awake(awake) as spinners, paused_gc() as gcp:
            real_time_priority(priority)
            run = run_split(loop, wire, plant)
        wire.end(run.status["status"], loop.timing.n_periods - 1)
        time.sleep(0.2)  # the end announced before the session closes
    finally:
        session.close()
    K = len(run.time)
    every = loop.timing.log_every
    for name, rows in wire.record.items():
        if rows:
            run.data[name] = np.asarray(rows)[::every][:K]
    _, margins = run_checks(built)
    result = result_of(run, built, margins.to_dict())
    result.extra["network"] = network_summary(result.data, wire, mode)
    # what pvfc.deploy.realtime did for the run
    result.extra["network"]["realtime"] = {
        "priority": priority, "keep_awake": spinners, "gc_collected_after": gcp.collected}
    # whether the plant's programs contract a·b + c (pvfc.runtime): lockstep is the
    # uncut run's bits only with FMA off in every process (docs/deploy.md)
    result.extra["network"]["fma"] = configure()["fma"]
    return result


def network_summary(data: dict, wire: Wire, mode: str) -> dict:
    """The network's record in numbers: periods on time, latencies, jitter, refusals.

    Parameters
    ----------
    data : dict
        The result's variables (``net_*``, ``tick_jitter``).
    wire : Wire
        The exchange (its inboxes' refusal counters).
    mode : str
        The timing mode.

    Returns
    -------
    dict
        ``mode``, ``periods``, ``on_time`` (fraction of periods with every command in
        time), ``late`` (per robot), ``zero_torque_s`` (per robot: when the plant applied
        zero torque, the first and last sample's time), ``latency_ms`` (median, p99, max),
        ``jitter_ms`` (median, p99, max), ``refused`` (per robot and reason).
    """
    late = np.asarray(data["net_late"])
    lat = np.asarray(data["net_latency"])
    zero = np.asarray(data["net_zero_torque"])
    t = np.arange(len(late)) * wire.period
    out = {
        "mode": mode,
        "periods": len(late),
        "on_time": float(np.mean(~np.any(late > 0, axis=1) & ~np.any(zero > 0, axis=1))),
        "late": [int(x) for x in late.sum(0)],
        "zero_torque_s": [
            [float(t[z > 0][0]), float(t[z > 0][-1])] if np.any(z > 0) else None for z in zero.T
        ],
        # real time: sample 0 is the lockstep start (it waits for every robot to be up)
        "latency_ms": _stats(lat[1:] if mode == "realtime" else lat),
        "refused": {
            str(i): {**dict(c.refused), **{f"telemetry {k}": v for k, v in tm.refused.items()}}
            for i, (c, tm) in enumerate(zip(wire.commands, wire.telemetry, strict=True))
        },
        "refused_key": wire.refused_key,
    }
    if "tick_jitter" in data:
        out["jitter_ms"] = _stats(np.asarray(data["tick_jitter"])[1:])
    return out


def _stats(a) -> dict:
    a = np.asarray(a, float).ravel()
    a = a[np.isfinite(a)] * 1e3
    if not a.size:
        return {"median": None, "p99": None, "max": None}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def timing_figure(data: dict, path) -> Path:
    """The latency (every robot's commands) and the tick jitter as histograms.

    Parameters
    ----------
    data : dict
        The result's variables (``net_latency``, ``tick_jitter``).
    path : path
        The PNG written.

    Returns
    -------
    Path
    """
    import matplotlib  # start-up time: the figure only when asked for

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # start-up time: as above

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    # sample 0 is the lockstep start (it waits for the robots); beyond the 99.9th
    # percentile, one overflow bin, counted in the label
    lat = np.asarray(data["net_latency"], float)[1:] * 1e3
    top = float(np.nanpercentile(lat, 99.9))
    for i in range(lat.shape[1]):
        x = lat[:, i][np.isfinite(lat[:, i])]
        over = int(np.sum(x > top))
        axes[0].hist(np.minimum(x, top), bins=80, histtype="step", log=True,
                     label=f"robot {i} ({over} beyond {top:.2f} ms)")  # fmt: skip
    axes[0].set(xlabel="sample sent → command received (ms)", ylabel="periods")
    axes[0].legend(fontsize=8)
    if "tick_jitter" in data:
        j = np.asarray(data["tick_jitter"], float)[1:] * 1e3
        j = j[np.isfinite(j)]
        top = float(np.percentile(j, 99.9))
        axes[1].hist(np.minimum(j, top), bins=80, log=True, color="C2",
                     label=f"{int(np.sum(j > top))} beyond {top:.2f} ms")  # fmt: skip
        axes[1].legend(fontsize=8)
    axes[1].set(xlabel="sample taken after its due time (ms)", ylabel="periods")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)


def run_robot(scenario, robot: int, *, duration: float | None = None, connect: str = ENDPOINT,
              prefix: str = "pvfc", timeout: float = 5.0, priority: int = 0,
              awake: bool = False, log=print) -> int:  # fmt: skip
    """Robot ``robot``'s process: its controller answering the plant's samples.

    Parameters
    ----------
    scenario : str, path or Scenario
        The scenario (the same the plant runs).
    robot : int
        The robot's index.
    duration : float, optional
        Override of the simulated time (s): the robot stops after the last period.
    connect : str
        The plant's zenoh endpoint.
    prefix : str
        The key expressions' prefix.
    timeout : float
        Seconds without a sample before it stops
        (:class:`~pvfc.deploy.hardware.PlantSilentError`).
    priority : int
        As :func:`run_plant`'s.
    awake : bool
        Keep every core awake (:func:`~pvfc.deploy.realtime.keep_awake`): for a robot on
        a machine of its own (a plant on the same machine keeps its cores awake already).
    log : callable
        Where its messages go.

    Returns
    -------
    int
        The samples it answered.
    """
    _seconds(timeout, "--timeout", MAX_WAIT_S)  # before any work
    check_endpoint(connect, "--connect")
    check_priority(priority)
    built, _ = split_loop(scenario, duration, controllers=False)
    rc = RobotController.from_scenario(built.scenario, robot)
    session = open_session(connect=connect)
    link = PlantLink(session, robot, prefix, timeout=timeout, log=log)
    try:
        # the set-up done: only now the measures of pvfc.deploy.realtime
        with keep_awake(awake), paused_gc():
            real_time_priority(priority)
            n = drive(rc, link, built.loop.timing.n_periods)
        if link.inbox.refused:
            log(f"robot {robot}: refused {dict(link.inbox.refused)}")
        return n
    finally:
        link.close()
        session.close()
