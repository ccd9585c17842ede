"""`mobets emulate` as a child of `mobets run --emulate`, and the links the loop opens."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from mobets.core.config import ConfigError
from mobets.emulation import EmulationRequest
from mobets.firmware_mock.links import XbeeLinkConfig
from mobets.firmware_mock.truth import read_truth
from mobets.loop.spec import Links
from mobets.run.request import RunRequest

class EmulatorProcess:
    """`mobets emulate` as a child process, for --emulate."""

    def __init__(self, emulation: EmulationRequest, duration_s: float, out_dir: Path):
        exe = Path(sys.executable).parent / "mobets"
        self.truth = out_dir / "truth.csv"
        self.status = out_dir / "emulator_status.json"
        self.duration_s = duration_s
        args = [str(exe), "emulate", "--print-ports", "--truth", str(self.truth), "--status", str(self.status),
                "--host-watches", *emulation.argv()]
        # Its own session: a Ctrl-C at the terminal must reach the loop first, and the
        # emulator only when the loop has turned every motor off.
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     start_new_session=True)
        self.ports: dict = {}
        self.clock: str | None = None  # real time: its physics' ClockBlock
        self.physics_pid: int | None = None
        self.wheels_pid: int | None = None  # real time: the wheel boards' process

    def wait_ready(self) -> dict:
        """Its ports, once it has said them (its start-up runs beside the caller's until
        then). :raises ConfigError: it ended without them, with its last line."""
        if self.ports:
            return self.ports
        line = self.proc.stdout.readline()
        if not line:
            err = self.proc.stderr.read().strip().splitlines()
            # its own line already says "mobets: error: "; main() says it once more
            raise ConfigError(err[-1].removeprefix("mobets: error: ") if err else "the emulator did not start")
        self.ports = json.loads(line)
        self.clock = self.ports.get("clock")
        self.physics_pid = self.ports.get("physics_pid")
        self.wheels_pid = self.ports.get("wheels_pid")
        return self.ports

    def stop(self) -> dict:
        """Stop it; its status (torque states, lag), with `ended_by_itself` (its exit code and
        last line on stderr) when it had exited before it was asked to: the run's link
        failures then have their cause."""
        ended = self.proc.poll()
        if ended is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            # it writes the ground truth's CSV as it stops: ~15 ms per second of robot time
            _, err = self.proc.communicate(timeout=10 + 0.03 * self.duration_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            _, err = self.proc.communicate()
        status = json.loads(self.status.read_text()) if self.status.exists() else {}
        lines = [line for line in (err or "").splitlines() if line.strip()]
        if ended is not None:
            status["ended_by_itself"] = {"exit_code": ended, "last_line": lines[-1] if lines else None}
        # what went wrong on its side (a link's exception), even when it had not exited yet
        status["errors"] = [line for line in lines if line.startswith("mobets emulate: error: ")]
        return status



# The largest packet of a cycle over the radio: the three servos' statuses to a Sync Read.
XBEE_CYCLE_PACKET_BYTES = 3 * (11 + 10)


def links(req: RunRequest, emulator: EmulatorProcess | None) -> Links:
    """Where the loop finds the robot; an emulator's once it has said its ports."""
    if emulator is not None:
        ports = emulator.wait_ready()
        dxl = ports["dynamixel"]
        if req.emulation.link == "xbee":
            # The host opens the emulated radio as it would a real one in transparent mode,
            # with the emulated link's own latency for its timeouts: over a radio a reply
            # takes ~20 ms, where the plain pty's timing would give up after ~4.
            one_way_ms = 1e3 * XbeeLinkConfig().one_way_s(XBEE_CYCLE_PACKET_BYTES)
            dxl = f"xbee://{dxl}?mode=transparent&latency_ms={one_way_ms:.1f}"
        return Links(dxl, "slcan", ports["can"])
    can_if, _, can_ch = (req.can or "").partition(":")
    if not can_ch:
        raise ConfigError(f"--can {req.can!r}: give INTERFACE:CHANNEL, for example slcan:/dev/ttyACM0 or socketcan:can0")
    return Links(req.port, can_if, can_ch)



def truth_of(emulator: EmulatorProcess) -> dict | None:
    return read_truth(emulator.truth) if emulator.truth.exists() and emulator.truth.stat().st_size else None


