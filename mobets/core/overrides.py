"""`--set key.path=value` overrides, applied to the raw configuration before validation."""

from __future__ import annotations

import copy
import tomllib

from mobets.core.errors import ConfigError


def parse_value(text: str):
    """A TOML value (number, boolean, array, quoted string); bare words stay strings."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_overrides(data: dict, assignments: tuple[str, ...]) -> dict:
    out = copy.deepcopy(data)
    for item in assignments:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE, for example --set controller.boundary_layer=0")
        node = out
        parts = key.strip().split(".")
        for p in parts[:-1]:
            child = node.setdefault(p, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {item!r}: '{p}' is a value, not a table")
            node = child
        node[parts[-1]] = parse_value(text.strip())
    return out


def override_sources(assignments: tuple[str, ...]) -> dict[str, str]:
    """key -> the assignment that set it (the last one, as applied), for error messages."""
    return {item.partition("=")[0].strip(): item for item in assignments}
