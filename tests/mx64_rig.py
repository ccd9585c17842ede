"""The MX-64 driver's test rig: emulated servos (firmware_mock's Mx64s on a DynamixelBus)
behind a pty served by PtyLink, or behind an in-process null modem, reached through
TransportPortHandler exactly as the driver reaches a U2D2; and a wrapper that loses,
delays or strays the servos' replies. The `make_rig` fixture builds one per test, on both
links (test_mx64_driver.py, test_mx64_lifecycle.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest
from mobets.drivers.dynamixel import PacketTiming, TransportPortHandler
from mobets.drivers.dynamixel.mx64 import Mx64Arm
from mobets.drivers.transport.null_modem import NullModem
from mobets.firmware_mock.dynamixel import DynamixelBus, Mx64
from mobets.firmware_mock.pty_link import PtyLink

from mobets.core.config import DynamixelBusConfig, load_config

BAUD = 1_000_000
# This VM stalls for tens of ms at times; a stall must not turn into a lost reply. Each
# deliberately missing reply costs about this long.
TIMING = PacketTiming(margin_s=0.1)
ZEROS, DIRECTIONS = (2048, 1000, 3000), (1, -1, 1)
ACTUATOR = load_config().actuators.arm  # kt 1.46 N m/A, 4.1 A, 4096 counts, 0.229 rpm
KT, LIMIT_A = 1.46, 4.1
RAD_PER_COUNT = 2 * math.pi / 4096
RPM = 2 * math.pi / 60
PROTOCOLS = pytest.mark.parametrize("protocol", [2, 1], ids=["P2", "P1"])


class Dropper:
    """An endpoint wrapper that loses the next `drop_next` replies, or every `every`-th, as
    a noisy wire would; or holds the next `late_next` back by `late_s`, as a stalled host would."""

    STALLED_GAP_S = 0.002  # between the replies a stalled device sends once it runs again

    def __init__(self, inner):
        self.inner = inner
        self.drop_next = 0
        self.every = 0
        self.late_next, self.late_s = 0, 0.0
        self.stray_next: bytes | None = None  # sent just before the next reply, as a late one would be
        self._held_until = 0.0
        self.replies = 0
        self.dropped = 0

    def receive(self, data: bytes, now: float):
        kept = []
        for when, reply in self.inner.receive(data, now):
            self.replies += 1
            if self.drop_next > 0 or (self.every and self.replies % self.every == 0):
                self.drop_next = max(0, self.drop_next - 1)
                self.dropped += 1
                continue
            if self.late_next > 0:
                self.late_next -= 1
                when += self.late_s
                self._held_until = when
            elif when < self._held_until + self.STALLED_GAP_S:  # a stalled device answers in order
                when = self._held_until = self._held_until + self.STALLED_GAP_S
            if self.stray_next is not None:
                kept.append((when, self.stray_next))
                self.stray_next = None
            kept.append((when, reply))
        return kept

    def tick(self, now: float):
        return self.inner.tick(now)


class OtherModel(Mx64):
    """A servo that answers a ping (P2) and a Model Number read (P1) with another model."""

    def __init__(self, protocol: int, id: int, model: int):
        self._model = model
        super().__init__(protocol, id, BAUD)
        self.memory[0:2] = model.to_bytes(2, "little")

    @property
    def model_number(self) -> int:
        return self._model


class ModemLink:
    """The in-process twin of a started PtyLink: a null modem, no pty and no thread."""

    error = None

    def __init__(self, endpoint):
        self.modem = NullModem(endpoint)
        self.url = self.modem.url

    def stop(self) -> None:
        self.modem.close()


@dataclass
class Rig:
    devices: dict[int, Mx64]
    bus: DynamixelBus
    dropper: Dropper
    link: PtyLink | ModemLink
    arm: Mx64Arm

    def silence(self, servo_id: int) -> None:
        with self.bus.lock:
            self.bus.devices.remove(self.devices[servo_id])


@pytest.fixture(params=["pty", "null"])
def make_rig(request):
    """The servos behind a pty (the bytes through the kernel, as on a U2D2) or an in-process
    null modem (the same bytes, no pty and no thread): every test runs on both."""
    made: list[Rig] = []

    def make(protocol: int, devices: list[Mx64] | None = None, *, retries: int = 2, **arm_options) -> Rig:
        devices = devices if devices is not None else [Mx64(protocol, i, BAUD) for i in (1, 2, 3)]
        bus = DynamixelBus(protocol, devices, BAUD)
        dropper = Dropper(bus)
        if request.param == "pty":
            link = PtyLink(dropper).start()
            url = "pty://" + link.path
        else:
            link = ModemLink(dropper)
            url = link.url
        port = TransportPortHandler.from_url(url, BAUD, float(protocol), TIMING)
        cfg = DynamixelBusConfig(protocol=protocol, baud=BAUD, ids=(1, 2, 3), zero_counts=ZEROS,
                                 directions=DIRECTIONS)
        arm = Mx64Arm(port, cfg, ACTUATOR, retries=retries, retry_budget_s=5.0, **arm_options)
        rig = Rig({d.id: d for d in devices}, bus, dropper, link, arm)
        made.append(rig)
        return rig

    yield make
    for rig in made:
        rig.arm.close()
        rig.link.stop()
        assert rig.link.error is None


def goal_raw(device: Mx64) -> int:
    return device.goal_current_raw if device.protocol == 2 else device.value("Goal Torque")
