"""Ask the OS for real-time treatment where it is permitted, and say what was refused.

SCHED_FIFO (which also drops the timer slack to 0), pinning to one CPU, and the garbage
collector frozen and disabled for the hot path. Each refusal is one line for the log;
none stops the loop, since a laptop or a CI runner may refuse all of them.
"""

from __future__ import annotations

import gc
import os

FIFO_PRIORITY = 50  # ros2_control's choice for its real-time thread


def enter_realtime(cpu: int | None = None, fifo: bool = True) -> list[str]:
    notes: list[str] = []
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        except (PermissionError, OSError, AttributeError) as e:
            notes.append(f"SCHED_FIFO not permitted ({getattr(e, 'strerror', None) or e}); running SCHED_OTHER: "
                         "expect more jitter (grant CAP_SYS_NICE or an rtprio limit to fix)")
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {cpu})
        except (OSError, AttributeError, ValueError) as e:
            notes.append(f"CPU affinity to core {cpu} not permitted ({e}); the loop may migrate between cores")
    gc.collect()
    gc.freeze()  # what exists now is never scanned again
    gc.disable()
    return notes


def leave_realtime() -> None:
    """Back to an ordinary thread: what follows the loop (deactivation's waits, the
    interpreter's teardown) keeps no deadline, and at SCHED_FIFO a long teardown spends the
    kernel's real-time budget (95 % of a CPU per second), whose throttling then stalls
    every real-time thread, the emulator's physics included, for tens of milliseconds."""
    gc.enable()
    gc.unfreeze()
    try:
        if os.sched_getscheduler(0) == os.SCHED_FIFO:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (PermissionError, OSError, AttributeError):
        pass
