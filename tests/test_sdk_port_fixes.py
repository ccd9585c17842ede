"""TransportPortHandler against dynamixel-sdk 4.1.0's own PortHandler, on real ptys.

Each fix is checked by one function that asserts the right behaviour; it passes with our
port and is shown to fail with the SDK's plain one, so every check can fail. The test plays
the servo through firmware_mock.pty_link.PtyLink.
"""

from __future__ import annotations

import itertools
import threading
import time
from unittest import mock

import pytest
from _link_peers import PortFactory, Servo, serving
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, GroupBulkRead, PacketHandler
from mobets.drivers.dynamixel import BulkRead, PacketTiming, TransportPortHandler
from mobets.drivers.protocol import dxl1, dxl2
from mobets.drivers.transport import make_transport

# This VM stalls for tens of ms at times (docs/performance-notes.md, introduction): a reply
# must not lose a race against such a stall, so tests wait generously. The SDK's own wait
# is 34 ms.
TIMING = PacketTiming(margin_s=0.25)
PRESENT_POSITION = 132
GOAL_POSITION = 116


@pytest.fixture()
def ports():
    """(ours, plain) port factories; every port made is closed at teardown."""
    factory = PortFactory(TIMING)
    yield factory.ours, factory.plain
    factory.close_all()


# --- (a) TX byte stuffing ------------------------------------------------------------------


def check_tx_stuffing(port, device) -> None:
    result, error = PacketHandler(2.0).write4ByteTxRx(port, 1, GOAL_POSITION, 0x00FDFFFF)
    expected = dxl2.encode(1, dxl2.Instruction.WRITE, bytes([GOAL_POSITION, 0, 0xFF, 0xFF, 0xFD, 0x00]))
    assert bytes(device.received) == expected, f"sent {bytes(device.received).hex(' ')}"
    assert result == COMM_SUCCESS and error == 0


def test_tx_stuffing_ours_sends_exactly_what_the_codec_encodes(ports):
    ours, _ = ports
    servo = Servo()
    with serving(servo) as (device, path):
        port = ours(path)
        check_tx_stuffing(port, device)
    assert servo.mem[GOAL_POSITION : GOAL_POSITION + 4] == b"\xff\xff\xfd\x00"  # the servo got the value
    assert port.counters.tx_restuffed == 1


def test_tx_stuffing_check_fails_on_the_plain_sdk(ports):
    _, plain = ports
    with serving(Servo()) as (device, path):
        with pytest.raises(AssertionError, match="sent ff ff fd 00 01 09 00 03 74 00 ff ff fd 00"):
            check_tx_stuffing(plain(path), device)  # unstuffed, LENGTH 9 instead of 10


# --- (b) RX de-stuffing --------------------------------------------------------------------


def check_rx(port, data: bytes) -> None:
    got, result, error = PacketHandler(2.0).readTxRx(port, 1, PRESENT_POSITION, len(data))
    assert result == COMM_SUCCESS, PacketHandler(2.0).getTxRxResult(result)
    assert bytes(got) == data, f"read {bytes(got).hex(' ')}"


SDK_LOSES = bytes.fromhex("FF FF FD FF FD FD")  # docs/protocol-facts.md §4, hazard 3


@pytest.mark.parametrize(
    "data",
    [
        SDK_LOSES,
        bytes.fromhex("FF FF FD FD"),  # genuine FD after FF FF FD: de-stuffing alone would eat it
        bytes.fromhex("FF FF FD"),  # ordinary stuffing
        bytes.fromhex("FF FF FD FD FF FD FD"),  # needs an X that is neither stuffed nor plain
        bytes.fromhex("01 FF FF FD 00 FF FF FD FD FF FF FD FF"),
    ],
    ids=lambda d: d.hex(),
)
def test_rx_destuffing_ours_returns_the_servos_bytes(ports, data):
    ours, _ = ports
    with serving(lambda f: dxl2.encode_status(f.id, 0, data)) as (_, path):
        port = ours(path)
        check_rx(port, data)
    assert port.counters.rx_reframed == 1 and port.counters.rx_unfixable == 0
    assert port.counters.crc_errors == 0


def test_rx_destuffing_check_fails_on_the_plain_sdk(ports):
    _, plain = ports
    with serving(lambda f: dxl2.encode_status(f.id, 0, SDK_LOSES)) as (_, path):
        with pytest.raises(AssertionError):
            check_rx(plain(path), SDK_LOSES)


