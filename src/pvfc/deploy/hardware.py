"""Where a real robot's driver meets its controller (issue 30 deliver 7; docs/deploy.md
"A hardware template").

:class:`Hardware` is the adapter's contract, three calls a period: :meth:`~Hardware.sample`
(block until this period's readings are taken, return them as a
:class:`~pvfc.deploy.controller.RobotMeasurement`), :meth:`~Hardware.write` (the wheel
torques to the drives) and :meth:`~Hardware.report` (the robot's log row, optional).
:func:`drive` is the loop every robot runs over it.

:class:`DeviceRobot` is the template for a real robot: subclass it and fill in the
device calls (:meth:`~DeviceRobot.wait_period`, :meth:`~DeviceRobot.read_wheel_angles`,
:meth:`~DeviceRobot.read_wheel_rates`, :meth:`~DeviceRobot.read_force`,
:meth:`~DeviceRobot.read_joint_angle`, :meth:`~DeviceRobot.write_wheel_torques`);
:class:`PlantLink` is the adapter whose devices are the plant process over zenoh (the
plant stands in for the robot: ``pvfc robot`` runs :func:`drive` over it).
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np

from pvfc.deploy import network as net
from pvfc.deploy.controller import RobotController, RobotMeasurement
from pvfc.deploy.message import (
    Command,
    Inbox,
    MalformedError,
    SensorMessage,
    Telemetry,
    pack_command,
    pack_telemetry,
    unpack,
)

__all__ = ["DeviceRobot", "Hardware", "PlantLink", "PlantSilentError", "drive"]


class PlantSilentError(RuntimeError):
    """No sensor message came for the robot's timeout: the plant stopped or the link
    is down; the robot stops commanding."""


class Hardware:
    """The adapter between a robot's devices and :func:`drive` (subclass it)."""

    def sample(self) -> tuple[int, RobotMeasurement] | None:
        """Block until period ``k``'s readings are taken; ``(k, measurement)``, or
        ``None`` when the run is over."""
        raise NotImplementedError

    def write(self, k: int, torques: np.ndarray) -> None:
        """Send the wheel torques ``(τ_R, τ_L)`` (N m) answering period ``k``.

        Parameters
        ----------
        k : int
        torques : (2,) ndarray
        """
        raise NotImplementedError

    def report(self, k: int, row: np.ndarray) -> None:
        """The robot's log row of period ``k`` (its estimates, flywheel); default:
        kept nowhere.

        Parameters
        ----------
        k : int
        row : (W,) ndarray
        """


def drive(controller: RobotController, hardware: Hardware, periods: int | None = None) -> int:
    """Robot ``i``'s loop: each period's readings through its controller to its wheels.

    Parameters
    ----------
    controller : RobotController
        Robot ``i``'s compiled step.
    hardware : Hardware
        Its devices.
    periods : int, optional
        Stop after answering period ``periods − 1`` (default: when ``sample`` says so).

    Returns
    -------
    int
        The periods answered.
    """
    serve = getattr(hardware, "serve", None)
    if serve is not None:  # an adapter that answers where its messages arrive
        return serve(controller, periods)
    state = controller.init()
    answered = 0
    while (got := hardware.sample()) is not None:
        k, m = got
        state, u, row = controller.step_logged(state, m)
        hardware.write(k, np.asarray(u))
        hardware.report(k, np.asarray(row))
        answered += 1
        if periods is not None and k >= periods - 1:
            break
    return answered


