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
