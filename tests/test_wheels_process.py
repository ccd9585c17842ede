"""Real time: the wheel boards are served by a process of their own, beside the servos'.

Two buses are two wires: a busy servos' side must not hold up the boards' replies (on
one GIL a SYNC waited for the servos' packet being handled, and latched late); and the
boards' process still follows the servos' side where the run's clock lives: the CAN
bus's fault windows count from the first control cycle, which only the servos see.
"""

from __future__ import annotations

import os
import threading
import time

from emulator_session import SETTINGS, session, wait_for, zero_goals
from mobets.drivers.wheels import WheelBoards


def test_the_boards_answer_while_the_servos_side_is_busy(cfg, scenario):
    with session(cfg, scenario, can_bus=True) as (em, port, ph, bus):
        assert em.wheels is not None and em.wheels.pid not in (None, os.getpid())
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        wb.configure(timeout=2.0)
        held, release = threading.Event(), threading.Event()

        def busy_servos_side():
            with em.robot.lock:  # what the servos' side holds while it handles a packet
                held.set()
                release.wait(2.0)

        worker = threading.Thread(target=busy_servos_side)
        worker.start()
        try:
            assert held.wait(1.0)
            wb.sync()
            reading = wb.read(0.2)  # well inside the time the servos' side stays busy
            assert reading.complete, reading.missing
        finally:
            release.set()
            worker.join()


def test_a_can_fault_window_counts_from_the_first_control_cycle(cfg, scenario):
    """`drop:bus=can,from=0.3`: the boards answer through set-up, however long it takes;
    0.3 s after the first Sync Write of setpoints (seen by the servos' process only)
    every frame of theirs is dropped."""
    with session(cfg, scenario, can_bus=True, faults=("drop:bus=can,p=1,from=0.3",)) as (em, port, ph, bus):
        wb = WheelBoards(bus, cfg.actuators.wheel, SETTINGS)
        wb.configure(timeout=2.0)
        time.sleep(0.4)  # robot time runs on: the window has not opened, since no cycle began
        wb.sync()
        assert wb.read(0.2).complete
        zero_goals(port, ph)  # the first control cycle's setpoints
        assert wait_for(lambda: em.robot.control_origin is not None)
        wb.sync()
        assert wb.read(0.2).complete  # still inside the first 0.3 s
        time.sleep(0.4)
        wb.sync()
        assert not wb.read(0.2).complete
