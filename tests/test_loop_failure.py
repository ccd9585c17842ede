"""A loop that cannot start is classified by its exception's type, in the child, and the
parent's exit code and metrics follow from that value, never from the message's text."""

from __future__ import annotations

import pickle

import pytest
from mobets.drivers.dynamixel.errors import CommunicationError
from mobets.drivers.transport import InvalidTransportUrl, PortNotFound
from mobets.drivers.wheels import BoardMissing

from mobets.core.errors import ConfigError
from mobets.exits import Exit
from mobets.loop.failure import LoopFailure


@pytest.mark.parametrize("error, outcome, code", [
    (ConfigError("loop.rate_hz = -1: must be > 0"), "bad_input", Exit.BAD_INPUT),
    (PortNotFound("/dev/ttyUSB9", "no such device"), "bad_input", Exit.BAD_INPUT),
    (InvalidTransportUrl("bogus://x", "unknown scheme"), "bad_input", Exit.BAD_INPUT),
    (CommunicationError("configure: servo 1 (joint 1): no reply after 3 attempt(s)"), "start_failed", Exit.LOOP_ERROR),
    (BoardMissing(("right",), "heartbeat"), "start_failed", Exit.LOOP_ERROR),
    (RuntimeError("ConfigError: a message that only looks like one"), "start_failed", Exit.LOOP_ERROR),
])
def test_the_outcome_follows_the_type(error, outcome, code):
    failure = LoopFailure.of(error)
    assert (failure.outcome, failure.exit_code) == (outcome, code)
    assert failure.line == f"{type(error).__name__}: {error}"


def test_a_failure_crosses_the_process_pipe_whole():
    failure = LoopFailure.of(PortNotFound("/dev/ttyUSB9", "no such device"))
    assert pickle.loads(pickle.dumps(failure)) == failure
