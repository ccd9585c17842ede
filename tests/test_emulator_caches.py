"""The emulator's shortcuts give what the plain computation gives.

The device side answers every packet of a 500 Hz loop, so it keeps what it derived until
its inputs move: CAN frame lengths computed a byte at a time, servo settings by
config_version (the setpoints a loop writes every cycle read through) and the current
they command by settings_version, the bus roster, sensor updates that change nothing,
and torques that nothing changed. Each test here drives a shortcut and the
reference side by side (or checks the invariant the shortcut relies on).
"""

from __future__ import annotations

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from mobets.core.plant import Plant
from mobets.drivers.protocol import dxl2
from mobets.drivers.wheels import frames as f
from mobets.firmware_mock.actuators import Mount, Mx64Actuator
from mobets.firmware_mock.dynamixel import DynamixelBus, HardwareError, Mx64
from mobets.firmware_mock.dynamixel.control_table import Access, baud_matches
from mobets.firmware_mock.physics_process import STATE_SIZE
from mobets.firmware_mock.realtime import MAX_SAMPLE_EXTRAPOLATION_S, RealtimeClock
from mobets.firmware_mock.robot import EmulatedRobot
from mobets.firmware_mock.wheels.canbus import (
    BusFrame,
    _crc15_int,
    _stuff_count_int,
    crc15,
    frame_bits,
    reference_frame_bits,
    stuff_count,
)

# -- CAN frame lengths -------------------------------------------------------------------------

bits_lists = st.lists(st.integers(0, 1), max_size=140)


def _as_int(bits: list[int]) -> int:
    return int("".join(map(str, bits)) or "0", 2)


