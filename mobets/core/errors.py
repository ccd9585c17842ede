"""The core's errors: what the configuration, the model and the reference can refuse.

The command line maps each to its exit code by type (mobets/cli.py), never by its text.
"""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names key, value and rule."""
