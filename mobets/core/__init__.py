"""The core: what every layer above builds on, and which imports nothing above it.

The configuration (schema, messages, `--set` overrides, errors), the robot's model
(pinocchio), the controllers (ESO, NFTSM), the reference path, and the plant with its
sensors. It imports numpy, pinocchio, pydantic and numba only; tests/test_layers.py holds
it to that (docs/architecture.md, "Layers").
"""