@st.composite
def bus_frames(draw) -> BusFrame:
    extended, remote = draw(st.booleans()), draw(st.booleans())
    ident = draw(st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    if remote:
        return BusFrame(ident, b"", extended, True, draw(st.integers(0, 8)))
    # Runs of equal bits are what stuffing is about: favour 0x00 and 0xFF bytes.
    data = draw(st.lists(st.sampled_from([0x00, 0xFF]) | st.integers(0, 255), max_size=8))
    return BusFrame(ident, bytes(data), extended)


@given(bus_frames())
def test_frame_bits_equals_the_bit_by_bit_reference(frame):
    assert frame_bits.__wrapped__(frame) == reference_frame_bits(frame)
    assert frame_bits(frame) == reference_frame_bits(frame)  # through the cache too


@given(bits_lists)
def test_integer_crc15_equals_the_bitwise_one(bits):
    assert _crc15_int(_as_int(bits), len(bits)) == crc15(bits)


@given(bits_lists)
def test_integer_stuff_count_equals_the_bitwise_one(bits):
    assert _stuff_count_int(_as_int(bits), len(bits)) == stuff_count(bits)


def test_stuffing_counts_a_stuff_bit_after_the_last_bit():
    bits = [0] * 5 + [1] * 4  # the five zeros take a stuff bit (a one), which the four ones join
    assert stuff_count(bits) == 2 == _stuff_count_int(_as_int(bits), len(bits))


# -- servo registers ---------------------------------------------------------------------------

WRITABLE = {p: [it for it in Mx64(p, 1).table.items if it.access is Access.RW] for p in (1, 2)}
# The items that change what a servo reports, or what its motor does, more often than the rest.
ENCODING = {2: ("Homing Offset", "Moving Threshold", "Torque Enable", "Goal Current", "Operating Mode"),
            1: ("Multi Turn Offset", "Torque Ctrl Mode Enable", "CW Angle Limit", "CCW Angle Limit", "Current",
                "Torque Enable", "Goal Torque", "Torque Limit")}


@st.composite
def item_writes(draw, protocol: int) -> tuple[int, bytes]:
    """(address, data): mostly a valid value of one item, sometimes any bytes anywhere."""
    items = WRITABLE[protocol]
    named = [it for it in items if it.name in ENCODING[protocol]]
    item = draw(st.sampled_from(named) | st.sampled_from(items))
    if draw(st.integers(0, 4)) == 0:
        return item.address, draw(st.binary(min_size=1, max_size=item.size + 1))
    lo = item.minimum if item.minimum is not None else 0
    hi = item.maximum if item.maximum is not None else (1 << 8 * item.size) - 1
    value = draw(st.sampled_from(sorted(item.allowed)) if item.allowed else st.integers(lo, hi))
    return item.address, item.encode(value).to_bytes(item.size, "little")


@st.composite
def servo_ops(draw, protocol: int) -> list[tuple]:
    """Whatever may reach a servo: host writes (valid or not, plain or to registers that
    change what it reports), sensor updates (often the same), faults, reboots, Clear."""
    ops = []
    for _ in range(draw(st.integers(1, 25))):
        kind = draw(st.sampled_from(["write", "write", "write", "sense", "sense", "sense", "inject",
                                     "clear_error", "reboot", "reset", "clear", "tick"]))
        if kind == "write":
            ops.append((kind, *draw(item_writes(protocol))))
        elif kind == "sense":
            ops.append((kind, draw(st.integers(-5000, 70000)), draw(st.integers(-1100, 1100)),
                        draw(st.integers(-2000, 2000)), draw(st.sampled_from([120, 120, 40, 200])),
                        draw(st.sampled_from([35, 95]))))
        elif kind in ("inject", "clear_error"):
            ops.append((kind, draw(st.sampled_from([int(HardwareError.OVERLOAD), int(HardwareError.OVERHEATING)]))))
        else:
            ops.append((kind, draw(st.floats(0, 100))))
    return ops


def _apply(d: Mx64, op: tuple) -> None:
    kind = op[0]
    if kind == "write":
        d.write(op[1], op[2])
    elif kind == "sense":
        load = op[3] // 2 if d.protocol == 1 else None
        d.set_present(*op[1:], load_units=load)
    elif kind == "inject":
        d.inject_hardware_error(op[1])
    elif kind == "clear_error":
        d.clear_hardware_error(op[1])
    elif kind == "reboot":
        d.reboot()
    elif kind == "reset":
        d.factory_reset()
    elif kind == "clear" and d.protocol == 2:
        d.clear(b"\x01\x44\x58\x4c\x22")
    elif kind == "tick":
        d.realtime_tick(op[1])


def _state(d: Mx64) -> tuple:
    return bytes(d.memory), d.hardware_error, d.status_error(None), d.torque_enabled


HEATING_UP = [("sense", 2048, 0, 0, 120, 35), ("sense", 2049, 3, 5, 120, 95), ("sense", 2050, 0, 0, 120, 35)]


@settings(max_examples=150)
@given(st.sampled_from([1, 2]).flatmap(lambda p: st.tuples(st.just(p), servo_ops(p))))
@example(case=(2, HEATING_UP))  # only the temperature moves: the hardware checks must still run
@example(case=(1, HEATING_UP))
def test_servo_shortcuts_change_nothing(cfg, case):
    """A servo with its shortcuts against one that re-senses every time, and the invariants
    the others rest on, after every step."""
    protocol, ops = case
    fast, plain = Mx64(protocol, 1), Mx64(protocol, 1)
    actuator = Mx64Actuator(fast, cfg.actuators.arm, Mount())
    for op in ops:
        _apply(fast, op)
        plain._sensed_from = plain._checked_from = None  # the reference repeats every sensor update in full
        _apply(plain, op)
        assert _state(fast) == _state(plain), op
        # The settings cache (value) holds what memory says.
        for item in fast.table.items:
            assert fast.value(item.name) == fast._get(item), item.name
        # A write that skipped re-encoding left the present registers as encoding gives them.
        before = bytes(fast.memory)
        fast._encode_present()
        assert bytes(fast.memory) == before, op
        # The actuator's cached command is what the registers say now.
        assert actuator.powered == fast.torque_enabled
        assert actuator.current_a() == actuator._registers_current_a()


@settings(max_examples=60)
@given(st.lists(st.tuples(st.integers(0, 2), st.sampled_from(["id", "baud", "remove", "add"]),
                          st.integers(0, 4)), max_size=12))
def test_bus_roster_follows_ids_bauds_and_the_device_list(steps):
    devices = [Mx64(2, i, 1_000_000) for i in (1, 2, 3)]
    bus = DynamixelBus(2, list(devices), 1_000_000)
    for index, what, value in steps:
        d = devices[index]
        if what == "id":
            d.write(7, bytes([value]))  # may clash with another device's ID
        elif what == "baud":
            d.write(8, bytes([max(value, 3)]))  # 3 is 1 Mbps; more takes it off the bus
        elif what == "remove" and d in bus.devices:
            bus.devices.remove(d)
        elif what == "add" and d not in bus.devices:
            bus.devices.append(d)
        listening = [x for x in bus.devices if baud_matches(x.baud_bps, bus.baud)]
        assert bus._listening() == listening
        for dxl_id in range(6):
            assert bus._addressed(dxl_id) == [x for x in listening if x.id == dxl_id]
        assert bus.devices_by_id == {x.id: x for x in listening}


# -- the torques the physics is told -----------------------------------------------------------

class RecordingPhysics:
    """Stands in for the physics process: frames on demand, and the command it holds."""

    origin = 0.0  # robot time 0 at time.monotonic() 0: the frames' t are the clock's

    def __init__(self, y0: np.ndarray):
        self.frame = np.zeros(STATE_SIZE)
        self.frame[1:1 + len(y0)] = y0
        self.held: tuple[np.ndarray, np.ndarray] | None = None

    def advance(self, t: float, velocity: float) -> None:
        self.frame[0] = t
        self.frame[1 + 5:1 + 10] = velocity  # theta_dot

    def read(self, out: np.ndarray) -> bool:
        out[:] = self.frame
        return True

    def command(self, torque: np.ndarray, holding: np.ndarray) -> None:
        self.held = (torque.copy(), holding.copy())


def _line(frame: tuple[int, bytes]) -> bytes:
    ident, data = frame
    return f"t{ident:03X}{len(data)}{data.hex().upper()}\r".encode()


def test_the_physics_always_holds_the_torques_the_devices_produce(cfg, scenario):
    """publish_torques skips the command when nothing it follows from moved: the command
    the physics holds must still be, after every packet, what the devices produce."""
    robot = EmulatedRobot(cfg, scenario, RealtimeClock)
    dxl, can = robot.dynamixel_endpoint(), robot.can_endpoint()
    for i in cfg.dynamixel.ids:
        for address, value in ((9, 0), (11, 0), (64, 1)):
            dxl.receive(dxl2.encode(i, dxl2.Instruction.WRITE, bytes([address, 0, value])), 0.0)
    can.receive(b"O\r", 0.0)
    for node in cfg.can.nodes:
        can.receive(_line(f.encode_config(node, 500, 100)), 0.0)
        can.receive(_line(f.encode_nmt(f.Command.ENABLE, node)), 0.0)
    physics = RecordingPhysics(robot.plant.y)
    robot.clock.physics = physics
    ids = cfg.dynamixel.ids
    for k in range(60):
        now = 0.01 + 0.002 * k
        if k % 3 == 0:  # a new frame, and the arm speeds up through the back-EMF limit
            physics.advance(now, 0.5 * k / 10)
        goal = (k // 4 % 5 - 2) * 300  # the same setpoint for a few cycles, then another
        body = bytes([102, 0, 2, 0]) + b"".join(bytes([i]) + goal.to_bytes(2, "little", signed=True) for i in ids)
        packets = [(dxl, dxl2.encode(0xFE, dxl2.Instruction.SYNC_READ, bytes([126, 0, 10, 0, *ids]))),
                   (dxl, dxl2.encode(0xFE, dxl2.Instruction.SYNC_WRITE, body)),
                   (can, _line(f.encode_sync(k))),
                   *((can, _line(f.encode_setpoint(node, goal))) for node in cfg.can.nodes)]
        if k == 30:
            packets.append((dxl, dxl2.encode(2, dxl2.Instruction.WRITE, bytes([64, 0, 0]))))  # torque off
        for endpoint, packet in packets:
            endpoint.receive(packet, now)
            assert physics.held is not None
            torque, holding = physics.held
            robot.load_torques()  # what the devices produce now, computed afresh
            np.testing.assert_array_equal(torque, robot.torque)
            np.testing.assert_array_equal(holding, robot.plant.holding)
    assert robot.torque[3] == 0.0 and robot.plant.holding[3] > 0  # servo 2 went limp


def test_the_devices_sample_the_robot_when_the_request_reaches_them(cfg, scenario):
    """Real time: a SYNC or a Sync Read half a millisecond after the physics' last frame
    reports the state half a millisecond on, at the frame's rate, as a board latching its
    counter does; past two frames (the physics is late), the robot integrated on to it."""
    robot = EmulatedRobot(cfg, scenario, RealtimeClock)
    physics = RecordingPhysics(robot.plant.y)
    robot.clock.physics = physics
    speed = 20.0  # rad/s, every joint
    physics.advance(1.0, speed)
    robot.clock.take_frame()
    board_counts = lambda: np.array([b.count for b in robot.boards], dtype=float)  # noqa: E731
    servo_counts = lambda: np.array([int.from_bytes(s.read(132, 4)[1], "little", signed=True)  # noqa: E731
                                     for s in robot.servos], dtype=float)  # Present Position
    per_rad_wheel = cfg.actuators.wheel.encoder_counts_per_motor_rev * cfg.actuators.wheel.gear_ratio / (2 * np.pi)
    per_rad_servo = 4096 / (2 * np.pi)
    sync_read = dxl2.encode(0xFE, dxl2.Instruction.SYNC_READ, bytes([132, 0, 4, 0, *cfg.dynamixel.ids]))
    servos = robot.dynamixel_endpoint()
    samples = {}
    for now in (1.0, 1.0005, 1.01):
        robot.clock.sample_wheels(now)
        servos.receive(sync_read, now)  # the servos sample when a packet that reads them arrives
        samples[now] = board_counts(), servo_counts()
    wheels = samples[1.0005][0] - samples[1.0][0]
    servos = np.abs(samples[1.0005][1] - samples[1.0][1])  # a servo's direction may be reversed
    np.testing.assert_allclose(wheels, speed * 0.0005 * per_rad_wheel, atol=1.0)
    np.testing.assert_allclose(servos, speed * 0.0005 * per_rad_servo, atol=1.0)
    # 10 ms on: where the scenario's physics takes the frame in 10 ms (the frame applied no torque)
    plant = Plant.from_config(cfg, scenario)
    plant.t, plant.y, plant.holding[:] = 1.0, physics.frame[1:1 + len(plant.y)], Plant.frame_holding(physics.frame)
    plant.advance(0.01, robot.torque)  # the devices' torques (the boards' and servos' own), none applied before
    moved = plant.theta - physics.frame[1:6]
    assert np.all(np.abs(moved) > speed * MAX_SAMPLE_EXTRAPOLATION_S)  # further than a frame moved on at its rate
    counted = (samples[1.01][0] - samples[1.0][0] + 2**31) % 2**32 - 2**31  # a board's count is 32 bits, wrapping
    np.testing.assert_allclose(counted, moved[:2] * per_rad_wheel, atol=1.0)
    np.testing.assert_allclose(np.abs(samples[1.01][1] - samples[1.0][1]), np.abs(moved[2:]) * per_rad_servo, atol=1.0)
