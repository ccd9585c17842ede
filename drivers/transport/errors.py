"""The ways a link can fail, as types a caller can catch, each with a one-line fix.

python-can's exception tree is the model: one base (TransportError) and a subclass per
cause that a person fixes differently. The OS reports these causes as errno values buried
in pyserial's SerialException; `port_error` is the one place that translates them.

TransportError is itself a SerialException (so an OSError), so code that reaches our links
through serial.serial_for_url and catches pyserial's error still catches ours.
"""

from __future__ import annotations

import errno as _errno

from serial import SerialException


class TransportError(SerialException):
    """A link that cannot be opened or used. str() is one line: the port and the fix."""

    def __init__(self, port: str, message: str, errno: int | None = None):
        super().__init__(f"{port}: {message}")
        self.port = port
        self.errno = errno


class InvalidTransportUrl(TransportError, ValueError):
    """A transport URL with an unknown scheme, a missing part or a bad option."""


class PortNotFound(TransportError):
    pass


class PortBusy(TransportError):
    pass


class PortPermissionDenied(TransportError):
    pass


class PortDisconnected(TransportError):
    """The device went away while open (USB unplugged, the pty's other end closed)."""


class WriteStalled(TransportError):
    """The device took no more bytes for the whole write timeout (its buffer stayed full)."""


class TransportClosed(TransportError):
    """Read or write on a transport that is not open."""


class XBeeDeliveryError(TransportError):
    """An XBee reported (0x8B Transmit Status) that a frame did not reach the remote."""

    def __init__(self, port: str, remote: str, frame_id: int, status: int, description: str):
        super().__init__(
            port,
            f"delivery to {remote} failed (frame {frame_id}): {description} (status 0x{status:02X}); "
            "check that the remote radio is powered, joined (ATAI = 0) and that the address is right",
        )
        self.remote = remote
        self.frame_id = frame_id
        self.status = status
        self.description = description


_NOT_FOUND = {_errno.ENOENT, _errno.ENODEV, _errno.ENXIO}
_BUSY = {_errno.EBUSY, _errno.EAGAIN, _errno.EWOULDBLOCK}
_DENIED = {_errno.EACCES, _errno.EPERM}


def port_error(port: str, err: BaseException) -> TransportError | None:
    """The typed error for an OS failure on port, or None when it is none of the known causes.

    pyserial wraps the OSError in a SerialException that keeps `errno` (open, and the
    exclusive flock, which fails with EWOULDBLOCK when another process holds the lock).
    """
    code = getattr(err, "errno", None)
    if code in _NOT_FOUND:
        return PortNotFound(
            port, "no such serial port; is the adapter plugged in? (list ports with `ls /dev/serial/by-id/`)", code
        )
    if code in _BUSY:
        return PortBusy(
            port, f"port is busy: another program has it open; find it with `fuser -v {port}` and close it", code
        )
    if code in _DENIED:
        return PortPermissionDenied(
            port,
            "permission denied; add yourself to the dialout group "
            "(`sudo usermod -aG dialout $USER`, then log out and back in)",
            code,
        )
    return None
