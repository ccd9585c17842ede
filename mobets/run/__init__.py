"""`mobets run`: the control loop on the emulator or on the robot, and what it leaves.

- request.py: what a run is asked for (RunRequest, holding the EmulationRequest whole);
- emulator_process.py: `mobets emulate` as a child, and the links the loop opens to it;
- session.py: one run from start to files (RunSession: start, drain, finish, exit code);
- drain.py: the parent's work while the loop runs (the ring, the pipe, the lag watch);
- results.py: the rows and the ground truth into a Timeseries, and the metrics.
"""
