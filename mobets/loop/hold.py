"""How long the law should expect its torque to be held, from the deadlines lately skipped.

The implicit e2 term is a deadbeat over its horizon (core/control/nftsm.py): held one
period longer than that, its torque overshoots e2 = 0 by all of it. On time a torque is
held one period. A host that skips deadlines holds some torques two or three (a VM's
vCPU preempted 1-3.8 ms at a time at 250 Hz), and then the arm's torque went from one
limit to the other every tick. Which torque will be held long is not known when it is
computed; that the host has lately been skipping is. So after a tick that ran whole
periods late, the law's horizon grows to twice the periods that tick's torque before it
was held (so that a torque held as long again still does not overshoot: at once the hold
the skip made, 1.5 times it, lost the path under a 3 s stall with NFTSM in
tests/test_loop_stalls.py's rig), and comes back down by one period every DECAY_S of
ticks (at 0.25 s NFTSM lost it under another stall's seed). On a quiet host and in
lock-step (which never skips) the law is exactly the one-step law.
"""

from __future__ import annotations


class HoldEnvelope:
    MARGIN = 2.0  # the horizon, in holds the skip made
    DECAY_S = 0.5  # a period of horizon less every 0.5 s (of ticks)

    def __init__(self, period_s: float):
        self.steps = 1.0
        self._decay = period_s / self.DECAY_S

    def update(self, skipped: int) -> float:
        """This tick's skipped periods in; the law's horizon, in periods, out."""
        stretched = self.MARGIN * (1.0 + skipped) if skipped else 1.0
        self.steps = max(stretched, self.steps - self._decay, 1.0)
        return self.steps
