"""`mobets run` given what it cannot use: one clear line, the documented exit code, and
metrics.json saying the same."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from run_rig import (
    _run,
    _assert_no_traceback,
    _one_clear_line,
)


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("run_bad_input")


def test_a_port_that_is_not_there_is_bad_input_with_its_reason_kept(work):
    out = work / "no-port"
    r = _run(["run", "--port", "/dev/ttyMOBETS-NOPE", "--can", "slcan:/dev/ttyMOBETS-NOPE2", "--duration", "1",
              "--out", out], cwd=work)
    line = _one_clear_line(r, "mobets: error: ")
    assert line.startswith("mobets: error: PortNotFound: ") and "/dev/ttyMOBETS-NOPE" in line
    m = json.loads((out / "metrics.json").read_text())
    assert (m["exit"], m["exit_code"], m["loop"]["ticks"]) == ("bad_input", 2, 0)


def test_a_port_with_no_servo_behind_it_is_a_loop_that_could_not_start(work):
    """A pty nobody answers on: the port opens, configure hears no servo. Exit 4, chosen by
    the error's type in the loop's process (the driver's ConfigurationError, not a
    ConfigError of ours), with metrics.json saying so."""
    master, slave = os.openpty()
    try:
        out = work / "no-servo"
        r = _run(["run", "--port", f"pty://{os.ttyname(slave)}", "--can", "slcan:/dev/ttyMOBETS-NOPE",
                  "--duration", "1", "--out", out], cwd=work)
        assert r.returncode == 4, (r.returncode, r.stderr)
        _assert_no_traceback(r.stderr)
        (line,) = [x for x in r.stderr.splitlines() if x.startswith("mobets: error: ")]
        assert line.startswith("mobets: error: ConfigurationError: ") and "did not answer" in line
        m = json.loads((out / "metrics.json").read_text())
        assert (m["exit"], m["exit_code"]) == ("start_failed", 4)
    finally:
        os.close(master)
        os.close(slave)


@pytest.mark.parametrize("args", [[], ["--emulate", "--port", "/dev/ttyUSB0", "--can", "slcan:/dev/ttyACM0"]],
                         ids=["neither", "both"])
def test_run_needs_exactly_one_of_emulate_and_port(work, args):
    r = _run(["run", *args, "--duration", "1", "--out", work / "never"], cwd=work)
    # click's usage error: the usage, a hint, and the one line that says what is wrong
    line = _one_clear_line(r, "Error: ")
    assert "--emulate" in line and "--port" in line
    assert not (work / "never").exists()


def test_run_on_a_port_that_does_not_exist(work):
    r = _run(["run", "--port", "/dev/nonexistent", "--can", "slcan:/dev/nonexistent", "--duration", "1",
              "--out", work / "noport"], cwd=work)
    assert r.stderr.strip().count("\n") == 0, r.stderr  # one line, nothing else
    line = _one_clear_line(r, "mobets: error: ")
    assert "/dev/nonexistent" in line


def test_run_with_a_bad_rate(work):
    r = _run(["run", "--emulate", "--set", "loop.rate_hz=-1", "--duration", "1", "--out", work / "badrate"],
             cwd=work)
    assert r.stderr.strip().count("\n") == 0, r.stderr
    line = _one_clear_line(r, "mobets: error: ")
    assert "loop.rate_hz = -1" in line
    assert not (work / "badrate").exists()


def test_run_with_a_bad_fault_spec_says_so_once(work):
    r = _run(["run", "--emulate", "--fault", "silent:id=9", "--duration", "1", "--out", work / "badfault"], cwd=work)
    assert r.stderr.strip().count("\n") == 0, r.stderr
    line = _one_clear_line(r, "mobets: error: ")
    assert line == "mobets: error: --fault 'silent:id=9': no servo has id 9; the bus has 1, 2, 3"
