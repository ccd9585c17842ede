"""Bad bytes and bad input, fuzzed: the emulator's parsers, the host's reply parsing, and the
configuration. Example counts are in each test's settings (docs/reliability.md lists them).

- the emulated servo bus and wheel adapter take any bytes without raising, never act on a
  packet whose CRC is wrong, and answer a good packet that follows garbage;
- the host, fed a status with any one byte changed, reports the servo as failed or gives
  the true value, never another one;
- `--set` and configuration files give a valid configuration or one ConfigError, never
  another exception.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mobets.core.config import DEFAULT_CONFIG, ConfigError, DynamixelBusConfig, load_config
from mobets.drivers.dynamixel import PacketTiming, TransportPortHandler
from mobets.drivers.dynamixel.mx64 import Mx64Arm
from mobets.drivers.protocol import dxl1, dxl2
from mobets.drivers.transport.null_modem import NullModem
from mobets.drivers.wheels import frames as wf
from mobets.firmware_mock.dynamixel import DynamixelBus, Mx64
from mobets.firmware_mock.wheels import BoardConfig, SlcanAdapter, WheelBoard

BAUD = 1_000_000
GAP_S = 0.1  # longer than any byte-to-byte gap a servo waits through: a new packet
CODECS = {1: dxl1, 2: dxl2}
LED = {1: 25, 2: 65}  # the LED register's address on each firmware (e-manual)
FUZZ = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _bus(protocol: int) -> DynamixelBus:
    return DynamixelBus(protocol, [Mx64(protocol, i, BAUD) for i in (1, 2, 3)], BAUD)


def _ping(protocol: int, servo: int) -> bytes:
    return CODECS[protocol].encode(servo, 0x01)


def _statuses(protocol: int, output) -> list:
    return _frames(CODECS[protocol], b"".join(data for _, data in output))


@FUZZ
@given(protocol=st.sampled_from([1, 2]), garbage=st.binary(max_size=200),
       chunks=st.lists(st.integers(1, 40), min_size=1, max_size=8))
def test_the_emulated_servos_take_any_bytes_and_answer_a_good_packet_after_them(protocol, garbage, chunks):
    bus, now, at, k = _bus(protocol), 1.0, 0, 0
    while at < len(garbage):  # in chunks, as a wire delivers them
        bus.receive(garbage[at:at + chunks[k % len(chunks)]], now)
        at, k, now = at + chunks[k % len(chunks)], k + 1, now + 1e-5
    replies = _statuses(protocol, bus.receive(_ping(protocol, 2), now + GAP_S))
    assert [f.id for f in replies] == [2]


@FUZZ
@given(protocol=st.sampled_from([1, 2]), data=st.data())
def test_a_write_with_any_byte_changed_is_never_acted_on_as_another_write(protocol, data):
    codec = CODECS[protocol]
    write = codec.encode(1, 0x03, bytes([LED[protocol], 0]) + b"\x01" if protocol == 2 else bytes([LED[1], 1]))
    at = data.draw(st.integers(0, len(write) - 1))
    bad = bytearray(write)
    bad[at] ^= data.draw(st.integers(1, 0xFF))
    bus = _bus(protocol)
    bus.receive(bytes(bad), 1.0)
    bus.receive(b"", 1.0 + GAP_S)
    lit = [d.id for d in bus.devices if d.memory[LED[protocol]] != 0]
    # The change may leave a packet that is still the same write (a P1 ID of 0xFF), never a
    # different one: the CRC (P2) or checksum (P1) refuses it.
    assert lit in ([], [1]), lit
    if lit:
        frames = [f for f in _frames(codec, bytes(bad)) if _good(protocol, f)]
        assert frames, "a servo acted on a packet that failed its check"


def _frames(codec, buf: bytes) -> list:
    out = []
    while buf:
        used, frame = codec.decode(buf)
        if used <= 0:
            break
        if frame is not None:
            out.append(frame)
        buf = buf[used:]
    return out


def _good(protocol: int, frame) -> bool:
    return frame.crc_ok if protocol == 2 else frame.checksum_ok


@FUZZ
@given(garbage=st.binary(max_size=120), cycle=st.integers(0, 255))
def test_the_emulated_wheel_adapter_takes_any_bytes_and_answers_a_sync_after_them(garbage, cycle):
    wheel = load_config().actuators.wheel
    adapter = SlcanAdapter([WheelBoard(BoardConfig.from_actuator(n, wheel)) for n in (1, 2)], bitrate=1_000_000)
    adapter.receive(b"O\r", 0.0)  # the channel opened, as python-can does
    adapter.receive(garbage, 0.01)
    sync_id, sync_data = wf.encode_sync(cycle)
    line = f"\rt{sync_id:03X}{len(sync_data)}{sync_data.hex().upper()}\r".encode()
    out = b"".join(d for _, d in adapter.receive(line, 0.02) + adapter.tick(0.1))
    # each board's ENCODER frame (0x180 + node) for this cycle, on its own line
    for node in (1, 2):
        assert f"t{0x180 + node:03X}8".encode() in out, out


# -- the host: a status with one byte changed ------------------------------------------------------

ACTUATOR = load_config().actuators.arm


class Corrupter:
    """The null modem's manipulator: changes byte `at` of the next reply by `flip`, when armed."""

    def __init__(self):
        self.armed, self.at, self.flip = False, 0, 0

    def __call__(self, direction: str, chunk: bytes) -> bytes:
        if direction != "rx" or not self.armed or not chunk:
            return chunk
        self.armed = False
        bad = bytearray(chunk)
        bad[self.at % len(bad)] ^= self.flip
        return bytes(bad)


