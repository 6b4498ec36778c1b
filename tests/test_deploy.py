"""pvfc.deploy (issue 30): robot i's controller as a compiled step of its own, fed the
readings the simulation's sensors take, against the simulation's torques; the wire
layout's round trip and its refusals (hypothesis over random bytes)."""

import math
import struct
import zlib

import jax
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pvfc.deploy import (
    Command,
    Inbox,
    MalformedError,
    RobotController,
    RobotMeasurement,
    SensorMessage,
    pack_command,
    pack_sensors,
    record_readings,
    unpack,
)
from pvfc.deploy.message import COMMAND, SENSORS, VERSION
from pvfc.scenarios.build import build
from pvfc.scenarios.load import load_scenario
from pvfc.scenarios.run import simulate_scenario

DURATION = 10.0


@pytest.fixture(scope="module")
def paper():
    """paper for 10 s: the simulation's torques, and each period's readings, torques and
    states from the loop's own period run as a scan of its own."""
    s = load_scenario("paper", duration=DURATION)
    loop = build(s).loop
    K = round(DURATION / loop.timing.period)
    ds = simulate_scenario(s).to_xarray()
    sim = np.stack([np.asarray(ds["torque_right"]), np.asarray(ds["torque_left"])], -1)
    return s, sim, record_readings(loop, K)


def _measurement(t, r, k, i):
    return RobotMeasurement(
        t[k], r.wheel_angles[k, i], r.wheel_rates[k, i], r.force[k, i], r.joint_angle[k, i]
    )


@pytest.mark.parametrize("robot", [0, 1])
def test_deployed_step_is_the_simulations(paper, robot):
    """Robot i's deployed step, fed its own readings of every period, commands the
    simulation's torques. Bit for bit they differ: XLA on the CPU contracts a·b + c into
    one FMA where both land in one fused kernel, so the same function rounds by where it
    is compiled (the loop's own period, scanned apart from the run's chunks, differs from
    the run by as much). So: one step from the loop's state rows within 1e-12 of the
    torques' scale, the step run alone for 10 s within 1e-11, as the loop's own re-scan.
    """
    s, sim, (t, r, u, (ss, cs)) = paper
    u = np.asarray(u)
    scale = np.abs(sim[:, robot]).max()
    assert scale > 0.1
    assert np.abs(u[:, robot] - sim[:, robot]).max() <= 1e-11 * scale
    rc = RobotController.from_scenario(s, robot=robot)
    state = rc.init()
    alone, one = [], []
    # the rows as NumPy arrays: a JAX array's row is one dispatched operation each (issue 37)
    rows_np = jax.tree.map(np.asarray, (ss, cs))
    for k in range(len(t)):
        m = _measurement(t, r, k, robot)
        state, tq = rc.step(state, m)
        alone.append(np.asarray(tq))
        at_k = [jax.tree.map(lambda x, k=k: x[k], tree) for tree in rows_np]
        rows = rc.state_from(*at_k)
        one.append(np.asarray(rc.step(rows, m)[1]))
    assert np.abs(np.array(one) - u[:, robot]).max() <= 1e-12 * scale
    assert np.abs(np.array(alone) - sim[:, robot]).max() <= 1e-11 * scale


def test_deployed_step_cost(paper):
    """The median of 10⁴ calls is far inside the 2 ms period (printed: µs)."""
    rc = RobotController.from_scenario(paper[0], robot=0)
    us = rc.cost(10_000)
    print(f"deployed step: {us:.1f} us median of 1e4 calls")
    assert us < 1000.0


@pytest.mark.parametrize(
    ("overrides", "match"),
    [
        ({"controller__type": "centralized"}, "decentralized"),
        ({"sensors__encoders__slip_std": 0.01}, "slip"),
        ({"sensors__dead_reckoning": False}, "dead_reckoning"),
    ],
)
def test_not_deployable_refused(overrides, match):
    with pytest.raises(ValueError, match=match):
        RobotController.from_scenario(load_scenario("paper", **overrides), robot=0)


def test_robot_out_of_range_refused():
    with pytest.raises(ValueError, match=r"0\.\.1"):
        RobotController.from_scenario("paper", robot=2)


