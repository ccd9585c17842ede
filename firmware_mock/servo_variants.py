"""`--servo id=N,...`: a servo on the emulated bus that differs from the configuration.

A lab's bus is rarely the configuration's: a servo with another ID or baud, another model,
an old firmware, a spare on the same cable, a low supply. `--servo` puts one on the
emulated bus, so that `scan`, `check` and `setup` can be tested against what they exist to
find. An ID the configuration has changes that servo; any other ID adds a servo that sits
on the bus and answers, with no joint behind it.

    --servo id=4                      a spare MX-64 with ID 4 on the bus
    --servo id=2,model=29             servo 2 reports model 29 (an MX-28)
    --servo id=1,voltage=9.5          servo 1 measures a 9.5 V supply
    --servo id=3,baud=57600           servo 3 listens at 57600 bps (its factory rate)
    --servo id=3,firmware=38          servo 3 runs firmware version 38
"""

from __future__ import annotations

from dataclasses import dataclass

from mobets.core.config import ConfigError

KEYS = ("id", "model", "firmware", "voltage", "baud")
SERVO_HELP = ("id=N[,model=M][,firmware=F][,voltage=V][,baud=B] (repeatable): a servo that differs from the "
              "configuration (an ID it has) or one more on the bus (any other ID), e.g. id=4 or id=2,model=29.")


class ServoSpecError(ConfigError):
    """A --servo value that cannot be used; the message says what form it takes."""


@dataclass(frozen=True)
class ServoVariant:
    id: int
    model: int | None = None
    firmware: int | None = None
    voltage_v: float | None = None
    baud: int | None = None


def parse_servo(spec: str) -> ServoVariant:
    values: dict[str, str] = {}
    for item in filter(None, (x.strip() for x in spec.split(","))):
        key, eq, value = item.partition("=")
        if not eq or key.strip() not in KEYS:
            raise ServoSpecError(f"--servo {spec!r}: '{item}' is not one of {', '.join(k + '=' for k in KEYS)}")
        values[key.strip()] = value.strip()
    if "id" not in values:
        raise ServoSpecError(f"--servo {spec!r}: give the servo's id=N")
    try:
        variant = ServoVariant(id=int(values["id"]),
                               model=int(values["model"]) if "model" in values else None,
                               firmware=int(values["firmware"]) if "firmware" in values else None,
                               voltage_v=float(values["voltage"]) if "voltage" in values else None,
                               baud=int(values["baud"]) if "baud" in values else None)
    except ValueError:
        raise ServoSpecError(f"--servo {spec!r}: id, model, firmware and baud take whole numbers, voltage volts") from None
    if not 0 <= variant.id <= 252:
        raise ServoSpecError(f"--servo {spec!r}: id is 0..252")
    if variant.model is not None and not 0 <= variant.model <= 0xFFFF:
        raise ServoSpecError(f"--servo {spec!r}: model is a 16-bit model number")
    if variant.firmware is not None and not 0 <= variant.firmware <= 0xFF:
        raise ServoSpecError(f"--servo {spec!r}: firmware is 0..255")
    if variant.voltage_v is not None and not 0.0 <= variant.voltage_v <= 25.5:
        raise ServoSpecError(f"--servo {spec!r}: voltage is 0..25.5 V")
    return variant
