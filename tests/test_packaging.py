"""The installed mobets: every package in the wheel, its names under `mobets`, its default
configuration inside it, and a run from outside the source tree.

pyproject lists the packages by hand (package-dir maps drivers/, firmware_mock/ and
configs/ under `mobets`); a folder left off that list would be missing from an install
and nowhere else. The wheel test builds the wheel, installs it with no dependencies into
a folder of its own (the dependencies come from this environment), and runs `mobets run
--emulate --lockstep --duration 1` from a directory that is not the repository.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]


def folder_of(package: str) -> Path:
    """Where package-dir puts a package's files in the repository."""
    mapping = PYPROJECT["package-dir"]
    parts = package.split(".")
    for k in range(len(parts), 0, -1):
        head = ".".join(parts[:k])
        if head in mapping:
            return ROOT / mapping[head] / Path(*parts[k:])
    raise AssertionError(f"{package}: no package-dir entry covers it")


def test_every_python_folder_is_a_listed_package():
    listed = {folder_of(p).resolve() for p in PYPROJECT["packages"]}
    folders = {init.parent.resolve() for top in ("mobets", "drivers", "firmware_mock") for init in (ROOT / top).rglob("__init__.py")}
    assert folders - listed == set()
    assert all(folder.is_dir() for folder in listed)


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """Built from a copy of what the wheel is made of, so that setuptools' build/ folder
    lands there and not in the repository."""
    source, out = tmp_path_factory.mktemp("source"), tmp_path_factory.mktemp("wheel")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for folder in set(PYPROJECT["package-dir"].values()):
        shutil.copytree(ROOT / folder, source / folder, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(out), str(source)],
                   check=True, capture_output=True, text=True, timeout=600)
    return next(out.glob("mobets-*.whl"))


def test_the_wheel_installs_under_mobets_alone_with_its_configuration(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names if not n.split("/")[0].endswith(".dist-info")}
    assert tops == {"mobets"}  # no top-level `drivers` or `firmware_mock` in site-packages
    assert {"mobets/configs/mobets.toml", "mobets/configs/scenarios/default.toml"} <= set(names)


def test_an_installed_wheel_runs_outside_the_source_tree(wheel, tmp_path):
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site), str(wheel)],
                   check=True, capture_output=True, text=True, timeout=300)
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run([sys.executable, "-c", "import mobets, mobets.core.config as c; print(mobets.__file__); "
                            "print(c.DEFAULT_CONFIG)"], cwd=work, env=env, capture_output=True, text=True, check=True)
    package, config = where.stdout.split()
    assert Path(package).is_relative_to(site) and Path(config).is_relative_to(site)
    run = subprocess.run([sys.executable, "-c", "from mobets.cli import console_main; console_main()", "run", "--emulate", "--lockstep",
                          "--duration", "1", "--out", str(work / "run")],
                         cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    metrics = json.loads((work / "run" / "metrics.json").read_text())
    assert metrics["exit"] == "completed"
