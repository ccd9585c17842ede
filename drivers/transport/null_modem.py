"""An in-process link: a null modem to a device-side endpoint, with a fault manipulator.

    modem = NullModem(endpoint, manipulator=drop_every(5, "rx"))
    port = TransportPortHandler.from_url(modem.url, 1_000_000, 2.0)   # null://<name>

pymodbus tests its clients against servers over a null modem in the same process; this is
ours. The endpoint is any device side that answers bytes with (time, bytes) pairs, as a
PtyLink's does (`receive(data, now)`, and `tick(now)` for output nobody asked for), so the
emulated servos and wheel boards serve it unchanged, and the real dynamixel-sdk and
python-can (through pyserial's URL handlers) drive it. A write hands the bytes to the
endpoint at once, on the caller's thread; a read returns the replies whose time has come,
waiting for the next one within its timeout. No pty and no thread: a test's failure is the
code's, not the scheduler's.

The manipulator sees every chunk each way, ("tx", host to device; "rx", device to host),
and returns what goes on (b"" drops it), so a test can lose, corrupt or cut a packet
exactly where it means to.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable, Iterable
from typing import Protocol

from mobets.drivers.transport.base import Transport
from mobets.drivers.transport.errors import PortNotFound
from mobets.drivers.transport.url import TransportUrl

Output = list[tuple[float, bytes]]
Manipulator = Callable[[str, bytes], bytes]  # (direction "tx" | "rx", chunk) -> what goes on
TICK_INTERVAL_S = 0.005  # as PtyLink polls its endpoint's timers

_MODEMS: dict[str, NullModem] = {}
_NAMES = itertools.count(1)
_LOCK = threading.Lock()


class Endpoint(Protocol):
    def receive(self, data: bytes, now: float) -> Output: ...

    def tick(self, now: float) -> Output: ...


def passthrough(direction: str, chunk: bytes) -> bytes:
    return chunk


class NullModem:
    """The device side's socket: registered under a name while open, so that a URL
    (null://<name>) reaches it from anything that opens ports by URL."""

    def __init__(self, endpoint: Endpoint, manipulator: Manipulator = passthrough, name: str | None = None):
        self.endpoint, self.manipulator = endpoint, manipulator
        with _LOCK:
            self.name = name or f"modem{next(_NAMES)}"
            if self.name in _MODEMS:
                raise ValueError(f"a null modem named {self.name!r} is already open")
            _MODEMS[self.name] = self
        self._pending: list[tuple[float, bytes]] = []  # (when, bytes) in time order
        self._next_tick = 0.0
        self.lock = threading.Lock()  # one packet at a time, as a wire carries them

    @property
    def url(self) -> str:
        return f"null://{self.name}"

    def close(self) -> None:
        with _LOCK:
            _MODEMS.pop(self.name, None)

    def __enter__(self) -> NullModem:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what the host's transport calls ------------------------------------------------------
    def send(self, data: bytes, now: float) -> None:
        chunk = self.manipulator("tx", data)
        if chunk:
            self._queue(self.endpoint.receive(chunk, now))

    def poll(self, now: float) -> None:
        if now >= self._next_tick:
            self._queue(self.endpoint.tick(now))
            self._next_tick = now + TICK_INTERVAL_S

    def take(self, n: int, now: float) -> bytes:
        """Up to n bytes of the replies due by now."""
        out = bytearray()
        while self._pending and self._pending[0][0] <= now and len(out) < n:
            when, data = self._pending.pop(0)
            room = n - len(out)
            out += data[:room]
            if len(data) > room:
                self._pending.insert(0, (when, data[room:]))
        return bytes(out)

    def due(self, now: float) -> int:
        return sum(len(d) for w, d in self._pending if w <= now)

    def next_due(self) -> float | None:
        return self._pending[0][0] if self._pending else None

    def drop_due(self, now: float) -> None:
        """What has arrived is dropped; what is still on its way is not (a UART's flush)."""
        self._pending = [p for p in self._pending if p[0] > now]

    def _queue(self, output: Iterable[tuple[float, bytes]]) -> None:
        for when, data in output:
            chunk = self.manipulator("rx", data) if data else b""
            if chunk:
                self._pending.append((when, chunk))
        self._pending.sort(key=lambda p: p[0])  # stable: equal times keep their order


def modem_named(name: str, url: str) -> NullModem:
    try:
        return _MODEMS[name]
    except KeyError:
        raise PortNotFound(url, f"no null modem named {name!r} is open in this process") from None


class NullModemTransport(Transport):
    """The host's side of a NullModem: a Transport like any other, found by URL."""

    def __init__(self, url: str, baud: int, modem_name: str):
        super().__init__(url, baud, latency_s=0.0)
        self._name = modem_name
        self._modem: NullModem | None = None

    @classmethod
    def from_url(cls, url: TransportUrl, baud: int) -> NullModemTransport:
        url.check_options(frozenset())
        return cls(url.text, baud, url.path)

    def _open(self) -> None:
        self._modem = modem_named(self._name, self.url)

    def _close(self) -> None:
        self._modem = None

    def _write(self, data: bytes) -> int:
        with self._modem.lock:
            self._modem.send(data, time.monotonic())
        return len(data)

    def _read(self, n: int, timeout: float | None) -> bytes:
        modem = self._modem
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            now = time.monotonic()
            with modem.lock:
                modem.poll(now)
                got = modem.take(n, now)
                next_due = modem.next_due()
            if got or (deadline is not None and now >= deadline):
                return got
            # Sleep to the next reply's time, or the endpoint's next timer, within the timeout.
            wake = min(x for x in (next_due, now + TICK_INTERVAL_S, deadline) if x is not None)
            time.sleep(max(0.0, wake - now))

    def _in_waiting(self) -> int:
        now = time.monotonic()
        with self._modem.lock:
            self._modem.poll(now)
            return self._modem.due(now)

    def _reset_input(self) -> None:
        now = time.monotonic()
        with self._modem.lock:
            self._modem.drop_due(now)

    def _set_baud(self, baud: int) -> None:
        pass  # the endpoint models its own wire time

    def _estimate_latency_s(self) -> float:
        return 0.0
