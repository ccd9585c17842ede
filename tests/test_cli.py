"""The `mobets` command line, run as a user runs it: a separate process, exit codes, files."""

from __future__ import annotations

import csv
import json
import math
import os
import selectors
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from mobets.core.config import load_config

MOBETS = Path(sys.executable).parent / "mobets"
JOINTS = ("R", "L", "1", "2", "3")
POSE = ("X", "Y", "Z", "phi")
ACTUATED = ("right_wheel_joint", "left_wheel_joint", "arm_joint_1", "arm_joint_2", "arm_joint_3")


def run(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    # cwd is a temporary directory so that a default runs/ directory never lands in the repo.
    return subprocess.run([str(MOBETS), *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def test_console_script_is_installed():
    assert MOBETS.is_file(), f"no console script at {MOBETS}; is the package installed?"


# --- bad input -------------------------------------------------------------------------------


def config_errors(result: subprocess.CompletedProcess) -> list[str]:
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr
    lines = result.stderr.splitlines()
    assert lines, "a refused input must say why"
    assert all(line.startswith("mobets: error: ") for line in lines), lines
    return lines


def test_bad_value_via_set(tmp_path):
    out = tmp_path / "out"
    result = run("simulate", "--set", "controller.sigma2=2.5", "--out", str(out), cwd=tmp_path)
    (line,) = config_errors(result)
    # the value came from the command line: the line says so, not the configuration file
    assert line.startswith("mobets: error: --set: controller.sigma2 = 2.5"), line
    assert "1 < sigma2 < 2" in line
    # Refused before anything ran: no output directory, no summary.
    assert not out.exists()
    assert result.stdout == ""


def test_several_bad_values_give_one_line_each(tmp_path):
    result = run("simulate", "--set", "controller.sigma2=2.5", "--set", "eso.w0=0", "--set", "loop.rate_hz=-3",
                 cwd=tmp_path)
    lines = config_errors(result)
    assert len(lines) == 3, lines
    for key in ("controller.sigma2 = 2.5", "eso.w0 = 0", "loop.rate_hz = -3"):
        assert sum(key in line for line in lines) == 1, (key, lines)


def test_unknown_key_gets_a_hint(tmp_path):
    (line,) = config_errors(run("urdf", "--set", "controler.k1=1", cwd=tmp_path))
    assert "unknown key 'controler'; did you mean 'controller'?" in line


def test_malformed_set(tmp_path):
    (line,) = config_errors(run("simulate", "--set", "controller.sigma2", cwd=tmp_path))
    assert "--set 'controller.sigma2': expected KEY=VALUE" in line


def test_missing_config_file(tmp_path):
    missing = tmp_path / "nope.toml"
    (line,) = config_errors(run("simulate", "--config", str(missing), cwd=tmp_path))
    assert str(missing) in line
    assert "no such configuration file" in line


def test_invalid_toml_config(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop]\nrate_hz = = 500\n")
    (line,) = config_errors(run("simulate", "--config", str(bad), cwd=tmp_path))
    assert str(bad) in line
    assert "not valid TOML" in line


def test_missing_scenario_file(tmp_path):
    missing = tmp_path / "no-scenario.toml"
    (line,) = config_errors(run("simulate", "--scenario", str(missing), cwd=tmp_path))
    assert str(missing) in line


@pytest.mark.parametrize("args, option, value", [
    (("simulate", "--controller", "pid"), "--controller", "pid"),
    (("simulate", "--rate", "-3"), "--rate", "-3"),
    (("simulate", "--duration", "0"), "--duration", "0"),
])
def test_bad_option_is_a_usage_error(tmp_path, args, option, value):
    result = run(*args, cwd=tmp_path)
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr
    assert f"Invalid value for '{option}'" in result.stderr
    assert value in result.stderr
    assert not (tmp_path / "runs").exists()


# --- a completed run -------------------------------------------------------------------------

DURATION, RATE = 0.5, 250


@pytest.fixture(scope="module", params=["eso-nftsm", "nftsm"])
def completed(request, tmp_path_factory):
    tmp = tmp_path_factory.mktemp(f"run-{request.param}")
    out = tmp / "out"
    result = run("simulate", "--controller", request.param, "--duration", str(DURATION), "--rate", str(RATE),
                 "--out", str(out), cwd=tmp)
    return request.param, result, out


def test_simulate_completes_and_summarises(completed):
    controller, result, out = completed
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    assert "end-effector RMS error" in result.stdout
    assert controller in result.stdout
    assert str(out) in result.stdout
    assert (out / "metrics.json").is_file()
    assert (out / "timeseries.csv").is_file()


def _floats(xs, n: int) -> None:
    assert isinstance(xs, list) and len(xs) == n, xs
    assert all(type(x) is float and math.isfinite(x) for x in xs), xs


def test_metrics_schema(completed):
    controller, _, out = completed
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == controller
    assert m["mode"] == "simulate"
    assert type(m["rate_hz"]) is float and m["rate_hz"] == RATE
    assert type(m["duration_s"]) is float and m["duration_s"] == DURATION
    assert m["exit"] == "completed"
    # 0.5 s of the path: a run cut short by --duration says so, not "end of the trajectory"
    path_s = load_config().trajectory.duration_s
    assert m["exit_reason"] == f"end of the run's 0.5 s (--duration), before the trajectory's end at {path_s:g} s"

    t = m["tracking"]
    for key in ("ee_rms_mm", "ee_max_mm_after_convergence", "mp_max_mm"):
        assert type(t[key]) is float and math.isfinite(t[key]) and t[key] >= 0, key
    assert t["convergence_time_s"] is None or type(t["convergence_time_s"]) is float
    _floats(t["joint_rms_rad"], 5)

    c = m["control"]
    _floats(c["torque_rms"], 5)
    _floats(c["chattering"], 5)

    eso = m["eso"]["disturbance_rel_rms_error"]
    if controller == "nftsm":
        assert eso is None  # no observer, nothing to score
    else:
        assert type(eso) is float and math.isfinite(eso) and eso >= 0


def test_summary_shows_the_written_metrics(completed):
    _, result, out = completed
    m = json.loads((out / "metrics.json").read_text())
    line = next(x for x in result.stdout.splitlines() if "end-effector RMS error" in x)
    assert line.split()[-2:] == [f"{m['tracking']['ee_rms_mm']:.3f}", "mm"]


def test_timeseries_columns_and_rows(completed):
    controller, _, out = completed
    with (out / "timeseries.csv").open() as f:
        rows = list(csv.reader(f))
    units, header, body = rows[0], rows[1], rows[2:]
    # the first line gives each column's unit, for readers that skip '#' lines (numpy, pandas)
    assert units[0] == "# units: s" and len(units) == len(header)
    assert dict(zip(header, units))["tau_2"] == "N m" and dict(zip(header, units))["P_e_X"] == "m"

    required = ["t"] + [f"theta_{j}" for j in JOINTS]
    for name in ("theta_d", "e1", "e2", "s", "tau", "x3_hat", "f"):
        required += [f"{name}_{j}" for j in JOINTS]
    required += [f"P_e_{p}" for p in POSE] + [f"P_d_{p}" for p in POSE]
    assert header[0] == "t"
    assert len(set(header)) == len(header)
    missing = [c for c in required if c not in header]
    assert not missing, missing
    # Kept in this order, so that a reader can slice blocks of five.
    positions = [header.index(c) for c in required]
    assert positions == sorted(positions)

    assert len(body) == round(DURATION * RATE) + 1
    assert all(len(r) == len(header) for r in body)
    t = [float(r[0]) for r in body]
    assert t[0] == 0.0 and t[-1] == pytest.approx(DURATION)

    x3 = [float(r[header.index("x3_hat_1")]) for r in body]
    if controller == "nftsm":
        assert all(math.isnan(x) for x in x3)
    else:
        assert all(math.isfinite(x) for x in x3)


# --- interrupted runs --------------------------------------------------------------------------

# The console script's code, plus one line on stderr once the control loop is running, so
# that the signal lands inside the loop without guessing how long start-up takes (building
# the reference grows with the horizon: ~10 s for 60 s on a slow machine).
_RUN_WITH_MARKER = """
import sys
import mobets.core.plant as plant
advance = plant.Plant.advance
def marked(self, *args, **kwargs):
    if not getattr(marked, "done", False):
        marked.done = True
        print("LOOP RUNNING", file=sys.stderr, flush=True)
    return advance(self, *args, **kwargs)
plant.Plant.advance = marked
from mobets.cli import main
sys.argv[0] = "mobets"
sys.exit(main())
"""


def _default_sigint() -> None:
    # A child started from a background job inherits SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler; a user's terminal gives the default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _wait_for_marker(proc: subprocess.Popen, timeout: float) -> str:
    # Raw reads on the descriptor: a buffered readline could swallow the marker into a
    # buffer that select() cannot see, and communicate() later reads the rest.
    seen = b""
    fd = proc.stderr.fileno()
    deadline = time.monotonic() + timeout
    with selectors.DefaultSelector() as sel:
        sel.register(fd, selectors.EVENT_READ)
        while b"LOOP RUNNING\n" not in seen:
            left = deadline - time.monotonic()
            if left <= 0 or not sel.select(timeout=left):
                raise AssertionError(f"the control loop never started; stderr so far: {seen!r}")
            chunk = os.read(fd, 65536)
            if not chunk:
                raise AssertionError(f"exited ({proc.wait()}) before the loop started: {seen!r}")
            seen += chunk
    return seen.decode()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_mid_run_writes_what_ran(tmp_path, sig):
    duration, rate = 20, 500  # long enough that the run is still going when the signal lands
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-c", _RUN_WITH_MARKER, "simulate", "--duration", str(duration), "--rate", str(rate),
         "--out", str(out)],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint,
    )
    try:
        before = _wait_for_marker(proc, timeout=120)
        time.sleep(0.3)  # a few hundred ticks in
        proc.send_signal(sig)
        stdout, after = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    stderr = before + after

    assert proc.returncode == 130, (proc.returncode, stderr)
    assert "Traceback" not in stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["exit"] == "interrupted"
    assert "interrupted" in m["exit_reason"]
    assert "end-effector RMS error" in stdout

    with (out / "timeseries.csv").open() as f:
        rows = list(csv.reader(f))[2:]  # after the units and the header
    assert 1 <= len(rows) < duration * rate + 1
    # The file holds the ticks that ran, not the preallocated tail of NaN.
    assert all(math.isfinite(float(r[1])) for r in rows)


# --- urdf ------------------------------------------------------------------------------------


def _check_urdf(text: str) -> ET.Element:
    root = ET.fromstring(text)
    assert root.tag == "robot"
    assert root.get("name") == "mob_ets"
    actuated = [j.get("name") for j in root.iter("joint") if j.get("type") != "fixed"]
    assert actuated == list(ACTUATED)
    return root


def test_urdf_to_stdout(tmp_path):
    result = run("urdf", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    root = _check_urdf(result.stdout)
    cfg = load_config()
    # The limits come from the configuration, not from a copy inside the URDF writer.
    for i, name in enumerate(ACTUATED[2:]):
        limit = root.find(f"joint[@name='{name}']/limit")
        assert float(limit.get("lower")) == cfg.robot.arm.lower_limits_rad[i]
        assert float(limit.get("upper")) == cfg.robot.arm.upper_limits_rad[i]


def test_urdf_to_file_follows_set(tmp_path):
    target = tmp_path / "robot.urdf"
    result = run("urdf", "--set", "robot.arm.upper_limits_rad=[2.5, 1.6, 2.6]", "--out", str(target), cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout == ""
    root = _check_urdf(target.read_text())
    assert float(root.find("joint[@name='arm_joint_1']/limit").get("upper")) == 2.5


# --- help ------------------------------------------------------------------------------------


def test_help(tmp_path):
    result = run("--help", cwd=tmp_path)
    assert result.returncode == 0
    assert "simulate" in result.stdout and "urdf" in result.stdout


def test_simulate_help(tmp_path):
    result = run("simulate", "--help", cwd=tmp_path)
    assert result.returncode == 0
    for option in ("--config", "--scenario", "--controller", "--duration", "--rate", "--out", "--set"):
        assert option in result.stdout
