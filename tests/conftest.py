"""Shared, expensive-to-build objects: the configuration, the models, the reference."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest

# Rerun's anonymous analytics start in its own processes (a viewer, the `rerun` CLI)
# unless CI is set; FORCE_RERUN_ANALYTICS would override even that. Every process the
# tests start inherits this environment.
os.environ.setdefault("CI", "1")
os.environ.pop("FORCE_RERUN_ANALYTICS", None)
# A run's figures take seconds to draw, and the suite makes about fifty runs: the tests of
# the figures ask for them (--figures, which the variable does not override).
os.environ.setdefault("MOBETS_FIGURES", "0")
# The references the runs build are kept for this session's processes alone: a test never
# reads one that another checkout or an earlier session left (mobets.reference_cache).
# The session that makes the folder removes it when it ends (a machine that runs the suite
# all day would otherwise keep one per session).
if "MOBETS_CACHE_DIR" not in os.environ:
    os.environ["MOBETS_CACHE_DIR"] = tempfile.mkdtemp(prefix="mobets-cache-")
    atexit.register(shutil.rmtree, os.environ["MOBETS_CACHE_DIR"], True)

from mobets.core.config import load_config
from mobets.core.scenario import load_scenario, scenario_path
from mobets.core.model import nominal_robot, true_robot
from mobets.core.model.dynamics import ReducedDynamics
from mobets.core.model.kinematics import Kinematics
from mobets.core.reference import build_reference


@pytest.fixture(scope="session")
def cfg():
    return load_config()


@pytest.fixture(scope="session")
def scenario(cfg):
    return load_scenario(scenario_path(cfg))


@pytest.fixture(scope="session")
def robot(cfg):
    return nominal_robot(cfg)


@pytest.fixture(scope="session")
def true_model(cfg, scenario):
    return true_robot(cfg, scenario)


@pytest.fixture()
def dynamics(robot):
    return ReducedDynamics(robot)


@pytest.fixture()
def kinematics(robot):
    return Kinematics(robot)


@pytest.fixture(scope="session")
def reference(cfg, robot):
    return build_reference(cfg, robot)
