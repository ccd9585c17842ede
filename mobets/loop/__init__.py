"""The hard-timed control loop: its schedule, its statistics, its process."""
