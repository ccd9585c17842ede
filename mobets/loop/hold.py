"""How long the law should expect its torque to be held, from how long the torques lately were.

The implicit e2 term is a deadbeat over its horizon (core/control/nftsm.py): held a
fraction longer than that, its torque overshoots e2 = 0 by that fraction. On time a torque
is held one period. A host that is preempted holds some torques longer: a deadline skipped
holds the torque before two periods or three (a VM's vCPU preempted 1-3.8 ms at a time at
250 Hz), and a stall inside a tick, between its read and its write, holds the torque before
a fraction of a period longer without skipping anything (the same stalls at 125 Hz: 1.3
periods at p90, 1.6 at worst, and not one deadline missed). Either way the arm's torque
went from one limit to the other. Which torque will be held long is not known when it is
computed; how long the one before it was is, to within the write's time. So the law's
horizon grows to the hold just seen plus MARGIN times its excess over a period (a torque
held as long again, or longer, still does not overshoot; at one skipped deadline, four
periods: at 1.5 times the hold NFTSM lost the path under a 3 s stall in
tests/test_loop_stalls.py's rig, and at three times the excess the 125 Hz stalls of six
more seeds tracked worse than at two), and comes back down by one period every DECAY_S of
ticks (at 0.25 s NFTSM lost it under another stall's seed). A hold within TOLERANCE of a
period (a quiet host's jitter) leaves the one-step law, and lock-step (which holds every
torque a period exactly) runs it to the bit. After a long stall the horizon is long and
comes down slowly: 30 ms at 250 Hz gives 23.5 periods, back to one in about 11 s.
"""

from __future__ import annotations

# Past this many periods a torque's hold is the host's doing, not its jitter: a quiet host's
# reads and wake-ups move a hold by 0.1-0.4 ms (under a tenth of a period at 250 Hz), and
# a tick late by more than half a period is a stall. Held this long, the one-step law
# overshoots by half (HoldEnvelope), and at 125 Hz such holds lost the path with not one
# deadline missed, which the deadlines' count cannot see.
LONG_HOLD = 1.5


class HoldEnvelope:
    MARGIN = 2.0  # the horizon over the hold seen, in that hold's excess over a period
    # A hold this little over a period is a quiet host's jitter (its reads and wake-ups
    # move 0.1-0.4 ms), which overshoots by as little: the one-step law stays.
    TOLERANCE = 0.1
    DECAY_S = 0.5  # a period of horizon less every 0.5 s (of ticks)

    def __init__(self, period_s: float):
        self.steps = 1.0
        self._decay = period_s / self.DECAY_S

    def update(self, held_periods: float) -> float:
        """How many periods the torque before was held in; the law's horizon, in periods, out."""
        excess = held_periods - 1.0
        stretched = held_periods + self.MARGIN * excess if excess > self.TOLERANCE else 1.0
        self.steps = max(stretched, self.steps - self._decay, 1.0)
        return self.steps
