"""The rigid-body model of Mob-ETS: description, pinocchio model, dynamics, kinematics."""

from __future__ import annotations

from mobets.core.config import MobetsConfig
from mobets.core.scenario import ScenarioConfig
from mobets.core.model.description import describe_robot
from mobets.core.model.multibody import MobileManipulator


def nominal_robot(cfg: MobetsConfig) -> MobileManipulator:
    """The model the controllers know."""
    return MobileManipulator(describe_robot(cfg.robot, cfg.actuators))


def true_robot(cfg: MobetsConfig, scenario: ScenarioConfig) -> MobileManipulator:
    """The robot a simulation integrates: the nominal one with the scenario's errors."""
    return MobileManipulator(
        describe_robot(cfg.robot, cfg.actuators, scenario.parameter_errors, scenario.payload.mass_kg, name="mob_ets_true")
    )
