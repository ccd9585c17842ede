"""Which Rerun viewer a run streams to (`--viewer`), and keeping Rerun's analytics quiet.

Nothing here imports rerun, so the command line can check `--viewer` before a run starts
without paying for the SDK's import.
"""

from __future__ import annotations

import importlib.util
import ipaddress
import os
import shutil
import socket
import sys
from collections.abc import MutableMapping
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlparse

VIEWER_MODES = ("spawn", "serve", "connect", "none")
_SCHEMES = ("rerun", "rerun+http", "rerun+https")
LOOPBACK = "127.0.0.1"
GRPC_PORT, WEB_PORT = 9876, 9090  # Rerun's defaults; serve moves on to a free port when taken


def quiet_analytics(environ: MutableMapping[str, str] = os.environ) -> bool:
    """Keep Rerun's anonymous analytics off under CI and pytest, for us and our children.

    re_analytics (rerun 0.41, crates/utils/re_analytics/src/native/pipeline.rs) starts no
    pipeline when the env var CI is set, unless FORCE_RERUN_ANALYTICS is truthy, which
    overrides everything. The viewer we spawn inherits this process's environment.
    """
    if "CI" not in environ and "PYTEST_CURRENT_TEST" not in environ and "pytest" not in sys.modules:
        return False
    environ.pop("FORCE_RERUN_ANALYTICS", None)
    environ.setdefault("CI", "1")
    return True


@dataclass(frozen=True)
class ViewerSpec:
    mode: str  # "spawn" | "serve" | "connect" | "none"
    url: str | None = None  # connect's gRPC URL; None: Rerun's default (rerun+http://127.0.0.1:9876/proxy)
    bind: str = LOOPBACK  # serve's interface: this machine alone unless the user opens it (serve=0.0.0.0)

    @property
    def open_to_the_network(self) -> bool:
        return self.mode == "serve" and not ipaddress.ip_address(self.bind).is_loopback


_FORMS = ("expected spawn, serve, serve=ADDRESS (the interface to listen on; 0.0.0.0 for every one), none, "
          "connect, connect=URL, connect URL, or a URL like rerun+http://HOST:PORT/proxy")


def _check_url(url: str, text: str) -> str:
    u = urlparse(url)
    try:
        u.port  # noqa: B018 - parses it: a port of letters, or past 65535, is refused here
    except ValueError:
        raise ValueError(f"viewer {text!r}: the port must be a number from 1 to 65535; {_FORMS}") from None
    if u.scheme not in _SCHEMES or not u.hostname or u.path != "/proxy":
        raise ValueError(f"viewer {text!r}: a viewer URL has scheme {', '.join(_SCHEMES)} and path /proxy; {_FORMS}")
    return url


def _check_address(address: str, text: str) -> str:
    try:
        return str(ipaddress.ip_address(address))
    except ValueError:
        raise ValueError(f"viewer {text!r}: serve= takes an IP address to listen on, such as 127.0.0.1 or "
                         f"0.0.0.0; {_FORMS}") from None


def parse_viewer(text: str) -> ViewerSpec:
    """spawn | serve | none | connect | connect=URL | connect URL | a bare rerun+http:// URL."""
    s = text.strip()
    if s.lower() in ("spawn", "serve", "none", "connect"):
        return ViewerSpec(s.lower())
    for sep in ("=", " "):
        head, found, rest = s.partition(sep)
        if found and head.strip().lower() == "connect" and rest.strip():
            return ViewerSpec("connect", _check_url(rest.strip(), text))
        if found and head.strip().lower() == "serve" and rest.strip():
            return ViewerSpec("serve", bind=_check_address(rest.strip(), text))
    if urlparse(s).scheme in _SCHEMES:
        return ViewerSpec("connect", _check_url(s, text))
    raise ValueError(f"viewer {text!r}: {_FORMS}")


def viewer_executable() -> str | None:
    """The rerun viewer binary: the one in the rerun-sdk wheel, else a `rerun` on PATH."""
    spec = importlib.util.find_spec("rerun_cli")
    if spec is not None and spec.origin:
        exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
        if exe.is_file():
            return str(exe)
    return shutil.which("rerun")


def has_display(environ: MutableMapping[str, str] | None = None) -> bool:
    env = os.environ if environ is None else environ
    return bool(env.get("DISPLAY") or env.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


def default_viewer(environ: MutableMapping[str, str] | None = None) -> ViewerSpec:
    """spawn for a user at a desk (a display and a viewer binary); none otherwise, and always under CI or pytest."""
    env = os.environ if environ is None else environ
    if "CI" in env or "PYTEST_CURRENT_TEST" in env:
        return ViewerSpec("none")
    return ViewerSpec("spawn") if has_display(env) and viewer_executable() is not None else ViewerSpec("none")


def free_port(preferred: int) -> int:
    for port in (preferred, 0):
        with socket.socket() as s:
            try:
                s.bind(("", port))
            except OSError:
                continue
            return s.getsockname()[1]
    raise OSError("no free TCP port")


def reachable(url: str, timeout_s: float = 2.0) -> None:
    u = urlparse(url)
    port = u.port or (443 if u.scheme in ("rerun", "rerun+https") else 80)
    try:
        with socket.create_connection((u.hostname, port), timeout=timeout_s):
            pass
    except OSError as e:
        raise ConnectionError(f"no viewer listening at {url} ({e.strerror or e})") from e