def test_rx_every_small_payload_of_the_hard_bytes_reads_back(ports):
    """All 1364 payloads of 1-5 bytes over {FF, FD, 00, 01}, through the pty and the SDK."""
    ours, _ = ports
    current = {"data": b""}
    with serving(lambda f: dxl2.encode_status(f.id, 0, current["data"])) as (_, path):
        port = ours(path)
        ph = PacketHandler(2.0)
        wrong = []
        for n in range(1, 6):
            for data in itertools.product(b"\xff\xfd\x00\x01", repeat=n):
                current["data"] = bytes(data)
                got, result, _ = ph.readTxRx(port, 1, PRESENT_POSITION, n)
                if result != COMM_SUCCESS or bytes(got) != current["data"]:
                    wrong.append(current["data"].hex())
    assert wrong == []
    assert port.counters.rx_unfixable == 0


# --- (c) Protocol 1.0 bulk read ------------------------------------------------------------

P1_VALUES = {1: bytes([0x23, 0x01]), 2: bytes([41])}  # ID 1: Present Position @36 (2 B); ID 2: temperature @43


def p1_bulk_reply(frame) -> bytes | None:
    if frame.code != dxl1.Instruction.BULK_READ:
        return None
    p = frame.params[1:]
    return b"".join(dxl1.encode(p[i + 1], 0, P1_VALUES[p[i + 1]][: p[i]]) for i in range(0, len(p), 3))


def add_p1_params(group) -> None:
    assert group.addParam(1, 36, 2) and group.addParam(2, 43, 1)


def test_p1_bulk_read_plain_group_raises_type_error(ports):
    _, plain = ports
    with serving(p1_bulk_reply, protocol=1.0) as (_, path):
        group = GroupBulkRead(plain(path), PacketHandler(1.0))
        add_p1_params(group)
        with pytest.raises(TypeError):
            group.txPacket()


def test_p1_bulk_read_ours_sends_the_instruction_and_reads_the_values(ports):
    ours, _ = ports
    with serving(p1_bulk_reply, protocol=1.0) as (device, path):
        group = BulkRead(ours(path, protocol=1.0), PacketHandler(1.0))
        add_p1_params(group)
        assert group.txRxPacket() == COMM_SUCCESS
        assert device.packets == [dxl1.encode(0xFE, dxl1.Instruction.BULK_READ, bytes([0x00, 2, 1, 36, 1, 2, 43]))]
        assert group.getData(1, 36, 2) == 0x0123
        assert group.getData(2, 43, 1) == 41


# --- the clock -----------------------------------------------------------------------------


def check_survives_forward_clock_step(port) -> None:
    """An NTP step forward between arming the timeout and the reply must not fire it."""
    real, calls = time.time, [0]

    def stepping() -> float:
        calls[0] += 1
        return real() + (3600.0 if calls[0] > 1 else 0.0)

    with mock.patch("time.time", stepping):
        value, result, _ = PacketHandler(2.0).read4ByteTxRx(port, 1, PRESENT_POSITION)
    assert result == COMM_SUCCESS and value == 0x12345678, PacketHandler(2.0).getTxRxResult(result)


def test_monotonic_clock_ours_ignores_a_wall_clock_step(ports):
    ours, _ = ports
    with serving(Servo({PRESENT_POSITION: 0x12345678}), delay=0.03) as (_, path):
        check_survives_forward_clock_step(ours(path))


def test_monotonic_clock_check_fails_on_the_plain_sdk(ports):
    _, plain = ports
    with serving(Servo({PRESENT_POSITION: 0x12345678}), delay=0.03) as (_, path):
        with pytest.raises(AssertionError, match="no status packet"):
            check_survives_forward_clock_step(plain(path))  # times out at once: 3600 s "passed"


def check_fires_with_the_wall_clock_running_backwards(port, at_least_s: float) -> None:
    """With time.time() stepping back on every call, a missing reply must still time out.

    The call runs on a thread so that a wait that never ends fails the check instead of
    hanging the suite; once time.time is restored the clock "jumps forward" and a stuck
    SDK loop ends too.
    """
    real, calls, out = time.time, [0], {}

    def backwards() -> float:
        calls[0] += 1
        return real() - 10.0 * calls[0]

    def transact() -> None:
        t0 = time.monotonic()
        out["result"] = PacketHandler(2.0).read4ByteTxRx(port, 1, PRESENT_POSITION)[1]
        out["elapsed"] = time.monotonic() - t0

    worker = threading.Thread(target=transact, daemon=True)
    with mock.patch("time.time", backwards):
        worker.start()
        worker.join(2.0)
        finished = not worker.is_alive()
    worker.join(5.0)
    assert finished, "the timeout never fired"
    assert out["result"] == COMM_RX_TIMEOUT
    assert out["elapsed"] >= at_least_s  # and it did not fire early


def test_timeout_still_fires_when_the_wall_clock_runs_backwards(ports):
    ours, _ = ports
    servo = Servo()
    servo.silent = True
    with serving(servo) as (_, path):
        port = ours(path)
        check_fires_with_the_wall_clock_running_backwards(port, port.packet_timeout_s(0))
    assert port.counters.timeouts == 1


