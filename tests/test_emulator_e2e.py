"""The emulator end to end: real ptys, the unmodified dynamixel-sdk, python-can's slcan.

Every test talks to the emulator the way the control stack does: PortHandler on the
Dynamixel pty and can.Bus(interface="slcan") on the CAN pty, either against
`mobets emulate` as a process of its own or against an in-process Emulator, whose true
state (robot.plant, robot.t) the tests compare with what came over the protocol.

Counts: 2048 + angle / (2 pi / 4096) (configs/mobets.toml, zero_counts and directions);
a positive joint angle lifts the link, so gravity lowers the counts of joint 2.

Patience: the SDK gives a reply 34 ms. With the emulator in the test's own process its
threads share the GIL with the SDK's busy wait, and on a loaded machine a reply can miss
that. Where a timeout is not what a test is about, `Patient` repeats a transaction that
timed out (after draining any late reply), a few times at most; a device that does not
answer still fails. Where it is (silent, drop), the SDK's own handler is used, once.
The faults, and torque off as the devices see it, are in test_emulator_faults.py; the
session and helpers both use, in emulator_session.py.
"""

from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path

import can
import numpy as np
import pytest
from dynamixel_sdk import (
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
    PortHandler,
)
from emulator_session import (
    BAUD,
    GOAL_CURRENT,
    IDS,
    JOINT_NAMES,
    MOBETS,
    OK,
    OPERATING_MODE,
    ROOT,
    SETTINGS,
    STATE_ADDR,
    STATE_LEN,
    TORQUE_ENABLE,
    ZERO,
    counts,
    current_mode_torque_on,
    read_ports_line,
    read_positions,
    s16,
    s32,
    session,
    spawn,
    stop_process,
    sync_read,
    u16,
    wait_for,
)
from mobets.drivers.protocol import dxl2
from mobets.drivers.wheels import WheelBoards
from mobets.drivers.wheels.can_io import open_can_bus
from mobets.firmware_mock.actuators import P2_CURRENT_A
from mobets.firmware_mock.emulator import Emulator, EmulatorOptions
from mobets.firmware_mock.links import XbeeLinkConfig
from mobets.firmware_mock.realtime import MAX_SAMPLE_EXTRAPOLATION_S, REALTIME_FRAME_S
from mobets.firmware_mock.truth import read_truth
from sdk_patience import Patient

# -- 1. the command, its ports and its signals -------------------------------------------------

def test_cli_p2_sdk_and_slcan_then_sigint(cfg):
    proc = spawn("--print-ports")
    try:
        ports = read_ports_line(proc)
        port = PortHandler(ports["dynamixel"])
        assert port.openPort() and port.setBaudRate(BAUD)
        ph = Patient(PacketHandler(2.0))
        try:
            for i in IDS:
                assert ph.ping(port, i) == (311, COMM_SUCCESS, 0)
            assert ph.raw.ping(port, 9)[1] == COMM_RX_TIMEOUT
        finally:
            port.closePort()

        bus = can.Bus(interface="slcan", channel=ports["can"], bitrate=1_000_000, sleep_after_open=0)
        try:
            wb = WheelBoards(bus, cfg.actuators.wheel)
            beats = wb.configure(timeout=2.0)
            assert set(beats) == {"right", "left"}
            cycle = wb.sync()
            reading = wb.read(timeout=0.5)
            assert reading.cycle == cycle and reading.complete, reading.missing
            assert reading.right is not None and reading.left is not None
        finally:
            bus.shutdown()
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    rest, err = stop_process(proc, signal.SIGINT, group=True)  # the physics process hears it too
    assert proc.returncode == 130, err  # interrupted, as the README's table says
    assert rest == "", "more than the one JSON line on stdout"
    assert "Traceback" not in err, err
    assert "torque on: none" in err


def test_cli_protocol_1_then_sigterm():
    proc = spawn("--print-ports", "--protocol", "1")
    try:
        ports = read_ports_line(proc)
        port = PortHandler(ports["dynamixel"])
        assert port.openPort() and port.setBaudRate(BAUD)
        try:
            ph = Patient(PacketHandler(1.0))
            for i in IDS:
                model, result, error = ph.ping(port, i)
                assert (model, result, error) == (310, COMM_SUCCESS, 0)
        finally:
            port.closePort()
    except BaseException:
        proc.kill()
        proc.communicate()
        raise
    rest, err = stop_process(proc, signal.SIGTERM)
    assert proc.returncode == 130, err
    assert rest == ""
    assert "Traceback" not in err, err


