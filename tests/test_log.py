"""One handler, one style, one verbosity for every command."""

from __future__ import annotations

import pytest

from lab_rig import standalone_emulator
from mobets import log


@pytest.fixture(autouse=True)
def _restore():
    yield
    log.configure(log.NORMAL)


def test_the_style_and_the_levels(capsys):
    log.configure(log.NORMAL)
    log.get().info("robot: servos 1, 2, 3")
    log.get("emulate").warning("fell behind")
    log.get().error("the reason", extra={"label": "safe stop"})
    log.get().warning("mobets: warning: t = 0.00 to 0.03 s: 2 missed", extra={"raw": True})
    log.get().debug("not at this level")
    assert capsys.readouterr().err.splitlines() == [
        "mobets: robot: servos 1, 2, 3", "mobets emulate: warning: fell behind", "mobets: safe stop: the reason",
        "mobets: warning: t = 0.00 to 0.03 s: 2 missed"]


def test_quiet_keeps_warnings_and_errors_and_verbose_adds_the_details(capsys):
    log.configure(log.QUIET)
    log.get().info("a note")
    log.get().warning("a warning")
    assert capsys.readouterr().err.splitlines() == ["mobets: warning: a warning"]
    assert log.quiet()
    log.configure(log.VERBOSE)
    log.get().debug("a detail")
    assert capsys.readouterr().err == "mobets: a detail\n"


@pytest.mark.parametrize(("flag", "said"), [(None, True), ("-q", False), ("--quiet", False)])
def test_a_command_s_notes_go_with_quiet(flag, said):
    with standalone_emulator("--lockstep", *([flag] if flag else [])) as (_, proc):
        pass
    _, err = proc.said
    assert ("mobets emulate: stopped at robot time" in err) is said, err
    assert proc.returncode == 130
