"""The uncertainty scenario: how the "true robot" the emulator and `simulate` run differs
from the nominal model the controllers know (parameter errors, a payload, friction, and
disturbances), and where a configuration's scenario file is."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field

from mobets.core.config import DEFAULT_CONFIG, MobetsConfig
from mobets.core.schema import Frozen, NonNegative, Positive, Vec3, Vec5, read_toml, validate


class ParameterErrors(Frozen):
    """Multiplicative errors of the true robot against the nominal model (1.0 = exact)."""

    platform_mass_scale: Positive = 1.0
    platform_inertia_scale: Positive = 1.0
    link_mass_scale: Vec3 = (1.0, 1.0, 1.0)
    link_inertia_scale: Vec3 = (1.0, 1.0, 1.0)
    armature_scale: Vec5 = (1.0,) * 5


class PayloadConfig(Frozen):
    """A point mass held at the end effector, unknown to the controller."""

    mass_kg: NonNegative = 0.0


class FrictionConfig(Frozen):
    """tau_f = coulomb * tanh(theta_dot / velocity_scale) + viscous * theta_dot, per joint."""

    coulomb_nm: Vec5 = (0.0,) * 5
    viscous_nms_per_rad: Vec5 = (0.0,) * 5
    velocity_scale_rad_s: Positive = 0.01


class StepDisturbance(Frozen):
    kind: Literal["step"]
    amplitude_nm: Vec5
    start_s: NonNegative = 0.0
    stop_s: float = math.inf


class SineDisturbance(Frozen):
    kind: Literal["sine"]
    amplitude_nm: Vec5
    frequency_hz: Positive
    phase_rad: float = 0.0
    start_s: NonNegative = 0.0
    stop_s: float = math.inf


Disturbance = Annotated[StepDisturbance | SineDisturbance, Field(discriminator="kind")]


class ScenarioConfig(Frozen):
    name: str
    description: str = ""
    parameter_errors: ParameterErrors = ParameterErrors()
    payload: PayloadConfig = PayloadConfig()
    friction: FrictionConfig = FrictionConfig()
    disturbance: tuple[Disturbance, ...] = ()


def parse_scenario(data: dict, source: str = "scenario") -> ScenarioConfig:
    return validate(ScenarioConfig, data, source)


def scenario_path(cfg: MobetsConfig, config_path: str | Path | None = None) -> Path:
    base = Path(config_path).parent if config_path is not None else DEFAULT_CONFIG.parent
    return (base / cfg.simulation.scenario).resolve()


def load_scenario(path: str | Path) -> ScenarioConfig:
    path = Path(path)
    return parse_scenario(read_toml(path, "scenario file", "--scenario"), str(path))
