"""What the emulated devices answer with in real time, against a physics that fell behind:
they wait for it (up to SAMPLE_WAIT_S), the age of what they answered with is metered per
bus while the host controls, and the host's watch judges that age, not the physics' lag
per frame (which a VM that stalls every process pushes past the bound while no device
looks)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mobets.core.plant import FRAME_SIZE, N
from mobets.emulator_watch import EmulatorWatch
from mobets.firmware_mock.clock import PEAK, SAMPLE_AGE, WATCH, ClockBlock, SampleMeter
from mobets.firmware_mock.realtime import MAX_SAMPLE_EXTRAPOLATION_S, RealtimeClock
from mobets.firmware_mock.robot import EmulatedRobot


@pytest.fixture
def block():
    b = ClockBlock.create()
    yield b
    b.close()


class LatePhysics:
    """A physics handle whose frames come in, one per read, at the robot times given (the
    last one stays): a physics catching up. Its origin (wall time of robot time 0) is set
    by the test against the request's time."""

    def __init__(self, clock: ClockBlock, frame_times: list[float], wheel_angle: float = 1.0):
        self.clock = clock
        self.origin = float("nan")
        self._frames = frame_times
        self._angle = wheel_angle
        self.reads = 0

    def read(self, out: np.ndarray) -> bool:
        t = self._frames[min(self.reads, len(self._frames) - 1)]
        self.reads += 1
        out[:] = 0.0
        out[0] = t
        out[1] = self._angle * t  # wheel 0's angle: which frame was sampled
        return True

    def command(self, torque, holding) -> None:
        pass


def _robot(cfg, scenario, physics, wait_s: float | None = None) -> EmulatedRobot:
    robot = EmulatedRobot(cfg, scenario, RealtimeClock)
    robot.clock.physics = physics
    if wait_s is not None:  # a VM that stalls a poll past the default wait must not fail the test
        robot.clock.sample_wait_s = wait_s
    return robot


def _sampled(cfg, scenario, block, frame_times, behind_s, bus, wait_s=None):
    """A request reaching a `bus` device `behind_s` after robot time 0, while the host controls."""
    block[WATCH] = 1.0
    physics = LatePhysics(block, frame_times=frame_times)
    robot = _robot(cfg, scenario, physics, wait_s)
    now = time.monotonic()
    physics.origin = now - behind_s
    (robot.clock.sample_wheels if bus == "wheels" else robot.clock.sample_servos)(now)
    return robot, physics


def _count_at(board, angle: float) -> int:
    board.set_wheel_state(angle, 0.0)
    return board.count


def test_a_device_waits_for_a_physics_behind_the_request_and_answers_with_its_fresh_state(cfg, scenario, block):
    """The robot's last frame is from robot time 0 and the request came 50 ms later; the
    physics catches up over three reads: the board latches the frame that covers the
    request, and the age metered is that frame's, not the 50 ms."""
    robot, physics = _sampled(cfg, scenario, block, [0.010, 0.030, 0.0495], 0.050, "wheels", wait_s=10.0)
    board = robot.boards[0]
    latched = board.count
    assert physics.reads == 3  # it waited for the third frame, and no longer
    assert latched == _count_at(board, 0.0495)  # the fresh frame's angle (velocity 0: no extrapolation)
    assert block[SAMPLE_AGE["wheels"]] == pytest.approx(0.050 - 0.0495, abs=1e-9)
    assert block.sample_figures()["samples_waited"] == 1
    assert block[SAMPLE_AGE["servos"]] == 0.0  # the other bus's slot is the other bus's


def test_a_physics_that_never_catches_up_gives_the_true_age_of_the_stale_state(cfg, scenario, block):
    """Stuck 80 ms behind (a starved physics): the device gives up waiting and answers with
    the latest frame; the age metered is the whole 80 ms, which the watch then judges."""
    began = time.monotonic()
    robot, physics = _sampled(cfg, scenario, block, [0.0], 0.080, "servos")
    assert time.monotonic() - began < 1.0  # it gave up (no timing claim: a liveness bound)
    assert physics.reads >= 2  # it did look again before giving up
    assert block.sample_age_max() == pytest.approx(0.080, abs=1e-9)
    watch = EmulatorWatch(block.name, max_lag_ms=5.0, foreign=False)
    try:
        assert watch.check(t=1.25)
        assert "fell 80.0 ms behind the wall clock at t = 1.25 s" in watch.message(None)
    finally:
        watch.close()
    # Still stuck at the next packet: read once, not waited for again (a stall must not hold
    # the bus for the whole wait at every packet), and its age still metered.
    reads = physics.reads
    later = time.monotonic()
    robot.clock.sample_servos(later)
    assert physics.reads == reads + 1
    assert block.sample_figures()["samples_waited"] == 1
    assert block.sample_age_max() == pytest.approx(later - physics.origin, abs=1e-9)


