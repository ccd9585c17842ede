"""A standalone `mobets emulate` for the lab commands' end-to-end tests, and a runner
for `mobets` itself: the commands reach the emulator over its ptys, as they would a robot."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

from emulator_session import read_ports_line

MOBETS = Path(sys.executable).parent / "mobets"


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def mobets(*args: str, env: dict | None = None, timeout: float = 120, cwd: Path | None = None,
           stdin: str | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(MOBETS), *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})}, cwd=cwd, input=stdin, preexec_fn=_default_sigint)


@contextlib.contextmanager
def standalone_emulator(*args: str, env: dict | None = None):
    """`mobets emulate ARGS --print-ports`: yields (its ports, the process); SIGINT at the end,
    after which `proc.said` holds what it wrote (stdout, stderr)."""
    proc = subprocess.Popen([str(MOBETS), "emulate", "--print-ports", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True,
                            env={**os.environ, **(env or {})})
    try:
        yield read_ports_line(proc, timeout=60), proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.said = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.said = proc.communicate()
