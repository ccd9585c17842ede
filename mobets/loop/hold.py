"""How long the law should expect its torque to be held, from the deadlines lately skipped.

The implicit e2 term is a deadbeat over its horizon (core/control/nftsm.py): held one
period longer than that, its torque overshoots e2 = 0 by all of it. On time a torque is
held one period. A host that skips deadlines holds some torques two or three (a VM's
vCPU preempted 1-3.8 ms at a time at 250 Hz), and then the arm's torque went from one
limit to the other every tick. Which torque will be held long is not known when it is
computed; that the host has lately been skipping is. So after a tick that ran whole
periods late, the law's horizon grows to the periods that tick's torque before it was
held, and decays back to one over DECAY_S of ticks on time: on a quiet host and in
lock-step (which never skips) the law is exactly the one-step law.
"""

from __future__ import annotations


class HoldEnvelope:
    DECAY_S = 0.5  # back from a hold of two periods to one

    def __init__(self, period_s: float):
        self.steps = 1.0
        self._decay = period_s / self.DECAY_S

    def update(self, skipped: int) -> float:
        """This tick's skipped periods in; the hold the law should expect, in steps, out."""
        self.steps = max(1.0 + skipped, self.steps - self._decay, 1.0)
        return self.steps