@pytest.mark.parametrize("spec", ["bogus:id=1", "drop:p=2", "silent:from=1", "drop:bus=spi",
                                  "hwerror:id=3,kind=melted", "delay:ms=abc", "drop:p", "silent:id=9",
                                  "silent:board=up", "hwerror:board=left,kind=overload", "silent:id=1,board=left"])
def test_cli_malformed_fault_exits_2(spec):
    proc = subprocess.run([str(MOBETS), "emulate", "--print-ports", "--fault", spec], cwd=ROOT,
                          capture_output=True, text=True, timeout=20)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == ""  # no ports: nothing was served
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("mobets: error:") and repr(spec) in lines[0]
    assert "Traceback" not in proc.stderr


# -- 2. physics in real time -------------------------------------------------------------------

def test_torque_off_arm_falls_and_reads_agree_with_truth(cfg, scenario):
    with session(cfg, scenario) as (em, port, ph, _):
        before = read_positions(port, ph)
        time.sleep(0.25)
        # Bracket each read by the true state just before and just after it: the physics
        # only moves while the emulator serves traffic or ticks.
        for _ in range(5):
            with em.robot.lock:
                lo = em.robot.plant.theta[2:].copy()
            got = read_positions(port, ph)
            with em.robot.lock:
                hi = em.robot.plant.theta[2:].copy()
            for j in range(3):
                a, b = sorted((counts(lo[j]), counts(hi[j])))
                assert a - 1 <= got[j] <= b + 1, (j, got[j], a, b)
        after = read_positions(port, ph)
        assert all(not d.torque_enabled for d in em.robot.servos)
    # joint 2 lowered by gravity (an unpowered gearbox may slow it, not stop it)
    assert after[1] <= before[1] - 10, (before, after)


def test_goal_current_against_gravity_holds_or_lifts(cfg, scenario):
    with session(cfg, scenario) as (em, port, ph, _):
        # 3.9 N m and 1.0 N m: more than gravity (with the payload) asks, not so much that
        # the joints reach the no-load speed, where the voltage limit leaves no torque
        current_mode_torque_on(port, ph, {2: 800, 3: 200})
        start = read_positions(port, ph)
        t0 = em.robot.t
        time.sleep(0.1)
        later = read_positions(port, ph)
        assert em.robot.t > t0 + 0.05
        # Present Current: the driven current, at most the goal (the voltage limit cuts it
        # while the joint lifts fast)
        value, result, error = ph.read2ByteTxRx(port, 2, 126)
        assert (result, error) == OK
        assert 0 < s16(value) <= 800
        assert em.robot.torque[3] > 0
        speed = abs(em.robot.plant.theta_dot[3])
    assert later[1] >= start[1], (start, later)
    assert speed < cfg.actuators.arm.velocity_limit_rad_s  # the set-up did what it says


def test_wheel_setpoint_turns_the_encoder(cfg, scenario):
    with session(cfg, scenario, can_bus=True) as (em, port, ph, bus):
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        wb.configure(timeout=2.0)
        wb.enable()
        seen = []
        for _ in range(8):
            wb.write_torque(0.2, 0.2)
            # the count latched at SYNC lies between the true angles just before and after
            # (the boards serve from a process of their own: the physics' latest frame is taken
            # here, not left to the servos' traffic)
            with em.robot.lock:
                em.robot.clock.take_frame()
                lo = em.robot.plant.theta[:2].copy()
            wb.sync()
            r = wb.read(0.5)
            with em.robot.lock:  # the board samples at SYNC, up to two frames past the latest one
                em.robot.clock.take_frame()
                hi = em.robot.plant.theta[:2] + MAX_SAMPLE_EXTRAPOLATION_S * em.robot.plant.theta_dot[:2]
            assert r.complete and not r.faults, (r.missing, r.faults)
            for side, state, a, b in (("right", r.right, lo[0], hi[0]), ("left", r.left, lo[1], hi[1])):
                a, b = sorted((round(a / wb.rad_per_count), round(b / wb.rad_per_count)))
                assert a - 1 <= state.count <= b + 1, (side, state.count, a, b)
            seen.append((r.right.count, r.left.count))
            time.sleep(0.02)
        wb.disable()
    right = [c[0] for c in seen]
    left = [c[1] for c in seen]
    assert right[-1] > right[0] + 10 and left[-1] > left[0] + 10, seen
    assert all(b >= a for a, b in zip(right, right[1:])), right


