"""The control loop: read, estimate and control, write, publish, on absolute deadlines.

Each tick
  read     hardware.read(t, dt): the arm's Sync Read and the wheels' SYNC
  compute  the reference at t, the controller's step, odometry
  write    hardware.write(t, dt, tau)
  publish  one row into the telemetry ring (never blocks; a full ring drops and counts)
and the time of each section is recorded. Nothing here does file, log or Rerun I/O.

A failed read holds the last good state and tells the controller so. N consecutive
failures, or T ms without a good read, end the run in a safe stop. Every way out (the
end, a signal, a fault, an exception) leaves through `finally`, which deactivates the
hardware: torques zeroed and every motor disabled.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mobets.core.control.law import Controller
from mobets.loop.approach import with_approach
from mobets.loop.hold import HoldEnvelope
from mobets.loop.hardware import Hardware
from mobets.loop.pose_feedback import Odometry, PoseFeedback
from mobets.loop.rows import SLICES, WIDTH
from mobets.loop.schedule import WALL_CLOCK, LoopClock, Schedule
from mobets.loop.stats import LoopStats
from mobets.core.model.compiled import CompiledDynamics
from mobets.core.model.multibody import MobileManipulator
from mobets.core.reference import ReferenceSamples
from mobets.signals import hold_signals
from mobets.telemetry.ring import TelemetryRing


# The shortest step the controller is given, in periods: two reads can return a hair apart
# (a late tick, then one on time), and an observer stepped ~0 would take a rate from noise.
MIN_STEP = 0.25


class SafeStop(Exception):
    """The bus failed beyond its budget; the message is the reason, in one line."""


class StopRequested(Exception):
    """Whoever started the run asked it to stop (the parent, when the emulator fell
    behind the wall clock); it knows why, and says so."""


@dataclass(frozen=True)
class FaultBudget:
    max_consecutive_failures: int = 5
    max_stale_s: float = 0.05


@dataclass
class LoopResult:
    exit: str  # "completed" | "interrupted" | "safe_stop" | "stopped" (on request)
    exit_reason: str
    ticks: int
    missed: int
    stats: LoopStats
    cpu_s: float
    wall_s: float
    deactivate_errors: list[str]


class Latency:
    """Everything the law uses, moved on to when its torque starts to act.

    The torque acts once the write reaches the devices, a read-to-write latency after the
    read (the loop measures it: a running mean of its compute and write sections). Each
    measured value was taken earlier (the arm's when the Sync Read reached the servos, the
    wheels' when the SYNC before it reached the boards), and the tick's reference is for its
    deadline, which the wake-up and the read are already past. So each joint is moved on
    over its own age with the acceleration the torque in force gives it (the law's own
    estimate f of eq. 11 plus M_bar^-1 tau: the ESO's model for ESO-NFTSM, the nominal one
    for NFTSM), and the reference at its own rate and acceleration from the deadline: the
    errors the law sees are those at the moment its torque acts, as in lock-step without
    delays, where nothing moves meanwhile. Without that, a sample-to-torque delay of about
    a period made the arm's torque chatter 3 N m per period. The model's acceleration is
    taken less its slow offset from the reference's (BIAS_TIME_S).
    """

    SMOOTHING = 0.05  # of the running mean, per tick
    # The law's model misses what it does not know (NFTSM's the payload, the friction and
    # the disturbances; ESO-NFTSM's what x3_hat has not caught yet), and the acceleration it
    # intends is off by that, steadily, while the closed loop's mean acceleration is the
    # reference's. So the prediction keeps the intended acceleration's fast part (what the
    # torque just sent changes) over the reference's own, and drops the slow offset, a
    # running mean over this time: NFTSM under 1.7 ms of delay went from 0.83 to 0.42 mm
    # after convergence (its undelayed figure), ESO-NFTSM from 0.20 to 0.19.
    # Slow against the period too: at 25 Hz (XBee) 50 ms is one period, and the mean would
    # take the fast part with it.
    BIAS_TIME_S, BIAS_PERIODS = 0.05, 12.5

    def __init__(self, robot: MobileManipulator, max_lead_s: float, fixed_s: float | None = None):
        """fixed_s: a latency known beforehand (lock-step playing a real-time run's delays)."""
        self.max_lead_s = max_lead_s
        self.latency_s = fixed_s or 0.0
        self.fixed = fixed_s is not None
        self.dynamics = CompiledDynamics(robot)
        self.acceleration = np.zeros(5)  # what the torque in force gives each joint
        self.dynamics.inertia_solve(np.zeros(5), np.zeros(5), self.acceleration)  # loads the compiled code now
        self._theta, self._theta_dot = np.zeros(5), np.zeros(5)
        self._theta_d, self._theta_d_dot = np.zeros(5), np.zeros(5)
        self._model_offset = np.zeros(5)  # the intended acceleration's slow part over the reference's
        self._offset_step = np.zeros(5)

    def torque_sent(self, theta: np.ndarray, tau: np.ndarray, f: np.ndarray, theta_d_ddot: np.ndarray,
                    dt: float) -> None:
        """The acceleration tau gives until the next torque acts: the law's model's, less
        its slow offset from the reference's acceleration."""
        a, offset, step = self.acceleration, self._model_offset, self._offset_step
        self.dynamics.inertia_solve(theta, tau, a)
        a += f
        np.subtract(a, theta_d_ddot, out=step)  # the running mean's step, in place: the hot path
        step -= offset
        step *= dt / max(self.BIAS_TIME_S, self.BIAS_PERIODS * dt)
        offset += step
        a -= offset

    def observe(self, seconds: float) -> None:
        if not self.fixed:
            self.latency_s += self.SMOOTHING * (seconds - self.latency_s)

    def ahead(self, held: _Held, now: float) -> tuple[np.ndarray, np.ndarray]:
        """theta and theta_dot when the torque will act."""
        lead = np.clip(now - held.sampled_at + self.latency_s, 0.0, self.max_lead_s)
        a = self.acceleration
        np.add(held.theta_dot, a * lead, out=self._theta_dot)
        np.add(held.theta, (held.theta_dot + 0.5 * a * lead) * lead, out=self._theta)
        return self._theta, self._theta_dot

    def reference_ahead(self, theta_d: np.ndarray, theta_d_dot: np.ndarray, theta_d_ddot: np.ndarray, now: float,
                        deadline: float) -> tuple[np.ndarray, np.ndarray]:
        """theta_d and its rate when the torque will act, from the tick's deadline."""
        lead = min(max(now + self.latency_s - deadline, 0.0), self.max_lead_s)
        np.add(theta_d, theta_d_dot * lead, out=self._theta_d)
        np.add(theta_d_dot, theta_d_ddot * lead, out=self._theta_d_dot)
        return self._theta_d, self._theta_d_dot


@dataclass
class _Held:
    """What the loop carries from tick to tick."""

    theta: np.ndarray  # the last good measurement
    theta_dot: np.ndarray
    sampled_at: np.ndarray  # when each of its values was taken
    odometry: Odometry
    last_good: float  # when the last good read came (wall time; the tick's time in lock-step)
    failures: int = 0  # failed reads in a row
    last_k: int = -1  # the last tick run
    last_read: float | None = None  # when the last read, good or not, returned (as last_good)
    last_write: float | None = None  # when the last torque went out (the loop's perf_counter)
    state_at: float | None = None  # when the last step's state was for (real time, the monotonic clock)


class ControlLoop:
    def __init__(self, hardware: Hardware, controller: Controller, reference: ReferenceSamples,
                 robot: MobileManipulator, ring: TelemetryRing, rate_hz: float, *, lockstep: bool = False,
                 budget: FaultBudget = FaultBudget(), spin_s: float = 0.0002, start_tolerance: float = 0.3,
                 approach_rate: float = 1.0, stop_request=None, pose_feedback: PoseFeedback | None = None,
                 write_delay_s: float | None = None, compensate_latency: bool = True,
                 end_reason: str = "end of the trajectory", clock: LoopClock = WALL_CLOCK,
                 hold_aware: bool = True):
        self.hw, self.ctl, self.ref, self.robot, self.ring = hardware, controller, reference, robot, ring
        self.rate_hz, self.dt = rate_hz, 1.0 / rate_hz
        self.lockstep, self.budget, self.spin_s, self.clock = lockstep, budget, spin_s, clock
        self.start_tolerance, self.approach_rate = start_tolerance, approach_rate
        self.stats = LoopStats(len(reference.t))
        self._row = np.zeros(WIDTH)
        # a shared value (multiprocessing RawValue) another process sets to stop the run
        self.stop_request = stop_request
        self.end_reason = end_reason  # what a run that ran its course says (core.reference.end_of_run)
        self.pose_feedback = pose_feedback
        # Real time measures its latency; lock-step playing a real-time run's delays
        # (--latency-ms) is told them. Plain lock-step has none: nothing moves meanwhile.
        self._latency = Latency(robot, max_lead_s=max(0.02, 10 * self.dt), fixed_s=write_delay_s)
        self._write_delay_s = write_delay_s or 0.0
        self._compensate = compensate_latency and (not lockstep or write_delay_s is not None)
        # the law's horizon after skipped deadlines (loop/hold.py); lock-step never skips
        self._hold = HoldEnvelope(self.dt) if hold_aware and not lockstep else None

    def run(self) -> LoopResult:
        exit, reason = "completed", self.end_reason
        k = 0
        errors: list[str] = []
        schedule: Schedule | None = None
        cpu0, wall0 = time.process_time(), self.clock.monotonic()
        try:
            held = self._activate()
            schedule = Schedule(self.dt, self.spin_s, clock=self.clock.monotonic, sleep=self.clock.sleep)
            n = len(self.ref.t)
            while True:
                lateness = 0.0 if self.lockstep else schedule.wait()
                k = schedule.tick - 1 if not self.lockstep else k
                if k >= n:
                    break
                self._tick(k, lateness, held, schedule.deadline(k))
                if self.lockstep:
                    k += 1
        except KeyboardInterrupt:
            # the tick's own time: with an approach before the trajectory, k T is not it
            t_stop = float(self.ref.t[min(k, len(self.ref.t) - 1)]) if len(self.ref.t) else k * self.dt
            exit, reason = "interrupted", f"interrupted at t = {t_stop:.3f} s"
        except SafeStop as e:
            exit, reason = "safe_stop", str(e)
        except StopRequested as e:
            exit, reason = "stopped", str(e)
        except Exception as e:  # a driver's error, or a bug: either way the motors go off first
            exit, reason = "safe_stop", f"{type(e).__name__}: {e}"
        finally:
            hold_signals()  # a second Ctrl-C must not cut the shutdown short
            try:
                errors = list(self.hw.deactivate())
            except Exception as e:  # noqa: BLE001 - reported with the result, never raised past it
                errors = [f"deactivate: {type(e).__name__}: {e}"]
        missed = schedule.missed if schedule is not None else 0
        return LoopResult(exit, reason, self.stats.n, missed, self.stats, time.process_time() - cpu0,
                          self.clock.monotonic() - wall0, errors)

    def _activate(self) -> _Held:
        """Torque on from a valid state; the reference from where the robot stands."""
        m = self.hw.activate()
        if not m.ok:
            raise SafeStop(f"no valid state at activation: {m.error}")
        # before an approach re-aligns the wheels' reference: their angles place the platform
        odometry = Odometry(self.ref.pose[0], self.ref.theta[0], m.theta, self.robot)
        self.ref = with_approach(self.ref, m.theta, self.dt, self.start_tolerance, self.approach_rate)
        if len(self.ref.t) > self.stats.capacity:
            self.stats = LoopStats(len(self.ref.t))
        self.ctl.reset(m.theta, m.theta_dot)
        if self.pose_feedback is not None:
            self.pose_feedback.reset()
        # How long the loop has gone without a good read: wall time in real time; in
        # lock-step, where the emulator waits for the loop, the loop's own time (the
        # activation read is the state at the first tick's time).
        last_good = float(self.ref.t[0]) if self.lockstep else self.clock.monotonic()
        return _Held(m.theta.copy(), m.theta_dot.copy(), m.sampled_at.copy(), odometry, last_good)

    def _tick(self, k: int, lateness: float, held: _Held, deadline: float) -> None:
        ref, clock, monotonic = self.ref, self.clock.perf_counter, self.clock.monotonic
        t = float(ref.t[k])
        if self.stop_request is not None and self.stop_request.value:
            raise StopRequested(f"stopped on request at t = {t:.3f} s")
        t_read = clock()
        m = self.hw.read(t, self.dt)
        now = monotonic()
        self._take(m, t if self.lockstep else now, t, held)
        t_compute = clock()
        # After skipped periods the observer and the discrete law must step the time
        # that really passed, not one period.
        skipped = k - held.last_k - 1  # before the first tick too: a late start skips periods
        by_deadlines = self.dt * (skipped + 1) if held.last_k >= 0 else self.dt
        dt_tick = by_deadlines if self.lockstep else self._state_interval(held, now, by_deadlines)
        held.last_k = k
        theta_d, theta_d_dot = self._reference(k, t, held, dt_tick)
        theta, theta_dot, law_d, law_d_dot = held.theta, held.theta_dot, theta_d, theta_d_dot
        if self._compensate:  # to when the torque acts (in lock-step, time is the tick's)
            clock_now, tick_at = (t, t) if self.lockstep else (now, deadline)
            theta, theta_dot = self._latency.ahead(held, clock_now)
            law_d, law_d_dot = self._latency.reference_ahead(theta_d, theta_d_dot, ref.theta_ddot[k], clock_now, tick_at)
        if self._hold is not None:
            self._expect_hold(held, t_compute, dt_tick)
        elif not self.lockstep:  # loop.hold_aware = false: the horizon the deadlines say, whatever the step
            self.ctl.hold_steps = by_deadlines / dt_tick
        out = self.ctl.step(theta, theta_dot, law_d, law_d_dot, ref.theta_ddot[k], dt_tick, fresh=m.ok)
        if self._compensate:
            self._latency.torque_sent(theta, out.tau, out.f_used, ref.theta_ddot[k], dt_tick)
        t_write = clock()
        self.hw.write(t, self.dt, out.tau)
        t_publish = clock()
        held_periods = self._held_periods(held, t_publish, by_deadlines)
        self._latency.observe(t_publish - t_compute)
        if m.ok:  # the torque acts now (lock-step: its WRITE delay into the period)
            acted = t + self._write_delay_s if self.lockstep else monotonic()
            self.stats.record_ages(acted - held.sampled_at[2], acted - min(held.sampled_at[0], held.sampled_at[1]))
        # The tick's own time on the monotonic clock: in real time its deadline, the time the
        # reference is for (the read returns a millisecond or two later, the robot moving on).
        self._publish(k, t, now if self.lockstep else deadline, lateness, float(m.ok), skipped, held_periods,
                      held, theta_d, out)
        self.stats.record(lateness, t_compute - t_read, t_write - t_compute, t_publish - t_write, clock() - t_publish)

    def _held_periods(self, held: _Held, written_at: float, by_deadlines: float) -> float:
        """How long the torque before this tick's was in force, in periods: from its write to
        this one's (NaN before the first in real time). In lock-step the plant steps a period
        per setpoint, so each torque is held over its deadlines exactly (the first too: the
        activation's zero torque)."""
        last, held.last_write = held.last_write, written_at
        if self.lockstep:
            return by_deadlines / self.dt
        return (written_at - last) / self.dt if last is not None else np.nan

    def _publish(self, k: int, t: float, mono: float, lateness: float, fresh: float, skipped: int,
                 held_periods: float, held: _Held, theta_d: np.ndarray, out) -> None:
        """The tick's row into the telemetry ring (never blocks): in place, no allocation."""
        row, S, ref = self._row, SLICES, self.ref
        row[0], row[1], row[2], row[3], row[4], row[5] = t, mono, lateness, fresh, skipped, held_periods
        row[S["theta_meas"]] = held.theta
        row[S["theta_dot_meas"]] = held.theta_dot
        row[S["theta_d"]] = theta_d
        row[S["e1"]], row[S["e2"]], row[S["s"]] = out.e1, out.e2, out.s
        row[S["tau"]], row[S["x3_hat"]] = out.tau, out.x3_hat
        row[S["pose_odom"]], row[S["pose_d"]], row[S["P_d"]] = held.odometry.pose, ref.pose[k], ref.P[k]
        self.ring.push(row)

    def _state_interval(self, held: _Held, now: float, by_deadlines: float) -> float:
        """In real time, the time between the instants this tick's state and the last one's
        are for: the reads' returns, moved on by the read-to-write latency when the law sees
        the state as its torque will act. A host stalled inside a tick moves them off the
        deadlines' grid without skipping one, and the observer, the position filter and the
        pose feedback, stepped a period, integrated a rate over the wrong time (tuned gains,
        which trust the integrated velocity, went 0.13 -> 0.72-0.92 mm RMS through this
        VM's stalls; on these intervals 0.21-0.23)."""
        state_at = now + (self._latency.latency_s if self._compensate else 0.0)
        interval = by_deadlines if held.state_at is None else max(state_at - held.state_at, MIN_STEP * self.dt)
        held.state_at = state_at
        return interval

    def _expect_hold(self, held: _Held, now: float, dt_step: float) -> None:
        """The law's horizon from how long the torque in force will have been held when this
        tick's goes out: from its write to this one's, a read-to-write latency from now."""
        held_periods = dt_step / self.dt if held.last_write is None else \
            (now + self._latency.latency_s - held.last_write) / self.dt
        # in units of the step's dt, whatever time it spans
        self.ctl.hold_steps = max(1.0, self._hold.update(held_periods) * self.dt / dt_step)

    def _take(self, m, since: float, t: float, held: _Held) -> None:
        """A good read replaces the held state; a failed one counts against the budget."""
        if m.ok:
            held.theta[:], held.theta_dot[:], held.sampled_at[:] = m.theta, m.theta_dot, m.sampled_at
            held.failures, held.last_good, held.last_read = 0, since, since
            return
        # How long the loop itself went between two reads: a host that hung or starved
        # (SIGSTOP, a swapping VM) past the budget is the likelier cause of a silence.
        gap, held.last_read = since - (held.last_read if held.last_read is not None else held.last_good), since
        held.failures += 1
        if held.failures >= self.budget.max_consecutive_failures:
            raise SafeStop(f"{held.failures} consecutive failed reads at t = {t:.3f} s: {m.error}")
        if since - held.last_good > self.budget.max_stale_s:
            stalled = f"; the loop itself went {1e3 * gap:.0f} ms between two reads (a hung or starved host)" \
                if gap > self.budget.max_stale_s else ""
            raise SafeStop(f"no good read for {1e3 * (since - held.last_good):.1f} ms at t = {t:.3f} s: "
                           f"{m.error}{stalled}")

    def _reference(self, k: int, t: float, held: _Held, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Odometry from this tick's wheels, then theta_d: the path's, corrected from the
        odometry pose once the path runs (the approach before it holds its own pose)."""
        pose = held.odometry.update(held.theta)
        ref = self.ref
        if self.pose_feedback is None or t < 0.0:
            return ref.theta[k], ref.theta_dot[k]
        return self.pose_feedback.step(pose, held.theta, ref.P[k], ref.theta[k], ref.theta_dot[k], dt)
