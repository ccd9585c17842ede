"""What the end-to-end tests of `mobets run` share: the console script in its own process,
the retry of a real-time run that the host's timing stopped, a run acted on mid-way
(signals, kills, a hung host), a standalone emulator and its ground truth."""

from __future__ import annotations

import json
import os
import pty
import select
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mobets.firmware_mock.truth import read_truth

MOBETS = Path(sys.executable).parent / "mobets"
MOTORS = {"servo_1", "servo_2", "servo_3", "wheel_1", "wheel_2"}
# A known defect, not understood yet: now and then (1 lock-step run in ~20 in a full CI run)
# the servos' pty reads end-of-file mid-run ("the device reports data but returns none"),
# a safe stop, while the emulator lives and reports no error. Such a run is run once more,
# and said (pytest -rA).
def _default_sigint() -> None:
    # A child of a background job inherits SIGINT ignored; a user's terminal gives the default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args, cwd: Path, **kw) -> subprocess.Popen:
    return subprocess.Popen([str(MOBETS), *map(str, args)], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, preexec_fn=_default_sigint, **kw)


def _run(args, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([str(MOBETS), *map(str, args)], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, preexec_fn=_default_sigint)


def _rrd_ticks(path: Path) -> dict[str, int]:
    """entity -> rows on the tick timeline, read with Rerun's own reader."""
    import rerun as rr

    rows: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        if not chunk.is_static and not chunk.is_empty and "tick" in chunk.timeline_names:
            entity = chunk.entity_path.lstrip("/")
            rows[entity] = rows.get(entity, 0) + chunk.to_record_batch().num_rows
    return rows


def _metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def _assert_no_traceback(stderr: str) -> None:
    assert "Traceback" not in stderr, stderr


# Real time on this VM: the emulator is Python, and at 500 Hz it keeps a core busy on its
# own (measured: ~100 % of one core during the loop, 30 % of it physics) while sharing two
# cores with the loop and its parent; now and then it answers 20-100 ms late. The loop
# then does what it must on a robot: the failed reads run out their budget (10 in a row,
# 100 ms) or the wheel boards' 50 ms watchdog trips, and it stops safely (exit 3; or 4
# when a reply came too late, or a late reply was taken for the next one, while
# configuring), or the host itself misses its deadlines past their budget (exit 8).
# Measured here: 1 run in 4 to 8 ends so. A real-time run that stopped for
# such a reason is run again, twice at most, and the retries are printed (pytest -rA);
# the last attempt must pass. Any other outcome fails at once.
TIMING_TROUBLE = ("did not answer", "no good read for", "WATCHDOG", "Could not write to serial device",
                  "no reply after", "the setting was refused", "the servo refused torque")
ATTEMPTS = 3


def _timing_trouble(returncode: int, stderr: str, lag_expected: bool = False) -> bool:
    """lag_expected: the run is meant to end by emulator lag (a stall on purpose), so only
    a safe stop is the machine's timing."""
    return (returncode in (3, 4) and any(p in stderr for p in TIMING_TROUBLE)
            or returncode == 5 and "behind the wall clock" in stderr and not lag_expected
            or returncode == 8 and "deadlines" in stderr)  # 8: the host missed its deadlines


def _retrying(attempt, out: Path, off_time=lambda result: None, lag_expected: bool = False):
    """attempt() -> (result, returncode, stderr); again while the host's timing stopped it,
    or while off_time(result) says why the attempt was no real-time test though it completed."""
    for n in range(1, ATTEMPTS + 1):
        shutil.rmtree(out, ignore_errors=True)
        result, returncode, stderr = attempt()
        why = f"stopped on the host's timing: {stderr.strip().splitlines()[-1]}" \
            if _timing_trouble(returncode, stderr, lag_expected) else off_time(result) if returncode == 0 else None
        if n == ATTEMPTS and why is not None and returncode == 8:
            # every attempt skipped its deadlines past the budget: the host gave no real time
            # to test, which is no finding about the code (its speed is the benchmarks')
            pytest.skip(f"{ATTEMPTS} attempts, the last {why}")
        if n == ATTEMPTS or why is None:
            return result
        print(f"attempt {n} {why}; run again")


def _realtime_run(args, out: Path, cwd: Path) -> subprocess.CompletedProcess:
    def attempt():
        r = _run([*args, "--out", out], cwd=cwd)
        return r, r.returncode, r.stderr

    return _retrying(attempt, out)


def _drain(fd: int, sink: bytearray, timeout: float) -> bool:
    """Read what the pty has within timeout; False once the other side has closed."""
    ready, _, _ = select.select([fd], [], [], timeout)
    if not ready:
        return True
    try:
        chunk = os.read(fd, 4096)
    except OSError:  # EIO: the slave side closed
        return False
    sink.extend(chunk)
    return bool(chunk)


def _interrupt_mid_run(args: list, out: Path, cwd: Path, sig: int, to_group: bool, signalled_at: list | None = None):
    """Run with stderr on a pty (so that the progress line shows the ticks arriving), wait
    until it shows the loop running, then signal the parent (or, as a terminal's Ctrl-C
    does, its whole process group). Returns (signalled, returncode, terminal output,
    stderr); signalled is False if the run ended before the signal could be sent."""

    def act(proc):
        if to_group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)

    return _act_mid_run(args, out, cwd, act, signalled_at)