def test_backwards_clock_check_fails_on_the_plain_sdk(ports):
    _, plain = ports
    servo = Servo()
    servo.silent = True
    with serving(servo) as (_, path):
        with pytest.raises(AssertionError, match="never fired"):
            # getTimeSinceStart restarts the timer whenever time goes back: it never expires
            check_fires_with_the_wall_clock_running_backwards(plain(path), 0.034)


# --- the computed timeout ------------------------------------------------------------------


def test_timeout_is_built_from_baud_latency_and_return_delay(ports):
    ours, plain = ports
    with serving(Servo()) as (_, path):
        port = TransportPortHandler(make_transport(f"pty://{path}", 57600), 2.0)
        byte = 10 / 57600
        assert port.packet_timeout_s(111) - port.packet_timeout_s(11) == pytest.approx(100 * byte)
        t = PacketTiming()
        assert port.packet_timeout_s(0) == pytest.approx(2 * port.transport.latency_s + t.return_delay_s + t.margin_s)

        # the instruction's bytes count too: they are still leaving the UART when write returns
        opened = ours(path, baud=57600)
        before = opened.packet_timeout_s(15)
        read = dxl2.encode(1, dxl2.Instruction.READ, bytes([PRESENT_POSITION, 0, 4, 0]))
        assert opened.writePort(list(read)) == len(read)
        assert opened.packet_timeout_s(15) - before == pytest.approx(len(read) * byte)

        # one return delay per status a sync read asks for
        sync = dxl2.encode(0xFE, dxl2.Instruction.SYNC_READ, bytes([PRESENT_POSITION, 0, 4, 0, 1, 2, 3]))
        opened.writePort(list(sync))
        two_more_delays = 2 * opened.timing.return_delay_s
        assert opened.packet_timeout_s(15) - before == pytest.approx(len(sync) * byte + two_more_delays)

        # and it is what the SDK's setPacketTimeout arms, in its ms
        opened.setPacketTimeout(15)
        assert opened.packet_timeout == pytest.approx(opened.packet_timeout_s(15) * 1000)
        sdk = plain(path)
        sdk.setBaudRate(57600)
        sdk.setPacketTimeout(15)
        assert sdk.packet_timeout == pytest.approx(34 + 15 * byte * 1000)  # the fixed 2 x 16 + 2 ms


def test_timeout_grows_by_twice_the_xbee_latency(ports):
    with serving(Servo()) as (_, path):
        pty = TransportPortHandler(make_transport(f"pty://{path}", 57600), 2.0)
        for url in (f"xbee://{path}?mode=transparent", f"xbee://{path}?mode=api&remote=0013A20012345678"):
            radio = TransportPortHandler(make_transport(url, 57600), 2.0)
            extra = 2 * (radio.transport.latency_s - pty.transport.latency_s)
            assert extra > 0.02  # air time and the far UART, both ways
            for n in (11, 15, 111):
                assert radio.packet_timeout_s(n) - pty.packet_timeout_s(n) == pytest.approx(extra)


# --- no busy-wait --------------------------------------------------------------------------


def check_no_busy_wait(port) -> None:
    """A reply that never comes: the wait must sleep, not spin.

    Two signs of spinning: readPort polled over and over (exact, whatever the machine's
    load), and CPU time close to the wall time (the SDK measures ~0.8-1.0 on an idle host).
    """
    polls, read = [0], port.readPort

    def counted(n: int):
        polls[0] += 1
        return read(n)

    port.readPort = counted
    wall0, cpu0 = time.monotonic(), time.process_time()
    _, result, _ = PacketHandler(2.0).read4ByteTxRx(port, 1, PRESENT_POSITION)
    wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    print(f"{type(port).__name__}: {polls[0]} polls, cpu {cpu * 1e3:.1f} ms / {wall * 1e3:.1f} ms ({cpu / wall:.2f})")
    assert result == COMM_RX_TIMEOUT
    assert wall >= 0.15  # the wait really happened
    assert polls[0] <= 3, f"readPort polled {polls[0]} times"
    assert cpu < 0.3 * wall, f"cpu/wall = {cpu / wall:.2f}"


def test_no_busy_wait_ours_sleeps_through_a_missing_reply(ports):
    ours, _ = ports
    servo = Servo()
    servo.silent = True
    with serving(servo) as (_, path):
        check_no_busy_wait(ours(path, query="?latency_ms=100"))  # a ~0.45 s wait


def test_no_busy_wait_check_fails_on_the_plain_sdk(ports):
    _, plain = ports
    servo = Servo()
    servo.silent = True
    with serving(servo) as (_, path), mock.patch("dynamixel_sdk.port_handler.LATENCY_TIMER", 100):
        with pytest.raises(AssertionError, match="polled"):
            check_no_busy_wait(plain(path))  # a 202 ms wait, spent spinning


