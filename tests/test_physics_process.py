"""The emulator's real-time physics process: its shared-memory seqlock, the torques a frame
caught up late takes, and that the emulator notices when the physics is gone."""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np
from mobets.firmware_mock.emulator import Emulator, EmulatorOptions
from mobets.firmware_mock.physics_process import (
    STATE_SIZE,
    PhysicsProcess,
    PhysicsSpec,
    Seqlock,
)
from mobets.core.plant import Plant
from mobets.firmware_mock.realtime import REALTIME_FRAME_S
from mobets.firmware_mock.truth import TruthFile, read_truth

SIZE = 64
WRITES = 20_000


def _writer(block: Seqlock, go) -> None:
    go.wait()
    v = np.empty(block.size)
    for k in range(1, WRITES + 1):
        v[:] = k
        block.write(v)


def test_a_reader_never_sees_a_half_written_block():
    """A writer in another process fills the block with k, k = 1, 2, ...: every read is
    one k throughout (never a mix of two writes), and k never goes back."""
    ctx = mp.get_context("spawn")
    block, go = Seqlock(ctx, SIZE), ctx.Event()
    proc = ctx.Process(target=_writer, args=(block, go))
    proc.start()
    out = np.empty(SIZE)
    seen, last, torn = 0, 0.0, 0
    try:
        go.set()
        while proc.is_alive() or seen == 0:
            if not block.written():
                continue
            block.read(out)
            torn += int(np.any(out != out[0]))
            assert out[0] >= last
            last = out[0]
            seen += 1
    finally:
        proc.join(30)
    block.read(out)
    assert torn == 0
    assert seen > 0 and np.all(out == WRITES)


def test_the_emulator_reports_a_dead_physics_process(cfg, scenario):
    em = Emulator(cfg, scenario, EmulatorOptions()).start()
    try:
        assert em.error is None
        em.robot.clock.physics._proc.kill()
        em.robot.clock.physics._proc.join(10)
        assert em.error is not None and "physics" in em.error
    finally:
        em.stop()


def test_the_commanded_torque_is_what_the_physics_integrates(cfg, scenario, tmp_path):
    """The command block carries the devices' torques: the truth rows the physics writes
    show them applied from the frame after they were published; time runs in frames."""
    path = tmp_path / "truth.csv"
    TruthFile(path).close()  # the header, as the emulator's start row would leave it
    plant = Plant.at_start(cfg, scenario)
    physics = PhysicsProcess(PhysicsSpec(cfg, scenario, plant.y.copy(), REALTIME_FRAME_S, path)).start()
    tau = np.array([0.05, -0.05, 0.0, 0.3, -0.1])
    frame = np.empty(STATE_SIZE)
    try:
        physics.command(tau, np.zeros(5))
        for _ in range(1000):
            if physics.read(frame) and frame[0] >= 0.1:
                break
            time.sleep(0.005)
    finally:
        physics.stop()
    truth = read_truth(path)
    assert frame[0] >= 0.1
    n = len(truth["t"])
    np.testing.assert_allclose(truth["t"], np.arange(1, n + 1) * REALTIME_FRAME_S, atol=1e-9)
    applied = np.column_stack([truth[f"tau_{j}"] for j in ("R", "L", "1", "2", "3")])
    np.testing.assert_allclose(applied[-1], tau)
    # The last frame is that torque integrated from the one before: redo it here.
    names = [f"{k}_{j}" for k in ("theta", "theta_dot") for j in ("R", "L", "1", "2", "3")] + ["pose_x", "pose_y", "pose_phi"]
    y = np.array([[truth[c][i] for c in names] for i in (-2, -1)])
    plant.y, plant.t = y[0].copy(), float(truth["t"][-2])
    plant.advance(REALTIME_FRAME_S, tau)
    np.testing.assert_allclose(plant.y, y[1], rtol=1e-6, atol=1e-8)


STALL_AT_S, STALL_S = 0.05, 0.04


def test_frames_caught_up_after_a_stall_take_the_torques_as_they_were_given(cfg, scenario, tmp_path):
    """The physics stops 40 ms at robot time 0.05 s (the `stall` fault: its process starved).
    A new torque given 15 ms into the stall acts from then on: the frames before it, caught
    up after it was given, still take the torque before. Caught up with the command as it
    stood, all of the stall took the new one, up to 15 ms early."""
    truth, origin, (first_by, given_from, given_by), before, after = _stall_run(cfg, scenario, tmp_path / "truth.csv")
    applied = np.column_stack([truth[f"tau_{j}"] for j in ("R", "L", "1", "2", "3")])
    ends = origin + truth["t"]  # each frame's end on the monotonic clock
    late = (ends < given_from) & (truth["mono"] > given_by)  # frames of before, computed after
    assert late.sum() >= 5, "the stall did not overlap the new torque"  # ~15 of them
    old = applied[(ends > first_by + REALTIME_FRAME_S) & (ends < given_from)]
    new = applied[ends > given_by + REALTIME_FRAME_S]
    np.testing.assert_array_equal(old, np.broadcast_to(before, old.shape))
    np.testing.assert_array_equal(new, np.broadcast_to(after, new.shape))


def _stall_run(cfg, scenario, path):
    TruthFile(path).close()
    plant = Plant.at_start(cfg, scenario)
    physics = PhysicsProcess(PhysicsSpec(cfg, scenario, plant.y.copy(), REALTIME_FRAME_S, path)).start()
    before, after = np.array([0.1, -0.1, 0.0, 0.2, 0.0]), np.array([-0.1, 0.1, 0.0, -0.2, 0.0])
    frame = np.empty(STATE_SIZE)
    try:
        physics.command(before, np.zeros(5))
        first_by = time.monotonic()
        physics.stall(STALL_AT_S, STALL_S)
        while time.monotonic() < physics.origin + STALL_AT_S + 0.015:
            time.sleep(0.001)
        given_from = time.monotonic()
        physics.command(after, np.zeros(5))
        given_by = time.monotonic()
        while not (physics.read(frame) and frame[0] >= STALL_AT_S + STALL_S + 0.05):
            time.sleep(0.005)
        origin = physics.origin
    finally:
        physics.stop()
    return read_truth(path), origin, (first_by, given_from, given_by), before, after
