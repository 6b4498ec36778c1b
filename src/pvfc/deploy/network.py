"""The plant and the robots as processes over eclipse-zenoh (issue 30, deliver 2, 3, 6;
docs/deploy.md).

One key expression per robot and direction, so that robot ``i``'s process subscribes to
its own sensors and nothing else:

* ``{prefix}/robot/{i}/sensors``: the plant's :class:`~pvfc.deploy.message.SensorMessage`
  of robot ``i`` (published by the plant only);
* ``{prefix}/robot/{i}/command``: robot ``i``'s
  :class:`~pvfc.deploy.message.Command`, then its
  :class:`~pvfc.deploy.message.Telemetry` (the plant subscribes to ``{prefix}/robot/*/command``
  and routes by the key's index; an :class:`~pvfc.deploy.message.Inbox` per robot and kind
  refuses what is not that robot's).

:class:`Wire` is the plant's exchange for :func:`pvfc.deploy.lockstep.run_split`:

* ``lockstep``: each sample waits for every robot's command and telemetry (re-sending the
  sample every :data:`RESEND_S` until they come, which also covers a robot that
  subscribes late); a robot silent for ``robot_timeout`` seconds gets zero torque for
  that period (``net_zero_torque``), and the plant goes on;
* ``realtime``: sample ``k`` is taken at ``start + k T`` on the wall clock; the commands
  that have come by ``start + k T + deadline`` are applied; a late one is counted
  (``net_late``) and the robot's last torque is held over the period; the late command
  itself is applied at the next period unless a newer came (``late = hold``) or never
  (``late = drop``).

Robot ``i``'s process is :func:`pvfc.deploy.hardware.drive` over a
:class:`~pvfc.deploy.hardware.PlantLink`: it answers each new sample with its command
and telemetry, re-sends its last answer when a sample comes again, and stops
(:class:`~pvfc.deploy.hardware.PlantSilentError`) when no sample has come for
``timeout`` seconds or the plant announces the end.
"""

from __future__ import annotations

import json
import queue
import time

import numpy as np

from pvfc.deploy.lockstep import Exchanged, measurement_of
from pvfc.deploy.message import (
    Command,
    Inbox,
    MalformedError,
    SensorMessage,
    Telemetry,
    pack_sensors,
    unpack,
)
from pvfc.safeio.render import clip, quote

__all__ = [
    "RESEND_S", "Wire", "check_endpoint", "command_key", "end_key", "open_session", "publisher",
    "sensors_key",
]  # fmt: skip

#: a lockstep sample is published again after this long without every answer (s)
RESEND_S = 0.05
#: after the last period, how long the plant waits for telemetry still on its way (s)
FINISH_S = 0.5
#: samples whose telemetry rows a late message may still fill in
ROWS_KEPT = 1000
#: how long sample 0 waits for robots that never answered (they compile first) (s)
STARTUP_S = 300.0
#: the default endpoint: loopback only
ENDPOINT = "tcp/127.0.0.1:7447"


