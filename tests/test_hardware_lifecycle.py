"""RobotHardware owns its lifecycle state (ros2_control's): a step out of order is one
clear error, not an AttributeError from a driver that does not exist yet; the ways out
(deactivate, close) run from any state."""

from __future__ import annotations

import numpy as np
import pytest

from mobets.drivers.dynamixel.state import Lifecycle
from mobets.hardware import HardwareStateError, RobotHardware


@pytest.fixture
def hardware(cfg):
    return RobotHardware(cfg, "pty:///dev/null", "slcan", "/dev/null", rate_hz=cfg.loop.rate_hz)


def test_a_cycle_before_configure_is_refused_by_name(hardware):
    assert hardware.state is Lifecycle.UNCONFIGURED
    with pytest.raises(HardwareStateError, match=r"read\(\) needs it inactive or active, but it is unconfigured"):
        hardware.read(0.0, 0.004)
    with pytest.raises(HardwareStateError, match=r"write\(\) needs it active"):
        hardware.write(0.0, 0.004, np.zeros(5))
    with pytest.raises(HardwareStateError, match=r"activate\(\) needs it inactive"):
        hardware.activate()


def test_the_ways_out_run_from_any_state(hardware):
    assert hardware.deactivate() == []  # nothing configured: nothing to turn off, no error
    hardware.close()
    assert hardware.state is Lifecycle.FINALIZED
    with pytest.raises(HardwareStateError, match=r"configure\(\) needs it unconfigured, but it is finalized"):
        hardware.configure()


class _Motors:
    """Stands in for the arm and the wheel boards: records what was asked of them."""

    def __init__(self):
        self.asked: list[str] = []

    def write_torque(self, right: float, left: float) -> None:
        self.asked.append(f"torque {right} {left}")

    def disable(self) -> None:
        self.asked.append("disable")

    def deactivate(self) -> None:
        self.asked.append("torque off")

    def close(self) -> None:
        self.asked.append("close")


def test_closing_an_active_robot_turns_every_motor_off_first(hardware):
    """A caller that only closes (the lab's jog and bench did) left the wheel boards
    enabled until their own 50 ms watchdog; close() deactivates an active robot first."""
    hardware.arm, hardware.wheels = _Motors(), _Motors()
    hardware.state = Lifecycle.ACTIVE
    hardware.close()
    assert hardware.wheels.asked == ["torque 0.0 0.0", "disable"]
    assert hardware.arm.asked == ["torque off", "close"]
    assert hardware.state is Lifecycle.FINALIZED
