"""`mobets scan` against `mobets emulate` over its pty, on both protocols."""

from __future__ import annotations

import json

import pytest

from lab_rig import mobets, standalone_emulator
from mobets.lab.scan import ALL_BAUDS, parse_bauds, parse_ids

MODEL = {2: 311, 1: 310}


@pytest.mark.parametrize("protocol", [2, 1])
def test_scan_finds_exactly_the_configured_servos_and_the_one_more_on_the_bus(protocol):
    with standalone_emulator("--lockstep", "--protocol", str(protocol), "--servo", "id=7,baud=57600") as (ports, _):
        r = mobets("scan", "--port", ports["dynamixel"], "--baud", "57600,1000000", "--ids", "0-20", "--json")
    assert r.returncode == 0, r.stderr
    found = [(s["id"], s["model_number"], s["baud"], s["protocol"]) for s in json.loads(r.stdout)]
    # the other protocol is asked too: a Protocol 1.0 packet is noise to a 2.0 servo, and back
    assert found == [(7, MODEL[protocol], 57600, protocol),
                     *((i, MODEL[protocol], 1_000_000, protocol) for i in (1, 2, 3))], found
    assert all(s["firmware"] is not None and s["model_name"].startswith("MX-64") for s in json.loads(r.stdout))


def test_scan_that_finds_nothing_says_so_and_exits_6():
    with standalone_emulator("--lockstep") as (ports, _):
        r = mobets("scan", "--port", ports["dynamixel"], "--baud", "115200", "--protocol", "2")
    assert r.returncode == 6, r.stderr
    assert r.stdout == ""
    (line,) = r.stderr.splitlines()
    assert line.startswith(f"mobets: not ready: no servo answered on {ports['dynamixel']} (Protocol 2.0 at 115200 bps")
    assert "--baud all" in line


def test_scan_of_a_port_that_is_not_there_is_bad_input():
    r = mobets("scan", "--port", "/dev/ttyUSB97")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    (line,) = r.stderr.splitlines()
    assert line.startswith("mobets: error: /dev/ttyUSB97: ")


@pytest.mark.parametrize(("text", "ids"), [("0-3", (0, 1, 2, 3)), ("5,1-2", (1, 2, 5)), ("252", (252,))])
def test_id_ranges(text, ids):
    assert parse_ids(text) == ids


@pytest.mark.parametrize("text", ["", "3-1", "253", "a-b", "1-"])
def test_bad_id_ranges_are_refused(text):
    with pytest.raises(ValueError, match="--ids"):
        parse_ids(text)


def test_baud_lists():
    assert parse_bauds("57600, 1000000,57600") == (57600, 1_000_000)
    assert parse_bauds("all") == ALL_BAUDS and 4_500_000 in ALL_BAUDS
    with pytest.raises(ValueError, match="--baud"):
        parse_bauds("fast")


def test_a_lost_firmware_reply_is_asked_again_and_a_servo_that_never_answers_has_none():
    from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS

    from mobets.lab.scan import FIRMWARE_TRIES, _firmware

    class Handler:
        def __init__(self, fail: int):
            self.fail, self.asked = fail, 0

        def read1ByteTxRx(self, port, servo_id, address):
            self.asked += 1
            return (44, COMM_SUCCESS, 0) if self.asked > self.fail else (0, COMM_RX_TIMEOUT, 0)

    once = Handler(fail=1)
    assert _firmware(None, once, 7) == 44 and once.asked == 2
    never = Handler(fail=99)
    assert _firmware(None, never, 7) is None and never.asked == FIRMWARE_TRIES