def open_session(listen: str | None = None, connect: str | None = None):
    """A zenoh peer session on explicit endpoints only (no multicast scouting).

    Parameters
    ----------
    listen : str, optional
        An endpoint to listen on (the plant: ``tcp/127.0.0.1:7447``).
    connect : str, optional
        An endpoint to connect to (a robot: the plant's).

    Returns
    -------
    zenoh.Session
    """
    import zenoh  # start-up time: the network's library, loaded by its processes only

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        _endpoint(c, "listen", listen)
    if connect:
        _endpoint(c, "connect", connect)
        # a peer started before the plant listens keeps trying (zenoh's own retry; with
        # its default timeout of 0 it tries once and gives up)
        c.insert_json5("connect/timeout_ms", "100")
        c.insert_json5("connect/exit_on_failure", "false")
        c.insert_json5("connect/retry", json.dumps(
            {"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}))
    try:
        return zenoh.open(c)
    except zenoh.ZError as e:  # the port taken, an address not of this machine
        where = f"--listen {quote(listen)}" if listen else f"--connect {quote(connect)}"
        raise ValueError(f"{where}: zenoh cannot open it ({_zenoh_reason(e)})") from None


def check_endpoint(endpoint: str, option: str) -> None:
    """Refuse an endpoint zenoh cannot read (before any work).

    Parameters
    ----------
    endpoint : str
        E.g. ``tcp/127.0.0.1:7447``.
    option : str
        ``--listen`` or ``--connect``, for the message.

    Raises
    ------
    ValueError
        Naming the option, the value and the form zenoh expects.
    """
    import zenoh  # start-up time: as open_session

    _endpoint(zenoh.Config(), option.lstrip("-"), endpoint)


def _endpoint(config, key: str, endpoint: str) -> None:
    import zenoh  # start-up time: as open_session

    try:
        config.insert_json5(f"{key}/endpoints", json.dumps([endpoint]))
    except zenoh.ZError as e:
        raise ValueError(
            f"--{key} {quote(endpoint)}: not a zenoh endpoint; expected "
            f"PROTOCOL/ADDRESS, e.g. {ENDPOINT} ({_zenoh_reason(e)})"
        ) from None


def _zenoh_reason(e) -> str:
    """zenoh's message without its source location and debug structure."""
    text = str(e)
    for cut in (" at /", " at src/", ", location"):
        text = text.split(cut)[0]
    text = text.removeprefix('Json5Err(Message { msg: "').strip('"')
    return clip(text, 200)


def publisher(session, key: str):
    """A publisher on ``key`` that sends each message at once.

    Parameters
    ----------
    session : zenoh.Session
    key : str
    """
    import zenoh  # start-up time: as open_session

    # express: sent at once, not batched with later messages (one message a period)
    return session.declare_publisher(
        key, express=True, congestion_control=zenoh.CongestionControl.BLOCK
    )


def sensors_key(prefix: str, i: int) -> str:
    """Robot ``i``'s sensor key expression.

    Parameters
    ----------
    prefix : str
    i : int
    """
    return f"{prefix}/robot/{i}/sensors"


def command_key(prefix: str, i: int | str) -> str:
    """Robot ``i``'s command key expression (``"*"``: every robot's).

    Parameters
    ----------
    prefix : str
    i : int or str
    """
    return f"{prefix}/robot/{i}/command"


def end_key(prefix: str) -> str:
    """The key expression on which the plant announces the run's end.

    Parameters
    ----------
    prefix : str
    """
    return f"{prefix}/end"


def _robot_of(key: str) -> int | None:
    parts = str(key).split("/")
    try:
        return int(parts[-2])
    except (ValueError, IndexError):
        return None


class Wire:
    """The plant's exchange over zenoh (the module docstring).

    Parameters
    ----------
    session : zenoh.Session
        The plant's session.
    n : int
        Robots.
    width : int
        Values of one robot's telemetry row.
    prefix : str
        The key expressions' prefix.
    mode : ``"lockstep"`` or ``"realtime"``
    period : float
        The control period ``T_c`` (s).
    deadline : float
        Real time: how long after its sample a command may come (s).
    late : ``"hold"`` or ``"drop"``
        Real time: what a late command becomes.
    robot_timeout : float
        Lockstep: how long a sample waits for a silent robot before its period runs with
        zero torque for that robot (s).

    Attributes
    ----------
    commands, telemetry : list of Inbox
        One per robot (their ``refused`` counters).
    record : dict of str to list
        Per period: ``net_latency`` (N), ``net_late`` (N), ``net_zero_torque`` (N),
        ``tick_jitter`` (the sample's start after its due time, s).
    """

    def __init__(self, session, n: int, width: int, prefix: str = "pvfc", *,
                 mode: str = "lockstep", period: float = 0.002, deadline: float = 0.0017,
                 late: str = "hold", robot_timeout: float = 2.0):  # fmt: skip
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be lockstep or realtime, got {mode!r}")
        if late not in ("hold", "drop"):
            raise ValueError(f"late must be hold or drop, got {late!r}")
        self.n, self.width, self.mode, self.period = n, width, mode, period
        self.deadline, self.late, self.robot_timeout = deadline, late, robot_timeout
        self.pubs = [publisher(session, sensors_key(prefix, i)) for i in range(n)]
        self.end_pub = publisher(session, end_key(prefix))
        self.q: queue.Queue = queue.Queue()
        self.sub = session.declare_subscriber(
            command_key(prefix, "*"),
            lambda s: self.q.put((time.time(), str(s.key_expr), bytes(s.payload.to_bytes()))),
        )
        self.commands = [Inbox(Command, i) for i in range(n)]
        self.telemetry = [Inbox(Telemetry, i) for i in range(n)]
        self.refused_key = 0  # messages on a key of no robot of this plant
        self.u = np.zeros((n, 2))  # the torques held (zero before any command)
        self.pending: list[Command | None] = [None] * n  # real time: a late command held
        self.record: dict[str, list] = {
            "net_latency": [], "net_late": [], "net_zero_torque": [], "tick_jitter": []
        }  # fmt: skip
        self.start: float | None = None
        #: the telemetry rows of the last ROWS_KEPT samples (sample -> (N, W) array), by
        #: reference: the run's log holds them (pvfc.deploy.lockstep.run_split)
        self._rows: dict[int, np.ndarray] = {}
        self.first_sent: dict[int, float] = {}  # sample -> its first publication's time
        self._lat: dict[tuple[int, int], float] = {}  # (sample, robot) -> latency, not yet recorded
        # None until a robot's first answer: a robot still starting is waited for
        self.last_heard: list[float | None] = [None] * n
        self.opened = time.monotonic()

    def finish(self, wait: float = FINISH_S) -> None:
        """After the last period: the telemetry still on its way taken in, for up to
        ``wait`` seconds or until every kept row is complete.

        In real time the plant moves on once every command is in; each robot's
        telemetry follows its command and, for the robot that answered last, comes
        after the period (before this, 51 % and 75 % of the two robots' rows of a
        60 s paper run stayed NaN, session 14): :meth:`_take` fills such a row in
        while later periods run, this takes in those of the last ones.

        Parameters
        ----------
        wait : float
            The longest wait (s).
        """
        end = time.monotonic() + wait
        while (left := end - time.monotonic()) > 0:
            last = max(self._rows, default=None)
            if last is None or not np.isnan(self._rows[last]).any():
                return
            self._take(left, {}, {}, {})

    def heard_from(self) -> set[int]:
        """The robots that have answered at least once."""
        return {i for i, h in enumerate(self.last_heard) if h is not None}

    def end(self, status: str, k: int) -> None:
        """Tell the robots the run is over (``status`` after sample ``k``).

        Parameters
        ----------
        status : str
            ``ok`` or ``diverged``.
        k : int
            The last sample.
        """
        self.end_pub.put(f"{status} {k}".encode())

    def _publish(self, k: int, t: float, reading, robots) -> float:
        sent = time.time()
        self.first_sent.setdefault(k, sent)
        self.first_sent.pop(k - 1000, None)
        for i in robots:
            m = measurement_of(t, reading, i)
            self.pubs[i].put(pack_sensors(SensorMessage(
                i, k, t, sent, tuple(m.wheel_angles), tuple(m.wheel_rates), tuple(m.force),
                float(m.joint_angle))))  # fmt: skip
        return sent

    def _take(self, timeout: float, got_cmd: dict, got_tele: dict, arrived: dict) -> bool:
        """One incoming message into its robot's inboxes; ``False`` on timeout."""
        try:
            when, key, data = self.q.get(timeout=max(timeout, 0.0))
        except queue.Empty:
            return False
        i = _robot_of(key)
        if i is None or not 0 <= i < self.n:
            self.refused_key += 1
            return True
        try:
            kind = type(unpack(data))
        except MalformedError:  # counted by the inbox its magic names (else the command's)
            kind = Telemetry if data[:4] == b"PVFT" else Command
        box = self.telemetry[i] if kind is Telemetry else self.commands[i]
        m = box.accept(data)
        if m is None:
            return True
        self.last_heard[i] = time.monotonic()
        if isinstance(m, Telemetry):
            row = self._rows.get(m.seq)
            if row is not None:  # its period is over: the row it was missing, filled in
                if len(m.values) == self.width:
                    row[i] = m.values
            else:
                got_tele[i] = m
        else:
            got_cmd[i] = m
            arrived[i] = when
            # from its sample's first publication, whenever it comes (late ones too)
            self._lat[(m.seq, i)] = when - self.first_sent.get(m.seq, np.nan)
        return True

    def __call__(self, k: int, t: float, reading) -> Exchanged:
        """Sample ``k``'s readings out, the robots' commands and telemetry in.

        Parameters
        ----------
        k : int
            The period.
        t : float
            Its time ``k T_c`` (s).
        reading : Reading
            Every robot's rows.

        Returns
        -------
        Exchanged
        """
        if self.mode == "realtime":
            return self._realtime(k, t, reading)
        return self._lockstep(k, t, reading)

    def _lockstep(self, k, t, reading) -> Exchanged:
        got_cmd: dict = {}
        got_tele: dict = {}
        arrived: dict = {}
        waiting = set(range(self.n))
        sent = self._publish(k, t, reading, waiting)
        last_send = time.monotonic()
        zero = np.zeros(self.n, bool)
        while waiting:
            self._take(RESEND_S, got_cmd, got_tele, arrived)
            done = {i for i in waiting if i in got_cmd and i in got_tele
                    and got_cmd[i].seq == k and got_tele[i].seq == k}  # fmt: skip
            waiting -= done
            now = time.monotonic()
            if k == 0 and now - self.opened > STARTUP_S and waiting - self.heard_from():
                raise RuntimeError(
                    f"robots {sorted(waiting - self.heard_from())} never answered in "
                    f"{STARTUP_S:g} s (started? connected to this plant's endpoint?)"
                )
            for i in list(waiting):
                heard = self.last_heard[i]
                if heard is not None and now - heard > self.robot_timeout:
                    zero[i] = True  # silent: this period without it
                    waiting.discard(i)
            if waiting and now - last_send > RESEND_S:
                sent = self._publish(k, t, reading, waiting)
                last_send = now
        return self._exchanged(k, sent, got_cmd, got_tele, arrived, zero, np.zeros(self.n, bool))

    def _realtime(self, k, t, reading) -> Exchanged:
        if self.start is None:  # sample 0 in lockstep: every robot answers before the clock
            out = self._lockstep(k, t, reading)
            self.record["net_late"][-1][:] = 0.0
            self.record["tick_jitter"].append(0.0)
            self.start = time.monotonic() - k * self.period
            return out
        due = self.start + k * self.period
        while (late_by := due - time.monotonic()) > 0:
            time.sleep(min(late_by, 0.0002) if late_by < 0.001 else late_by - 0.0008)
        self.record["tick_jitter"].append(time.monotonic() - due)
        got_cmd: dict = {}
        got_tele: dict = {}
        arrived: dict = {}
        sent = self._publish(k, t, reading, range(self.n))
        end = due + self.deadline
        while (left := end - time.monotonic()) > 0:
            self._take(left, got_cmd, got_tele, arrived)
            if all(i in got_cmd and got_cmd[i].seq == k for i in range(self.n)):
                break
        late = np.array([not (i in got_cmd and got_cmd[i].seq == k) for i in range(self.n)])
        return self._exchanged(k, sent, got_cmd, got_tele, arrived, np.zeros(self.n, bool), late)

    def _exchanged(self, k, sent, got_cmd, got_tele, arrived, zero, late) -> Exchanged:
        tele = np.full((self.n, self.width), np.nan)
        latency = np.full(self.n, np.nan)
        for i in range(self.n):
            c = got_cmd.get(i)
            if zero[i]:
                self.u[i] = 0.0
            elif c is not None and c.seq == k:
                self.u[i] = c.torques
                self.pending[i] = None
            elif late[i]:
                if c is not None and self.late == "hold":  # an older sample's, come late
                    self.pending[i] = c
                p = self.pending[i]
                if p is not None and self.late == "hold":  # held from the last period
                    self.u[i] = p.torques
                    self.pending[i] = None
            tm = got_tele.get(i)
            if tm is not None and tm.seq == k and len(tm.values) == self.width:
                tele[i] = tm.values
        self._rows[k] = tele  # a robot's row that comes later is filled in (_take)
        self._rows.pop(k - ROWS_KEPT, None)
        self.record["net_latency"].append(latency)
        rec = self.record["net_latency"]
        for (j, i), v in list(self._lat.items()):
            if j < len(rec):
                rec[j][i] = v
                del self._lat[(j, i)]
        self.record["net_late"].append(np.asarray(late, float))
        self.record["net_zero_torque"].append(zero.astype(float))
        return Exchanged(self.u.copy(), tele)
