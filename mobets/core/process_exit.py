"""A process's end without the interpreter's last full garbage collection.

At exit CPython collects every object it still holds. Over numba's typing tables (and
Rerun's), that was 0.2-0.3 s of each process's life here, spent after its work was done:
a tenth of a short `simulate`, and the loop's process and the emulator's at the end of
every `run`, which waits for them. Frozen, the objects stay as they are until the
process is gone; atexit handlers and module teardown still run, and so do the flushes of
files closed or freed by their last reference (a buffered file held only by a reference
cycle would not be flushed: mobets closes its files). Call it
last, on the way out of a process's entry point (never in a process that goes on: its
garbage would no longer be collected).
"""

from __future__ import annotations

import gc


def skip_final_collection() -> None:
    gc.freeze()
