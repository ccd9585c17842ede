"""Transports on real ptys: URLs, round trips, blocking reads, typed errors, FTDI, XBee, spy,
and pyserial/python-can riding our URLs. The device side is played by the test."""

from __future__ import annotations

import errno
import os
import time
import tty
from pathlib import Path

import can
import pytest
import serial
from _link_peers import OTHER, REMOTE, SlcanAdapter, XBeeRadio
from digi.xbee.models.address import XBee64BitAddress
from digi.xbee.models.mode import OperatingMode
from digi.xbee.models.status import TransmitStatus
from digi.xbee.packets.base import XBeePacket
from digi.xbee.packets.common import TransmitPacket
from digi.xbee.packets.factory import build_frame
from mobets.drivers.transport import (
    InvalidTransportUrl,
    PortBusy,
    PortNotFound,
    PortPermissionDenied,
    TransportClosed,
    XBeeDeliveryError,
    ftdi_latency_warning,
    make_transport,
    open_transport,
    parse_url,
    port_error,
    register_url_handlers,
)
from mobets.drivers.transport.serial_port import (
    PtyTransport,
    SerialConfig,
    SerialTransport,
)
from mobets.drivers.transport.spy import SpyTransport
from mobets.drivers.transport.urlhandler import TransportSerial
from mobets.drivers.transport.xbee import XBeeApiTransport, XBeeTransparentTransport
from mobets.drivers.transport.xbee_frames import ApiFrameReader
from mobets.firmware_mock.pty_link import PtyLink


@pytest.fixture()
def pty_pair():
    """(master fd, slave path); the test keeps the slave open so the master never sees EIO."""
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    yield master, os.ttyname(slave)
    os.close(master)
    os.close(slave)


def read_master(master: int, n: int, timeout: float = 2.0) -> bytes:
    import select

    out = b""
    deadline = time.monotonic() + timeout
    while len(out) < n and (left := deadline - time.monotonic()) > 0:
        if select.select([master], [], [], left)[0]:
            out += os.read(master, n - len(out))
    return out


def api_url(path: str, escaped: bool = False, remote: str = REMOTE) -> str:
    return f"xbee://{path}?mode=api&remote={remote}" + ("&escaped=1" if escaped else "")


# --- URLs ----------------------------------------------------------------------------------


def test_bare_path_and_schemes_select_the_backend():
    assert parse_url("/dev/ttyUSB0").scheme == "serial"
    assert type(make_transport("/dev/ttyUSB0")) is SerialTransport
    assert type(make_transport("serial:///dev/ttyUSB0")) is SerialTransport
    assert type(make_transport("pty:///dev/pts/7")) is PtyTransport
    assert type(make_transport("xbee:///dev/ttyUSB0")) is XBeeTransparentTransport
    assert type(make_transport("xbee:///dev/ttyUSB0?mode=transparent")) is XBeeTransparentTransport
    assert type(make_transport(api_url("/dev/ttyUSB0"))) is XBeeApiTransport
    spy = make_transport(f"spy://{api_url('/dev/ttyUSB0', escaped=True)}&file=/tmp/x.log")
    assert isinstance(spy, SpyTransport) and isinstance(spy.inner, XBeeApiTransport)
    assert spy.inner.xbee.escaped and spy.inner.xbee.remote == REMOTE  # inner options reach the inner URL
    assert make_transport("pty:///dev/pts/7", 57600).baud == 57600


def test_url_options_reach_the_config():
    t = make_transport("serial:///dev/ttyUSB3?latency_ms=4&exclusive=0")
    assert t.config.path == "/dev/ttyUSB3" and t.config.exclusive is False
    assert t.latency_s == pytest.approx(0.004)
    x = make_transport("xbee:///dev/ttyUSB0?mode=api&remote=0013a20012345678&hops=2&max_payload=66")
    assert x.xbee.remote == REMOTE and x.xbee.link.hops == 2 and x.xbee.link.max_payload == 66


