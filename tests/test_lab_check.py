"""`mobets check` against `mobets emulate` over its ptys: a healthy robot passes, and each
kind of trouble fails on the line that names it."""

from __future__ import annotations

import json

import pytest

from lab_rig import mobets, standalone_emulator


def _check(*emulator_args: str, protocol: int = 2, can: bool = True) -> tuple[int, list[dict], str]:
    with standalone_emulator("--lockstep", "--protocol", str(protocol), *emulator_args) as (ports, _):
        args = ["check", "--port", ports["dynamixel"], "--json", "--set", f"dynamixel.protocol={protocol}"]
        r = mobets(*args, *(["--can", f"slcan:{ports['can']}"] if can else []))
    return r.returncode, json.loads(r.stdout) if r.stdout else [], r.stderr


def _levels(findings: list[dict], level: str) -> list[tuple[str, str]]:
    return [(f["subject"], f["item"]) for f in findings if f["level"] == level]


@pytest.mark.parametrize("protocol", [2, 1])
def test_a_healthy_robot_passes_every_line(protocol):
    rc, findings, stderr = _check(protocol=protocol)
    assert rc == 0, stderr
    assert _levels(findings, "FAIL") == []
    subjects = {f["subject"] for f in findings if f["level"] == "OK" and f["item"] == "present"}
    assert subjects == {"servo 1 (joint 1)", "servo 2 (joint 2)", "servo 3 (joint 3)", "right wheel board",
                        "left wheel board"}
    # the factory's return delay is what run changes, and check says so without writing it
    assert ("servo 1 (joint 1)", "return delay") in _levels(findings, "WARN")


def test_a_servo_of_another_model_fails_its_model_line():
    rc, findings, stderr = _check("--servo", "id=2,model=29")
    assert rc == 6
    assert _levels(findings, "FAIL") == [("servo 2 (joint 2)", "model")]
    (model,) = [f for f in findings if f["level"] == "FAIL"]
    assert "MX-28" in model["detail"] and model["fix"] == "fit an MX-64 here"
    assert stderr.strip() == "mobets: not ready: 1 check(s) failed: servo 2 (joint 2) model"


def test_a_protocol_1_servo_on_a_protocol_2_configuration_is_told_which_protocol():
    # an MX-64T's model number, answering Protocol 2.0: the firmware, not the hardware, is other
    rc, findings, _ = _check("--servo", "id=1,model=310")
    assert rc == 6
    (model,) = [f for f in findings if f["level"] == "FAIL"]
    assert model["fix"] == "set [dynamixel] protocol = 1"


def test_a_missing_servo_fails_its_present_line():
    rc, findings, _ = _check("--fault", "silent:id=3", can=False)
    assert rc == 6
    assert _levels(findings, "FAIL") == [("servo 3 (joint 3)", "present")]


def test_a_low_supply_fails_its_supply_line_and_the_voltage_error_it_raised():
    rc, findings, _ = _check("--servo", "id=1,voltage=9.0", can=False)
    assert rc == 6
    assert _levels(findings, "FAIL") == [("servo 1 (joint 1)", "supply"), ("servo 1 (joint 1)", "hardware error")]
    (supply,) = [f for f in findings if f["item"] == "supply" and f["level"] == "FAIL"]
    assert supply["detail"] == "9.0 V, outside its limits 9.5-16.0 V"


def test_a_spare_on_the_bus_is_a_warning():
    rc, findings, _ = _check("--servo", "id=9", can=False)
    assert rc == 0
    assert ("servo 9", "not configured") in _levels(findings, "WARN")


def test_check_needs_one_of_emulate_or_port():
    r = mobets("check")
    assert r.returncode == 2 and "give exactly one of --emulate or --port DEV" in r.stderr


def test_check_emulate_runs_the_same_table():
    r = mobets("check", "--emulate", "--servo", "id=2,model=29")
    assert r.returncode == 6, r.stderr
    assert "FAIL  servo 2 (joint 2)  model: MX-28" in r.stdout
    assert r.stdout.splitlines()[-1].endswith("WARN, 1 FAIL")
