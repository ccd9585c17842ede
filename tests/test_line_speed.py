"""The emulated servos hear a host only at their own baud, as on a real bus: the pty's
line speed, set by the host's pyserial, is the bus's."""

from __future__ import annotations

import os
import pty

import pytest
import serial
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, PacketHandler, PortHandler

from mobets.firmware_mock.emulator import Emulator, EmulatorOptions
from mobets.firmware_mock.line_speed import line_speed


@pytest.mark.parametrize("baud", [57_600, 1_000_000, 4_000_000, 4_500_000, 250_000])
def test_the_rate_a_host_sets_is_read_from_the_other_end(baud):
    master, slave = pty.openpty()
    try:
        with serial.Serial(os.ttyname(slave), baud):
            assert line_speed(master) == baud
    finally:
        os.close(master)
        os.close(slave)


@pytest.fixture(scope="module", params=[2, 1])
def emulator(request, cfg, scenario):
    em = Emulator(cfg, scenario, EmulatorOptions(lockstep=True, protocol=request.param)).start()
    yield em, request.param
    em.stop()


def _ping(path: str, baud: int, protocol: int) -> tuple[int, int]:
    port = PortHandler(path)
    assert port.openPort() and port.setBaudRate(baud)
    try:
        model, result, _ = PacketHandler(float(protocol)).ping(port, 1)
        return model, result
    finally:
        port.closePort()


def test_a_host_at_another_baud_hears_nothing_and_at_the_servos_baud_is_answered(emulator, cfg):
    em, protocol = emulator
    path = em.ports["dynamixel"]
    assert cfg.dynamixel.baud == 1_000_000
    assert _ping(path, 57_600, protocol) == (0, COMM_RX_TIMEOUT)
    assert _ping(path, 1_000_000, protocol) == ({2: 311, 1: 310}[protocol], COMM_SUCCESS)
    assert _ping(path, 115_200, protocol)[1] == COMM_RX_TIMEOUT  # and again after a change back
