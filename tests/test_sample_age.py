"""What the emulated devices answer with in real time, against a physics that fell behind:
they integrate the robot on from its latest frame to the request (up to MAX_CATCH_UP_S),
the age of what they answered with is metered per bus while the host controls, and the
host's watch judges that age, not the physics' lag per frame (which a VM that stalls every
process pushes past the bound while no device looks)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from mobets.core.plant import FRAME_SIZE, N, Plant
from mobets.emulator_watch import EmulatorWatch
from mobets.firmware_mock.clock import PEAK, SAMPLE_AGE, WATCH, ClockBlock, SampleMeter
from mobets.firmware_mock.realtime import MAX_CATCH_UP_S, MAX_SAMPLE_EXTRAPOLATION_S, RealtimeClock
from mobets.firmware_mock.robot import EmulatedRobot

MOVING = np.array([0.3, -0.2, 0.1, 0.5, -0.4])  # rad/s: every joint on its way somewhere
APPLIED = np.array([0.4, -0.3, 0.2, 1.5, 0.1])  # N m, the frame's torques
# The holding friction: this process's own view of it (each device process knows only its
# own bus's motors: the other bus's look unpowered to it), and the physics' in the frame.
LOCAL_HOLDING = np.array([0.3, 0.3, 1.5, 1.5, 1.5])
FRAME_HOLDING = np.array([0.0, 0.0, 0.0, 1.5, 0.0])
OWN = {"wheels": slice(0, 2), "servos": slice(2, 5)}


@pytest.fixture
def block():
    b = ClockBlock.create()
    yield b
    b.close()


class StoppedPhysics:
    """A physics handle that published its last frame and then nothing: its origin (the wall
    time of robot time 0) is set by the test against the request's time."""

    def __init__(self, clock: ClockBlock):
        self.clock = clock
        self.origin = float("nan")

    def read(self, out: np.ndarray) -> bool:
        return False  # no newer frame

    def command(self, torque, holding) -> None:
        pass


def _robot(cfg, scenario, block) -> tuple[EmulatedRobot, StoppedPhysics]:
    """A robot whose latest frame is at robot time 0, moving, with APPLIED torques and
    FRAME_HOLDING; its devices drive other torques now (the host wrote since)."""
    block[WATCH] = 1.0  # the host controls
    robot = EmulatedRobot(cfg, scenario, RealtimeClock)
    physics = StoppedPhysics(block)
    robot.clock.physics = physics
    robot.plant.t = robot.t = 0.0
    robot.plant.theta_dot[:] = MOVING
    robot.plant.applied_torque[:] = APPLIED
    robot.plant.holding[:] = LOCAL_HOLDING
    robot.torque = np.array([-0.5, 0.6, -0.7, 2.5, -0.3])
    robot.clock._frame_holding = FRAME_HOLDING.copy()
    robot.clock.note_latest()
    return robot, physics


def _physics_at(cfg, scenario, robot: EmulatedRobot, seconds: float, bus: str, holding=FRAME_HOLDING) -> np.ndarray:
    """What a physics of the scenario would have published `seconds` after the latest frame,
    as the `bus` devices see it: a plant of its own from the same state, that bus's joints
    under the torques its devices drive now, the others' as the frame applied them, and the
    frame's holding friction."""
    plant = Plant.from_config(cfg, scenario)
    plant.t, plant.y = robot.clock._latest[0], robot.clock._latest[1]
    plant.holding[:] = holding
    tau = APPLIED.copy()
    tau[OWN[bus]] = robot.torque[OWN[bus]]
    plant.advance(seconds, tau)
    return plant.y.copy()


def _count_at(board, angle: float) -> int:
    board.set_wheel_state(angle, 0.0)
    return board.count


def test_a_device_integrates_on_from_a_late_frame_to_the_request(cfg, scenario, block):
    """The latest frame is 12 ms old when the SYNC arrives (a physics stalled that long): the
    boards latch the wheels where the physics would have had them at the request, and the
    age metered is nil, not 12 ms."""
    robot, physics = _robot(cfg, scenario, block)
    # robot time 0 at clock time 0: the request's 12 ms is the float the expectation
    # integrates, so both take the same substeps
    physics.origin = 0.0
    robot.clock.sample_wheels(0.012)
    expected = _physics_at(cfg, scenario, robot, 0.012, "wheels")
    board = robot.boards[0]
    latched = board.count
    assert latched == _count_at(board, expected[0])
    assert latched != _count_at(board, robot.clock._latest[1][0])  # not the old frame's angle
    # the arm's holding friction as the physics had it, not as this bus's process knows it
    assert latched != _count_at(board, _physics_at(cfg, scenario, robot, 0.012, "wheels", LOCAL_HOLDING)[0])
    assert block[SAMPLE_AGE["wheels"]] == pytest.approx(0.0, abs=1e-9)
    assert block.sample_figures()["samples_caught_up"] == 1
    assert block[SAMPLE_AGE["servos"]] == 0.0  # the other bus's slot is the other bus's


