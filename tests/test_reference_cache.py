"""The reference kept between runs: the same arrays as a fresh build, a new key for any
change it depends on, and a bad file rebuilt rather than trusted."""

from __future__ import annotations

import numpy as np
import pytest

from mobets import reference_cache
from mobets.core.config import ConfigError, load_config
from mobets.core.model import nominal_robot
from mobets.core.reference import build_reference


@pytest.fixture
def disk(tmp_path, monkeypatch):
    monkeypatch.setenv("MOBETS_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(reference_cache, "_MEMORY", {})
    return tmp_path


def _short(overrides=()):
    return load_config(overrides=("trajectory.duration_s=0.5", *overrides))


def test_a_kept_reference_is_the_one_a_fresh_build_gives(disk, robot):
    cfg = _short()
    first = reference_cache.cached_reference(cfg, robot, 0.5)
    assert len(list(disk.glob("reference-*.npz"))) == 1
    reference_cache._MEMORY.clear()  # a new process: from the disk
    again = reference_cache.cached_reference(cfg, robot, 0.5)
    fresh = build_reference(cfg, robot, horizon_s=0.5)
    assert again is not first
    for name in ("t", "x", "xd", "xdd"):
        np.testing.assert_array_equal(getattr(again, name), getattr(fresh, name))


@pytest.mark.parametrize("change", ["trajectory.end=[5.0, 0.0, 0.42, 0.0]", "robot.arm.nominal_posture_rad=[0.0, 0.7, -0.9]"])
def test_what_the_reference_depends_on_is_in_its_key(change):
    assert reference_cache.reference_key(_short(), 0.5) != reference_cache.reference_key(_short((change,)), 0.5)
    assert reference_cache.reference_key(_short(), 0.5) != reference_cache.reference_key(_short(), 2.0)


def test_a_cut_file_is_built_again(disk, robot):
    cfg = _short()
    reference_cache.cached_reference(cfg, robot, 0.5)
    (f,) = disk.glob("reference-*.npz")
    f.write_bytes(f.read_bytes()[:100])
    reference_cache._MEMORY.clear()
    ref = reference_cache.cached_reference(cfg, robot, 0.5)
    np.testing.assert_array_equal(ref.x, build_reference(cfg, robot, horizon_s=0.5).x)


def test_an_unreachable_path_is_still_an_error_every_time(disk, robot):
    cfg = _short(("robot.arm.upper_limits_rad=[2.6, 0.81, 2.6]",))  # the path lifts joint 2 past it
    for _ in range(2):
        with pytest.raises(ConfigError):
            reference_cache.cached_reference(cfg, nominal_robot(cfg), 0.5)
    assert not list(disk.glob("reference-*.npz"))


def test_off_keeps_nothing_on_disk(tmp_path, monkeypatch, robot):
    monkeypatch.setenv("MOBETS_CACHE_DIR", "off")
    monkeypatch.setattr(reference_cache, "_MEMORY", {})
    monkeypatch.chdir(tmp_path)
    reference_cache.cached_reference(_short(), robot, 0.5)
    assert reference_cache.cache_dir() is None and not list(tmp_path.iterdir())