@pytest.fixture(scope="module", params=[2, 1], ids=["P2", "P1"])
def arm_rig(request):
    protocol = request.param
    devices = [Mx64(protocol, i, BAUD) for i in (1, 2, 3)]
    for d, counts in zip(devices, (1000, 2048, 3100)):
        d.set_present(counts, 12, -30, 120, 35)  # values a changed byte would show as different (12 V, 35 C)
    corrupter = Corrupter()
    modem = NullModem(DynamixelBus(protocol, devices, BAUD), corrupter)
    port = TransportPortHandler.from_url(modem.url, BAUD, float(protocol), PacketTiming(margin_s=0.005))
    arm = Mx64Arm(port, DynamixelBusConfig(protocol=protocol), ACTUATOR, retries=0)
    arm.configure()
    truth = arm.read()
    assert not truth.failed
    yield arm, corrupter, truth
    arm.close()
    modem.close()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(at=st.integers(0, 40), flip=st.integers(1, 0xFF))
def test_the_host_never_takes_a_changed_status_for_a_value(arm_rig, at, flip):
    arm, corrupter, truth = arm_rig
    corrupter.at, corrupter.flip, corrupter.armed = at, flip, True
    state = arm.read()
    corrupter.armed = False
    for k, sid in enumerate(arm.ids):
        if sid in state.failed:
            continue
        assert state.positions_rad[k] == truth.positions_rad[k], (sid, at, flip)
        assert state.velocities_rad_s[k] == truth.velocities_rad_s[k], (sid, at, flip)


# -- the configuration -----------------------------------------------------------------------------

KEYS = ["loop.rate_hz", "loop.max_consecutive_failures", "loop.max_stale_ms", "controller.k1", "controller.sigma2",
        "controller.boundary_layer", "controller.discretization", "dynamixel.ids", "dynamixel.baud",
        "dynamixel.protocol", "dynamixel.bus_watchdog_ms", "trajectory.duration_s", "trajectory.start",
        "robot.arm.masses_kg", "can.nodes", "metrics.convergence_threshold_mm", "emulator.max_lag_ms",
        "nope", "loop", "loop.rate_hz.x", "dynamixel.ids[2]"]
VALUES = st.one_of(
    st.integers(-10**6, 10**6).map(str), st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["true", "false", "nan", "inf", "-inf", '"x"', "[]", "[1,2]", "[1,2,3]", "[1.0, 2.0, 3.0, 4.0]",
                     "{a = 1}", "", "[", '"', "0x10", "1e400"]),
    st.text(max_size=12))


@settings(max_examples=400, deadline=None)
@given(key=st.sampled_from(KEYS), value=VALUES)
def test_any_set_gives_a_configuration_or_one_config_error(key, value):
    try:
        load_config(overrides=(f"{key}={value}",))
    except ConfigError as e:  # one line per bad value, each naming its key
        assert str(e) and all(line.strip() for line in str(e).splitlines()), str(e)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=st.text(max_size=200))
def test_any_configuration_file_gives_a_configuration_or_one_config_error(tmp_path, text):
    path = tmp_path / "fuzzed.toml"
    path.write_text(text)
    try:
        load_config(path)
    except ConfigError as e:
        assert str(e), text


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_the_shipped_configuration_with_lines_cut_gives_a_configuration_or_one_config_error(tmp_path, data):
    lines = DEFAULT_CONFIG.read_text().splitlines()
    cut = data.draw(st.sets(st.integers(0, len(lines) - 1), min_size=1, max_size=12))
    path = tmp_path / "cut.toml"
    path.write_text("\n".join(line for k, line in enumerate(lines) if k not in cut))
    try:
        load_config(path)
    except ConfigError as e:
        assert str(e)
