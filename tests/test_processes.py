"""``pvfc plant`` and ``pvfc robot`` as processes on loopback (issue 30): lockstep gives
the arrays of the period cut at the wire run in one process, bit for bit; robot 0's
key expression carries robot 0's sensors only; faults are survived and recorded.

Every process runs under a subprocess timeout; nothing asserts on wall-clock time."""

import json
import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from pvfc.deploy.message import SensorMessage, unpack
from pvfc.deploy.network import open_session, sensors_key
from pvfc.io.netcdf import load_result
from pvfc.scenarios.load import load_scenario, scenario_yaml, validate
from pvfc.scenarios.run import simulate_scenario

#: a short run for the default suite (the acceptance's 10 s is behind slow)
SHORT = 1.0
#: no process may outlive this (s): compiling three programs on a loaded 2-core machine
LIMIT = 600


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_STARTED: list[subprocess.Popen] = []


def _pvfc(*args, env=None):
    p = subprocess.Popen([sys.executable, "-m", "pvfc", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip
    _STARTED.append(p)
    return p


@pytest.fixture(autouse=True)
def _no_leftovers():
    """A failed test leaves no process of its own behind (each is killed by its id)."""
    yield
    while _STARTED:
        p = _STARTED.pop()
        if p.poll() is None:
            p.kill()
            p.communicate(timeout=60)


def _run_processes(tmp_path, duration, *plant_args, robots=(0, 1), prefix="pvfc",
                   scenario="paper", env=None):  # fmt: skip
    ep = f"tcp/127.0.0.1:{_port()}"
    plant = _pvfc("plant", scenario, "--duration", str(duration), "--out", str(tmp_path),
                  "--listen", ep, "--prefix", prefix, *plant_args, env=env)  # fmt: skip
    bots = [_pvfc("robot", scenario, "--robot", str(i), "--duration", str(duration),
                  "--connect", ep, "--prefix", prefix, env=env) for i in robots]  # fmt: skip
    return ep, plant, bots


def _finish(p):
    out, _ = p.communicate(timeout=LIMIT)
    return p.returncode, out


#: a lossy, late channel (pvfc.sim.channel) on the commands
NET = {"delay": 0.003, "jitter": {"distribution": "uniform", "scale": 0.001},
       "loss": {"model": "gilbert_elliott", "p_gb": 0.05, "p_bg": 0.3, "loss_bad": 0.8},
       "seed": 5}  # fmt: skip


def _scenario_file(tmp_path, **network):
    d = load_scenario("paper").model_dump(mode="json")
    d["network"] = network
    # μ between the apparent masses (MODEL.md §7): the force loop survives the delay
    # (μ = 1 diverges within 0.2 s behind 3 ms; docs/network.md)
    d["controller"]["mu"] = 40.0
    path = tmp_path / "net.yaml"
    path.write_text(scenario_yaml(validate(d)), encoding="utf-8")
    return str(path)


def _assert_bitwise(result, reference):
    assert set(reference.data) <= set(result.data)
    for k, v in reference.data.items():
        a, b = np.asarray(result.data[k]), np.asarray(v)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), k


def test_lockstep_processes_equal_the_cut_period_in_process(tmp_path):
    """One plant and two robot processes in lockstep, 1 s of paper (μ = 40) behind a lossy,
    late channel (network: 3 ms + uniform jitter, Gilbert–Elliott loss): every array of the
    plant's result.nc equals the same scenario run in this process (`pvfc run` with
    network.split), bit for bit: the channel in-process and on the wire are one."""
    scenario = _scenario_file(tmp_path, **NET)
    _, plant, bots = _run_processes(tmp_path / "out", SHORT, scenario=scenario)
    for b in bots:
        code, out = _finish(b)
        assert code == 0, out
    code, out = _finish(plant)
    assert code == 0, out
    r = load_result(tmp_path / "out" / "result.nc")
    s = load_scenario(scenario, duration=SHORT)
    ref = simulate_scenario(load_scenario(s, network={**NET, "split": True}))
    _assert_bitwise(r, ref)
    assert np.all(np.asarray(r.data["net_late"]) == 0)
    assert np.all(np.isfinite(np.asarray(r.data["net_latency"])))
    age = np.asarray(r.data["net_command_age"])
    assert np.nanmin(age) >= 2  # the channel acted: no command younger than its delay


def test_robot_zero_receives_its_own_sensors_only(tmp_path):
    """A peer subscribed as robot 0 (its sensor key) during a lockstep run receives
    messages of robot 0 only, every period's."""
    ep, plant, bots = _run_processes(tmp_path, SHORT, prefix="iso")
    got = []
    session = open_session(connect=ep)
    try:
        sub = session.declare_subscriber(
            sensors_key("iso", 0), lambda s: got.append((str(s.key_expr), bytes(s.payload.to_bytes())))
        )
        for b in bots:
            assert _finish(b)[0] == 0
        assert _finish(plant)[0] == 0
        time.sleep(0.2)
        sub.undeclare()
    finally:
        session.close()
    msgs = [unpack(d) for _, d in got]
    assert {k for k, _ in got} == {"iso/robot/0/sensors"}
    assert all(isinstance(m, SensorMessage) and m.robot == 0 for m in msgs)
    # every sample after the subscription started, in order (re-sends repeat one)
    seqs = sorted({m.seq for m in msgs})
    assert seqs and seqs[-1] == round(SHORT / 0.002) - 1
    assert seqs == list(range(seqs[0], seqs[-1] + 1))


#: FMA off in every process (pvfc.runtime): each operation rounded once, whatever the
#: program around it, so the cut period computes the uncut scan's bits
NO_FMA = {**os.environ, "PVFC_FMA": "0"}


@pytest.mark.slow  # three processes for 5000 periods: about 2 min on the loaded 2-core machine
def test_lockstep_paper_10s_bitwise(tmp_path):
    """The acceptance: paper for 10 s, one plant and two robot processes: every array
    equal to `pvfc run paper --duration 10`, bit for bit, with FMA off in all four
    processes (`PVFC_FMA=0`; with it on, the uncut scan contracts `a·b + c` across
    the parts and differs by up to 1.1e-11 N m: docs/deploy.md)."""
    _, plant, bots = _run_processes(tmp_path / "net", 10.0, env=NO_FMA)
    for b in bots:
        assert _finish(b)[0] == 0
    assert _finish(plant)[0] == 0
    run = subprocess.run(
        [sys.executable, "-m", "pvfc", "run", "paper", "--duration", "10",
         "--out", str(tmp_path / "run"), "--no-figures", "-q"],
        capture_output=True, text=True, timeout=LIMIT, env=NO_FMA,
    )  # fmt: skip
    assert run.returncode == 0, run.stdout + run.stderr
    net, ref = load_result(tmp_path / "net" / "result.nc"), load_result(tmp_path / "run" / "result.nc")
    assert net.scenario.network is None and ref.scenario.network is None
    _assert_bitwise(net, ref)
    summary = json.loads((tmp_path / "net" / "summary.json").read_text(encoding="utf-8"))
    assert summary["network"]["fma"] == "off"  # the plant says how it compiled


_CUT_EQUALS_SCAN = """
import json, sys
import numpy as np
from pvfc.runtime import configure
from pvfc.scenarios.load import load_scenario
from pvfc.scenarios.run import simulate_scenario
state = configure()
name, duration = sys.argv[1], sys.argv[2]
scan = simulate_scenario(load_scenario(name, f"duration={duration}")).data
cut = simulate_scenario(load_scenario(name, f"duration={duration}", "network.split=true")).data
differ = [k for k in scan if np.asarray(scan[k]).tobytes() != np.asarray(cut[k]).tobytes()]
print(json.dumps({"fma": state["fma"], "n": len(scan), "differ": differ}))
"""


# experiment behind slow: four more processes compiling two more loops (issue 37)
@pytest.mark.parametrize("name", ["paper", pytest.param("experiment", marks=pytest.mark.slow)])
def test_the_cut_period_is_the_scan_bit_for_bit_without_fma(name):
    """In one process with FMA off, the period cut at the wire (network.split: the plant's
    and each robot's compiled programs) gives every array of the uncut scan, bit for
    bit; with FMA on it does not (the contraction the option switches off is the
    cause: nothing else differs between the two processes)."""
    out = {}
    for fma in ("0", "1"):
        run = subprocess.run([sys.executable, "-c", _CUT_EQUALS_SCAN, name, "1.0"],
                             capture_output=True, text=True, timeout=LIMIT,
                             env={**os.environ, "PVFC_FMA": fma})  # fmt: skip
        assert run.returncode == 0, run.stderr
        out[fma] = json.loads(run.stdout.strip().splitlines()[-1])
    assert out["0"]["fma"] == "off" and out["1"]["fma"] == "on"
    assert out["0"]["n"] >= 38 and out["0"]["differ"] == []
    assert len(out["1"]["differ"]) > 10


class _Rows:
    """Two robots' readings, as PlantSide.sample gives them."""

    wheel_angles = np.zeros((2, 2))
    wheel_rates = np.zeros((2, 2))
    force = np.zeros((2, 2))
    joint_angle = np.zeros(2)


def test_plant_refuses_malformed_foreign_and_stale_commands():
    """A hostile peer on each robot's command key answers every sample with a truncated
    message, a flipped bit, a command of the other robot, a stale command, telemetry
    holding NaN, then the valid command and telemetry. The plant applies exactly the
    valid torques and counts every other message under its reason; nothing compiles."""
    import threading

    from pvfc.deploy.message import (
        Command,
        Telemetry,
        pack_command,
        pack_telemetry,
    )
    from pvfc.deploy.network import Wire, command_key

    ep = f"tcp/127.0.0.1:{_port()}"
    plant = open_session(listen=ep)
    peer = open_session(connect=ep)
    K, width = 40, 3
    try:
        wire = Wire(plant, 2, width, "hostile", robot_timeout=30.0)
        pubs = [peer.declare_publisher(command_key("hostile", i)) for i in range(2)]

        def valid(i, k):
            return (0.001 * k + i, -0.002 * k)

        def answer(sample):
            m = unpack(bytes(sample.payload.to_bytes()))
            i, k = m.robot, m.seq
            ok = pack_command(Command(i, k, m.t, 0.0, valid(i, k)))
            flipped = bytearray(ok)
            flipped[30] ^= 0x04
            for b in (
                ok[:-3],  # truncated
                bytes(flipped),  # a bit flipped: the CRC refuses it
                pack_command(Command(1 - i, k, m.t, 0.0, (99.0, 99.0))),  # another robot's
                *([pack_command(Command(i, k - 1, m.t, 0.0, (77.0, 77.0)))] if k else []),  # stale
                pack_telemetry(Telemetry(i, k, m.t, 0.0, (np.nan,) * width)),  # non-finite
                ok,
                pack_telemetry(Telemetry(i, k, m.t, 0.0, (float(k),) * width)),
            ):
                pubs[i].put(b)

        subs = [peer.declare_subscriber(sensors_key("hostile", i), answer) for i in range(2)]
        out = []
        worker = threading.Thread(
            target=lambda: out.extend(wire(k, k * 0.002, _Rows()) for k in range(K))
        )
        worker.start()
        worker.join(timeout=120)
        assert not worker.is_alive()
        for s in subs:
            s.undeclare()
    finally:
        peer.close()
        plant.close()
    for k, got in enumerate(out):
        assert np.array_equal(got.u, np.array([valid(0, k), valid(1, k)])), k
        assert np.array_equal(got.telemetry, np.full((2, width), float(k))), k
    for i in range(2):
        c, tm = wire.commands[i].refused, wire.telemetry[i].refused
        # every sample's hostile messages, but the last one's may still be in flight
        assert c["length"] >= K - 1 and c["crc"] >= K - 1, c
        assert c["foreign"] >= K - 1 and c["out-of-order"] >= K - 2, c
        assert tm["non-finite"] >= K - 1, tm


def test_hardware_template_drives_the_plant_process(tmp_path):
    """The hardware template (pvfc.deploy.hardware.DeviceRobot) with its device calls
    served by the plant process (PlantLink: the plant stands in for the robot): two
    robots driven from this process in lockstep; the plant applies exactly the torques
    the drivers wrote, and the readings the drivers read are the plant's messages."""
    import threading

    from pvfc.deploy.controller import RobotController
    from pvfc.deploy.hardware import DeviceRobot, PlantLink, drive

    class PlantDevices(DeviceRobot):
        """A driver whose devices are the plant's messages."""

        def __init__(self, link, period):
            super().__init__(period)
            self.link, self.m, self.written = link, None, []

        def wait_period(self, k):
            got = self.link.sample()
            if got is None:
                return False
            self.m = got[1]
            return True

        def read_wheel_angles(self):
            return tuple(self.m.wheel_angles)

        def read_wheel_rates(self):
            return tuple(self.m.wheel_rates)

        def read_force(self):
            return tuple(self.m.force)

        def read_joint_angle(self):
            return float(self.m.joint_angle)

        def write_wheel_torques(self, tau_r, tau_l):
            self.written.append((tau_r, tau_l))
            self.link.write(self.k - 1, np.array([tau_r, tau_l]))

        def report(self, k, row):
            self.link.report(k, row)

    duration = 0.4
    ep = f"tcp/127.0.0.1:{_port()}"
    plant = _pvfc("plant", "paper", "--duration", str(duration), "--out", str(tmp_path),
                  "--listen", ep, "--prefix", "hw")  # fmt: skip
    K = round(duration / 0.002)
    session = open_session(connect=ep)
    devices, links = [], []
    try:
        for i in range(2):
            link = PlantLink(session, i, "hw")
            links.append(link)
            devices.append(PlantDevices(link, 0.002))
        rcs = [RobotController.from_scenario("paper", i) for i in range(2)]
        threads = [threading.Thread(target=drive, args=(rc, dev, K))
                   for rc, dev in zip(rcs, devices, strict=True)]  # fmt: skip
        for t in threads:
            t.start()
        code, out = _finish(plant)
        for t in threads:
            t.join(timeout=60)
    finally:
        for link in links:
            link.close()
        session.close()
    assert code == 0, out
    r = load_result(tmp_path / "result.nc")
    for i, dev in enumerate(devices):
        w = np.array(dev.written)
        assert w.shape == (K, 2)
        assert np.asarray(r.data["torque_right"])[:, i].tobytes() == w[:, 0].tobytes()
        assert np.asarray(r.data["torque_left"])[:, i].tobytes() == w[:, 1].tobytes()
    assert not np.any(np.asarray(r.data["net_zero_torque"]))


def _seqs_seen(ep, prefix, robot, until, running=(), timeout=LIMIT) -> int:
    """Wait until robot's sensor key has carried sample ``until`` (a peer listening); the
    last sample seen. A process of ``running`` that ends first fails the test at once,
    with what each process printed (a slow-suite run at 2e7a547 waited the whole
    ``timeout`` on three processes that had ended two minutes into it, and said only
    that the plant never got there)."""
    seen = []
    session = open_session(connect=ep)
    try:
        sub = session.declare_subscriber(
            sensors_key(prefix, robot), lambda s: seen.append(unpack(bytes(s.payload.to_bytes())).seq)
        )
        t0 = time.monotonic()
        while not seen or max(seen) < until:
            assert time.monotonic() - t0 < timeout, "the plant never got there"
            if any(p.poll() is not None for p in running):
                for p in running:
                    if p.poll() is None:
                        p.kill()  # so that its output can be read: it ends now
                said = "\n".join(f"{p.args[3:5]}: exit {code}\n{out[-3000:]}"
                                  for p in running for code, out in [_finish(p)])  # fmt: skip
                pytest.fail(f"a process ended before robot {robot}'s sample {until} "
                            f"(seen: {max(seen) if seen else 'none'}):\n{said}")  # fmt: skip
            time.sleep(0.05)
        sub.undeclare()
    finally:
        session.close()
    return max(seen)


@pytest.mark.slow  # a robot process restarted mid-run compiles again: about 1 min loaded
def test_robot_killed_and_restarted(tmp_path):
    """Robot 1's process killed at sample ≥ 100 and started again: the plant goes on
    with zero torque for robot 1 while it is silent (net_zero_torque, exactly zero
    torque in those periods), takes the new process's commands once it answers, and
    ends ok; summary.json says when."""
    import json

    ep, plant, bots = _run_processes(tmp_path, 30.0, prefix="kill")
    _seqs_seen(ep, "kill", 1, 100, (plant, *bots))
    bots[1].kill()
    bots[1].wait(timeout=60)
    # the plant goes on without robot 1 (its robot_timeout, 2 s, passed) before the new
    # process starts: a restart quicker than the timeout (a warm cache) is never missed
    at = _seqs_seen(ep, "kill", 1, 0, (plant, bots[0]))
    _seqs_seen(ep, "kill", 1, at + 50, (plant, bots[0]))
    again = _pvfc("robot", "paper", "--robot", "1", "--duration", "30", "--connect", ep,
                  "--prefix", "kill")  # fmt: skip
    for b in (bots[0], again):
        assert _finish(b)[0] == 0
    assert _finish(plant)[0] in (0, 1)  # a robot restarted with no odometry may diverge
    r = load_result(tmp_path / "result.nc")
    zero = np.asarray(r.data["net_zero_torque"])[:, 1] > 0
    assert zero.any() and not zero[:100].any()
    assert not np.asarray(r.data["net_zero_torque"])[:, 0].any()
    tr, tl = (np.asarray(r.data[k])[:, 1] for k in ("torque_right", "torque_left"))
    assert np.all(tr[zero] == 0.0) and np.all(tl[zero] == 0.0)
    last_zero = np.flatnonzero(zero)[-1]
    assert last_zero < len(zero) - 1 and np.any(tr[last_zero + 1 :] != 0.0)  # it came back
    def strict(c):
        raise ValueError(f"{c} in summary.json: not standard JSON")

    net = json.loads((tmp_path / "summary.json").read_text(), parse_constant=strict)["network"]
    t0, t1 = net["zero_torque_s"][1]
    assert t0 == pytest.approx(np.flatnonzero(zero)[0] * 0.002)
    assert t1 == pytest.approx(last_zero * 0.002)


def test_plant_killed_robots_stop(tmp_path):
    """The plant process killed mid-run: each robot stops commanding after its timeout
    and exits with code 4 and a message naming the last sample."""
    ep, plant, bots = _run_processes(tmp_path, 30.0, prefix="gone")
    _seqs_seen(ep, "gone", 0, 50, (plant, *bots))
    plant.kill()
    plant.wait(timeout=60)
    for b in bots:
        code, out = _finish(b)
        assert code == 4, out
        assert "no sensor message" in out and "stopped commanding" in out
