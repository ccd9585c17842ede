"""The emulated wheel boards and the host client, over python-can's virtual bus and over
python-can's real slcan interface on a pty."""

from __future__ import annotations

import math
import uuid

import can
import pytest
from mobets.drivers.wheels import BoardFault, BoardMissing, BusSettings, WheelBoards
from mobets.drivers.wheels import frames as f
from mobets.drivers.wheels.can_io import from_can_message
from mobets.drivers.wheels.client import WheelReading, WheelState
from mobets.firmware_mock.pty_link import PtyLink
from mobets.firmware_mock.wheels import (
    BoardConfig,
    BoardsOnBus,
    BusFrame,
    SlcanAdapter,
    WheelBoard,
)
from mobets.firmware_mock.wheels.canbus import frame_bits

READ = 0.5  # bounded wait for frames that are already on the virtual bus


@pytest.fixture()
def wheel(cfg):
    return cfg.actuators.wheel


def make_boards(wheel, **overrides):
    return [WheelBoard(BoardConfig.from_actuator(1, wheel, **overrides)),
            WheelBoard(BoardConfig.from_actuator(2, wheel, **overrides))]


class Rig:
    """A host client and two boards on one virtual channel; the test owns the boards' clock."""

    def __init__(self, wheel, boards=None, settings=BusSettings()):
        channel = f"wheels-{uuid.uuid4()}"
        self.host_bus = can.Bus(interface="virtual", channel=channel)
        self.board_bus = can.Bus(interface="virtual", channel=channel)
        self.boards = make_boards(wheel) if boards is None else boards
        self.bridge = BoardsOnBus(self.board_bus, self.boards)
        self.client = WheelBoards(self.host_bus, wheel, settings)

    def cycle(self, now: float, cycle: int | None = None):
        self.client.sync(cycle)
        self.bridge.poll(now)
        return self.client.read(READ)

    def close(self):
        self.bridge.stop()
        self.host_bus.shutdown()
        self.board_bus.shutdown()


@pytest.fixture()
def rig(wheel):
    r = Rig(wheel)
    yield r
    r.close()


def start(rig, now=0.0):
    rig.client.enable()
    rig.bridge.poll(now)


# --- sync and state -------------------------------------------------------------------------------

def test_sync_gets_both_states_with_the_cycle(rig, wheel):
    rad_per_count = 2 * math.pi / (400 * wheel.gear_ratio)
    rig.boards[0].set_wheel_state(1000 * rad_per_count, 3.0)
    rig.boards[1].set_wheel_state(-250 * rad_per_count, -1.0)
    reading = rig.cycle(0.0, cycle=200)
    assert reading.complete and reading.cycle == 200 and not reading.faults
    assert reading.right.count == 1000 and reading.left.count == -250
    assert reading.right.angle_rad == pytest.approx(1000 * rad_per_count)
    # one count per 10 ms window: 3 rad/s is 57.3 counts per window, reported as 57
    assert reading.right.velocity_rad_s == pytest.approx(5700 * rad_per_count)
    assert reading.left.velocity_rad_s == pytest.approx(-1900 * rad_per_count)
    assert rig.client.counters.timeouts == 0 and rig.client.counters.stale_frames == 0


def test_cycle_counter_wraps_and_is_echoed(rig):
    rig.client.sync(254)
    rig.bridge.poll(0.0)
    assert rig.client.read(READ).cycle == 254
    cycles = [rig.cycle(0.001 * k).cycle for k in range(3)]
    assert cycles == [255, 0, 1]


def test_stale_replies_are_not_taken_for_the_current_cycle(rig):
    rig.client.sync(7)
    rig.bridge.poll(0.0)  # replies to cycle 7 wait on the bus, unread
    rig.client.sync(8)
    rig.bridge.poll(0.001)
    reading = rig.client.read(READ)
    assert reading.cycle == 8 and reading.complete
    assert rig.client.counters.stale_frames == 4


def test_replies_taken_in_meanwhile_count_for_the_read_after(rig):
    """take_arrived() takes what has come without waiting (the host busy on the servos'
    bus meanwhile); the read after it has the whole cycle, without waiting for it again."""
    rig.client.sync(9)
    rig.client.take_arrived()  # nothing has come yet: it returns at once
    rig.bridge.poll(0.0)
    for _ in range(200):  # the virtual bus delivers on another thread: until the cycle is in
        rig.client.take_arrived()
        if rig.client._collect.complete():
            break
    reading = rig.client.read(0.0)  # no time to wait: only what was taken in meanwhile
    assert reading.complete and reading.cycle == 9
    assert rig.client.counters.timeouts == 0 and rig.client.counters.stale_frames == 0


