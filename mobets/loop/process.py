"""The control loop's own process, the parent's side: what it is asked, and starting it.

The parent keeps the terminal, the telemetry and the files; the child keeps the robot
(mobets.loop.child). They share a telemetry ring (shared memory) and a pipe, over which the
child sends one-line notes while it sets up and the LoopResult summary at the end; a
second pipe brings the child its links. This module stays light: the parent imports it,
and the controller, the model and the drivers are the child's alone.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import dataclass

from mobets.core.process_exit import skip_final_collection
from mobets.loop.spec import Links, LoopSpec


@dataclass
class LoopHandle:
    """The parent's side of the loop's process."""

    proc: mp.process.BaseProcess
    conn: object  # the pipe's reading end
    stop: object  # a RawValue the loop reads every tick
    links_out: object  # the writing end of the pipe the child waits on for its Links

    def connect(self, links: Links | None) -> None:
        """The child's links: it opens them once its parts are built. None: there is
        nothing to connect to (an emulator that did not start); the child ends quietly."""
        try:
            self.links_out.send(links)
        except OSError:
            pass  # the child has ended already: its error is in conn, for the drain
        finally:
            self.links_out.close()

    def request_stop(self) -> None:
        """The loop stops at its next tick, through deactivate, with exit "stopped"."""
        self.stop.value = 1


def _child_main(*args) -> None:
    from mobets.loop.child import run_child  # imported in the child alone: the parent never needs it

    try:
        run_child(*args)
    finally:
        skip_final_collection()  # the run waits for this process's end


def start_loop(spec: LoopSpec) -> LoopHandle:
    """The loop's process, started; it waits for LoopHandle.connect before it opens a link."""
    ctx = mp.get_context("spawn")  # a clean interpreter: no inherited threads or locks
    parent, child = ctx.Pipe(duplex=False)
    links_in, links_out = ctx.Pipe(duplex=False)
    stop = ctx.RawValue("i", 0)
    proc = ctx.Process(target=_child_main, args=(spec, child, links_in, stop, os.getpid()), name="mobets-loop")
    proc.start()
    child.close()
    links_in.close()
    return LoopHandle(proc, parent, stop, links_out)
