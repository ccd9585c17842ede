"""The line speed a host set on its end of a pty, read from the emulator's end.

A pty has no wire, but the two ends share one termios: the rate a host's pyserial asked
for (a standard Bxxx or any rate through BOTHER) is there to read from the master. Linux'
TCGETS2 gives it exactly (4.5 Mbps too); elsewhere the Bxxx code of tcgetattr does. The
emulated servos hear only at their own Baud Rate (bus.py), so a host at the wrong rate
hears nothing, as on a real bus.
"""

from __future__ import annotations

import array
import fcntl
import sys
import termios

TCGETS2 = 0x802C542A  # _IOR('T', 0x2A, struct termios2), x86 and arm
_SPEED_AT = 9  # c_ispeed's index in struct termios2 as 32-bit words: 4 flags, then c_line and 19 c_cc, padded
_CODES = {getattr(termios, f"B{b}"): b for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000,
                                                  921600, 1000000, 1152000, 2000000, 2500000, 3000000, 3500000,
                                                  4000000) if hasattr(termios, f"B{b}")}


def line_speed(fd: int) -> int | None:
    """The pty's input rate in bit/s, or None if it cannot be told."""
    if sys.platform == "linux":
        words = array.array("I", [0] * 16)
        try:
            fcntl.ioctl(fd, TCGETS2, words, True)
            return int(words[_SPEED_AT]) or None
        except OSError:
            pass
    try:
        return _CODES.get(termios.tcgetattr(fd)[4])
    except termios.error:
        return None
