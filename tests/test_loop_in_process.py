"""The control loop on the real drivers and the real bytes, in one process and one thread:
RobotHardware (dynamixel-sdk, python-can's slcan) over two in-process null modems to the
emulated robot in lock-step. No pty, no emulator process, no scheduler between them; and
it must give what `mobets run --emulate --lockstep` gives over ptys, tick for tick."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.drivers.transport.null_modem import NullModem
from mobets.firmware_mock.lockstep import lockstep
from mobets.firmware_mock.robot import EmulatedRobot
from mobets.hardware import RobotHardware
from mobets.loop.child import loop_parts, make_loop
from mobets.loop.spec import LoopSpec
from mobets.loop.rows import WIDTH, columns
from mobets.telemetry.ring import TelemetryRing
from mobets.timeseries import read_csv

MOBETS = Path(sys.executable).parent / "mobets"
RATE, DURATION = 250.0, 0.6


class NoStop:
    value = 0  # the parent's stop request, never made here


def run_in_process() -> tuple[object, dict[str, np.ndarray]]:
    cfg = load_config()
    robot = EmulatedRobot(cfg, load_scenario(scenario_path(cfg)), lockstep(1.0 / RATE))
    ring = TelemetryRing.create(4096, WIDTH)
    with NullModem(robot.dynamixel_endpoint()) as arm, NullModem(robot.can_endpoint()) as wheels:
        spec = LoopSpec(cfg, "eso-nftsm", DURATION, RATE, True, ring.name, ring.capacity)
        parts = loop_parts(spec)
        hardware = RobotHardware(cfg, arm.url, "slcan", wheels.url, rate_hz=RATE, lockstep=True)
        try:
            hardware.configure()
            result = make_loop(spec, parts, hardware, ring, NoStop()).run()
        finally:
            hardware.close()
    rows = ring.pop()
    ring.close()
    return result, columns(rows)


def test_the_loop_over_null_modems_is_the_lockstep_run_over_ptys(tmp_path):
    result, c = run_in_process()
    assert result.exit == "completed" and result.missed == 0
    out = tmp_path / "pty"
    r = subprocess.run([str(MOBETS), "run", "--emulate", "--lockstep", "--viewer", "none", "--rate", str(RATE),
                        "--duration", str(DURATION), "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ts = read_csv(out / "timeseries.csv")
    assert ts.rows == len(c["t"])  # the same ticks, the approach to the start included
    np.testing.assert_array_equal(ts.t, c["t"][:, 0])
    # timeseries.csv holds 9 significant digits: equal to those
    np.testing.assert_allclose(ts["theta_meas"], c["theta_meas"], rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(ts["tau"], c["tau"], rtol=1e-8, atol=1e-9)
    assert np.abs(c["tau"]).max() > 0.1  # the loop drove the motors
