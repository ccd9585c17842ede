"""What every configuration file's schema is built of: frozen, strict models, the checked
field types, and reading a TOML file into one with a message that names the key."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

from mobets.core.config_messages import describe_errors
from mobets.core.errors import ConfigError

N_JOINTS = 5  # theta = [theta_R, theta_L, theta_1, theta_2, theta_3]


class Frozen(BaseModel):
    # Strict: TOML has its own types, and `true` or "500" is not a rate. Lists arrive as
    # tuples (see as_tuples), so strictness costs nothing there.
    model_config = ConfigDict(frozen=True, extra="forbid", strict=True)


def _vector(n: int):
    def check(v: tuple[float, ...]) -> tuple[float, ...]:
        if len(v) != n:
            raise ValueError(f"needs exactly {n} numbers, got {len(v)}")
        if not all(math.isfinite(x) for x in v):
            raise ValueError("must be finite numbers")
        return v

    return AfterValidator(check)


Vec3 = Annotated[tuple[float, ...], _vector(3)]
Vec4 = Annotated[tuple[float, ...], _vector(4)]
Vec5 = Annotated[tuple[float, ...], _vector(5)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]
Length = Annotated[float, Field(gt=0, le=5.0, allow_inf_nan=False)]  # metres; 5 m catches mm
Offset = Annotated[float, Field(ge=-5.0, le=5.0, allow_inf_nan=False)]
Mass = Annotated[float, Field(gt=0, le=500.0, allow_inf_nan=False)]


def per_joint(value: float | tuple[float, ...], n: int = N_JOINTS) -> tuple[float, ...]:
    """A gain given once applies to every joint (the paper's diag(k, ..., k))."""
    if isinstance(value, (int, float)):
        return (float(value),) * n
    return tuple(float(x) for x in value)


def read_toml(path: Path, what: str = "configuration file", option: str = "--config") -> dict:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such {what} (pass {option} PATH)") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a {what} (pass {option} PATH)") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None


def as_tuples(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: as_tuples(v) for k, v in x.items()}
    if isinstance(x, list):
        return tuple(as_tuples(v) for v in x)
    return x


def validate(model: type[Frozen], data: dict, source: str, overrides: dict[str, str] | None = None):
    try:
        return model.model_validate(as_tuples(data))
    except ValidationError as e:
        raise ConfigError(describe_errors(e, data, source, model, overrides)) from None
