"""The wire layout of robot ``i``'s sensor message and its command, version 1
(docs/deploy.md, issue 30 deliver 2).

Both are fixed little-endian structs ending in a CRC-32 of every byte before it:

=========  ==========  =====  ================================================
message    field       type   meaning
=========  ==========  =====  ================================================
all        magic       4s     ``b"PVFS"`` sensors, ``b"PVFC"`` command, ``b"PVFT"``
all        version     u16    :data:`VERSION`
all        robot       u16    the robot's index ``i``
all        seq         u64    the period ``k`` (a command answers sample ``k``)
all        t           f64    the sample's time ``k T_c`` (s)
all        sent        f64    the sender's wall clock at sending (s, latency)
sensors    wheels      2 f64  encoders ``(ϕ_R, ϕ_L)`` (rad)
sensors    rates       2 f64  tachometers (rad/s)
sensors    force       2 f64  force sensor (N, robot frame)
sensors    joint       f64    joint encoder ``φ − θ_i`` (rad)
command    torques     2 f64  ``(τ_R, τ_L)`` (N m)
telemetry  count       u16    how many values follow (``n``)
telemetry  values      n f64  the robot's row of the loop's sensor and controller log
all        crc         u32    ``zlib.crc32`` of the bytes before it
=========  ==========  =====  ================================================

A telemetry message (magic ``b"PVFT"``) follows each command: the robot's estimates
and flywheel, which the plant's result holds as the simulation's does (its order:
:attr:`pvfc.deploy.RobotController.log_layout`).

:class:`Inbox` is a receiver's gate: a message is applied only if it has the right
length, magic, version and CRC, is for this receiver's robot, holds finite numbers
and is newer than the last one accepted; every refusal is counted by its reason.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections import Counter
from typing import NamedTuple

__all__ = [
    "COMMAND",
    "SENSORS",
    "VERSION",
    "Command",
    "Inbox",
    "MalformedError",
    "SensorMessage",
    "Telemetry",
    "pack_command",
    "pack_sensors",
    "pack_telemetry",
    "unpack",
]

#: the layout's version; a receiver refuses any other
VERSION = 1

_HEAD = "<4sHHQdd"
SENSORS = struct.Struct(_HEAD + "7dI")
COMMAND = struct.Struct(_HEAD + "2dI")
#: a telemetry message's head (then ``count`` f64 and the CRC)
TELEMETRY = struct.Struct(_HEAD + "H")
_MAGIC = {b"PVFS": SENSORS, b"PVFC": COMMAND, b"PVFT": TELEMETRY}


class SensorMessage(NamedTuple):
    """Robot ``i``'s readings at sample ``seq`` (the plant's or its hardware's).

    Attributes
    ----------
    robot, seq : int
    t, sent : float
    wheel_angles, wheel_rates, force : tuple of 2 floats
    joint_angle : float
    """

    robot: int
    seq: int
    t: float
    sent: float
    wheel_angles: tuple[float, float]
    wheel_rates: tuple[float, float]
    force: tuple[float, float]
    joint_angle: float


class Command(NamedTuple):
    """Robot ``i``'s wheel torques answering sample ``seq``.

    Attributes
    ----------
    robot, seq : int
    t, sent : float
    torques : tuple of 2 floats
    """

    robot: int
    seq: int
    t: float
    sent: float
    torques: tuple[float, float]


class Telemetry(NamedTuple):
    """Robot ``i``'s log row at sample ``seq`` (sent after its command).

    Attributes
    ----------
    robot, seq : int
    t, sent : float
    values : tuple of floats
    """

    robot: int
    seq: int
    t: float
    sent: float
    values: tuple


def _sealed(layout: struct.Struct, *values) -> bytes:
    body = layout.pack(*values, 0)[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


def pack_sensors(m: SensorMessage) -> bytes:
    """The sensor message's bytes (:data:`SENSORS`, 92 bytes).

    Parameters
    ----------
    m : SensorMessage
    """
    return _sealed(
        SENSORS, b"PVFS", VERSION, m.robot, m.seq, m.t, m.sent,
        *m.wheel_angles, *m.wheel_rates, *m.force, m.joint_angle,
    )  # fmt: skip


def pack_command(c: Command) -> bytes:
    """The command's bytes (:data:`COMMAND`, 52 bytes).

    Parameters
    ----------
    c : Command
    """
    return _sealed(COMMAND, b"PVFC", VERSION, c.robot, c.seq, c.t, c.sent, *c.torques)


def pack_telemetry(m: Telemetry) -> bytes:
    """The telemetry message's bytes (:data:`TELEMETRY`, then ``8 n + 4`` bytes).

    Parameters
    ----------
    m : Telemetry
    """
    n = len(m.values)
    body = TELEMETRY.pack(b"PVFT", VERSION, m.robot, m.seq, m.t, m.sent, n)
    body += struct.pack(f"<{n}d", *m.values)
    return body + struct.pack("<I", zlib.crc32(body))


class MalformedError(ValueError):
    """A message refused; ``reason`` names why (the :class:`Inbox` counter's key).

    Parameters
    ----------
    reason : str
        Why, in one word (``magic``, ``length``, ``crc``, ``version``, ``non-finite``,
        ``kind``, ``foreign``, ``out-of-order``).
    detail : str
        What was found, for the message.
    """

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


def unpack(data: bytes) -> SensorMessage | Command | Telemetry:
    """A message from its bytes, checked whole.

    Parameters
    ----------
    data : bytes

    Returns
    -------
    SensorMessage, Command or Telemetry

    Raises
    ------
    MalformedError
        With ``reason`` one of ``magic``, ``length``, ``crc``, ``version``,
        ``non-finite``.
    """
    data = bytes(data)
    layout = _MAGIC.get(data[:4])
    if layout is None:
        raise MalformedError("magic", f"{data[:4]!r} is not b'PVFS', b'PVFC' or b'PVFT'")
    size = layout.size
    if layout is TELEMETRY and len(data) >= size:
        size += 8 * TELEMETRY.unpack(data[:size])[-1] + 4
    if len(data) != size:
        raise MalformedError("length", f"{len(data)} bytes, the layout has {size}")
    if layout is TELEMETRY:
        n = TELEMETRY.unpack(data[: TELEMETRY.size])[-1]
        v = (*TELEMETRY.unpack(data[: TELEMETRY.size])[:-1],
             *struct.unpack(f"<{n}dI", data[TELEMETRY.size :]))  # fmt: skip
    else:
        v = layout.unpack(data)
    if v[-1] != zlib.crc32(data[:-4]):
        raise MalformedError("crc", "the checksum does not match the bytes")
    if v[1] != VERSION:
        raise MalformedError("version", f"layout version {v[1]}, this reader knows {VERSION}")
    floats = v[4:-1]
    if not all(math.isfinite(x) for x in floats):
        raise MalformedError("non-finite", "a number is NaN or infinite")
    head = (v[2], v[3], v[4], v[5])
    if layout is SENSORS:
        return SensorMessage(*head, v[6:8], v[8:10], v[10:12], v[12])
    if layout is TELEMETRY:
        return Telemetry(*head, tuple(v[6:-1]))
    return Command(*head, v[6:8])


class Inbox:
    """A receiver's gate for one robot's messages of one kind.

    Parameters
    ----------
    kind : type
        :class:`SensorMessage` (a robot's inbox), :class:`Command` or
        :class:`Telemetry` (the plant's, one each per robot).
    robot : int
        The robot whose messages it takes.

    Attributes
    ----------
    refused : collections.Counter
        Refusals by reason: those of :func:`unpack`, ``kind`` (the other message),
        ``foreign`` (another robot's), ``out-of-order`` (not newer than the last).
    last : int
        The last accepted ``seq`` (``-1`` before any).
    """

    def __init__(self, kind: type, robot: int):
        self.kind = kind
        self.robot = robot
        self.refused: Counter = Counter()
        self.last = -1

    def accept(self, data: bytes) -> SensorMessage | Command | Telemetry | None:
        """The message if it passes every check, else ``None`` (the refusal counted).

        Parameters
        ----------
        data : bytes
        """
        try:
            m = unpack(data)
        except MalformedError as e:
            self.refused[e.reason] += 1
            return None
        if not isinstance(m, self.kind):
            self.refused["kind"] += 1
        elif m.robot != self.robot:
            self.refused["foreign"] += 1
        elif m.seq <= self.last:
            self.refused["out-of-order"] += 1
        else:
            self.last = m.seq
            return m
        return None