def test_requests_through_one_stall_continue_one_integration(cfg, scenario, block):
    """At 5 ms and then 9 ms past the frame: the second answer is the robot 9 ms on, as one
    integration from the frame gives it; a newer frame then starts from itself. (Within
    1e-4: an integration in two pieces may take a substep more than one of the whole, by a
    float's rounding of its length; the frame moved on at its rate is 1.2 rad/s off in a
    joint's velocity after 9 ms.)"""
    robot, physics = _robot(cfg, scenario, block)
    clock = robot.clock
    physics.origin = 0.0  # robot time is clock time
    first = clock._sample(0.005, "servos")[0]
    second = clock._sample(0.009, "servos")[0]
    np.testing.assert_allclose(first, _physics_at(cfg, scenario, robot, 0.005, "servos"), rtol=0, atol=1e-9)
    np.testing.assert_allclose(second, _physics_at(cfg, scenario, robot, 0.009, "servos"), rtol=0, atol=1e-4)
    robot.plant.t = robot.t = 0.0085  # the physics publishes again, from another state
    robot.plant.theta[:] += 0.1
    clock.note_latest()
    third = clock._sample(0.011, "servos")[0]  # 2.5 ms after it: integrated from it
    np.testing.assert_allclose(third, _physics_at(cfg, scenario, robot, 0.0025, "servos"), rtol=0, atol=1e-4)
    assert np.abs(third - second).max() > 0.05  # from the new frame's state, not the old integration's
    assert block.sample_figures()["samples_caught_up"] == 3


def test_a_physics_stopped_past_the_catch_up_gives_the_age_of_where_it_got_to(cfg, scenario, block):
    """Stopped 80 ms ago (a starved physics): the device integrates MAX_CATCH_UP_S on and
    answers from there; the age metered is the 60 ms left, which the watch then judges."""
    robot, physics = _robot(cfg, scenario, block)
    now = time.monotonic()
    physics.origin = now - 0.080
    robot.clock.sample_servos(now)
    assert block.sample_age_max() == pytest.approx(0.080 - MAX_CATCH_UP_S, abs=1e-9)
    watch = EmulatorWatch(block.name, max_lag_ms=5.0, foreign=False)
    try:
        assert watch.check(t=1.25)
        assert "fell 60.0 ms behind the wall clock at t = 1.25 s" in watch.message(None)
    finally:
        watch.close()


def test_a_fresh_frame_is_moved_on_at_its_rate_not_integrated(cfg, scenario, block):
    robot, physics = _robot(cfg, scenario, block)
    now = time.monotonic()
    physics.origin = now - 0.0005
    y, age, _ = robot.clock._sample(now, "wheels")
    assert age == pytest.approx(0.0005, abs=1e-9) and 0.0005 < MAX_SAMPLE_EXTRAPOLATION_S
    assert y is robot.clock._latest[1]  # the frame itself, its age for the devices to move it on
    assert block.sample_figures()["samples_caught_up"] == 0


def test_the_meter_counts_only_while_the_host_controls(block):
    meter = SampleMeter(block, "servos")
    meter.note(0.5, caught_up=True)  # start-up: not watched
    block[WATCH] = 1.0
    meter.note(0.001, caught_up=False)
    meter.note(0.003, caught_up=True)
    meter.note(0.002, caught_up=False)
    block[WATCH] = 2.0  # the run winds down
    meter.note(0.9, caught_up=True)
    assert block.sample_figures() == {"sample_age_max": pytest.approx(3.0), "samples_caught_up": 1}


def test_a_closed_block_is_not_written(block):
    other = ClockBlock.create()
    meter = SampleMeter(other, "wheels")
    other.close()
    meter.note(0.1, caught_up=True)  # the run is over: nothing to write to, and no error


def test_the_watch_judges_what_the_devices_answered_with_not_the_physics_lag(block):
    """The physics published a frame 12 ms late (the VM stalled) but caught up before any
    device looked: no breach. A device that answered with a 6 ms old state: a breach."""
    watch = EmulatorWatch(block.name, max_lag_ms=5.0, foreign=False)
    try:
        block[WATCH] = 1.0
        block[PEAK] = 0.012
        SampleMeter(block, "servos").note(0.0015, caught_up=True)
        assert not watch.check(t=0.5)
        assert not watch.exceeded({"max": 12.0, **block.sample_figures()})
        SampleMeter(block, "wheels").note(0.006, caught_up=True)
        assert watch.check(t=0.7) and watch.breach == (pytest.approx(0.006), 0.7)
        assert watch.exceeded({"max": 12.0, **block.sample_figures()})
    finally:
        watch.close()


def test_a_frame_holds_its_state():
    frame = np.arange(FRAME_SIZE, dtype=float)
    t, y = Plant.frame_state(frame)
    assert t == 0.0 and y[0] == 1.0 and y[N] == 1.0 + N
    y[0] = -1.0
    assert frame[1] == 1.0  # a copy: the frame buffer is read into again


def test_a_realtime_run_says_what_its_devices_answered_with_beside_the_physics_lag():
    from mobets.run.results import emulator_line

    m = {"emulator": {"max_lag_ms": 5.0, "realtime_lag_ms": {"p50": 0.1, "p99": 0.42, "max": 7.25, "frames": 4000,
                                                             "sample_age_max": 1.84, "samples_caught_up": 12}}}
    line = emulator_line(m)
    assert "1.84 ms" in line and "bound 5 ms" in line and "12 samples integrated on" in line and "0.42/7.25 ms" in line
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
