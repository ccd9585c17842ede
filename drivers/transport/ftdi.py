"""The FTDI latency timer: how long an FT232 holds a short reply before sending it on.

An FTDI chip forwards received bytes to the host when its buffer fills or its latency
timer (default 16 ms) runs out. A Dynamixel status packet never fills the buffer, so every
reply waits the full timer: 16 ms caps a bus at about 55 Hz, 1 ms lets it reach 450-700 Hz
(docs/performance-notes.md §2). The kernel shows the timer in sysfs (docs/protocol-facts.md
§5); the sysfs root is a parameter so that a test can stand in a directory of its own.
"""

from __future__ import annotations

import os

UDEV_RULE = 'ACTION=="add", SUBSYSTEM=="usb-serial", DRIVER=="ftdi_sio", ATTR{latency_timer}="1"'
UDEV_FILE = "/etc/udev/rules.d/99-ftdi-latency.rules"


def _device_name(port: str) -> str:
    # /dev/serial/by-id/usb-FTDI_... links to ../../ttyUSB0
    return os.path.basename(os.path.realpath(port))


def latency_timer_path(port: str, sysfs_root: str = "/sys") -> str:
    return os.path.join(sysfs_root, "bus", "usb-serial", "devices", _device_name(port), "latency_timer")


def read_latency_timer(port: str, sysfs_root: str = "/sys") -> int | None:
    """The timer in ms, or None when the port has none (not a USB-serial FTDI device)."""
    if not _device_name(port).startswith("ttyUSB"):
        return None
    try:
        with open(latency_timer_path(port, sysfs_root)) as f:
            return int(f.read().strip())
    except (OSError, ValueError):
        return None


def ftdi_latency_warning(port: str, sysfs_root: str = "/sys") -> str | None:
    """A warning with the exact fix when port is an FTDI device whose timer is not 1 ms."""
    ms = read_latency_timer(port, sysfs_root)
    if ms is None or ms == 1:
        return None
    path = latency_timer_path(port, sysfs_root)
    return (
        f"{port}: FTDI latency timer is {ms} ms, so every reply waits up to {ms} ms; "
        f"fix now with `echo 1 | sudo tee {path}`, and for good with the udev rule "
        f"`{UDEV_RULE}` in {UDEV_FILE} (then `sudo udevadm control --reload` and replug)"
    )
