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
    NOT_READY = 6  # a lab command found the robot not ready: no servo found, a check failed, a write not read back
    INCOMPLETE = 7  # mobets sweep: some runs did not finish (their rows say why); the same command again runs them
    OVERRUN = 8  # mobets run in real time: the host missed more deadlines than loop.max_missed_fraction
    OFF_LOCKSTEP = 9  # mobets run --against-lockstep: real time tracked worse than its lock-step twin
    INTERRUPTED = 130  # Ctrl-C, as a shell reports SIGINT


# A finished run's outcome (metrics.json `exit`, which the loop sets) and its exit code.
# "stopped": the parent asked the loop to stop, which only its emulator-lag watch does.
OUTCOME_EXIT = {"completed": Exit.OK, "safe_stop": Exit.SAFE_STOP, "emulator_lag": Exit.EMULATOR_LAG,
                "stopped": Exit.EMULATOR_LAG, "overrun": Exit.OVERRUN, "off_lockstep": Exit.OFF_LOCKSTEP,
                "interrupted": Exit.INTERRUPTED}


def exit_for(outcome: str) -> Exit:
    """The exit code of a run that ran; an outcome without one is a bug, and says so."""
    try:
        return OUTCOME_EXIT[outcome]
    except KeyError:
        raise ValueError(f"no exit code for the outcome {outcome!r}") from None


class NotReady(Exception):
    """A lab command's finding that the robot is not ready (exit 6); str() is its one line."""