def test_angles_are_continuous_across_the_counter_wrap(wheel):
    boards = make_boards(wheel, initial_count=(1 << 32) - 30)
    r = Rig(wheel, boards)
    try:
        rad_per_count = 2 * math.pi / (400 * wheel.gear_ratio)
        seen = []
        for k, counts in enumerate([0, 20, 40, 60, 10, -50, -10]):  # across 2^32 and back
            for b in boards:
                b.set_wheel_state(counts * rad_per_count, 0.0)
            seen.append(r.cycle(0.001 * k).right.count)
        assert boards[0].count == (1 << 32) - 40  # the raw counter did wrap, twice
        assert seen == [c - 30 for c in [0, 20, 40, 60, 10, -50, -10]]
    finally:
        r.close()


def test_a_silent_board_is_missing_from_the_reading(wheel):
    r = Rig(wheel, boards=make_boards(wheel)[:1])
    try:
        reading = r.cycle(0.0)
        assert reading.missing == ("left",) and reading.right is not None
        assert r.client.counters.timeouts == 1
        with pytest.raises(BoardMissing) as err:
            reading.raise_for_status()
        assert err.value.sides == ("left",)
    finally:
        r.close()


def test_bad_and_foreign_frames_are_counted_not_fatal(rig):
    rig.client.sync(3)
    rig.board_bus.send(can.Message(arbitration_id=0x181, data=b"\x01\x02\x03", is_extended_id=False))
    rig.board_bus.send(can.Message(arbitration_id=0x123, data=b"\x00", is_extended_id=False))
    rig.board_bus.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=True))
    rig.board_bus.send(can.Message(arbitration_id=0x185, data=bytes(8), is_extended_id=False))  # node 5
    rig.bridge.poll(0.0)
    assert rig.client.read(READ).complete
    c = rig.client.counters
    assert (c.bad_frames, c.foreign_frames) == (1, 3)


# --- setpoints, torque, limits -----------------------------------------------------------------------

def test_torque_becomes_current_and_wheel_torque(rig, wheel):
    start(rig)
    assert rig.client.write_torque(0.6, -0.9) == (800, -1200)  # tau / (0.025 N m/A x 30)
    rig.bridge.poll(0.001)
    right, left = rig.boards
    assert (right.setpoint_ma, left.setpoint_ma) == (800, -1200)
    assert right.motor_current_a == pytest.approx(0.8)
    assert right.wheel_torque_nm == pytest.approx(0.6) and left.wheel_torque_nm == pytest.approx(-0.9)
    reading = rig.cycle(0.002)
    assert reading.right.current_a == pytest.approx(0.8) and reading.left.torque_nm == pytest.approx(-0.9)
    assert reading.right.flags == f.StatusFlag.ENABLED


def test_torque_is_clamped_at_the_current_limit(rig, wheel):
    start(rig)
    assert rig.client.write_torque(5.0, -5.0) == (2000, -2000)
    assert rig.client.counters.clamped_setpoints == 2
    rig.bridge.poll(0.001)
    assert rig.boards[0].wheel_torque_nm == pytest.approx(wheel.torque_limit_nm)  # 1.5 N m
    # the board clamps on its own too, and says so
    rig.host_bus.send(can.Message(arbitration_id=0x201, data=f.encode_setpoint(1, 30000)[1], is_extended_id=False))
    reading = rig.cycle(0.002)
    assert rig.boards[0].motor_current_a == pytest.approx(wheel.current_limit_a)
    assert reading.right.current_a == pytest.approx(2.0)
    assert reading.right.flags == f.StatusFlag.ENABLED | f.StatusFlag.CURRENT_LIMITED


def test_non_finite_torque_is_refused(rig):
    with pytest.raises(ValueError):
        rig.client.write_torque(float("nan"), 0.0)
    assert rig.client.counters.frames_sent == 0


