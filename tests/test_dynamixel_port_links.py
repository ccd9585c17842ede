"""TransportPortHandler beyond the SDK bug fixes: bauds, counters, group reads, replies
that arrive in pieces, and the SDK over an XBee radio in API mode."""

from __future__ import annotations

import threading

import pytest
from _link_peers import DxlDevice, PortFactory, Servo, XBeeRadio, serving
from digi.xbee.models.status import TransmitStatus
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupSyncRead,
    PacketHandler,
)
from mobets.drivers.dynamixel import BulkRead, PacketTiming, TransportPortHandler
from mobets.drivers.protocol import dxl2
from mobets.drivers.transport import XBeeDeliveryError, make_transport
from mobets.firmware_mock.pty_link import PtyLink

TIMING = PacketTiming(margin_s=0.25)  # see test_sdk_port_fixes: the VM stalls at times
PRESENT_POSITION = 132
SDK_LOSES = bytes.fromhex("FF FF FD FF FD FD")


@pytest.fixture()
def ports():
    factory = PortFactory(TIMING)
    yield factory.ours, factory.plain
    factory.close_all()


def check_rx(port, data: bytes) -> None:
    got, result, _ = PacketHandler(2.0).readTxRx(port, 1, PRESENT_POSITION, len(data))
    assert result == COMM_SUCCESS and bytes(got) == data


def test_bulk_read_still_works_on_protocol_2(ports):
    ours, _ = ports
    def reply(frame):
        p = frame.params
        return b"".join(dxl2.encode_status(p[i], 0, bytes([p[i]] * p[i + 3])) for i in range(0, len(p), 5))
    with serving(reply) as (_, path):
        group = BulkRead(ours(path), PacketHandler(2.0))
        assert group.addParam(3, PRESENT_POSITION, 4) and group.addParam(7, 146, 1)
        assert group.txRxPacket() == COMM_SUCCESS
        assert group.getData(3, PRESENT_POSITION, 4) == 0x03030303 and group.getData(7, 146, 1) == 7


def test_rx_packets_arriving_a_byte_at_a_time(ports):
    """A USB adapter hands replies over in pieces: a lone FF, a header, half a CRC."""
    ours, _ = ports
    with serving(lambda f: dxl2.encode_status(f.id, 0, SDK_LOSES), byte_gap=0.0005) as (_, path):
        port = ours(path)
        for _ in range(3):
            check_rx(port, SDK_LOSES)
    assert port.counters.rx_reframed == 3


def test_framer_fed_byte_by_byte_gives_what_it_gives_whole():
    from mobets.drivers.dynamixel.counters import PortCounters
    from mobets.drivers.dynamixel.framing import Dxl1RxFramer, Dxl2RxFramer

    stream = (b"\x00\xff" + dxl2.encode_status(1, 0, SDK_LOSES) + b"\xff\xff"
              + dxl2.encode_status(2, 0, b"\x01\x02") + b"\xff")
    results = {}

    def run() -> None:
        for framer_type in (Dxl2RxFramer, Dxl1RxFramer):
            whole, pieces = framer_type(PortCounters()), framer_type(PortCounters())
            whole.feed(stream)
            for b in stream:
                pieces.feed(bytes([b]))
            results[framer_type.__name__] = (pieces.flush(10_000), whole.flush(10_000))

    worker = threading.Thread(target=run, daemon=True)  # a framer that loops fails, not hangs
    worker.start()
    worker.join(5.0)
    assert len(results) == 2, "a framer stopped making progress on a partial packet"
    for pieces, whole in results.values():
        assert pieces == whole
    assert results["Dxl1RxFramer"][0] == stream  # P1 passes every byte on untouched


def test_any_baud_on_a_pty_and_dynamixel_bauds_on_a_uart(ports):
    ours, plain = ports
    with serving(Servo()) as (_, path):
        port = ours(path)
        assert port.setBaudRate(4_500_000) and port.transport.baud == 4_500_000
        assert port.getCFlagBaud(1_234_567) == 1_234_567
        assert not plain(path).setBaudRate(4_500_000)
    uart = TransportPortHandler(make_transport("serial:///dev/ttyUSB9"), 2.0)  # never opened
    assert uart.transport.real_uart
    assert uart.getCFlagBaud(4_500_000) == 4_500_000 and uart.getCFlagBaud(2_250_000) == 2_250_000
    assert uart.getCFlagBaud(1_234_567) == -1


def test_counters_count_transactions_bytes_timeouts_and_crc_errors(ports):
    ours, _ = ports
    servo = Servo({PRESENT_POSITION: 7})
    with serving(servo) as (_, path):
        port = ours(path)
        ph = PacketHandler(2.0)
        assert ph.read4ByteTxRx(port, 1, PRESENT_POSITION)[:2] == (7, COMM_SUCCESS)
        servo.corrupt_next = True
        assert ph.read4ByteTxRx(port, 1, PRESENT_POSITION)[1] == COMM_RX_CORRUPT
        servo.silent = True
        assert ph.read4ByteTxRx(port, 1, PRESENT_POSITION)[1] == COMM_RX_TIMEOUT
    c = port.counters
    assert (c.transactions, c.bytes_written, c.bytes_read) == (3, 3 * 14, 2 * 15)
    assert (c.timeouts, c.crc_errors) == (1, 1)


def test_sync_read_of_three_servos(ports):
    ours, _ = ports
    with serving(Servo({PRESENT_POSITION: 0xFDFFFF01})) as (_, path):  # stuffed in every status
        group = GroupSyncRead(ours(path), PacketHandler(2.0), PRESENT_POSITION, 4)
        for i in (1, 2, 3):
            group.addParam(i)
        assert group.txRxPacket() == COMM_SUCCESS
        assert [group.getData(i, PRESENT_POSITION, 4) for i in (1, 2, 3)] == [0xFDFFFF01] * 3


def test_sdk_over_xbee_api_and_a_delivery_failure():
    servo = Servo({PRESENT_POSITION: 0x0BADF00D})
    framer = DxlDevice(servo)

    def remote_bus(data: bytes) -> bytes:
        return b"".join(reply for _, reply in framer.receive(data, 0.0))

    radio = XBeeRadio(device=remote_bus, escaped=True)
    with PtyLink(radio) as link:
        url = f"xbee://{link.path}?mode=api&remote=0013A20012345678&escaped=1"
        port = TransportPortHandler.from_url(url, 115200, 2.0, TIMING)
        assert port.openPort()
        try:
            ph = PacketHandler(2.0)
            assert ph.read4ByteTxRx(port, 1, PRESENT_POSITION)[:2] == (0x0BADF00D, COMM_SUCCESS)
            radio.delivery = TransmitStatus.NETWORK_ACK_FAILURE
            with pytest.raises(XBeeDeliveryError, match="Network ACK Failure"):
                ph.read4ByteTxRx(port, 1, PRESENT_POSITION)
            assert not port.is_using  # the SDK is not left believing the port busy
            radio.delivery = TransmitStatus.SUCCESS
            assert ph.read4ByteTxRx(port, 1, PRESENT_POSITION)[:2] == (0x0BADF00D, COMM_SUCCESS)
        finally:
            port.closePort()
