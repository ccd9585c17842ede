"""The emulator's real-time physics process: its shared-memory seqlock, and that the
emulator notices when the physics is gone."""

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