def test_disable_drops_torque_to_zero_and_ignores_setpoints(rig):
    start(rig)
    rig.client.write_torque(1.0, 1.0)
    rig.bridge.poll(0.001)
    assert rig.boards[0].wheel_torque_nm > 0.9
    rig.client.disable()
    rig.client.write_torque(1.0, 1.0)
    reading = rig.cycle(0.002)
    assert all(b.wheel_torque_nm == 0.0 and not b.enabled for b in rig.boards)
    assert reading.right.current_a == 0.0 and reading.right.flags == f.StatusFlag.NONE
    rig.client.enable()  # re-enabling starts from a zero setpoint, not the old one
    rig.bridge.poll(0.003)
    assert rig.boards[0].enabled and rig.boards[0].wheel_torque_nm == 0.0


def test_emergency_stop_is_one_broadcast_frame(rig):
    start(rig)
    rig.client.write_torque(1.0, -1.0)
    sent = rig.client.counters.frames_sent
    rig.client.emergency_stop()
    rig.bridge.poll(0.001)
    assert rig.client.counters.frames_sent == sent + 1
    assert not any(b.enabled for b in rig.boards)


# --- watchdog and faults --------------------------------------------------------------------------

def test_watchdog_trips_when_setpoints_stop_and_is_reported(rig):
    watchdog = rig.boards[0].watchdog_s
    start(rig, 0.0)
    t = 0.0
    for _ in range(10):  # fed every 20 ms: never trips
        t += 0.02
        rig.client.write_torque(0.3, 0.3)
        rig.bridge.poll(t)
    assert all(b.enabled and not b.faults for b in rig.boards)
    rig.bridge.poll(t + watchdog - 0.001)
    assert all(b.enabled for b in rig.boards)
    rig.bridge.poll(t + watchdog + 0.001)
    assert all(b.faults == f.Fault.WATCHDOG and b.wheel_torque_nm == 0.0 for b in rig.boards)
    reading = rig.cycle(t + watchdog + 0.002)
    assert dict(reading.faults) == {"right": f.Fault.WATCHDOG, "left": f.Fault.WATCHDOG}
    assert reading.right.flags == f.StatusFlag.FAULT and reading.right.current_a == 0.0
    assert rig.client.counters.fault_reports == 2
    with pytest.raises(BoardFault) as err:
        reading.raise_for_status()
    assert err.value.faults["left"] == f.Fault.WATCHDOG

    # setpoints no longer move it; clearing leaves it disabled until enabled again
    rig.client.write_torque(0.3, 0.3)
    rig.client.clear_faults()
    rig.bridge.poll(t + 0.2)
    assert all(not b.faults and not b.enabled and b.wheel_torque_nm == 0.0 for b in rig.boards)
    rig.client.poll()
    assert not any(rig.client.faults.values())
    rig.client.enable()
    rig.client.write_torque(0.3, 0.3)
    rig.bridge.poll(t + 0.21)
    assert rig.boards[0].wheel_torque_nm == pytest.approx(0.3, abs=1e-3)


def test_watchdog_timeout_is_configurable(rig):
    rig.host_bus.send(can.Message(arbitration_id=0x601, data=f.encode_config(1, 20, 100)[1], is_extended_id=False))
    start(rig, 0.0)
    rig.bridge.poll(0.019)
    assert rig.boards[0].enabled and rig.boards[1].enabled
    rig.bridge.poll(0.021)
    assert rig.boards[0].faults == f.Fault.WATCHDOG and rig.boards[1].enabled  # node 2 keeps 100 ms


def test_enable_is_refused_while_a_fault_is_latched(rig):
    rig.bridge.poll(0.0)
    rig.boards[0].inject_fault(f.Fault.ENCODER, 0.001)
    rig.client.enable()
    rig.bridge.poll(0.002)
    assert not rig.boards[0].enabled and rig.boards[1].enabled
    rig.client.poll()
    assert rig.client.faults["right"] == f.Fault.ENCODER
    assert rig.client.counters.fault_reports == 1  # the refusal reports, but raises nothing new


def test_undervoltage_outlasts_a_clear_while_the_supply_is_low(rig):
    rig.bridge.poll(0.0)
    rig.boards[1].set_supply_voltage(8.0, 0.001)
    rig.client.clear_faults()
    rig.bridge.poll(0.002)
    assert rig.boards[1].faults == f.Fault.UNDERVOLTAGE
    rig.boards[1].set_supply_voltage(12.0, 0.003)
    rig.client.clear_faults()
    rig.bridge.poll(0.004)
    assert rig.boards[1].faults == f.Fault.NONE


