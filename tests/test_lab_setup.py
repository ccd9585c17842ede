"""`mobets setup` against `mobets emulate` over its pty: each write read back, and `scan`
finding the servo where setup put it."""

from __future__ import annotations

import json

import pytest

from lab_rig import mobets, standalone_emulator
from mobets.lab.setup import Wanted


@pytest.mark.parametrize("protocol", [2, 1])
def test_setup_moves_a_servo_to_a_new_id_and_baud_and_scan_finds_it_there(protocol):
    with standalone_emulator("--lockstep", "--protocol", str(protocol)) as (ports, _):
        port = ports["dynamixel"]
        r = mobets("setup", "--port", port, "--protocol", str(protocol), "--id", "2", "--new-id", "9",
                   "--new-baud", "57600", "--return-delay-us", "0", "--yes")
        assert r.returncode == 0, r.stderr
        assert "ID: 2 -> 9: written, read back" in r.stdout
        assert "Baud Rate: 1000000 bps -> 57600 bps: written, read back" in r.stdout or \
            "Baud Rate: 1000000 bps -> 57143 bps: written, read back" in r.stdout  # P1: 2 Mbps / 35
        found = json.loads(mobets("scan", "--port", port, "--protocol", str(protocol), "--baud", "57600,1000000",
                                  "--ids", "0-20", "--json").stdout)
        assert sorted((s["id"], s["baud"]) for s in found) == [(1, 1_000_000), (3, 1_000_000), (9, 57600)]
        # and back as the configuration has it: then nothing is left to change
        r = mobets("setup", "--port", port, "--protocol", str(protocol), "--baud", "57600", "--id", "9",
                   "--from-config", "2", "--yes")
        assert r.returncode == 0, r.stderr
        again = mobets("setup", "--port", port, "--protocol", str(protocol), "--id", "2", "--from-config", "2")
        assert again.returncode == 0 and "already set; nothing to write" in again.stdout, again.stdout


def test_setup_asks_and_refuses_to_write_unasked_when_not_at_a_terminal():
    with standalone_emulator("--lockstep") as (ports, _):
        r = mobets("setup", "--port", ports["dynamixel"], "--id", "1", "--new-id", "5", stdin="")
        assert r.returncode == 2, r.stderr
        assert "ID: 1 -> 5" in r.stdout and "give --yes to write these" in r.stderr
        # nothing was written: servo 1 is still servo 1
        found = json.loads(mobets("scan", "--port", ports["dynamixel"], "--protocol", "2", "--baud", "1000000",
                                  "--ids", "0-9", "--json").stdout)
        assert [s["id"] for s in found] == [1, 2, 3]


def test_a_servo_that_is_not_there_is_exit_4_naming_it():
    with standalone_emulator("--lockstep") as (ports, _):
        r = mobets("setup", "--port", ports["dynamixel"], "--id", "7", "--new-id", "5", "--yes")
    assert r.returncode == 4 and "Traceback" not in r.stderr
    (line,) = r.stderr.splitlines()
    assert line.startswith("mobets: error: ") and "servo 7" in line


@pytest.mark.parametrize(("wanted", "says"), [
    (Wanted(mode="current"), "--mode: the Protocol 1.0 firmware has no such register"),
    (Wanted(current_limit_a=9.0), "--current-limit-a 0..6.5"),
    (Wanted(id=253), "--new-id 0..252"),
])
def test_values_a_servo_cannot_take_are_refused_before_anything_is_read(wanted, says):
    protocol = 1 if wanted.mode else 2
    with pytest.raises(ValueError, match=says):
        wanted.registers(protocol)


def test_a_baud_no_code_gives_is_refused():
    with pytest.raises(ValueError, match="no Protocol 2 MX-64 Baud Rate value gives 250000 bps"):
        Wanted(baud=250_000).registers(2)