# -- the wire layout -------------------------------------------------------------------
finite = st.floats(allow_nan=False, allow_infinity=False)
u16 = st.integers(0, 2**16 - 1)
u64 = st.integers(0, 2**64 - 1)
pair = st.tuples(finite, finite)
sensor_messages = st.builds(SensorMessage, u16, u64, finite, finite, pair, pair, pair, finite)
commands = st.builds(Command, u16, u64, finite, finite, pair)


def _bits(x):
    return struct.pack("<d", x)


@settings(max_examples=300, deadline=None)
@given(sensor_messages)
def test_sensor_message_round_trip(m):
    data = pack_sensors(m)
    assert len(data) == SENSORS.size == 92
    back = unpack(data)
    assert isinstance(back, SensorMessage)
    assert back[:2] == m[:2]
    flat = lambda x: [v for f in x[2:] for v in (f if isinstance(f, tuple) else (f,))]  # noqa: E731
    assert [_bits(v) for v in flat(back)] == [_bits(v) for v in flat(m)]


@settings(max_examples=300, deadline=None)
@given(commands)
def test_command_round_trip(c):
    data = pack_command(c)
    assert len(data) == COMMAND.size == 52
    back = unpack(data)
    assert isinstance(back, Command) and back[:2] == c[:2]
    assert [_bits(v) for v in (back.t, back.sent, *back.torques)] == [
        _bits(v) for v in (c.t, c.sent, *c.torques)
    ]


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=200), st.sampled_from([SensorMessage, Command]))
def test_random_bytes_refused_and_counted(data, kind):
    inbox = Inbox(kind, robot=0)
    assert inbox.accept(data) is None
    assert sum(inbox.refused.values()) == 1 and inbox.last == -1


@settings(max_examples=300, deadline=None)
@given(commands, st.data())
def test_any_bit_flip_or_length_change_refused(c, data):
    raw = bytearray(pack_command(c))
    bit = data.draw(st.integers(0, 8 * len(raw) - 1))
    raw[bit // 8] ^= 1 << (bit % 8)
    with pytest.raises(MalformedError):
        unpack(bytes(raw))
    good = pack_command(c)
    cut = data.draw(st.integers(0, len(good) - 1))
    with pytest.raises(MalformedError) as e:
        unpack(good[:cut] + (b"" if cut else b"x"))
    assert e.value.reason in ("magic", "length")


def _sealed_command(version, torque):
    body = COMMAND.pack(b"PVFC", version, 0, 5, 0.01, 0.0, torque, 0.0, 0)[:-4]
    return body + struct.pack("<I", zlib.crc32(body))


def test_refusals_by_reason():
    """Foreign, other-kind, out-of-order, other-version and non-finite messages are
    refused with their reason counted; only new own messages are applied."""
    inbox = Inbox(Command, robot=1)

    def cmd(robot, seq):
        return pack_command(Command(robot, seq, seq * 0.002, 0.0, (0.1, -0.1)))

    assert inbox.accept(cmd(1, 3)).seq == 3
    assert inbox.accept(cmd(0, 4)) is None  # robot 0's command at robot 1's gate
    assert inbox.accept(cmd(1, 3)) is None  # a duplicate
    assert inbox.accept(cmd(1, 2)) is None  # late
    sensors = SensorMessage(1, 9, 0.0, 0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), 0.0)
    assert inbox.accept(pack_sensors(sensors)) is None
    assert inbox.accept(_sealed_command(VERSION + 1, 0.1)) is None
    assert inbox.accept(_sealed_command(VERSION, math.nan)) is None
    assert inbox.accept(cmd(1, 4)).seq == 4
    assert dict(inbox.refused) == {
        "foreign": 1, "out-of-order": 2, "kind": 1, "version": 1, "non-finite": 1,
    }  # fmt: skip
    assert inbox.last == 4


