"""Work split with one spawned process: the caller does its part while a second process
does the other, for CPU-bound Python that shares nothing (a report's figures).

The second process is spawned, not forked (the caller may have threads: a Rerun sink, a
drain), and starts with SIGINT ignored, inherited through its exec before its first
import: a terminal's Ctrl-C reaches the whole process group, and it is the caller's to act
on. The caller ends the second process if its own part is cut short, and the caller's
death (a SIGKILL too) ends it.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import threading
from collections.abc import Callable, Sequence

from mobets.loop.cpu import usable_cpus
from mobets.signals import terminate_with_parent


class BesideError(Exception):
    """The second process's part failed (or it died without a word); the message says how."""


def spare_cpus() -> int:
    """The CPUs this process may run on, at most two: how many processes a split can use."""
    return min(2, usable_cpus())


def run_beside(target: Callable[..., None], args: Sequence, here: Callable[[], None]) -> None:
    """target(*args) in a spawned process while here() runs in this one; both done on return.
    Raises what here() raises, or BesideError for the other's failure."""
    ctx = multiprocessing.get_context("spawn")
    receive, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child, args=(target, tuple(args), send, os.getpid()), daemon=True)
    try:
        with _sigint_ignored():
            child.start()
        send.close()
        here()
        failure = _outcome(child, receive)
    finally:
        if child.is_alive():
            child.terminate()  # cut short here (an interrupt, an error), or done and on its way out
        child.join()
        receive.close()
    if failure is not None:
        raise BesideError(failure)


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while inside (on the main thread, where handlers live)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _outcome(child, receive) -> str | None:
    """What the second process says once it is done: None, or why it failed (also when it
    died without a word: a spawn's pipe gives no EOF to wait for)."""
    died = "the second process ended without finishing its part (exit {})"
    while not receive.poll(0.05):
        if not child.is_alive() and not receive.poll(0):
            return died.format(child.exitcode)
    try:
        return receive.recv()
    except EOFError:  # its end closed as it died: reaped, it has an exit code to tell
        child.join(timeout=5.0)
        return died.format(child.exitcode)


def _child(target: Callable[..., None], args: tuple, conn, parent_pid: int) -> None:
    terminate_with_parent(parent_pid)  # a caller killed outright (SIGKILL) takes this one with it
    try:
        target(*args)
        said = None
    except Exception as e:  # noqa: BLE001 - told to the caller, which raises it as its own
        said = f"{type(e).__name__}: {e}"
    with contextlib.suppress(OSError):  # a caller that has gone hears nothing, and says nothing of it
        conn.send(said)
