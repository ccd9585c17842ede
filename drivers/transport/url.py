"""Transport URLs: which link to open, as one string a config file can hold.

    serial:///dev/ttyUSB0[?opts]     or the bare path /dev/ttyUSB0
    pty:///dev/pts/3[?opts]
    xbee:///dev/ttyUSB0?mode=transparent|api[&remote=0013A20012345678][&escaped=1]...
    null://<name>                    (an in-process null modem: drivers.transport.null_modem)
    spy://<inner url>[&file=PATH]     (also tap://, the name under which pyserial sees it)

The query belongs to the whole URL, so a wrapper (spy) takes its own keys from it and
hands the rest on to the URL it wraps.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from urllib.parse import parse_qsl, urlencode

from mobets.drivers.transport.errors import InvalidTransportUrl


@dataclass(frozen=True)
class TransportUrl:
    scheme: str
    path: str
    options: tuple[tuple[str, str], ...] = ()
    text: str = ""

    def option(self, key: str, default: str | None = None) -> str | None:
        return dict(self.options).get(key, default)

    def check_options(self, known: frozenset[str] | set[str]) -> None:
        unknown = sorted(k for k, _ in self.options if k not in known)
        if unknown:
            raise InvalidTransportUrl(
                self.text, f"unknown option {unknown[0]!r} for {self.scheme}://; known: {', '.join(sorted(known))}"
            )

    def without(self, keys: set[str]) -> TransportUrl:
        return replace(self, options=tuple((k, v) for k, v in self.options if k not in keys))

    def inner(self) -> str:
        """For a wrapper (spy://<inner>): the wrapped URL with the options left to it."""
        return f"{self.path}?{urlencode(self.options)}" if self.options else self.path


def parse_url(url: str) -> TransportUrl:
    if not isinstance(url, str) or not url:
        raise InvalidTransportUrl(str(url), "a transport URL must be a non-empty string")
    scheme, sep, rest = url.partition("://")
    if not sep:
        scheme, rest = "serial", url  # a bare device path, as pyserial takes it
    scheme = scheme.lower()
    if not scheme.isidentifier():
        raise InvalidTransportUrl(url, f"{scheme!r} is not a URL scheme")
    # The first '?' after an inner 'scheme://' still starts the (shared) query.
    path, _, query = rest.partition("?")
    if not path:
        raise InvalidTransportUrl(url, "the URL names no device path")
    pairs = parse_qsl(query, keep_blank_values=True)
    keys = [k for k, _ in pairs]
    dup = next((k for k in keys if keys.count(k) > 1), None)
    if dup is not None:
        raise InvalidTransportUrl(url, f"option {dup!r} is given twice")
    return TransportUrl(scheme, path, tuple(pairs), url)


def flag(url: TransportUrl, key: str, default: bool) -> bool:
    value = url.option(key)
    if value is None:
        return default
    if value.lower() in ("1", "true", "yes", "on"):
        return True
    if value.lower() in ("0", "false", "no", "off"):
        return False
    raise InvalidTransportUrl(url.text, f"option {key}={value!r} must be 0 or 1")


def number(url: TransportUrl, key: str, default: float | None, *, minimum: float = 0.0) -> float | None:
    value = url.option(key)
    if value is None:
        return default
    try:
        x = float(value)
    except ValueError:
        raise InvalidTransportUrl(url.text, f"option {key}={value!r} must be a number") from None
    if not x >= minimum:
        raise InvalidTransportUrl(url.text, f"option {key}={value!r} must be at least {minimum:g}")
    return x