# -- 3. lock-step -------------------------------------------------------------------------------

def lockstep_session(cfg, scenario, truth_path: Path, n: int) -> dict:
    """N cycles: sync read + SYNC/read, then Goal Currents + wheel setpoints."""
    rate = cfg.loop.rate_hz
    log: dict = {"reads": [], "wheels": []}
    with session(cfg, scenario, can_bus=True, lockstep=True, truth_path=truth_path) as (em, port, ph, bus):
        robot = em.robot
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        wb.configure(timeout=2.0)
        sr = GroupSyncRead(port, ph.raw, STATE_ADDR, STATE_LEN)
        sw = GroupSyncWrite(port, ph.raw, GOAL_CURRENT, 2)
        for i in IDS:
            assert sr.addParam(i) and sw.addParam(i, u16(0))

        # No setpoints yet: however much the host reads, the physics stands still.
        for _ in range(5):
            assert sync_read(sr, port) == COMM_SUCCESS
            wb.sync()
            assert wb.read(0.5).complete
        for i in IDS:
            assert ph.write1ByteTxRx(port, i, OPERATING_MODE, 0) == OK
            assert ph.write1ByteTxRx(port, i, TORQUE_ENABLE, 1) == OK
        time.sleep(0.05)
        log["idle"] = (robot.t, robot.clock.cycles)
        wb.enable()

        def read_cycle():
            assert sync_read(sr, port) == COMM_SUCCESS
            wb.sync()
            r = wb.read(0.5)
            assert r.complete and not r.faults, (r.missing, r.faults)
            data = tuple((s16(sr.getData(i, 126, 2)), s32(sr.getData(i, 128, 4)), s32(sr.getData(i, 132, 4)))
                         for i in IDS)
            # Between the host's read and its next setpoints nothing moves the plant: the
            # devices report exactly the true state (and the torque they applied).
            with robot.lock:
                theta, tau = robot.plant.theta.copy(), robot.torque.copy()
            kt = cfg.actuators.arm.torque_constant_nm_per_a
            for j, (cur, _, pos) in enumerate(data):
                assert pos == counts(theta[2 + j]), (j, pos, theta[2 + j])
                assert cur == round(tau[2 + j] / kt / P2_CURRENT_A), (j, cur, tau[2 + j])
            assert r.right.count == round(theta[0] / wb.rad_per_count)
            assert r.left.count == round(theta[1] / wb.rad_per_count)
            log["reads"].append(data)
            log["wheels"].append((r.right.count, r.left.count, r.right.velocity_rad_s))

        for k in range(n):
            read_cycle()
            goals = (50, 400 + 3 * k, 150)  # a varying setpoint, so that any lag would show
            for i, g in zip(IDS, goals):
                assert sw.changeParam(i, u16(g))
            assert sw.txPacket() == COMM_SUCCESS
            wb.write_torque(0.2, 0.1)
        read_cycle()  # waits for the last cycle to complete
        log["t"], log["cycles"], log["rate"] = robot.t, robot.clock.cycles, rate
        log["final_theta"] = robot.plant.theta.copy()
        wb.disable()
    log["rows"] = em.truth.rows
    return log


@pytest.fixture(scope="module")
def two_lockstep_runs(cfg, scenario, tmp_path_factory):
    base = tmp_path_factory.mktemp("lockstep")
    n = 60
    runs = [lockstep_session(cfg, scenario, base / f"truth{k}.csv", n) for k in range(2)]
    return n, runs, [base / f"truth{k}.csv" for k in range(2)]