class DeviceRobot(Hardware):
    """A real robot's adapter: fill in the device calls; the period's clock, the
    measurement's layout and the units are done here.

    Parameters
    ----------
    period : float
        The control period ``T_c`` (s), as the scenario's ``timing.period``.
    """

    def __init__(self, period: float):
        self.period = period
        self.k = 0

    # -- the device calls a driver fills in ------------------------------------------
    def wait_period(self, k: int) -> bool:
        """Block until period ``k`` starts on the robot's clock (``k T_c`` after the
        start); ``False`` ends the run. A real-time loop: ``clock_nanosleep`` or the
        drive's sync signal.

        Parameters
        ----------
        k : int
            The period.
        """
        raise NotImplementedError

    def read_wheel_angles(self) -> tuple[float, float]:
        """The wheel encoders ``(ϕ_R, ϕ_L)`` (rad): ``counts × 2π / counts_per_rev``."""
        raise NotImplementedError

    def read_wheel_rates(self) -> tuple[float, float]:
        """The tachometers (rad/s; read with ``sensors.encoders.velocity: rate``)."""
        raise NotImplementedError

    def read_force(self) -> tuple[float, float]:
        """The force sensor (N, robot frame), after its low-pass filter."""
        raise NotImplementedError

    def read_joint_angle(self) -> float:
        """The joint encoder ``φ − θ_i`` (rad)."""
        raise NotImplementedError

    def write_wheel_torques(self, tau_r: float, tau_l: float) -> None:
        """Command the wheel drives.

        Parameters
        ----------
        tau_r, tau_l : float
            The right and left wheel torques (N m).
        """
        raise NotImplementedError

    # -- the adapter ----------------------------------------------------------------
    def sample(self) -> tuple[int, RobotMeasurement] | None:
        """The device reads of the next period as a measurement (:class:`Hardware`)."""
        k = self.k
        if not self.wait_period(k):
            return None
        self.k += 1
        m = RobotMeasurement(
            np.float64(k) * self.period, np.array(self.read_wheel_angles(), np.float64),
            np.array(self.read_wheel_rates(), np.float64), np.array(self.read_force(), np.float64),
            np.float64(self.read_joint_angle()),
        )  # fmt: skip
        return k, m

    def write(self, k: int, torques: np.ndarray) -> None:
        """The torques to the drives (:class:`Hardware`).

        Parameters
        ----------
        k : int
        torques : (2,) ndarray
        """
        self.write_wheel_torques(float(torques[0]), float(torques[1]))


