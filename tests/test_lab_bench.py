"""`mobets bench` against `mobets emulate` over its ptys: the run's cycle, timed, and every
motor off at the end as the emulator sees it."""

from __future__ import annotations

import json

import pytest

from lab_rig import mobets, standalone_emulator
from run_rig import _retrying
from mobets.lab.bench import can_cycle_bits, dxl_cycle_bytes


def test_the_wire_limit_counts_the_cycle_s_bytes():
    # Protocol 2.0, three servos: Sync Read 17 B, three statuses of 21 B, Sync Write 23 B
    assert dxl_cycle_bytes(2, 3) == (17 + 63, 17 + 63 + 23)
    # Protocol 1.0: Bulk Read 16 B, three statuses of 12 B, Sync Write 17 B
    assert dxl_cycle_bytes(1, 3) == (16 + 36, 16 + 36 + 17)
    # SYNC 65, ENCODER 135, DRIVE 115, SETPOINT 75 bits at worst (docs/wheel-protocol.md)
    assert can_cycle_bits() == 65 + 2 * (135 + 115 + 75) == 715


@pytest.mark.parametrize("protocol", [2, 1])
def test_bench_times_the_cycle_and_leaves_every_motor_off(protocol, tmp_path):
    status = tmp_path / "status.json"

    def attempt():
        with standalone_emulator("--protocol", str(protocol), "--status", str(status)) as (ports, _):
            r = mobets("bench", "--port", ports["dynamixel"], "--can", f"slcan:{ports['can']}", "--cycles", "100",
                       "--json", "--set", f"dynamixel.protocol={protocol}")
        return r, r.returncode, r.stderr

    def off_time(r) -> str | None:
        # A read that timed out while this VM stalled the emulator (CI: 1 to 4 of 100 on a
        # loaded day) is the host's timing, as in the real-time runs: run again, said.
        failed = json.loads(r.stdout)["failed_cycles"]
        return f"had {failed} failed cycles of 100 (a stalled machine)" if failed else None

    r = _retrying(attempt, tmp_path / "unused", off_time)
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    _, cycle_bytes = dxl_cycle_bytes(protocol, 3)
    # the slower wire's: the servos' bytes at 1 Mbps, or the boards' 715 bits at 1 Mbit/s
    assert result["limit_ms"] == pytest.approx(max(cycle_bytes * 10, can_cycle_bits()) / 1_000_000 * 1e3)
    assert result["cycles"] == 100 and result["failed_cycles"] == 0
    # the emulator models the wire time: no cycle can beat the bytes' own
    assert result["p50_ms"] >= result["limit_ms"] and result["read_p50_ms"] > 0
    torque_on = json.loads(status.read_text())["torque_on"]
    assert torque_on and not any(torque_on.values()), torque_on


def test_bench_needs_the_wheel_bus_with_a_port():
    r = mobets("bench", "--port", "/dev/ttyUSB0")
    assert r.returncode == 2 and "--port needs --can" in r.stderr
