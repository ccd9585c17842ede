"""One emulated MX-64: its control table memory and the firmware's rules; no physics.

It keeps every byte of its control table and applies the firmware's checks on a write,
so what a host writes is what a later read returns, and a bad write changes nothing.
Physics reads the commands (`torque_enabled`, `operating_mode`, `goal_current_raw`, ...),
writes the sensed state with `set_present` and raises faults with `inject_hardware_error`.
Errors stay protocol-neutral (`InstructionFault`, errors.py) until `status_error` builds the status byte.

Shutdown differs by firmware, as the e-manual says:
- P2: a Hardware Error Status bit that is also in Shutdown(63) clears Torque Enable and
  latches; Torque Enable cannot be set to 1 again until a reboot (a write of 1 is refused
  with Result Fail) and every status carries Alert (0x80) while Hardware Error Status != 0.
- P1: the motor loses torque because Torque Limit(34) becomes 0; it stays 0 while the
  condition lasts, and the host may write it non-zero once the condition is gone. Every
  status carries the condition's error bit (overload 0x20, overheating 0x04, voltage 0x01).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

from mobets.firmware_mock.dynamixel.control_table import (
    Access,
    Area,
    ControlTable,
    Item,
    LimitKind,
    OperatingMode,
    baud_bps,
    baud_code,
    p1_operating_mode,
    table_for,
)
from mobets.firmware_mock.dynamixel.errors import P1_HARDWARE_BITS, HardwareError, InstructionFault, status_error

RDT_UNIT_S = 2e-6
BUS_WATCHDOG_UNIT_S = 0.020
# What a tripped Bus Watchdog makes read-only, until Bus Watchdog(98) is written 0.
GOAL_VALUES = frozenset({"Goal PWM", "Goal Current", "Goal Velocity", "Goal Position"})
# The commands a host writes every control cycle (both firmwares' names): they move
# settings_version but not config_version, so what derives from the rest stays cached.
SETPOINTS = GOAL_VALUES | {"Goal Torque", "Moving Speed"}
TICK_MODULO = 32768  # Realtime Tick counts milliseconds, 0..32767


CLEAR_MULTI_TURN = b"\x01\x44\x58\x4c\x22"  # Clear's option 0x01 and its fixed key "DXL\""
# The writable items that _encode_present reads or writes, per firmware: only a write that
# touches one of them can change what the present registers say (P1's Current is both).
_ENCODING_ITEMS = {2: frozenset({"Homing Offset", "Moving Threshold"}),
                   1: frozenset({"Multi Turn Offset", "Torque Ctrl Mode Enable", "CW Angle Limit",
                                 "CCW Angle Limit", "Current"})}


@dataclass(frozen=True)
class Present:
    """What the sensors last reported; it survives a reboot, as the shaft's angle does."""

    position_counts: int = 0  # actual shaft position, 4096 per revolution, multi-turn
    velocity_units: int = 0  # P2 0.229 rpm; P1 0.114 rpm; CCW positive
    current_units: int = 0  # P2 Present Current, 3.36 mA; P1 Current(68), 4.5 mA
    voltage_dv: int = 120  # 0.1 V
    temperature_c: int = 25
    load_units: int | None = None  # P1 Present Load, 0.1 % of max torque; CCW positive


