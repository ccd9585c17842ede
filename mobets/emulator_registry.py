"""Where a running `mobets emulate` says which ports it serves, so `mobets ports` lists it.

One small JSON file per emulator process in a folder of the user's own (the runtime dir,
else the temp dir), written when its ports are up and removed when it stops; a file whose
process is gone (a SIGKILLed emulator) is stale and is removed by whoever finds it.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path


def registry_dir() -> Path:
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    base = Path(runtime) if runtime and os.path.isdir(runtime) else Path(tempfile.gettempdir()) / f"mobets-{os.getuid()}"
    return base / "mobets-emulators"


@dataclass(frozen=True)
class RunningEmulator:
    pid: int
    dynamixel: str  # the servos' pty
    can: str  # the wheel boards' SLCAN pty
    protocol: int
    link: str
    lockstep: bool

    @property
    def can_spec(self) -> str:
        return f"slcan:{self.can}"


def register(emulator: RunningEmulator, folder: Path | None = None) -> Path:
    folder = folder or registry_dir()
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = folder / f"{emulator.pid}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(asdict(emulator)) + "\n")
    tmp.replace(path)  # whole or not at all: a reader never sees half a file
    return path


def unregister(pid: int, folder: Path | None = None) -> None:
    (folder or registry_dir()).joinpath(f"{pid}.json").unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process with that pid: not ours, but alive
        return True
    return True


def running_emulators(folder: Path | None = None) -> list[RunningEmulator]:
    """The emulators serving now, oldest pid first; stale entries are removed."""
    folder = folder or registry_dir()
    found = []
    for path in sorted(folder.glob("*.json")) if folder.is_dir() else []:
        try:
            emulator = RunningEmulator(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError):
            continue  # being written, or not ours
        if _alive(emulator.pid) and Path(emulator.dynamixel).exists():
            found.append(emulator)
        else:
            path.unlink(missing_ok=True)
    return sorted(found, key=lambda e: e.pid)