# --- heartbeat and configure ----------------------------------------------------------------------

def _heartbeats(bus) -> list[f.Heartbeat]:
    out = []
    while (msg := bus.recv(timeout=0)) is not None:
        m = f.decode(*from_can_message(msg))
        if isinstance(m, f.Heartbeat):
            out.append(m)
    return out


@pytest.mark.parametrize("period_ms", [100, 30])
def test_heartbeat_comes_at_the_configured_period(rig, period_ms):
    if period_ms != 100:  # the power-on default is 100 ms
        for node in (1, 2):
            rig.host_bus.send(can.Message(arbitration_id=0x600 + node,
                                          data=f.encode_config(node, 100, period_ms)[1], is_extended_id=False))
    for k in range(0, 1001):
        rig.bridge.poll(k * 0.001)
    beats = [b for b in _heartbeats(rig.host_bus) if b.node == 1]
    uptimes = [b.uptime_ms for b in beats]
    assert uptimes[0] == 0  # a heartbeat at power-on
    steady = uptimes[2:] if period_ms != 100 else uptimes[1:]  # after CONFIG's immediate beat
    assert all(b - a == period_ms for a, b in zip(steady, steady[1:]))
    assert len(beats) >= 1000 // period_ms
    assert all(b.state == f.BoardState.DISABLED and b.protocol_version == f.PROTOCOL_VERSION == 2 for b in beats)


def test_configure_finds_both_boards_and_sets_them(wheel):
    r = Rig(wheel, settings=BusSettings(watchdog_s=0.04, heartbeat_s=0.25))
    r.bridge.start()
    try:
        beats = r.client.configure()
        assert set(beats) == {"right", "left"} and beats["left"].node == 2
        assert all(b.watchdog_s == 0.04 and b.heartbeat_s == 0.25 for b in r.boards)
        assert r.client.heartbeat_age("right") is not None
    finally:
        r.close()


def test_configure_names_the_missing_board(wheel):
    r = Rig(wheel, boards=[WheelBoard(BoardConfig.from_actuator(2, wheel))],
            settings=BusSettings(presence_timeout_s=0.1))
    r.bridge.start()
    try:
        with pytest.raises(BoardMissing) as err:
            r.client.configure()
        assert err.value.sides == ("right",) and r.client.counters.timeouts == 1
    finally:
        r.close()


