"""The --fault grammar the help shows is the one the parser takes."""

from __future__ import annotations

import pytest
from click.testing import CliRunner

from mobets.cli import cli
from mobets.firmware_mock.fault_grammar import BOARD_ERRORS, BUS_KINDS, DEVICE_KINDS, EXAMPLES, PHYSICS_KINDS, SERVO_ERRORS
from mobets.firmware_mock.faults import FaultSpecError, parse_fault


@pytest.mark.parametrize("example", EXAMPLES)
def test_every_example_in_the_help_parses(example):
    assert parse_fault(example).kind == example.partition(":")[0]


@pytest.mark.parametrize("command", ["run", "emulate"])
def test_both_commands_show_every_kind_of_fault(command):
    help_text = " ".join(CliRunner().invoke(cli, [command, "--help"]).output.split())
    for name in BUS_KINDS + DEVICE_KINDS + PHYSICS_KINDS + SERVO_ERRORS + BOARD_ERRORS:
        assert f" {name} " in help_text or f"={name} " in help_text or f"{name})" in help_text, name


@pytest.mark.parametrize("kind", SERVO_ERRORS)
def test_each_servo_error_the_help_names_is_taken(kind):
    assert parse_fault(f"hwerror:id=3,at=1,kind={kind}").hw == kind


@pytest.mark.parametrize("kind", BOARD_ERRORS)
def test_each_board_error_the_help_names_is_taken_and_not_on_a_servo(kind):
    assert parse_fault(f"hwerror:board=right,kind={kind}").hw == kind
    with pytest.raises(FaultSpecError, match="kind must be one of overload"):
        parse_fault(f"hwerror:id=3,kind={kind}")
