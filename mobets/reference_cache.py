"""The reference, built once per trajectory and kept: in this process, and on disk.

build_reference integrates the closed-loop IK over the whole path (about 40 000 calls of
the field for the 10 s path) before the first tick: 5 s of a run's start on a fast
machine, 20 s on a slow one, the same every time for the same trajectory. So it is kept,
keyed by everything it depends on: the trajectory, the robot's configuration, the horizon,
and the source of the code that computes it (a change there is a new key, never a stale
reference). On disk it lives in $MOBETS_CACHE_DIR, or the user's cache directory
(~/.cache/mobets); MOBETS_CACHE_DIR=off turns the disk cache off. A file that cannot be
read or written is rebuilt or skipped, never an error.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

import mobets.core.model as model_package
import mobets.core.reference as reference_module
from mobets.core.config import MobetsConfig
from mobets.core.model.multibody import MobileManipulator
from mobets.core.reference import Reference, build_reference, path_from_config

_MEMORY: dict[str, Reference] = {}


def cache_dir() -> Path | None:
    configured = os.environ.get("MOBETS_CACHE_DIR")
    if configured == "off":
        return None
    if configured:
        return Path(configured)
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "mobets"


def _code_digest() -> bytes:
    h = hashlib.sha256()
    files = [Path(reference_module.__file__), *sorted(Path(model_package.__file__).parent.glob("*.py"))]
    for f in files:
        h.update(f.read_bytes())
    return h.digest()


def reference_key(cfg: MobetsConfig, horizon_s: float | None) -> str:
    end = max(cfg.trajectory.duration_s, horizon_s or 0.0)
    h = hashlib.sha256(_code_digest())
    for part in (cfg.trajectory.model_dump_json(), cfg.robot.model_dump_json(), repr(float(end))):
        h.update(part.encode())
    return h.hexdigest()[:32]


def cached_reference(cfg: MobetsConfig, robot: MobileManipulator, horizon_s: float | None = None) -> Reference:
    """build_reference(cfg, robot, horizon_s), from memory or disk when it was built before."""
    key = reference_key(cfg, horizon_s)
    ref = _MEMORY.get(key)
    if ref is None:
        ref = _load(key, cfg)
    if ref is None:
        ref = build_reference(cfg, robot, horizon_s=horizon_s)  # a ConfigError is raised, not kept
        _store(key, ref)
    _MEMORY[key] = ref
    return ref


def _file(key: str) -> Path | None:
    d = cache_dir()
    return None if d is None else d / f"reference-{key}.npz"


def _load(key: str, cfg: MobetsConfig) -> Reference | None:
    f = _file(key)
    if f is None or not f.exists():
        return None
    try:
        with np.load(f) as z:
            return Reference(z["t"], z["x"], z["xd"], z["xdd"], path_from_config(cfg))
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):  # a cut or foreign file: built again
        return None


def _store(key: str, ref: Reference) -> None:
    f = _file(key)
    if f is None:
        return
    try:
        f.parent.mkdir(parents=True, exist_ok=True)
        # Written aside and renamed: a reader never sees half a file, two writers never mix.
        fd, tmp = tempfile.mkstemp(dir=f.parent, suffix=".npz.part")
        with os.fdopen(fd, "wb") as out:
            np.savez(out, t=ref.t, x=ref.x, xd=ref.xd, xdd=ref.xdd)
        os.replace(tmp, f)
    except OSError:
        pass  # no cache this time; the run does not depend on it