def test_deployed_step_with_quantised_noisy_sensors():
    """experiment's sensors (4096-count wheel encoders read by the tracking loop, whose
    state travels in the robot's row; a 16384-count joint encoder, 0.05 N force noise):
    the noise and the quantisation are the hardware's
    (in the readings), the rest is the deployed step's; 2 s against the loop's period."""
    s = load_scenario("experiment", duration=2.0)
    loop = build(s).loop
    t, r, u, _ = record_readings(loop, round(2.0 / loop.timing.period))
    q = 2 * np.pi / 4096
    counts = np.round(np.asarray(r.wheel_angles) / q)
    # a driver's count × 2π/4096 is the simulation's reading, to the bit
    assert np.array_equal(counts * q, np.asarray(r.wheel_angles))
    u = np.asarray(u)
    for robot in (0, 1):
        rc = RobotController.from_scenario(s, robot=robot)
        state, out = rc.init(), []
        for k in range(len(t)):
            state, tq = rc.step(state, _measurement(t, r, k, robot))
            out.append(np.asarray(tq))
        scale = np.abs(u[:, robot]).max()
        assert np.abs(np.array(out) - u[:, robot]).max() <= 1e-11 * scale


def test_a_real_time_plant_that_diverged_with_every_command_late_says_so(monkeypatch, tmp_path):
    """``pvfc plant --realtime``: a run in which no command came within its deadline has
    no latency to report (``None`` in ``summary.json``); the command ends with exit 1 and
    one line naming the divergence, not a traceback (measured: a plant far behind its
    clock on a loaded machine diverged at 5.35 s, every period late)."""
    import types

    from typer.testing import CliRunner

    import pvfc.deploy.processes as processes
    from pvfc.cli import app

    def run_plant(*args, **kwargs):
        return types.SimpleNamespace(
            status="diverged", message="diverged at t = 5.35 s: runaway joint force",
            extra={"network": {"periods": 2676, "on_time": 0.00037,
                               "latency_ms": {"median": None, "p99": None, "max": None}}},
        )  # fmt: skip

    monkeypatch.setattr(processes, "run_plant", run_plant)
    res = CliRunner().invoke(app, ["plant", "paper", "--realtime", "--out", str(tmp_path / "p")])
    assert res.exit_code == 1, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert "diverged (diverged at t = 5.35 s: runaway joint force): 2676 periods" in res.output
    assert "0.04 % on time, no command in time" in res.output


class _Session:
    """A zenoh session's two calls the plant's Wire makes, recording what is published."""

    def __init__(self):
        self.put: list[tuple[str, bytes]] = []

    def declare_publisher(self, key, **_):
        put = self.put
        return type("Pub", (), {"put": lambda self, b: put.append((key, b))})()

    def declare_subscriber(self, key, callback):
        return None


def test_real_time_telemetry_after_its_period_is_filled_in():
    """Real time: the plant moves on once every command of sample k is in; the telemetry
    that follows each command, for the robot that answered last, comes after the
    period. Its row is filled in when it comes (by reference, the row the run's log
    holds), a row of another width is refused, and ``finish`` takes in the last rows
    before the run ends (51 % and 75 % of the rows were NaN before, session 14)."""
    from pvfc.deploy.message import Command, Telemetry, pack_telemetry
    from pvfc.deploy.network import Wire, command_key

    wire = Wire(_Session(), 2, 3, mode="realtime")
    rows = {}
    for k in (5, 6):
        cmd = {i: Command(i, k, 0.002 * k, 0.0, (0.1 * i, -0.1)) for i in range(2)}
        tele0 = {0: Telemetry(0, k, 0.002 * k, 0.0, (1.0, 2.0, 3.0))}
        got = wire._exchanged(k, 0.0, cmd, tele0, {}, np.zeros(2, bool), np.zeros(2, bool))
        rows[k] = got.telemetry
        assert np.array_equal(rows[k][0], [1.0, 2.0, 3.0]) and np.isnan(rows[k][1]).all()
    assert np.array_equal(got.u, [[0.0, -0.1], [0.1, -0.1]])
    late = [Telemetry(1, 5, 0.01, 0.0, (4.0, 5.0)), Telemetry(1, 6, 0.012, 0.0, (4.0, 5.0, 6.0))]
    wire.q.put((0.0, command_key("pvfc", 1), pack_telemetry(late[0])))
    assert wire._take(0.1, {}, {}, {})
    assert np.isnan(rows[5][1]).all()  # two values for three: refused, the row stays NaN
    wire.q.put((0.0, command_key("pvfc", 1), pack_telemetry(late[1])))
    wire.finish(wait=1.0)
    assert np.array_equal(rows[6][1], [4.0, 5.0, 6.0]) and wire.q.empty()
