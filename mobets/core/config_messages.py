"""Validation errors as the one-line messages a user reads: key, value, rule, and a
did-you-mean for an unknown key."""

from __future__ import annotations

import difflib
from typing import Any

from pydantic import BaseModel, ValidationError

_UNION_TAGS = ("step", "sine")  # pydantic puts the discriminator's value in the location

def _key(loc: tuple[Any, ...]) -> str:
    parts: list[str] = []
    for p in loc:
        if isinstance(p, int):
            parts.append(f"[{p}]")
        elif p in _UNION_TAGS or str(p).startswith(("function-", "tagged-union")):
            continue
        else:
            parts.append(("." if parts else "") + str(p))
    return "".join(parts)


def _lookup(data: Any, loc: tuple[Any, ...]) -> tuple[bool, Any]:
    for p in loc:
        if isinstance(data, dict) and p not in data and p in _UNION_TAGS:
            continue
        try:
            data = data[p]
        except (KeyError, IndexError, TypeError):
            return False, None
    return True, data


def _known_keys(model: type[BaseModel], loc: tuple[Any, ...]) -> list[str]:
    for p in loc[:-1]:
        if isinstance(p, int):
            continue
        field = model.model_fields.get(str(p))
        ann = getattr(field, "annotation", None)
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return []
        model = ann
    return sorted(model.model_fields)


def describe_errors(err: ValidationError, data: dict, source: str, model: type[BaseModel]) -> str:
    """One line per bad value: where, what it is, and the rule it breaks."""
    lines = []
    for e in err.errors():
        loc = tuple(e["loc"])
        key = _key(loc)
        msg = e["msg"].removeprefix("Value error, ")
        if not key:  # a rule across several keys: its message names them
            lines.append(f"{source}: {msg}")
        elif e["type"] == "extra_forbidden":
            known = _known_keys(model, loc)
            close = difflib.get_close_matches(str(loc[-1]), known, n=1)
            hint = f"; did you mean '{close[0]}'?" if close else (f"; known keys: {', '.join(known)}" if known else "")
            lines.append(f"{source}: unknown key '{key}'{hint}")
        elif e["type"] == "missing":
            lines.append(f"{source}: missing key '{key}'")
        else:
            found, value = _lookup(data, loc)
            shown = f" = {value!r}" if found and not isinstance(value, dict) else ""
            lines.append(f"{source}: {key}{shown}: {msg}")
    return "\n".join(lines)