class Mx64:
    """One servo. `id` and `baud_bps` (and any other EEPROM items by name, in `eeprom`) are
    its configuration at power-on; a factory reset returns to the e-manual's values."""

    supply_dv = 120  # the supply its sensor measures, 0.1 V (the robot's 12 V)

    def __init__(self, protocol: int = 2, id: int = 1, baud_bps: int | None = None, *,
                 eeprom: Mapping[str, int] | None = None, present: Present = Present()):
        self.protocol = protocol
        self.table: ControlTable = table_for(protocol)
        self._named = self.table.named
        self.memory = bytearray(self.table.end)
        self._id_at, self._baud_at = self._named["ID"].address, self._named["Baud Rate"].address
        # Moves whenever a writable register may have changed (a host write, a reboot, a
        # shutdown); sensor updates and the tick leave it. What the motor does follows from
        # those registers alone, so a reader may keep what it derived until this moves.
        self.settings_version = 0
        # ... and this one whenever one other than the SETPOINTS may have: a loop's Goal
        # Current write every cycle leaves the limits, modes and offsets the firmware's
        # checks read after every packet and sensor update.
        self.config_version = 0
        self._settings: dict[str, int] = {}  # decoded writable items but setpoints, as of _settings_at
        self._settings_at = 0
        for item in self.table.items:
            self._put(item, item.initial)
        config = dict(eeprom or {})
        config["ID"] = id
        if baud_bps is not None:
            config["Baud Rate"] = baud_code(protocol, baud_bps)
        for name, value in config.items():
            item = self.table[name]
            if item.area is not Area.EEPROM or item.access is Access.R or not item.in_range(value):
                raise ValueError(f"{name} = {value} is not a writable EEPROM value of model "
                                 f"{self.table.model_number}")
            self._put(item, value)
        self._present = present
        self._sensed_from: tuple | None = None  # what set_present last encoded and checked
        self._checked_from: tuple | None = None  # what its hardware checks last ran on
        self._injected = self._sensed = self._latched = 0
        self._registered: tuple[int, bytes] | None = None
        self._turn_offset = 0
        self._boot_time: float | None = None
        self._last_instruction = -math.inf  # when the Bus Watchdog last heard an instruction
        self._boot()

    # -- configuration the bus needs ---------------------------------------------------
    @property
    def model_number(self) -> int:
        return self.value("Model Number")

    def set_identity(self, model: int | None = None, firmware: int | None = None) -> None:
        """Another model number or firmware version than this table's: what the factory
        burnt in (read-only to a host, kept by a factory reset), to emulate a bus that
        holds another servo than the host expects."""
        self._identity = {"Model Number": model, "Firmware Version": firmware}
        for name, value in self._identity.items():
            if value is not None:
                self._put(name, value)

    @property
    def id(self) -> int:
        return self.value("ID")

    @property
    def bus_identity(self) -> bytes:
        """The raw ID and Baud Rate registers: who the device answers to, and at what rate.
        A bus keeps its roster while these stay (a Goal Current write moves
        settings_version at every cycle, and leaves them)."""
        return bytes((self.memory[self._id_at], self.memory[self._baud_at]))

    @property
    def baud_bps(self) -> int:
        return baud_bps(self.protocol, self.value("Baud Rate"))

    @property
    def return_delay_s(self) -> float:
        return self.value("Return Delay Time") * RDT_UNIT_S

    @property
    def status_return_level(self) -> int:
        return self.value("Status Return Level")

    # -- what physics reads ------------------------------------------------------------
    def value(self, name: str) -> int:
        """The decoded value of a control table item, by its e-manual name."""
        item = self._named[name]
        if item.access is not Access.RW or name in SETPOINTS:
            return self._get(item)
        # The other writable items change only with config_version: the firmware's checks
        # after every sensor update and packet read the same few limits again and again.
        # Another thread may read too (a watch asks torque_enabled while the pty's thread
        # serves): a version gets a new dict, never a cleared one, and memory is read only
        # after the dict is in hand, so no entry is older than its dict's version.
        version = self.config_version
        if self._settings_at != version:
            self._settings, self._settings_at = {}, version
        settings = self._settings
        value = settings.get(name)
        if value is None:
            value = settings[name] = self._get(item)
        return value

    @property
    def torque_enabled(self) -> bool:
        """Whether the motor may produce torque (P1 also needs Torque Limit > 0)."""
        on = self.value("Torque Enable") == 1
        return on and (self.protocol == 2 or self.value("Torque Limit") > 0)

    @property
    def operating_mode(self) -> OperatingMode:
        return self._mode(self.memory)

    @property
    def goal_current_raw(self) -> int:
        """P2 Goal Current(102), signed, 3.36 mA per unit."""
        self._need(2, "Goal Current")
        return self.value("Goal Current")

    @property
    def goal_torque_raw(self) -> int | None:
        """P1 Goal Torque(71), signed (CCW positive), 4.5 mA per unit; None unless Torque
        Ctrl Mode Enable(70) = 1, since the firmware ignores it otherwise."""
        self._need(1, "Goal Torque")
        return self.value("Goal Torque") if self.value("Torque Ctrl Mode Enable") == 1 else None

    @property
    def goal_position_raw(self) -> int:
        return self.value("Goal Position")

    @property
    def goal_velocity_raw(self) -> int:
        """P2 Goal Velocity(104), signed 0.229 rpm; P1 Moving Speed(32) as stored."""
        return self.value("Goal Velocity" if self.protocol == 2 else "Moving Speed")

    @property
    def torque_limit_raw(self) -> int:
        """P1 Torque Limit(34), 0.1 % of max torque; P2 Current Limit(38), 3.36 mA."""
        return self.value("Torque Limit" if self.protocol == 1 else "Current Limit")

    @property
    def hardware_error(self) -> int:
        """The active and latched Hardware Error Status bits."""
        return self._injected | self._sensed | self._latched

    @property
    def in_shutdown(self) -> bool:
        if self.protocol == 2:
            return bool(self._latched)
        return bool(self.hardware_error & self.value("Shutdown"))

    # -- what physics writes -------------------------------------------------------------
    def set_present(self, position_counts: int, velocity_units: int, current_units: int,
                    voltage: int, temperature: int, *, load_units: int | None = None) -> None:
        """Update the read-only present values (voltage in 0.1 V, temperature in degC).
        The firmware's own checks follow: over Temperature Limit is Overheating, outside
        the voltage limits is Input Voltage Error, and either may shut the motor down."""
        # The same values onto the same registers and faults leave every byte as it is: a
        # servo at rest is sensed after every physics frame.
        inputs = (position_counts, velocity_units, current_units, voltage, temperature, load_units,
                  self.config_version, self._turn_offset, self._injected, self._latched)
        if inputs == self._sensed_from:
            return
        self._present = Present(position_counts, velocity_units, current_units, voltage, temperature,
                                load_units)
        self._encode_present()
        # The checks see only temperature, voltage, the limits and the fault bits; a moving
        # servo's position, velocity and current leave them as they were.
        if (voltage, temperature, self.config_version, self._injected, self._latched) != self._checked_from:
            self._sense()
            self._apply_hardware()
            self._checked_from = (voltage, temperature, self.config_version, self._injected, self._latched)
        self._sensed_from = inputs[:6] + (self.config_version, self._turn_offset, self._injected,
                                           self._latched)  # as they stand after the checks

    def inject_hardware_error(self, bits: int) -> None:
        """Raise hardware conditions (HardwareError bits); they last until cleared."""
        if self.protocol == 1 and bits & ~P1_HARDWARE_BITS:
            raise ValueError(f"Protocol 1.0 firmware reports only bits {int(P1_HARDWARE_BITS):#04x}")
        self._injected |= bits
        self._apply_hardware()

    def clear_hardware_error(self, bits: int = 0xFF) -> None:
        """The injected conditions are gone. A P2 shutdown stays latched until reboot."""
        self._injected &= ~bits
        self._apply_hardware()

    def realtime_tick(self, now: float) -> None:
        """Advance Realtime Tick to `now` (seconds, any monotonic clock), and the Bus
        Watchdog's clock with it."""
        if self._boot_time is None:
            self._boot_time = now
        ms = int((now - self._boot_time) * 1000) % TICK_MODULO
        self._put(self._named["Realtime Tick"], ms)
        self._watch(now)

    def heard_instruction(self, now: float) -> None:
        """An instruction packet crossed the bus at `now`: the Bus Watchdog's interval
        restarts (the e-manual: "all the Instruction Packet" count, whoever they address)."""
        self._last_instruction = now

    @property
    def bus_watchdog_tripped(self) -> bool:
        return self.protocol == 2 and self.value("Bus Watchdog") == -1

    def _watch(self, now: float) -> None:
        """P2 Bus Watchdog(98), 1..127 x 20 ms, watched while torque is on: past it with no
        instruction heard, the servo stops (its current goal to zero), the register reads
        -1, and the Goal values turn read-only until a host writes 0 to it."""
        if self.protocol != 2:
            return  # MX-64 Protocol 1.0 has no watchdog
        units = self.value("Bus Watchdog")
        if units <= 0 or self.value("Torque Enable") != 1:
            self._last_instruction = now  # nothing is watched: the interval starts when it is
            return
        if now - self._last_instruction > units * BUS_WATCHDOG_UNIT_S:
            self._put("Bus Watchdog", -1)
            self._put("Goal Current", 0)  # current mode: the motor stops pulling

    # -- instructions ----------------------------------------------------------------------
    def ping_params(self) -> bytes:
        if self.protocol == 1:
            return b""
        return bytes([self.model_number & 0xFF, self.model_number >> 8, self.value("Firmware Version")])

    def read(self, address: int, length: int) -> tuple[InstructionFault | None, bytes]:
        if address < 0 or length < 0 or address + length > self.table.end:
            return InstructionFault.ACCESS, b""
        if self._plain(address, length):
            return None, bytes(self.memory[address:address + length])
        return None, bytes(self.memory[self._resolve(a)] for a in range(address, address + length))

    def write(self, address: int, data: bytes, *, commit: bool = True) -> InstructionFault | None:
        """Write data at address, all or nothing. commit=False only checks."""
        if not data:
            return InstructionFault.LENGTH
        staged = bytearray(self.memory)
        touched: dict[int, Item] = {}
        covered: set[int] = set()
        plain, item_at, end = self._plain(address, len(data)), self.table.byte_items.get, self.table.end
        for i, byte in enumerate(data):
            a = address + i if plain else self._resolve(address + i)
            item = item_at(a)
            if item is None:
                if i == 0 or address + i >= end:
                    return InstructionFault.ACCESS
                continue  # a reserved byte inside the span: the firmware skips it
            touched[item.address] = item
            covered.add(a)
            staged[a] = byte
        items = list(touched.values())
        fault = self._check_access(items, staged) or self._check_length(items, covered) \
            or self._check_values(items, staged)
        if fault is None and commit:
            self.memory[:] = staged
            self.settings_version += 1
            if any(item.name not in SETPOINTS for item in items):
                self.config_version += 1
            if not _ENCODING_ITEMS[self.protocol].isdisjoint(item.name for item in items):
                self._encode_present()  # Homing Offset and the P1 mode change what is reported
            self._apply_hardware()
        return fault

    def reg_write(self, address: int, data: bytes) -> InstructionFault | None:
        fault = self.write(address, data, commit=False)
        if fault is None:
            self._registered = (address, bytes(data))
            self._put(self.table[self.table.registered], 1)
        return fault

    def action(self) -> InstructionFault | None:
        if self._registered is None:
            return InstructionFault.INSTRUCTION
        address, data = self._registered
        self._registered = None
        self._put(self.table[self.table.registered], 0)
        return self.write(address, data)

    def factory_reset(self, option: int = 0xFF) -> InstructionFault | None:
        """0xFF everything, 0x01 all but ID, 0x02 all but ID and Baud Rate (P1: always 0xFF)."""
        if option not in (0xFF, 0x01, 0x02):
            return InstructionFault.RANGE
        kept_names = {0xFF: (), 0x01: ("ID",), 0x02: ("ID", "Baud Rate")}[option]
        kept = {name: self.value(name) for name in (*kept_names, "Model Number", "Firmware Version")}
        for item in self.table.items:
            if item.area is Area.EEPROM:
                self._put(item, kept.get(item.name, item.initial))
        self.reboot()
        return None

    def reboot(self) -> None:
        """RAM back to its initial values, EEPROM kept, hardware errors and shutdown cleared."""
        self._injected = self._latched = 0
        self._turn_offset = 0
        self._boot_time = None
        self._boot()

    def clear(self, params: bytes) -> InstructionFault | None:
        """P2 Clear: bring Present Position back within one revolution; not while moving."""
        if bytes(params) != CLEAR_MULTI_TURN:
            return InstructionFault.RANGE
        if self.value("Moving"):
            return InstructionFault.RESULT_FAIL
        reported = self.value("Present Position")
        self._turn_offset += reported - reported % 4096
        self._encode_present()
        return None

    def status_error(self, fault: InstructionFault | None) -> int:
        """The ERR byte of a status packet reporting fault (None: success)."""
        return status_error(self.protocol, fault, self.hardware_error)

    # -- internals -----------------------------------------------------------------------
    def _boot(self) -> None:
        for item in self.table.items:
            if item.area is Area.RAM:
                self._put(item, item.initial)
        self._encode_present()
        self._sense()
        for item in self.table.items:
            if item.area is Area.RAM and item.initial_from is not None:
                source = self._get(self.table[item.initial_from])
                self._put(item, min(max(source, item.minimum), item.maximum))
        self._apply_hardware()

    def _encode_present(self) -> None:
        p = self._present
        if self.protocol == 2:
            position = p.position_counts + self.value("Homing Offset") - self._turn_offset
            self._put_clipped("Present Position", position)
            self._put_clipped("Present Velocity", p.velocity_units)
            self._put_clipped("Present Current", p.current_units)
            self._put_clipped("Present Input Voltage", p.voltage_dv)
            moving = abs(p.velocity_units) > self.value("Moving Threshold")
        else:
            if self.operating_mode is OperatingMode.EXTENDED_POSITION:
                position = max(-28672, min(28672, p.position_counts + self.value("Multi Turn Offset")))
            else:
                position = p.position_counts % 4096  # the absolute encoder within one turn
            self._put_clipped("Present Position", position)
            self._put("Present Speed", p.velocity_units)  # sign-magnitude saturates by itself
            self._put_clipped("Current", 2048 + p.current_units)
            self._put_clipped("Present Voltage", p.voltage_dv)
            if p.load_units is not None:
                self._put("Present Load", p.load_units)
            moving = p.velocity_units != 0
        self._put_clipped("Present Temperature", p.temperature_c)
        self._put("Moving", int(moving))

    def _sense(self) -> None:
        p, sensed = self._present, 0
        if p.temperature_c > self.value("Temperature Limit"):
            sensed |= HardwareError.OVERHEATING
        if not self.value("Min Voltage Limit") <= p.voltage_dv <= self.value("Max Voltage Limit"):
            sensed |= HardwareError.INPUT_VOLTAGE
        self._sensed = sensed

    def _apply_hardware(self) -> None:
        mask = self.value("Shutdown")
        if self.protocol == 2:
            tripped = (self._injected | self._sensed) & mask
            if tripped:
                self._latched |= tripped
                self._put("Torque Enable", 0)
            self._put("Hardware Error Status", self.hardware_error)
        elif self.hardware_error & mask:
            self._put("Torque Limit", 0)

    def _check_access(self, items: list[Item], staged: bytearray) -> InstructionFault | None:
        if self.bus_watchdog_tripped and any(item.name in GOAL_VALUES for item in items):
            return InstructionFault.RANGE  # the e-manual: a Goal write then answers Data Range Error
        torque_on = self.value("Torque Enable") == 1
        eeprom_locked = torque_on if self.protocol == 2 else self.value("Lock") == 1
        for item in items:
            if item.access is Access.R or (item.area is Area.EEPROM and eeprom_locked):
                return InstructionFault.ACCESS
            # P1 Lock: "the power must be turned off and then turned on again to change into 0".
            if item.name == "Lock" and self.value("Lock") == 1 and self._get(item, staged) == 0:
                return InstructionFault.ACCESS
        return None

    def _check_length(self, items: list[Item], covered: set[int]) -> InstructionFault | None:
        if self.protocol == 1:
            return None  # P1 firmware takes part of an item as plain memory
        for item in items:
            if not covered.issuperset(range(item.address, item.end)):
                return InstructionFault.LENGTH
        return None

    def _check_values(self, items: list[Item], staged: bytearray) -> InstructionFault | None:
        values = {}
        for item in items:
            raw = int.from_bytes(staged[item.address:item.end], "little")
            value = item.decode(raw)
            if value is None or not item.in_range(value):
                return InstructionFault.RANGE
            values[item.name] = value
        mode: OperatingMode | None = None  # only bounds that hold in some modes need it
        for item in items:
            for bound in item.bounds:
                if bound.modes is not None:
                    mode = self._mode(staged) if mode is None else mode
                    if mode not in bound.modes:
                        continue
                limit = self._get(self.table[bound.item], staged)
                v = values[item.name]
                if bound.side == "max":
                    ok = v <= limit
                else:
                    ok = v >= limit if bound.side == "min" else abs(v) <= limit
                if not ok:
                    return InstructionFault.ANGLE_LIMIT if bound.kind is LimitKind.ANGLE else InstructionFault.LIMIT
        if values.get("Torque Enable") == 1 and self.protocol == 2 and self.in_shutdown:
            return InstructionFault.RESULT_FAIL
        return None

    def _mode(self, memory: bytearray) -> OperatingMode:
        if self.protocol == 2:
            return OperatingMode(self._get(self.table["Operating Mode"], memory))
        return p1_operating_mode(*(self._get(self.table[n], memory) for n in
                                   ("Torque Ctrl Mode Enable", "CW Angle Limit", "CCW Angle Limit")))

    def _plain(self, address: int, length: int) -> bool:
        """Whether no byte of the span is Indirect Data: then every byte is where it is
        addressed, and the span needs no resolving byte by byte."""
        lo, hi = self.table.indirect_span
        return address + length <= lo or address >= hi

    def _resolve(self, address: int) -> int:
        """Where a byte really lives: Indirect Data n stands for the byte that Indirect
        Address n names, unless that is itself indirect data or outside the table."""
        pointer = self.table.indirect.get(address)
        if pointer is None:
            return address
        target = self.memory[pointer] | self.memory[pointer + 1] << 8
        return address if target in self.table.indirect or target >= self.table.end else target

    def _get(self, item: Item, memory: bytearray | None = None) -> int:
        memory = self.memory if memory is None else memory
        value = item.decode(int.from_bytes(memory[item.address:item.end], "little"))
        return 0 if value is None else value

    def _put(self, item: Item | str, value: int) -> None:
        item = self._named[item] if isinstance(item, str) else item
        raw = item.encode(value).to_bytes(item.size, "little")
        if item.access is Access.RW and self.memory[item.address:item.end] != raw:
            self.settings_version += 1
            if item.name not in SETPOINTS:
                self.config_version += 1
        self.memory[item.address:item.end] = raw

    def _put_clipped(self, name: str, value: int) -> None:
        """Saturate a sensor value into its item rather than wrap it."""
        item = self._named[name]
        lo, hi = item.representable
        self._put(item, max(lo, min(hi, value)))

    def _need(self, protocol: int, name: str) -> None:
        if self.protocol != protocol:
            raise AttributeError(f"{name} exists only on the Protocol {protocol}.0 firmware")

    def __repr__(self) -> str:
        return f"Mx64(protocol={self.protocol}, id={self.id}, baud_bps={self.baud_bps})"
