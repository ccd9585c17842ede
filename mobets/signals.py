"""How mobets' processes meet SIGINT and SIGTERM, in one place.

- the commands (`simulate`, the end of `run`): SIGTERM is a Ctrl-C: stop, write what there
  is, exit 130 (`sigterm_as_interrupt`);
- `mobets run`'s parent while the loop runs: both signals go on to the loop's process as a
  SIGTERM, which deactivates the motors, and the parent drains to the end (`forwarded_to`);
- the loop's process: the first signal stops the loop, the rest are ignored, so that a
  second Ctrl-C cannot cut the deactivation short (`interrupt_once`, `hold_signals`); and
  its parent's death is a SIGTERM too (`terminate_with_parent`);
- `mobets emulate`: either signal sets an event that ends the serving (`stop_event`); as
  `mobets run`'s child, its parent's death is a SIGTERM too (`terminate_with_parent`).

The device side (firmware_mock) imports nothing of the app; its children handle theirs
where they start (wheels_process.py, physics_process.py).
"""

from __future__ import annotations

import ctypes
import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

STOPPING = (signal.SIGINT, signal.SIGTERM)
PR_SET_PDEATHSIG = 1  # linux/prctl.h


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C."""


def _raise_terminated(signum, frame) -> None:
    raise Terminated()


def ignore_signal(signum, frame) -> None:
    """A handler that does nothing. Unlike SIG_IGN, a signal that arrived just before it
    was installed is not reported on stderr as "ignored due to race condition"."""


def hold_signals() -> None:
    """From here on SIGINT and SIGTERM do nothing (a shutdown that must finish)."""
    try:
        for sig in STOPPING:
            signal.signal(sig, ignore_signal)
    except ValueError:  # not the main thread: the caller owns the signals
        pass


def interrupt_once(signum, frame) -> None:
    """The loop's process stops on the first SIGINT or SIGTERM and ignores the rest.

    A Ctrl-C at a terminal reaches the loop and the parent, which forwards a SIGTERM: a
    second KeyboardInterrupt landing while the first is handled, or inside the shutdown
    before it has put the signals aside, would cut the deactivation short and leave
    motors with torque on."""
    hold_signals()
    raise KeyboardInterrupt


def install_interrupt_once() -> None:
    """The loop's process: SIGTERM ends a run as Ctrl-C does; SIGINT too, unless the process
    was started with it ignored (as Python itself leaves it then)."""
    for sig in STOPPING:
        if signal.getsignal(sig) is not signal.SIG_IGN or sig == signal.SIGTERM:
            signal.signal(sig, interrupt_once)


def terminate_with_parent(parent_pid: int) -> None:
    """A SIGTERM when the parent dies (a SIGKILL of `mobets run` alone). The loop's process
    stops and switches the motors off, rather than drive the trajectory to its end with
    nobody watching; the emulator `run` started stops serving. Linux only; elsewhere the
    devices' watchdogs remain."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
    except (OSError, AttributeError):
        return
    if os.getppid() != parent_pid:  # it died before the request took
        os.kill(os.getpid(), signal.SIGTERM)


@contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextmanager
def forwarded_to(proc) -> Iterator[None]:
    """While inside: SIGINT and SIGTERM here reach `proc` (a multiprocessing process) as a
    SIGTERM, which the loop treats as Ctrl-C, and this process carries on to collect what
    the loop leaves."""
    def forward(signum, frame) -> None:
        if proc.is_alive():
            proc.terminate()

    previous = {sig: signal.signal(sig, forward) for sig in STOPPING}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def stop_event() -> threading.Event:
    """An event that SIGINT or SIGTERM sets, for a process that serves until told to stop."""
    stop = threading.Event()
    for sig in STOPPING:
        signal.signal(sig, lambda *_: stop.set())
    return stop