@pytest.mark.parametrize(
    "url, words",
    [
        ("bogus:///dev/x", ["unknown scheme 'bogus'", "serial"]),
        ("pty:///dev/pts/1?speed=9", ["unknown option 'speed'", "latency_ms"]),
        ("xbee:///dev/ttyUSB0?mode=api", ["remote="]),
        ("xbee:///dev/ttyUSB0?mode=api&remote=12", ["16 hex digits"]),
        ("xbee:///dev/ttyUSB0?mode=fast", ["'transparent' or 'api'"]),
        ("pty:///dev/pts/1?latency_ms=x", ["must be a number"]),
        ("pty://", ["no device path"]),
    ],
)
def test_bad_urls_fail_with_one_line(url, words):
    with pytest.raises(InvalidTransportUrl) as e:
        make_transport(url)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg
    assert isinstance(e.value, ValueError)


# --- serial / pty --------------------------------------------------------------------------


@pytest.mark.parametrize("scheme", ["pty://", "serial://", ""])
def test_round_trip_all_byte_values(pty_pair, scheme):
    master, path = pty_pair
    every = bytes(range(256))
    with open_transport(f"{scheme}{path}", 1_000_000) as t:
        assert t.write(every) == 256
        assert read_master(master, 256) == every
        os.write(master, every[::-1])
        got = b""
        while len(got) < 256:
            chunk = t.read(256 - len(got), 2.0)
            assert chunk, "a read with data on the line must not time out"
            got += chunk
        assert got == every[::-1]
        assert not t.real_uart  # a pty is recognised whatever the scheme
    assert not t.is_open
    with pytest.raises(TransportClosed):
        t.read(1, 0)


def test_read_returns_what_is_there_without_waiting_for_n(pty_pair):
    master, path = pty_pair
    with open_transport(f"pty://{path}") as t:
        os.write(master, b"abc")
        t0 = time.monotonic()
        assert t.read(100, 5.0) == b"abc"
        assert time.monotonic() - t0 < 2.5  # returned with the first bytes, not at the timeout
        assert t.read(0, 5.0) == b""  # nothing asked for: no wait at all
        os.write(master, b"xyz")
        deadline = time.monotonic() + 2
        while t.in_waiting < 3 and time.monotonic() < deadline:
            time.sleep(0.001)
        assert t.in_waiting == 3
        t.reset_input_buffer()
        assert t.read(10, 0) == b""


def test_read_timeout_blocks_without_burning_cpu(pty_pair):
    _, path = pty_pair
    with open_transport(f"pty://{path}") as t:
        wall0, cpu0 = time.monotonic(), time.process_time()
        assert t.read(16, 0.2) == b""
        wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
    assert wall >= 0.2
    assert cpu < 0.3 * wall, f"cpu {cpu:.4f} s during a {wall:.3f} s wait"


# --- errors --------------------------------------------------------------------------------


def test_missing_port_is_port_not_found():
    with pytest.raises(PortNotFound) as e:
        open_transport("/dev/nonexistent")
    msg = str(e.value)
    assert msg.startswith("/dev/nonexistent: ") and "\n" not in msg and "plugged in" in msg
    assert e.value.errno == errno.ENOENT
    assert isinstance(e.value, serial.SerialException)  # what pyserial's callers catch


def test_busy_port_is_port_busy(pty_pair):
    _, path = pty_pair
    with open_transport(f"pty://{path}"):
        with pytest.raises(PortBusy) as e:
            open_transport(f"pty://{path}")
    msg = str(e.value)
    assert msg.startswith(f"{path}: ") and "\n" not in msg and f"fuser -v {path}" in msg
    open_transport(f"pty://{path}").close()  # the lock goes with the first holder