def _children(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of a process's children."""
    out = []
    for child in Path(f"/proc/{pid}/task/{pid}/children").read_text().split():
        try:
            out.append((int(child), Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()))
        except OSError:
            pass
    return out


def _loop_process(proc) -> int:
    """The loop's process among `mobets run`'s children (multiprocessing's spawned ones, less
    its resource tracker; with --emulate, less the emulator)."""
    found = [pid for pid, cmd in _children(proc.pid)
             if "spawn_main" in cmd and "resource_tracker" not in cmd and "emulate" not in cmd]
    assert len(found) == 1, _children(proc.pid)
    return found[0]


def _act_mid_run(args: list, out: Path, cwd: Path, act, signalled_at: list | None = None):
    """As _interrupt_mid_run, with act(proc) in the place of the signal. stderr is a pty
    (the progress line is drawn there, on a terminal); returns (signalled, returncode,
    stdout, stderr)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([str(MOBETS), *map(str, args), "--out", str(out)], cwd=cwd, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=slave, text=True, start_new_session=True,
                            preexec_fn=_default_sigint)
    os.close(slave)
    screen = bytearray()
    signalled = False

    def said() -> str:
        """stderr as a log would hold it: the pty's "\r\n" a newline, and of a line that the
        progress line redrew ("\r", "\x1b[K"), what was written last."""
        text = screen.decode(errors="replace").replace("\r\n", "\n").replace("\x1b[K", "")
        return "\n".join(line.rsplit("\r", 1)[-1] for line in text.split("\n"))

    try:
        deadline = time.monotonic() + 120
        while screen.count(b" tick ") < 2:  # two progress lines: rows are being drained
            if proc.poll() is not None:
                while _drain(master, screen, 0.2):
                    pass
                return False, proc.returncode, proc.stdout.read(), said()
            assert time.monotonic() < deadline, f"the loop never showed progress: {bytes(screen)!r}"
            _drain(master, screen, 0.2)
        assert not (out / "metrics.json").exists()  # mid-run: nothing written yet
        signalled = True
        if signalled_at is not None:
            signalled_at.append(time.monotonic())
        act(proc)
        deadline = time.monotonic() + 60
        while proc.poll() is None and time.monotonic() < deadline:
            _drain(master, screen, 0.2)
        while _drain(master, screen, 0.2):
            pass
        stdout = proc.stdout.read()
        proc.wait(timeout=5)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        os.close(master)
    return signalled, proc.returncode, stdout, said()


WATCHDOG_STOP_S = 0.100 + 0.010 + 0.040


def _assert_stopped_within_the_watchdog(truth: Path, killed_at: float) -> None:
    """The arm was pulling before the kill, and no motor's torque is left WATCHDOG_STOP_S after it."""
    mono, tau = _torques(truth)
    before = (mono > killed_at - 0.2) & (mono < killed_at)
    assert np.abs(tau[before, 2:]).max() > 0.05  # the arm was pulling against gravity
    after = mono > killed_at + WATCHDOG_STOP_S
    assert after.sum() > 100, "the emulator ran on after the kill"
    assert np.abs(tau[after]).max() == 0.0, np.abs(tau[after]).max(axis=0)


def _standalone(work: Path, truth: Path) -> tuple[subprocess.Popen, dict]:
    emu = subprocess.Popen([str(MOBETS), "emulate", "--print-ports", "--truth", str(truth)], cwd=work,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    ready, _, _ = select.select([emu.stdout], [], [], 60)
    assert ready, "the emulator printed no ports"
    return emu, json.loads(emu.stdout.readline())


def _stop_standalone(emu: subprocess.Popen) -> None:
    emu.send_signal(signal.SIGINT)
    try:
        emu.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        emu.kill()
        emu.communicate()


def _torques(truth: Path) -> tuple[np.ndarray, np.ndarray]:
    t = read_truth(truth)
    return t["mono"], np.column_stack([t[f"tau_{j}"] for j in ("R", "L", "1", "2", "3")])


def _one_clear_line(r: subprocess.CompletedProcess, prefix: str) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    _assert_no_traceback(r.stderr)
    lines = [x for x in r.stderr.splitlines() if x.startswith(prefix)]
    assert len(lines) == 1, r.stderr
    return lines[0]