class DeafOnce(WheelBoard):
    """A board that misses the first CONFIG sent to it, as when its frame or its answer is lost."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.configs_heard = 0

    def receive(self, frame, now):
        if frame[0] == f.CONFIG + self.config.node:
            self.configs_heard += 1
            if self.configs_heard == 1:
                return []
        return super().receive(frame, now)


@pytest.mark.parametrize("tries", [5, 1])
def test_configure_asks_a_board_again_when_its_answer_was_lost(wheel, tries):
    deaf = DeafOnce(BoardConfig.from_actuator(1, wheel))
    r = Rig(wheel, boards=[deaf, WheelBoard(BoardConfig.from_actuator(2, wheel))],
            settings=BusSettings(presence_timeout_s=0.5, config_tries=tries))
    r.bridge.start()
    try:
        if tries == 1:
            with pytest.raises(BoardMissing) as err:
                r.client.configure()
            assert err.value.sides == ("right",)
            return
        assert set(r.client.configure()) == {"right", "left"}
        assert deaf.configs_heard == 2 and r.boards[1].frames_received >= 1
    finally:
        r.close()


# --- python-can's real slcan interface over a pty --------------------------------------------------------

def test_slcan_replies_are_timed_by_the_bus(wheel):
    boards = make_boards(wheel)
    a = SlcanAdapter(boards, bitrate=1_000_000)
    a.receive(b"C\rS8\rO\rZ1\r", 9.0)
    assert [d[:4] for _, d in a.tick(9.0)] == [b"t701", b"t702"]  # power-on heartbeats
    out = a.receive(b"t2012D007\rt20220000\rt08012A\r", 9.05)  # two setpoints and a SYNC, one chunk
    lines = [(t, d) for t, d in out if d.startswith(b"t")]
    ids = [int(d[1:4], 16) for _, d in lines]
    assert ids == [0x181, 0x182, 0x281, 0x282]
    assert all(len(d) == 5 + 2 * int(d[4:5]) + 4 + 1 for _, d in lines)  # Z1: a 4-digit timestamp each
    sync_end = 9.05 + frame_bits(BusFrame(0x080, b"\x2a")) / 1e6
    # SYNC won arbitration over the setpoints; then setpoint R, then the first reply, which
    # became ready while that setpoint was on the wire
    first = BusFrame(0x181, bytes.fromhex(lines[0][1][5:21].decode()))
    setpoint = BusFrame(0x201, b"\xd0\x07")
    assert lines[0][0] == pytest.approx(sync_end + (frame_bits(setpoint) + frame_bits(first)) / 1e6, abs=1e-9)
    assert all(b[0] - a_[0] >= 53e-6 for a_, b in zip(lines, lines[1:]))  # no two frames at once
    assert boards[0].setpoint_ma == 0  # disabled: the setpoint arrived but was ignored
    assert boards[0].setpoints_received == 1


def test_python_can_slcan_configure_sync_read_and_setpoint(wheel):
    boards = make_boards(wheel)
    adapter = SlcanAdapter(boards)
    rad_per_count = 2 * math.pi / (400 * wheel.gear_ratio)
    boards[0].set_wheel_state(1234 * rad_per_count, 0.0)
    boards[1].set_wheel_state(-4321 * rad_per_count, 0.0)
    with PtyLink(adapter) as link:
        bus = can.Bus(interface="slcan", channel=link.path, bitrate=1_000_000, sleep_after_open=0)
        try:
            assert bus.get_version(1.0) == (10, 13)
            client = WheelBoards(bus, wheel)
            beats = client.configure()
            assert set(beats) == {"right", "left"}
            assert list(adapter.commands)[:4] == ["C", "S8", "", "O"] and adapter.bitrate == 1_000_000
            client.enable()
            assert client.write_torque(0.75, -0.375) == (1000, -500)
            for _ in range(3):
                client.sync()
                reading = client.read(1.0)
                assert reading.complete and not reading.faults, reading
                client.write_torque(0.75, -0.375)
            assert (reading.right.count, reading.left.count) == (1234, -4321)
            assert reading.right.current_a == pytest.approx(1.0) and reading.left.current_a == pytest.approx(-0.5)
            assert boards[0].wheel_torque_nm == pytest.approx(0.75)
            assert boards[1].wheel_torque_nm == pytest.approx(-0.375)
            assert boards[0].watchdog_s == BusSettings().watchdog_s
            client.disable()
            client.sync()
            assert client.read(1.0).right.current_a == 0.0
        finally:
            bus.shutdown()
    assert link.error is None


def _state(flags: f.StatusFlag) -> WheelState:
    return WheelState(count=0, angle_rad=0.0, velocity_rad_s=0.0, current_a=0.0, torque_nm=0.0, flags=flags,
                      latched_at=0.0)


def test_a_fault_report_counts_once_the_boards_own_state_bears_it_out():
    """A heartbeat or STATUS whose faults one flipped bit of its slcan line invented (no
    checksum) must not stop a run: a fault counts where that board's DRIVE frame for the
    same SYNC is flagged FAULT too, as a board that latched one flags every frame."""
    healthy, faulted = _state(f.StatusFlag.ENABLED), _state(f.StatusFlag.FAULT)
    invented = f.Fault.OVERCURRENT | f.Fault.UNDERVOLTAGE | f.Fault.OVERTEMPERATURE  # CI's, on a healthy board
    reading = WheelReading(7, {"right": healthy, "left": healthy}, {"left": invented})
    assert dict(reading.confirmed_faults) == {}
    reading.raise_for_status()  # nothing to raise: the left board drives on
    reading = WheelReading(7, {"right": faulted, "left": healthy}, {"right": f.Fault.OVERCURRENT, "left": invented})
    assert dict(reading.confirmed_faults) == {"right": f.Fault.OVERCURRENT}
    with pytest.raises(BoardFault) as err:
        reading.raise_for_status()
    assert dict(err.value.faults) == {"right": f.Fault.OVERCURRENT}
    # a side without a state this SYNC confirms nothing (its silence is read()'s to judge)
    assert dict(WheelReading(7, {"right": healthy}, {"left": f.Fault.WATCHDOG}).confirmed_faults) == {}