def open_as_nobody(path: str) -> str:
    """Root bypasses file permissions, so try the open in a forked child that is 'nobody'."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # child: no pytest machinery from here on, only os._exit
        os.close(r)
        try:
            os.setgid(65534)
            os.setuid(65534)
            try:
                open_transport(path).close()
                out = "OPENED"
            except PortPermissionDenied as e:
                out = f"DENIED {e}"
            except BaseException as e:  # noqa: BLE001 - reported to the parent
                out = f"OTHER {type(e).__name__}: {e}"
            os.write(w, out.encode())
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        out = f.read()
    os.waitpid(pid, 0)
    return out


def test_denied_permission_is_port_permission_denied(pty_pair):
    _, path = pty_pair
    os.chmod(path, 0o600)  # the owner's only
    if os.geteuid() == 0:
        out = open_as_nobody(path)
    else:
        os.chmod(path, 0o000)
        try:
            open_transport(path).close()
            out = "OPENED"
        except PortPermissionDenied as e:
            out = f"DENIED {e}"
    assert out.startswith(f"DENIED {path}: ") and "dialout" in out and "\n" not in out, out
    # and the mapping itself, for both errno values the kernel uses
    for code in (errno.EACCES, errno.EPERM):
        err = port_error("/dev/ttyUSB0", serial.SerialException(code, "could not open port"))
        assert isinstance(err, PortPermissionDenied) and "usermod -aG dialout" in str(err)
    assert isinstance(port_error("/dev/ttyUSB0", OSError(errno.EBUSY, "busy")), PortBusy)
    assert port_error("/dev/ttyUSB0", OSError(errno.EIO, "io")) is None


# --- FTDI latency timer ----------------------------------------------------------------------


def fake_sysfs(root: Path, name: str, ms: int) -> None:
    d = root / "bus" / "usb-serial" / "devices" / name
    d.mkdir(parents=True)
    (d / "latency_timer").write_text(f"{ms}\n")


def test_ftdi_latency_16_warns_with_the_exact_fix(tmp_path):
    fake_sysfs(tmp_path, "ttyUSB0", 16)
    w = ftdi_latency_warning("/dev/ttyUSB0", sysfs_root=str(tmp_path))
    path = tmp_path / "bus/usb-serial/devices/ttyUSB0/latency_timer"
    assert w is not None and "\n" not in w
    assert "16 ms" in w
    assert f"echo 1 | sudo tee {path}" in w
    assert 'ACTION=="add", SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", ATTR{latency_timer}="1"' in w
    # the same timer sets the link's latency estimate
    t = SerialTransport(SerialConfig("/dev/ttyUSB0", sysfs_root=str(tmp_path)), 1_000_000)
    assert t.latency_s == pytest.approx(0.016)


def test_ftdi_latency_1_or_no_timer_gives_no_warning(tmp_path):
    fake_sysfs(tmp_path, "ttyUSB1", 1)
    assert ftdi_latency_warning("/dev/ttyUSB1", sysfs_root=str(tmp_path)) is None
    assert ftdi_latency_warning("/dev/ttyUSB2", sysfs_root=str(tmp_path)) is None  # no sysfs entry
    assert ftdi_latency_warning("/dev/ttyACM0", sysfs_root=str(tmp_path)) is None  # CDC-ACM: no timer
    t = SerialTransport(SerialConfig("/dev/ttyUSB1", sysfs_root=str(tmp_path)), 1_000_000)
    assert t.latency_s == pytest.approx(0.001)


# --- XBee ----------------------------------------------------------------------------------


def parse_requests(raw: bytes, escaped: bool) -> list[TransmitPacket]:
    """Independent of our reader: digi-xbee's own unescaping and packet parsing."""
    frames, buf = [], bytearray(raw)
    while buf:
        assert buf[0] == 0x7E
        nxt = buf.find(0x7E, 1) if escaped else -1
        seg = bytes(buf if nxt < 0 else buf[:nxt])
        if escaped:
            frame = bytearray([0x7E]) + XBeePacket.unescape_data(seg[1:])
            del buf[: len(seg)]
        else:
            frame = buf[: (buf[1] << 8 | buf[2]) + 4]
            del buf[: len(frame)]
        packet = build_frame(bytearray(frame), OperatingMode.API_MODE)
        assert isinstance(packet, TransmitPacket)
        frames.append(packet)
    return frames


