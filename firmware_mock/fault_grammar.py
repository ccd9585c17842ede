"""The `--fault` grammar: its kinds, keys and help text, defined once and import-light, so
that the command line's help can show it without loading the emulator (faults.py parses)."""

from __future__ import annotations

BUS_KINDS = ("drop", "corrupt", "delay", "noise")
DEVICE_KINDS = ("silent", "hwerror")
PHYSICS_KINDS = ("stall",)
BUSES = ("dynamixel", "can")
SIDES = ("right", "left")  # the boards in [can] nodes order
SERVO_ERRORS = ("overload", "overheat", "voltage")
BOARD_ERRORS = ("overcurrent", "encoder", "undervoltage", "overtemperature")

EXAMPLES = ("drop:bus=dynamixel,p=0.1", "delay:bus=can,ms=5", "silent:id=2,from=4",
            "hwerror:board=left,at=1,kind=encoder", "stall:at=2,ms=50")


def _one_of(names: tuple[str, ...]) -> str:
    return " | ".join(names)  # spaced: the help wraps at spaces, never inside a name


FAULT_HELP = (
    f"KIND:key=value,... (repeatable). A bus: {_one_of(BUS_KINDS)} with bus={_one_of(BUSES)}, p=P (the "
    "probability, per reply; noise: per byte), ms=MS (delay). A device: silent or hwerror with id=N (a servo; "
    f"kind={_one_of(SERVO_ERRORS)}) or board={_one_of(SIDES)} (kind={_one_of(BOARD_ERRORS)}). The physics: "
    "stall with at=S, ms=MS (real time). Any of them in a window from=S, to=S (or at=S), seconds of control. "
    f"E.g. {', '.join(EXAMPLES)}."
)