def test_lockstep_idle_host_does_not_advance_physics(two_lockstep_runs):
    _, runs, _ = two_lockstep_runs
    for log in runs:
        assert log["idle"] == (0.0, 0)
        # the first cycle's read is the initial state: still no step
        assert log["reads"][0][1][0] == 0  # nothing sensed any current before a setpoint


def test_lockstep_n_cycles_advance_exactly_n_periods(two_lockstep_runs):
    n, runs, _ = two_lockstep_runs
    for log in runs:
        assert log["cycles"] == n
        assert log["t"] == pytest.approx(n / log["rate"], rel=0, abs=1e-12)
        assert len(log["reads"]) == n + 1


def without_mono(path: Path) -> list[str]:
    """The truth file's lines without its `mono` column, the one wall-clock value in it."""
    lines = path.read_text().splitlines()
    mono = lines[0].split(",").index("mono")
    return [",".join(c for k, c in enumerate(line.split(",")) if k != mono) for line in lines]


def test_lockstep_is_deterministic(two_lockstep_runs):
    _, (a, b), (ta, tb) = two_lockstep_runs
    assert without_mono(ta) == without_mono(tb)  # byte for byte, but for the wall clock
    assert a["reads"] == b["reads"]
    assert a["wheels"] == b["wheels"]
    np.testing.assert_array_equal(a["final_theta"], b["final_theta"])
    # and the runs did something worth comparing
    assert a["reads"][-1][1][2] != a["reads"][0][1][2]
    assert a["wheels"][-1][0] > a["wheels"][0][0]


def test_lockstep_answers_a_servo_read_after_the_boards_answered_the_sync_before_it(cfg, scenario):
    """The host sends the wheels' SYNC, then the arm's read: once it holds the servo's
    status, the boards' replies are on their pty, even when the boards' side is a
    millisecond slower (a delay fault), so the host need not wait for them."""
    with session(cfg, scenario, lockstep=True, faults=("delay:bus=can,ms=1",)) as (em, port, ph, _):
        bus = open_can_bus("slcan", em.ports["can"], 1_000_000, sleep_after_open=0)
        try:
            wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
            wb.configure(timeout=2.0)
            for _ in range(5):
                wb.sync()
                # patient: a stall of the emulator past the SDK's 34 ms is the machine's load
                # (CI: -3001 once), not the order under test, which the boards' reading shows
                assert ph.read4ByteTxRx(port, 2, 132)[1:] == OK
                reading = wb.read(0.0)
                assert reading.complete, reading.missing
        finally:
            bus.shutdown()


def test_lockstep_read_in_the_same_chunk_as_the_last_setpoint_waits_for_the_step(cfg, scenario):
    """A host (or a busy pty) may hand over its Goal Current sync write and its next read
    in one piece; the read still belongs to the next cycle and must see its step."""
    with session(cfg, scenario, can_bus=True, lockstep=True) as (em, port, ph, bus):
        robot = em.robot
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        current_mode_torque_on(port, ph, {})
        wb.write_torque(0.0, 0.0)  # the wheel boards' setpoints first
        assert wait_for(lambda: all(b.setpoints_received == 1 for b in robot.boards))
        assert robot.clock.cycles == 0
        goal = 500
        params = bytes([GOAL_CURRENT, 0, 2, 0]) + b"".join(bytes([i, *u16(goal)]) for i in IDS)
        packets = dxl2.encode(dxl2.BROADCAST_ID, dxl2.Instruction.SYNC_WRITE, params) \
            + dxl2.encode(2, dxl2.Instruction.READ, bytes([126, 0, 2, 0]))
        port.writePort(list(packets))
        # One request, one step: not repeated, so the reply may take a stalled host's time.
        port.setPacketTimeoutMillis(2000)
        data, result, error = ph.raw.readRx(port, 2, 2)
        assert (result, error) == OK
        assert robot.clock.cycles == 1
        # Present Current after the step is the goal (as torque), not the 0 of t = 0.
        assert s16(data[0] | data[1] << 8) == goal


# -- 4. ground truth ----------------------------------------------------------------------------