@pytest.mark.parametrize("escaped", [False, True], ids=["AP1", "AP2"])
def test_xbee_api_writes_transmit_requests_to_the_remote(pty_pair, escaped):
    master, path = pty_pair
    payload = bytes(range(200)) + b"\x7e\x7d\x11\x13" * 5  # > 84 bytes, and every byte AP=2 escapes
    with open_transport(api_url(path, escaped)) as t:
        assert t.write(payload) == len(payload)
        time.sleep(0.05)
        raw = read_master(master, 100_000, timeout=0.3)
    frames = parse_requests(raw, escaped)
    assert [len(f.rf_data) for f in frames] == [84, 84, 52]
    assert b"".join(bytes(f.rf_data) for f in frames) == payload
    assert all(f.x64bit_dest_addr == XBee64BitAddress.from_hex_string(REMOTE) for f in frames)
    ids = [f.frame_id for f in frames]
    assert 0 not in ids and len(set(ids)) == 3  # frame ID 0 would suppress the status
    if escaped:
        assert 0x11 not in raw and 0x13 not in raw and raw.count(0x7E) == 3


@pytest.mark.parametrize("escaped", [False, True], ids=["AP1", "AP2"])
def test_xbee_api_reads_receive_packets_from_the_remote_only(escaped):
    radio = XBeeRadio(escaped=escaped)
    with PtyLink(radio) as link, open_transport(api_url(link.path, escaped)) as t:
        os.write(link.master, radio.rx_packet(b"not for us", XBee64BitAddress.from_hex_string(OTHER)))
        os.write(link.master, radio.rx_packet(b"\x7e\x13hello\x11\x7d"))
        got = b""
        while len(got) < 9:
            chunk = t.read(64, 2.0)
            assert chunk
            got += chunk
        assert got == b"\x7e\x13hello\x11\x7d"
        assert t.frames_ignored == 1


def test_xbee_delivery_failure_raises_a_typed_error():
    radio = XBeeRadio(device=lambda data: b"reply")
    with PtyLink(radio) as link, open_transport(api_url(link.path)) as t:
        t.write(b"ping")
        assert t.read(16, 2.0) == b"reply"
        deadline = time.monotonic() + 2
        while t.pending_status and time.monotonic() < deadline:
            t.read(1, 0.01)
        assert t.pending_status == 0  # the success status was matched and cleared
        radio.delivery = TransmitStatus.ADDRESS_NOT_FOUND
        t.write(b"ping")
        with pytest.raises(XBeeDeliveryError) as e:
            t.read(16, 2.0)  # the reply that will not come: the status says why at once
    err = e.value
    assert err.status == 0x24 and err.remote == REMOTE and "\n" not in str(err)
    assert "Address not found" in str(err) and REMOTE in str(err)


def test_xbee_failure_survives_an_input_reset_and_stops_the_next_write():
    radio = XBeeRadio()
    radio.delivery = TransmitStatus.NO_ACK
    with PtyLink(radio) as link, open_transport(api_url(link.path)) as t:
        t.write(b"write-only, no reply expected")
        deadline = time.monotonic() + 2
        while not radio.requests and time.monotonic() < deadline:
            time.sleep(0.001)
        time.sleep(0.1)  # the radio writes the status right after taking the request
        t.reset_input_buffer()  # what the SDK's clearPort does before each send
        with pytest.raises(XBeeDeliveryError, match="No acknowledgement"):
            t.write(b"next")
        assert len(radio.requests) == 1  # the failed link was not sent more


def test_xbee_frame_reader_resynchronises_after_garbage():
    radio = XBeeRadio()
    good = radio.rx_packet(b"ok")
    bad = bytearray(good)
    bad[-1] ^= 0xFF  # checksum broken
    reader = ApiFrameReader(escaped=False)
    packets = []
    for b in b"\x00\x7e" + bytes(bad) + good[:5]:  # byte by byte, across frame edges
        packets += reader.feed(bytes([b]))
    packets += reader.feed(good[5:])
    assert [bytes(p.rf_data) for p in packets] == [b"ok"]
    assert reader.bad_frames >= 1


