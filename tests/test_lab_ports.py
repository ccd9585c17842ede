"""`mobets ports`: the machine's serial ports and CAN interfaces, and the running emulators."""

from __future__ import annotations

import json
import os

from serial.tools.list_ports_common import ListPortInfo

from lab_rig import mobets, standalone_emulator
from mobets.emulator_registry import RunningEmulator, register, running_emulators
from mobets.lab.ports import can_interfaces, describe, find_ports, serial_ports


def _usb_port(device: str, vid: int, pid: int, serial: str, description: str) -> ListPortInfo:
    info = ListPortInfo(device, skip_link_detection=True)  # pyserial's own record, as comports() gives
    info.vid, info.pid, info.serial_number, info.description, info.manufacturer = vid, pid, serial, description, "FTDI"
    return info


def _sysfs(root, device: str, latency_ms: int) -> None:
    folder = root / "bus" / "usb-serial" / "devices" / device
    folder.mkdir(parents=True)
    (folder / "latency_timer").write_text(f"{latency_ms}\n")


def test_an_ftdi_adapter_at_16_ms_gets_the_exact_fix_and_one_at_1_ms_none(tmp_path):
    _sysfs(tmp_path, "ttyUSB0", 16)
    _sysfs(tmp_path, "ttyUSB1", 1)
    comports = lambda: [_usb_port("/dev/ttyUSB1", 0x0403, 0x6014, "FT1", "U2D2"),  # noqa: E731
                        _usb_port("/dev/ttyUSB0", 0x0403, 0x6001, "A50285BI", "FT232R USB UART")]
    slow, fast = serial_ports(str(tmp_path), comports)
    assert (slow.device, slow.usb_id, slow.serial_number, slow.latency_timer_ms) == \
        ("/dev/ttyUSB0", "0403:6001", "A50285BI", 16)
    assert f"echo 1 | sudo tee {tmp_path}/bus/usb-serial/devices/ttyUSB0/latency_timer" in slow.fix
    assert 'ATTR{latency_timer}="1"' in slow.fix
    assert fast.latency_timer_ms == 1 and fast.fix is None
    text = "\n".join(describe(find_ports(str(tmp_path), comports, registry=tmp_path / "none")))
    assert "latency timer 16 ms WARN" in text and "latency timer 1 ms OK" in text
    assert text.count("fix: ") == 1


def test_a_cdc_acm_port_is_named_as_an_slcan_candidate(tmp_path):
    comports = lambda: [_usb_port("/dev/ttyACM0", 0x16D0, 0x117E, "CANABLE1", "CANable")]  # noqa: E731
    text = "\n".join(describe(find_ports(str(tmp_path), comports, registry=tmp_path / "none")))
    assert "--can slcan:/dev/ttyACM0" in text


def test_socketcan_interfaces_are_those_of_type_280(tmp_path):
    for name, kind, state in (("can0", 280, "up"), ("vcan1", 280, "down"), ("eth0", 1, "up")):
        folder = tmp_path / "class" / "net" / name
        folder.mkdir(parents=True)
        (folder / "type").write_text(f"{kind}\n")
        (folder / "operstate").write_text(f"{state}\n")
    assert [(c.name, c.up, c.can_spec) for c in can_interfaces(str(tmp_path))] == \
        [("can0", True, "socketcan:can0"), ("vcan1", False, "socketcan:vcan1")]


def test_a_registered_emulator_whose_process_is_gone_is_dropped(tmp_path):
    dead = RunningEmulator(pid=2**22 + 12345, dynamixel="/dev/null", can="/dev/null", protocol=2, link="serial",
                           lockstep=False)
    path = register(dead, tmp_path)
    alive = RunningEmulator(pid=os.getpid(), dynamixel="/dev/null", can="/dev/null", protocol=1, link="xbee",
                            lockstep=True)
    register(alive, tmp_path)
    assert running_emulators(tmp_path) == [alive]
    assert not path.exists()


def test_ports_lists_a_running_emulator_with_the_options_that_reach_it(tmp_path):
    env = {"XDG_RUNTIME_DIR": str(tmp_path)}
    with standalone_emulator("--protocol", "1", "--lockstep", env=env) as (ports, _):
        r = mobets("ports", "--json", env=env)
        assert r.returncode == 0, r.stderr
        (listed,) = json.loads(r.stdout)["emulators"]
        assert (listed["dynamixel"], listed["can_spec"], listed["protocol"], listed["lockstep"]) == \
            (ports["dynamixel"], f"slcan:{ports['can']}", 1, True)
        table = mobets("ports", env=env).stdout
        assert f"--port {ports['dynamixel']} --can slcan:{ports['can']}" in table
    # stopped: no longer listed
    assert json.loads(mobets("ports", "--json", env=env).stdout)["emulators"] == []
