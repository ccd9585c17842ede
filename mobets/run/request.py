"""What a `mobets run` is asked for, once its options are parsed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.emulation import EmulationRequest
from mobets.telemetry.viewer import ViewerSpec

# One Sync Read takes ~32-37 ms over the emulated Zigbee link (6 ms each way plus 35 kbps:
# docs/performance-notes.md §2): at 30 Hz 12 % of the deadlines went, at 25 Hz none.
XBEE_RATE_HZ = 25.0


def default_rate(cfg: MobetsConfig, link: str) -> float:
    """loop.rate_hz on a serial bus; over XBee what the radio link can carry."""
    return min(cfg.loop.rate_hz, XBEE_RATE_HZ) if link == "xbee" else cfg.loop.rate_hz


@dataclass(frozen=True)
class RunRequest:
    controller: str
    duration_s: float
    rate_hz: float
    out_dir: Path
    port: str | None = None  # on the robot: the servos' port
    can: str | None = None  # on the robot: "interface:channel"
    emulation: EmulationRequest | None = None  # --emulate: what the emulator is asked for, whole
    scenario_name: str | None = None
    viewer: ViewerSpec = ViewerSpec("none")
    scenario: ScenarioConfig | None = None  # --emulate: the emulated robot's, for the run folder
    against_lockstep: bool = False  # real time: judged against its lock-step twin (run/lockstep_twin.py)
    figures: bool = True  # the run's figures into out_dir/figures/ (report/run_figures.py)

    @property
    def emulate(self) -> bool:
        return self.emulation is not None

    @property
    def lockstep(self) -> bool:
        return self.emulation is not None and self.emulation.lockstep

    @property
    def delays_s(self) -> tuple[float, float, float]:
        """(servos' read, write, wheels' read) in s: zero unless --latency-ms gave them."""
        return self.emulation.delays_s if self.emulation is not None else (0.0, 0.0, 0.0)