class PlantLink(Hardware):
    """The plant process as robot ``i``'s devices (``pvfc plant``): its sensor messages
    are the readings, commands and telemetry go back on the robot's command key.

    Each new sample is answered once; a sample that comes again (the plant's lockstep
    re-send) is answered with the last answer; refused messages are counted
    (:attr:`inbox`); the run ends on the plant's end message or after ``timeout``
    seconds without a sample (:class:`PlantSilentError`).

    Parameters
    ----------
    session : zenoh.Session
        Connected to the plant.
    robot : int
        ``i``.
    prefix : str
        The key expressions' prefix.
    timeout : float
        Seconds without a sample, once the first came, before the robot stops.
    startup : float
        Seconds it waits for the first sample.
    log : callable
        Where its one-line messages go.
    """

    def __init__(self, session, robot: int, prefix: str = "pvfc", *, timeout: float = 5.0,
                 startup: float = 300.0, log=print):  # fmt: skip
        self.robot, self.timeout, self.startup, self.log = robot, timeout, startup, log
        self.q: queue.Queue = queue.Queue()
        #: :meth:`serve`'s handler while it runs (else the messages are queued)
        self._handler = None
        self._lock = threading.Lock()
        deliver = self._deliver
        self.subs = [
            session.declare_subscriber(net.sensors_key(prefix, robot),
                                       lambda s: deliver(bytes(s.payload.to_bytes()))),
            # the plant's end of the run (a diverged run ends early): None marks it
            session.declare_subscriber(net.end_key(prefix), lambda s: deliver(None)),
        ]  # fmt: skip
        self.pub = net.publisher(session, net.command_key(prefix, robot))
        self.inbox = Inbox(SensorMessage, robot)
        self.answer: list[bytes] = []
        self.current: SensorMessage | None = None

    def _deliver(self, data: bytes | None) -> None:
        with self._lock:  # the two subscribers' callbacks may come on two threads
            if self._handler is None:
                self.q.put(data)
            else:
                self._handler(data)

    def _silent(self, wait: float) -> PlantSilentError:
        return PlantSilentError(
            f"robot {self.robot}: no sensor message for {wait:g} s after sample "
            f"{self.inbox.last}; stopped commanding"
        )

    def _accept(self, data: bytes | None):
        """One incoming message: ``("end", None)``, ``("new", (k, measurement))`` or
        ``("old", None)`` (refused or a repeat, answered again when it is one)."""
        if data is None:
            self.log(f"robot {self.robot}: the plant ended the run after sample {self.inbox.last}")
            return "end", None
        m = self.inbox.accept(data)
        if m is not None:
            self.current, self.answer = m, []
            return "new", (m.seq, RobotMeasurement(
                np.float64(m.t), np.array(m.wheel_angles, np.float64),
                np.array(m.wheel_rates, np.float64), np.array(m.force, np.float64),
                np.float64(m.joint_angle),
            ))  # fmt: skip
        if self.answer and _is_repeat(data, self.inbox.last):
            for b in self.answer:  # the plant asks again: the answer was lost or late
                self.pub.put(b)
        return "old", None

    def sample(self) -> tuple[int, RobotMeasurement] | None:
        """The next new sensor message as a measurement (:class:`Hardware`)."""
        while True:
            wait = self.timeout if self.answer else self.startup
            try:
                data = self.q.get(timeout=wait)
            except queue.Empty:
                raise self._silent(wait) from None
            kind, got = self._accept(data)
            if kind != "old":
                return got

    def serve(self, controller: RobotController, periods: int | None = None) -> int:
        """:func:`drive`'s loop with each sample answered in the subscriber's callback,
        on zenoh's thread, where the message arrives: handing it to the main thread
        through a queue costs a thread's wake-up on every period (zenoh's callback
        round trip on the idle loopback 0.043 ms median, a channel read by the main
        thread 0.58 ms, session 13). The main thread waits for the end and watches for
        the plant's silence (``timeout``, ``startup``).

        Parameters
        ----------
        controller : RobotController
        periods : int, optional
            Stop after answering period ``periods − 1``.

        Returns
        -------
        int
            The periods answered.
        """
        done, failed = threading.Event(), []
        box = {"state": controller.init(), "answered": 0, "heard": time.monotonic()}

        def handle(data):
            if done.is_set():
                return
            try:
                kind, got = self._accept(data)
                if kind == "end":
                    done.set()
                elif kind == "new":
                    k, m = got
                    box["state"], u, row = controller.step_logged(box["state"], m)
                    self.write(k, np.asarray(u))
                    self.report(k, np.asarray(row))
                    box["answered"] += 1
                    box["heard"] = time.monotonic()
                    if periods is not None and k >= periods - 1:
                        done.set()
            except BaseException as e:  # raised again on the main thread
                failed.append(e)
                done.set()

        with self._lock:
            self._handler = handle
            while not self.q.empty():  # what came before serving began
                handle(self.q.get_nowait())
        try:
            while not done.wait(0.05):
                wait = self.timeout if box["answered"] else self.startup
                if time.monotonic() - box["heard"] > wait:
                    raise self._silent(wait)
        finally:
            with self._lock:
                self._handler = None
        if failed:
            raise failed[0]
        return box["answered"]

    def write(self, k: int, torques: np.ndarray) -> None:
        """The command of sample ``k`` (:class:`Hardware`).

        Parameters
        ----------
        k : int
        torques : (2,) ndarray
        """
        b = pack_command(Command(self.robot, k, self.current.t, time.time(),
                                 (float(torques[0]), float(torques[1]))))  # fmt: skip
        self.answer.append(b)
        self.pub.put(b)

    def report(self, k: int, row: np.ndarray) -> None:
        """The telemetry of sample ``k`` (:class:`Hardware`).

        Parameters
        ----------
        k : int
        row : (W,) ndarray
        """
        b = pack_telemetry(Telemetry(self.robot, k, self.current.t, time.time(),
                                     tuple(np.asarray(row).tolist())))  # fmt: skip
        self.answer.append(b)
        self.pub.put(b)

    def close(self) -> None:
        """Stop listening."""
        for s in self.subs:
            s.undeclare()


def _is_repeat(data: bytes, last: int) -> bool:
    try:
        m = unpack(data)
    except MalformedError:
        return False
    return isinstance(m, SensorMessage) and m.seq == last