def test_truth_file_lockstep_rows_match_the_plant(two_lockstep_runs, cfg):
    n, (log, _), (path, _) = two_lockstep_runs
    truth = read_truth(path)
    # one row for the start and one per step: row k is the state after k periods
    assert len(truth["t"]) == n + 1 == log["rows"]
    np.testing.assert_allclose(truth["t"], np.arange(n + 1) / log["rate"], rtol=1e-9, atol=1e-12)
    assert np.all(np.diff(truth["mono"]) >= 0)
    final = np.array([truth[f"theta_{j}"][-1] for j in JOINT_NAMES])
    np.testing.assert_allclose(final, log["final_theta"], rtol=1e-8, atol=1e-9)
    # ... which is what the host read in cycle k
    for k in range(n + 1):
        for j, name in enumerate(("1", "2", "3")):
            assert log["reads"][k][j][2] == counts(truth[f"theta_{name}"][k]), (k, j)
        per_rad = cfg.actuators.wheel.counts_per_wheel_rev / (2 * math.pi)
        assert log["wheels"][k][0] == round(truth["theta_R"][k] * per_rad), k


def test_truth_file_realtime_one_row_per_frame(cfg, scenario, tmp_path):
    """Real time: the physics process writes a row per frame of its clock grid, with no gap,
    after the start row; the robot's own view after stop is the last of them."""
    path = tmp_path / "truth.csv"
    seen: list[float] = []
    em = Emulator(cfg, scenario, EmulatorOptions(truth_path=path))
    em.robot.on_step.append(seen.append)
    em.start()
    try:
        port = PortHandler(em.ports["dynamixel"])
        assert port.openPort() and port.setBaudRate(BAUD)
        ph = Patient(PacketHandler(2.0))
        for _ in range(20):
            read_positions(port, ph)
        time.sleep(0.05)
        port.closePort()
    finally:
        em.stop()
    theta = em.robot.plant.theta.copy()
    truth = read_truth(path)
    frame = REALTIME_FRAME_S
    n = len(truth["t"]) - 1
    assert n > 20
    np.testing.assert_allclose(truth["t"], np.arange(n + 1) * frame, rtol=0, atol=1e-9)  # the start, then every frame
    assert np.all(np.diff(truth["mono"][1:]) >= 0)
    # The devices took in frames as their traffic came: each one the truth has.
    assert len(seen) >= 20 and set(np.round(np.array(seen) / frame)).issubset(set(range(1, n + 1)))
    assert truth["t"][-1] == pytest.approx(em.robot.t, rel=1e-8)
    final = np.array([truth[f"theta_{j}"][-1] for j in JOINT_NAMES])
    np.testing.assert_allclose(final, theta, rtol=1e-8, atol=1e-9)


# -- 5. the XBee link model -----------------------------------------------------------------------

def test_xbee_link_ping_works(cfg, scenario):
    with session(cfg, scenario, link="xbee") as (_, port, ph, _b):
        for i in IDS:
            assert ph.ping(port, i) == (311, COMM_SUCCESS, 0)
        value, result, error = ph.read4ByteTxRx(port, 2, 132)
        assert (result, error) == OK and abs(s32(value) - ZERO) < 4096


@pytest.mark.parametrize("lockstep", [False, True])
def test_xbee_reply_is_later_by_latency_and_air_time(cfg, scenario, lockstep):
    xcfg = XbeeLinkConfig()
    ping = dxl2.encode(1, dxl2.Instruction.PING)

    def reply(link: str):
        em = Emulator(cfg, scenario, EmulatorOptions(link=link, lockstep=lockstep))  # not started
        try:
            now = time.monotonic()
            return now, em.links["dynamixel"].endpoint.receive(ping, now)
        finally:
            em.stop()

    now_s, serial = reply("serial")
    now_x, xbee = reply("xbee")
    assert len(serial) == len(xbee) == 1 and serial[0][1] == xbee[0][1]
    status = serial[0][1]
    assert dxl2.decode(status)[1].params[:2] == (311).to_bytes(2, "little")
    air = 8 * (len(ping) + len(status)) / xcfg.throughput_bps
    # each relative to its own request time: the serial reply is wire time and return delay
    assert (xbee[0][0] - now_x) - (serial[0][0] - now_s) >= 2 * xcfg.latency_s + air - 1e-9