def test_a_fresh_frame_is_sampled_without_waiting(cfg, scenario, block):
    _, physics = _sampled(cfg, scenario, block, [0.0], 0.0005, "wheels")
    assert physics.reads == 0
    assert block.sample_age_max() == pytest.approx(0.0005, abs=1e-9) and 0.0005 < MAX_SAMPLE_EXTRAPOLATION_S
    assert block.sample_figures()["samples_waited"] == 0


def test_the_meter_counts_only_while_the_host_controls(block):
    meter = SampleMeter(block, "servos")
    meter.note(0.5, waited=True)  # start-up: not watched
    block[WATCH] = 1.0
    meter.note(0.001, waited=False)
    meter.note(0.003, waited=True)
    meter.note(0.002, waited=False)
    block[WATCH] = 2.0  # the run winds down
    meter.note(0.9, waited=True)
    assert block.sample_figures() == {"sample_age_max": pytest.approx(3.0), "samples_waited": 1}


def test_a_closed_block_is_not_written(block):
    other = ClockBlock.create()
    meter = SampleMeter(other, "wheels")
    other.close()
    meter.note(0.1, waited=True)  # the run is over: nothing to write to, and no error


def test_the_watch_judges_what_the_devices_answered_with_not_the_physics_lag(block):
    """The physics published a frame 12 ms late (the VM stalled) but caught up before any
    device looked: no breach. A device that answered with a 6 ms old state: a breach."""
    watch = EmulatorWatch(block.name, max_lag_ms=5.0, foreign=False)
    try:
        block[WATCH] = 1.0
        block[PEAK] = 0.012
        SampleMeter(block, "servos").note(0.0015, waited=True)
        assert not watch.check(t=0.5)
        assert not watch.exceeded({"max": 12.0, **block.sample_figures()})
        SampleMeter(block, "wheels").note(0.006, waited=True)
        assert watch.check(t=0.7) and watch.breach == (pytest.approx(0.006), 0.7)
        assert watch.exceeded({"max": 12.0, **block.sample_figures()})
    finally:
        watch.close()


def test_a_frame_holds_its_state():
    frame = np.arange(FRAME_SIZE, dtype=float)
    from mobets.core.plant import Plant

    t, y = Plant.frame_state(frame)
    assert t == 0.0 and y[0] == 1.0 and y[N] == 1.0 + N
    y[0] = -1.0
    assert frame[1] == 1.0  # a copy: the frame buffer is read into again


def test_a_realtime_run_says_what_its_devices_answered_with_beside_the_physics_lag():
    from mobets.run.results import emulator_line

    m = {"emulator": {"max_lag_ms": 5.0, "realtime_lag_ms": {"p50": 0.1, "p99": 0.42, "max": 7.25, "frames": 4000,
                                                             "sample_age_max": 1.84, "samples_waited": 12}}}
    line = emulator_line(m)
    assert "1.84 ms" in line and "bound 5 ms" in line and "12 samples waited" in line and "0.42/7.25 ms" in line
    assert emulator_line({"emulator": {"max_lag_ms": None, "realtime_lag_ms": None}}) is None  # lock-step
    assert emulator_line({}) is None  # the robot itself


class _Emulator:
    """What StandaloneWatch asks of an emulator: its clock block, its robot, its motors."""

    def __init__(self, block: ClockBlock):
        self.block = block
        self.robot = type("Robot", (), {"control_origin": None, "t": 0.0})()
        self.torque = {"servo_1": False, "wheel_1": False}

    def clock_handles(self) -> dict:
        return {"clock": self.block.name}

    def torque_states(self) -> dict:
        return dict(self.torque)


def test_a_standalone_emulator_watches_from_the_first_goal_to_every_motor_off_after_one_was_on(block):
    """A host may write its first goal (the control origin) before it enables a torque: the
    watch must not take the motors still off then for the end of the host's run."""
    from mobets.emulator_watch import StandaloneWatch

    emulator = _Emulator(block)
    watch = StandaloneWatch(emulator, max_lag_ms=5.0)
    try:
        watch.poll()
        assert block[WATCH] == 0.0  # no control yet
        emulator.robot.control_origin = 0.2
        watch.poll()
        watch.poll()  # goals written, no torque on yet: still the host's run
        assert block[WATCH] == 1.0
        emulator.torque["servo_1"] = True
        watch.poll()
        assert block[WATCH] == 1.0
        emulator.torque["servo_1"] = False  # the host let go
        watch.poll()
        assert block[WATCH] == 2.0 and watch.status()["lag_bound_passed"] is False
    finally:
        watch.close()
