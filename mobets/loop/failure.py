"""Why the loop's process could not start: a value sent to the parent, not a line of text.

The child classifies the exception by its type (what the user can fix, against what the
robot or its link refused), and the parent takes the exit code and the metrics' `exit`
from that; it never reads the message to decide.
"""

from __future__ import annotations

from dataclasses import dataclass

from mobets.drivers.transport import (
    InvalidTransportUrl,
    PortBusy,
    PortNotFound,
    PortPermissionDenied,
)
from mobets.core.errors import ConfigError
from mobets.exits import Exit

# The user's to fix from the command line or the configuration: a value, a name, a path.
BAD_INPUT = (ConfigError, InvalidTransportUrl, PortNotFound, PortBusy, PortPermissionDenied)


@dataclass(frozen=True)
class LoopFailure:
    outcome: str  # "bad_input", "start_failed" or "loop_ended" (it died): the metrics' `exit`
    error_type: str  # the exception's class, for the record
    message: str

    @classmethod
    def of(cls, error: BaseException) -> LoopFailure:
        outcome = "bad_input" if isinstance(error, BAD_INPUT) else "start_failed"
        return cls(outcome, type(error).__name__, str(error))

    @property
    def exit_code(self) -> Exit:
        return Exit.BAD_INPUT if self.outcome == "bad_input" else Exit.LOOP_ERROR

    @property
    def line(self) -> str:
        return f"{self.error_type}: {self.message}"
