"""`mobets jog` against `mobets emulate` over its ptys, in real time: the joint ends within
one encoder count of its target, and every motor is off after, as the emulator sees it."""

from __future__ import annotations

import json

import pytest

from lab_rig import mobets, standalone_emulator
from mobets.core.config import DEFAULT_CONFIG

LAB = str(DEFAULT_CONFIG.parent / "scenarios" / "lab.toml")


@pytest.mark.parametrize(("protocol", "joint", "by"), [(2, "3", 0.3), (1, "1", -0.25)])
def test_jog_ends_within_a_count_of_its_target_with_every_motor_off(protocol, joint, by, tmp_path):
    status = tmp_path / "status.json"
    with standalone_emulator("--protocol", str(protocol), "--scenario", LAB, "--status", str(status)) as (ports, _):
        r = mobets("jog", joint, "--by", str(by), "--speed", "0.5", "--port", ports["dynamixel"],
                   "--can", f"slcan:{ports['can']}", "--json", "--set", f"dynamixel.protocol={protocol}")
    assert r.returncode == 0, r.stderr
    result = json.loads(r.stdout)
    assert result["arrived"] and result["error_counts"] <= 1.0, result
    assert result["target_rad"] == pytest.approx(result["start_rad"] + by)
    torque_on = json.loads(status.read_text())["torque_on"]
    assert torque_on and not any(torque_on.values()), torque_on


def test_a_target_outside_the_joint_s_limits_is_refused_before_anything_moves(tmp_path):
    status = tmp_path / "status.json"
    with standalone_emulator("--lockstep", "--status", str(status)) as (ports, _):
        r = mobets("jog", "2", "--to", "2.5", "--port", ports["dynamixel"], "--can", f"slcan:{ports['can']}")
    assert r.returncode == 2, r.stderr
    assert "joint 2: +2.500 rad is outside its limits [-0.3, 1.6]" in r.stderr
    assert not any(json.loads(status.read_text())["torque_on"].values())


@pytest.mark.parametrize(("args", "says"), [
    (("1",), "give exactly one of --to RAD or --by RAD"),
    (("R", "--to", "1.0", "--emulate"), "a wheel turns without end: give it --by RAD"),
])
def test_jog_needs_one_explicit_target(args, says):
    r = mobets("jog", *args)
    assert r.returncode == 2 and says in r.stderr