def test_xbee_transparent_passes_bytes_and_models_the_radio(pty_pair):
    master, path = pty_pair
    with open_transport(f"xbee://{path}?mode=transparent", 115200) as t:
        t.write(b"\xff\xff\xfd\x00raw")
        assert read_master(master, 7) == b"\xff\xff\xfd\x00raw"
        os.write(master, b"back")
        assert t.read(4, 2.0) == b"back"
        pty = make_transport(f"pty://{path}", 115200)
        assert t.latency_s > 5 * pty.latency_s  # air time, far UART and RO, not a pty's wake-up
        two_hops = make_transport(f"xbee://{path}?hops=2", 115200)
        assert two_hops.latency_s > t.latency_s


# --- spy -----------------------------------------------------------------------------------


def test_spy_hexdumps_both_directions_and_passes_data(pty_pair, tmp_path):
    master, path = pty_pair
    log = tmp_path / "wire.log"
    with open_transport(f"spy://pty://{path}?file={log}") as t:
        assert t.write(b"\xff\xff\xfd\x00HELLO") == 9
        assert read_master(master, 9) == b"\xff\xff\xfd\x00HELLO"
        os.write(master, b"\x01\x02abc")
        assert t.read(5, 2.0) == b"\x01\x02abc"
        assert t.read(5, 0.01) == b""  # a timeout: not logged
    lines = log.read_text().splitlines()
    tx = [ln for ln in lines if " TX " in ln]
    rx = [ln for ln in lines if " RX " in ln]
    assert len(tx) == 1 and "0000  FF FF FD 00 48 45 4C 4C  4F" in tx[0] and tx[0].rstrip().endswith("....HELLO")
    assert len(rx) == 1 and "01 02 61 62 63" in rx[0]
    assert lines[0].split()[1] == "OPEN" and lines[-1].split()[1] == "CLOS"


# --- pyserial URL handlers and python-can ---------------------------------------------------


def test_serial_for_url_opens_xbee_after_registration():
    register_url_handlers()
    register_url_handlers()  # twice is harmless
    assert serial.protocol_handler_packages.count("mobets.drivers.transport.urlhandler") == 1
    radio = XBeeRadio(device=lambda data: data.upper(), escaped=True)
    with PtyLink(radio) as link:
        ser = serial.serial_for_url(api_url(link.path, escaped=True), baudrate=115200, timeout=2.0)
        try:
            assert isinstance(ser, TransportSerial) and isinstance(ser.transport, XBeeApiTransport)
            assert ser.write(b"hello xbee") == 10
            assert ser.read(10) == b"HELLO XBEE"  # pyserial semantics: all 10, within the timeout
            ser.timeout = 0
            assert ser.read(10) == b""
        finally:
            ser.close()
        assert bytes(radio.requests[0].rf_data) == b"hello xbee"
        pty = serial.serial_for_url(f"pty://{link.path}?latency_ms=2", timeout=0)
        assert pty.transport.latency_s == pytest.approx(0.002)
        pty.close()


def test_python_can_slcan_rides_an_xbee_url():
    register_url_handlers()
    adapter = SlcanAdapter()
    radio = XBeeRadio(device=adapter)
    with PtyLink(radio) as link:
        bus = can.Bus(interface="slcan", channel=api_url(link.path), bitrate=500_000, sleep_after_open=0)
        try:
            bus.send(can.Message(arbitration_id=0x123, data=b"\x01\x02\x03", is_extended_id=False))
            os.write(link.master, radio.rx_packet(b"t3212BEEF\r"))
            msg = bus.recv(2.0)  # the adapter's OK replies (CR) are no frames: recv skips them
            assert msg is not None, "the wheel board's frame never arrived"
        finally:
            bus.shutdown()
        assert msg.arbitration_id == 0x321 and msg.data == b"\xbe\xef" and msg.dlc == 2
        deadline = time.monotonic() + 2
        while b"C" not in adapter.lines[6:] and time.monotonic() < deadline:
            time.sleep(0.01)
    # slcan's handshake: close, bitrate (S6 = 500k), data bitrate (none: an empty command),
    # open, and open once more at the end of __init__; then the frame; close at shutdown
    assert adapter.lines[:6] == [b"C", b"S6", b"", b"O", b"O", b"t1233010203"]
    assert adapter.lines[-1] == b"C"
