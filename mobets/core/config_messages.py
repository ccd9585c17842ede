"""Validation errors as the one-line messages a user reads: key, value, rule, and a
did-you-mean for an unknown key."""

from __future__ import annotations

import difflib
import typing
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


def _tuple_length(model: type[BaseModel], loc: tuple[Any, ...]) -> int | None:
    """How many items the fixed-length tuple at loc (a field's path) takes, if it is one."""
    for i, p in enumerate(loc):
        field = model.model_fields.get(str(p))
        ann = getattr(field, "annotation", None)
        if i == len(loc) - 1:
            args = typing.get_args(ann)
            return len(args) if typing.get_origin(ann) is tuple and args and Ellipsis not in args else None
        if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
            return None
        model = ann
    return None


def _override_for(key: str, overrides: dict[str, str]) -> str | None:
    """The `--set` that an error at key is about: that key, or a value inside the table."""
    for target, assignment in overrides.items():
        if key == target or target.startswith((key + ".", key + "[")) or key.startswith((target + ".", target + "[")):
            return assignment
    return None


def describe_errors(err: ValidationError, data: dict, source: str, model: type[BaseModel],
                    overrides: dict[str, str] | None = None) -> str:
    """One line per bad value: where (the file, or the `--set` that put it there), what it
    is, and the rule it breaks."""
    return "\n".join(_describe(e, data, source, model, overrides or {}) for e in err.errors())


def _describe(e: dict, data: dict, source: str, model: type[BaseModel], overrides: dict[str, str]) -> str:
    loc = tuple(e["loc"])
    key = _key(loc)
    msg = e["msg"].removeprefix("Value error, ")
    if not key:  # a rule across several keys: its message names them
        mentioned = [a for k, a in overrides.items() if k.rpartition(".")[2] in msg]
        return f"{source}{''.join(f' with --set {a}' for a in mentioned)}: {msg}"
    # A value a `--set` put there is the user's typing, not the file's: say so.
    where = "--set" if _override_for(key, overrides) is not None else source
    if e["type"] == "extra_forbidden":
        known = _known_keys(model, loc)
        close = difflib.get_close_matches(str(loc[-1]), known, n=1)
        hint = f"; did you mean '{close[0]}'?" if close else (f"; known keys: {', '.join(known)}" if known else "")
        return f"{where}: unknown key '{key}'{hint}"
    if e["type"] == "missing" and isinstance(loc[-1], int):  # a fixed-length list too short
        loc, key = loc[:-1], _key(loc[:-1])
        n = _tuple_length(model, tuple(p for p in loc if not isinstance(p, int)))
        found, value = _lookup(data, loc)
        got = f", got {len(value)}" if found and isinstance(value, (list, tuple)) else ""
        msg = (f"needs exactly {n} items" if n is not None else "too few items") + got
    elif e["type"] == "missing":
        return f"{where}: missing key '{key}'"
    found, value = _lookup(data, loc)
    shown = f" = {value!r}" if found and not isinstance(value, dict) else ""
    return f"{where}: {key}{shown}: {msg}"
