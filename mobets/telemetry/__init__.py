"""Telemetry: what leaves the control loop, without ever blocking it."""
