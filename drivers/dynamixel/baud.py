"""The MX-64's Baud Rate register: its codes and the rates they give (e-manual), both firmwares.

Protocol 2.0 (MX-64(2.0), register 8) has a table of eight; Protocol 1.0 (MX-64T,
register 4) runs at 2 Mbps / (value + 1), with three extra codes above 249.
"""

from __future__ import annotations

P2_BAUD = {0: 9600, 1: 57600, 2: 115200, 3: 1_000_000, 4: 2_000_000, 5: 3_000_000, 6: 4_000_000, 7: 4_500_000}
P1_BAUD_EXTRA = {250: 2_250_000, 251: 2_500_000, 252: 3_000_000}


def baud_bps(protocol: int, code: int) -> int:
    if protocol == 2:
        return P2_BAUD[code]
    return P1_BAUD_EXTRA.get(code, round(2_000_000 / (code + 1)))


def baud_matches(a_bps: float, b_bps: float) -> bool:
    """Whether two UARTs at these rates understand each other (a few % of mismatch is fine,
    as P1's 57,143 bps against a host's 57,600)."""
    return abs(a_bps - b_bps) <= BAUD_TOLERANCE * b_bps


BAUD_TOLERANCE = 0.03


def baud_code(protocol: int, bps: int) -> int:
    """The Baud Rate value closest to bps; ValueError if none is within tolerance."""
    codes = P2_BAUD if protocol == 2 else {c: baud_bps(1, c) for c in range(253)}
    code = min(codes, key=lambda c: abs(codes[c] - bps))
    if not baud_matches(codes[code], bps):
        raise ValueError(f"no Protocol {protocol} MX-64 Baud Rate value gives {bps} bps")
    return code


