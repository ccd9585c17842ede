"""mobets' exit codes, defined once (the README's table is their documentation)."""

from __future__ import annotations

from enum import IntEnum


class Exit(IntEnum):
    OK = 0
    FAILURE = 1  # internal error: a bug (MOBETS_DEBUG=1 shows the traceback)
    BAD_INPUT = 2  # a configuration value, a missing file, a bad option
    SAFE_STOP = 3  # mobets run: the bus failed beyond its budget, or a device reported a fault
    LOOP_ERROR = 4  # the control loop could not start (a device missing or misconfigured)
    EMULATOR_LAG = 5  # the emulated robot fell behind the wall clock: no real-time test
    INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT
