"""Servo-bus transactions through dynamixel-sdk: retried within a budget, failures typed.

Each call is one logical transaction (a Read, a Write, a Ping, a group read, a Sync
Write). A failure to get a usable reply (timeout, corrupt status, port busy, TX failure,
or a servo saying it received a corrupted packet) is retried while fewer than `retries`
retries were made and `retry_budget_s` has not run out since the first attempt
(time.monotonic). A retry costs only the wait for its reply; one that follows a timeout
also waits a packet margin once it succeeds, for the late reply (see _discard_late_replies).

Group reads send with the SDK's GroupSyncRead (P2) and BulkRead (P1, which repairs the
SDK's GroupBulkRead there) but receive here: the SDK's group rxPacket throws away each
status's error byte, so an Alert or a P1 overload bit would go unseen, and it takes the
statuses strictly in list order, so one silent servo also costs every servo listed after
it (its loop discards their packets while it waits for the silent one's). Here statuses
are taken as they arrive and matched by ID, and only the missing IDs are asked again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import TypeVar

from dynamixel_sdk import (
    BROADCAST_ID,
    COMM_PORT_BUSY,
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    COMM_TX_FAIL,
    INST_PING,
    INST_READ,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
)
from dynamixel_sdk import protocol1_packet_handler as sdk_p1
from dynamixel_sdk import protocol2_packet_handler as sdk_p2
from mobets.drivers.dynamixel.bulk_read import BulkRead
from mobets.drivers.dynamixel.errors import (
    CommunicationError,
    DeviceError,
    ServoFault,
    servo_label,
)
from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.tables import (
    P1_HARDWARE_BITS,
    P2_ALERT,
    P2_CRC_ERROR,
    P2_ERROR_NUMBER_MASK,
    P1StatusError,
    table_for,
)
from mobets.drivers.dynamixel.units import decode, encode_bytes
from mobets.drivers.transport import TransportError

T = TypeVar("T")

# Why a result code failed, and what to do about it.
_CAUSES: Mapping[int, tuple[str, str]] = {
    COMM_RX_TIMEOUT: ("no reply", "check the servo's power and cable, and that it runs Protocol {p}.0 as ID {id} "
                                  "at {baud} bps"),
    COMM_RX_CORRUPT: ("a corrupt reply", "check the cable and its termination; lower the baud or raise "
                                         "PacketTiming.margin_s if the link is slow"),
    COMM_PORT_BUSY: ("the port busy", "one Mx64Arm owns its port: do not share it between threads"),
    COMM_TX_FAIL: ("the instruction not sent", "the port did not take the whole packet; check the adapter"),
}


@dataclass
class DriverCounters:
    """Counted per logical transaction and attempt; the port counts packets and bytes."""

    transactions: int = 0  # attempts, retries included
    retries: int = 0
    timeouts: int = 0  # replies that did not come (per servo, per attempt)
    corrupt: int = 0  # statuses the SDK rejected (bad CRC/checksum, cut short, malformed)
    tx_failures: int = 0  # instruction packets the port did not take, or port busy
    device_errors: int = 0  # statuses with an error the driver raised DeviceError for
    device_crc_errors: int = 0  # servos reporting they received a corrupted instruction
    misfits: int = 0  # statuses of the right ID with another read's byte count: a late reply

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _check_policy(retries: int, retry_budget_s: float) -> None:
    if retries < 0 or retry_budget_s < 0:
        raise ValueError("retries and retry_budget_s must be >= 0")


class Transactions:
    def __init__(self, port: TransportPortHandler, protocol: int, joints: Mapping[int, int], *,
                 retries: int = 2, retry_budget_s: float = 0.01, clock: Callable[[], float] = time.monotonic):
        _check_policy(retries, retry_budget_s)
        self.port = port
        self.protocol = protocol
        self.ph = PacketHandler(float(protocol))
        self.table = table_for(protocol)
        self.joints = dict(joints)  # servo ID -> joint number, for messages
        self.retries = retries
        self.retry_budget_s = retry_budget_s
        self.clock = clock
        self.counters = DriverCounters()
        self._sdk = sdk_p2 if protocol == 2 else sdk_p1
        self._data_at = sdk_p2.PKT_PARAMETER0 + 1 if protocol == 2 else sdk_p1.PKT_PARAMETER0
        self._group_reads: dict[tuple[int, int, tuple[int, ...]], object] = {}
        self._sync_writes: dict[str, GroupSyncWrite] = {}

    @contextmanager
    def patient(self, retries: int, retry_budget_s: float) -> Iterator[None]:
        """Another retry policy for the transactions inside: setting up and shutting down
        keep no deadline, so there a lossy link gets more tries than a cycle can afford."""
        _check_policy(retries, retry_budget_s)
        kept = self.retries, self.retry_budget_s
        self.retries, self.retry_budget_s = retries, retry_budget_s
        try:
            yield
        finally:
            self.retries, self.retry_budget_s = kept

    def label(self, servo_id: int) -> str:
        if servo_id == BROADCAST_ID:
            return "servos " + ", ".join(map(str, self.joints)) + " (broadcast)"
        return servo_label(servo_id, self.joints.get(servo_id))

    # --- single-servo transactions -------------------------------------------------------

    def ping(self, servo_id: int, *, retries: int | None = None) -> tuple[int | None, int]:
        """(model number, status error byte). A Ping is answered whatever the Status Return
        Level; the P1 status carries no model, and the SDK's P1 ping follows it with a Read
        that a servo at level 0 ignores, so on P1 only the Ping is sent (model None)."""
        def checked_ping() -> tuple[int | None, int, int]:
            # As the SDK's ping builds it; its status taken only with a ping's byte count
            # (P2: the model and the firmware), not a late read's (_exchange).
            if self.protocol == 2:
                packet = [0] * 10
                packet[sdk_p2.PKT_ID], packet[sdk_p2.PKT_LENGTH_L], packet[sdk_p2.PKT_INSTRUCTION] = servo_id, 3, \
                    INST_PING
                data, result, error = self._exchange(packet, 3)
                return (data[0] | data[1] << 8 if data else None), result, error
            packet = [0] * 6  # FF FF ID LEN INST CHK
            packet[sdk_p1.PKT_ID], packet[sdk_p1.PKT_LENGTH], packet[sdk_p1.PKT_INSTRUCTION] = servo_id, 2, INST_PING
            _, result, error = self._exchange(packet, 0)
            return None, result, error

        return self._retrying("ping", servo_id, checked_ping, retries)

    def read_status(self, servo_id: int, name: str, operation: str = "read", *,
                    retries: int | None = None) -> tuple[int | None, int]:
        """(value, status error byte); the value is None when the status carried no data."""
        reg = self.table[name]
        data, error = self._retrying(f"{operation}: read {name}", servo_id,
                                     lambda: self._read_once(servo_id, reg.address, reg.size), retries)
        if len(data) != reg.size:
            return None, error
        return decode(reg, int.from_bytes(bytes(data), "little")), error

    def read_block(self, servo_id: int, names: Sequence[str], operation: str = "read", *,
                   retries: int | None = None) -> tuple[dict[str, int], int]:
        """These registers in one READ, from the lowest to the end of the highest (what lies
        between is read and dropped); ({name: value}, status error byte), {} when the status
        carried no data. One status whose length no other request of a check shares: a late
        reply cannot pass for it, as one to a read of a same-sized register can for that."""
        regs = [self.table[name] for name in names]
        start, end = min(r.address for r in regs), max(r.end for r in regs)
        data, error = self._retrying(f"{operation}: read {len(regs)} registers", servo_id,
                                     lambda: self._read_once(servo_id, start, end - start), retries)
        if len(data) != end - start:
            return {}, error
        raw = bytes(data)
        return {r.name: decode(r, int.from_bytes(raw[r.address - start:r.end - start], "little")) for r in regs}, error

    def read(self, servo_id: int, name: str, operation: str, *, allow_alert: bool = False,
             retries: int | None = None) -> int:
        value, error = self.read_status(servo_id, name, operation, retries=retries)
        self.check(operation, servo_id, error, allow_alert=allow_alert)
        if value is None:
            raise self.comm_error(f"{operation}: read {name}", servo_id, COMM_RX_CORRUPT, 1)
        return value

    def write(self, servo_id: int, name: str, value: int, operation: str, *, allow_alert: bool = False,
              retries: int | None = None) -> None:
        reg = self.table[name]
        data = list(encode_bytes(reg, value))
        _, error = self._retrying(
            f"{operation}: write {name} = {value}", servo_id,
            lambda: (None, *self.ph.writeTxRx(self.port, servo_id, reg.address, reg.size, data)), retries)
        self.check(operation, servo_id, error, allow_alert=allow_alert)

    def broadcast_write(self, name: str, value: int) -> bool:
        """One write to every servo at once (ID 254): no status comes back, so nothing can
        time out or be mistaken for another reply. True if the bytes went out."""
        reg = self.table[name]
        return self.ph.writeTxOnly(self.port, BROADCAST_ID, reg.address, reg.size,
                                   list(encode_bytes(reg, value))) == COMM_SUCCESS

    def reboot(self, servo_id: int) -> int:
        """P2 Reboot; the status goes out before the servo restarts. Returns its error byte."""
        _, error = self._retrying("reboot", servo_id,
                                  lambda: (None, *self.ph.reboot(self.port, servo_id)), None)
        return error

    def hardware_status(self, servo_id: int) -> int | None:
        """P2 Hardware Error Status(70), or None if it could not be read."""
        try:
            value, _ = self.read_status(servo_id, "Hardware Error Status")
        except CommunicationError:
            return None
        return value

    # --- status error bytes --------------------------------------------------------------

    def fault(self, servo_id: int, error: int, *, allow_alert: bool = False) -> ServoFault | None:
        """The decoded fault a status error byte reports, or None if there is none to raise.
        allow_alert: a hardware condition alone is no failure of this instruction (the
        servo carried it out), as when switching torque off on a servo that shut down."""
        if error == 0:
            return None
        if self.protocol == 2:
            if allow_alert and error & P2_ERROR_NUMBER_MASK == 0:
                return None
            hw = self.hardware_status(servo_id) if error & P2_ALERT else None
            return ServoFault.from_status(2, servo_id, self.joints.get(servo_id), error, hw)
        if allow_alert and error & ~P1_HARDWARE_BITS == 0:
            return None
        return ServoFault.from_status(1, servo_id, self.joints.get(servo_id), error)

    def check(self, operation: str, servo_id: int, error: int, *, allow_alert: bool = False) -> None:
        fault = self.fault(servo_id, error, allow_alert=allow_alert)
        if fault is not None:
            self.counters.device_errors += 1
            raise DeviceError(operation, [fault])

    # --- group transactions --------------------------------------------------------------

    def group_read(self, operation: str, start: int, length: int, ids: Sequence[int],
                   between: Callable[[], None] | None = None
                   ) -> tuple[dict[int, tuple[bytes, int]], dict[int, CommunicationError]]:
        """({id: (data, error byte)}, {id: why it has no data}) for one block per servo.

        The replies take their wire time whatever the host does, so work for another bus
        costs the cycle nothing there: `between` runs once the instruction is out and after
        each status that leaves others still to come (take in what the other bus has
        brought so far)."""
        began = self.clock()
        pending, got, crc_reported = list(ids), {}, {}
        attempt = 0
        while True:
            attempt += 1
            self.counters.transactions += 1
            result = self._send_group_read(operation, start, length, pending)
            if between is not None and attempt == 1:
                between()
            if result == COMM_SUCCESS:
                statuses, result = self._receive(pending, length, between)
            else:
                self._count(result)
                statuses = {}
            for sid, (data, error) in statuses.items():
                if self._device_crc(error):
                    crc_reported[sid] = (data, error)
                elif len(data) == length or error:
                    got[sid] = (data, error)
                else:
                    self.counters.corrupt += 1
            pending = [i for i in pending if i not in got]
            if not pending:
                return got, {}
            if result == COMM_SUCCESS:
                result = COMM_RX_CORRUPT  # every status came, but not all were usable
            if attempt > self.retries or self.clock() - began >= self.retry_budget_s:
                for sid in [i for i in pending if i in crc_reported]:
                    got[sid] = crc_reported[sid]  # the servo's own word: DeviceError, not a timeout
                failed = {i: self.comm_error(f"{operation}: group read", i, result, attempt)
                          for i in pending if i not in got}
                return got, failed
            self.counters.retries += 1

    def sync_write(self, operation: str, name: str, values: Mapping[int, int]) -> None:
        """One Sync Write of `name` to every servo in values. It has no reply, so only a
        packet the port did not take can fail (and is retried)."""
        reg = self.table[name]
        group = self._sync_writes.get(name)
        if group is None:
            group = self._sync_writes[name] = GroupSyncWrite(self.port, self.ph, reg.address, reg.size)
        group.clearParam()
        for sid, value in values.items():
            group.addParam(sid, list(encode_bytes(reg, value)))
        self._retrying(f"{operation}: sync write {name}", BROADCAST_ID, lambda: (None, group.txPacket(), 0), None)

    # --- internals -----------------------------------------------------------------------

    def _retrying(self, operation: str, servo_id: int, attempt: Callable[[], tuple[T, int, int]],
                  retries: int | None) -> tuple[T, int]:
        retries = self.retries if retries is None else retries
        began, n, timed_out = self.clock(), 0, False
        while True:
            n += 1
            self.counters.transactions += 1
            try:
                value, result, error = attempt()
            except TransportError as e:
                raise CommunicationError(f"{operation}: the link failed: {e}", servo_id=servo_id,
                                         joint=self.joints.get(servo_id), operation=operation,
                                         attempts=n) from e
            if result == COMM_SUCCESS and not self._device_crc(error):
                if timed_out:
                    self._discard_late_replies()
                return value, error
            # A reply that did not come, or one that was another's (a misfit), may still be on its way.
            timed_out = timed_out or result in (COMM_RX_TIMEOUT, COMM_RX_CORRUPT)
            self._count(result, error)
            if n > retries or self.clock() - began >= self.retry_budget_s:
                if result == COMM_SUCCESS:
                    return value, error  # the servo kept reporting a CRC error: let check() say so
                if timed_out:  # nor may the next transaction take it for its own
                    self._discard_late_replies()
                raise self.comm_error(operation, servo_id, result, n)
            self.counters.retries += 1

    def _read_once(self, servo_id: int, address: int, size: int) -> tuple[list[int], int, int]:
        """One READ, as the SDK's readTxRx sends it, but its status is taken only if it
        carries `size` bytes: the SDK slices `size` bytes from whatever status came with the
        ID, so a late reply to a read of a shorter register gave its value and CRC bytes as
        this one's (`mobets check` on a stalling machine read Current Limit 0). A misfit is
        a corrupt reply: retried, and the late replies discarded after (dynamixel-sdk 4.1.0)."""
        if self.protocol == 2:
            packet = [0] * 14
            packet[sdk_p2.PKT_ID], packet[sdk_p2.PKT_LENGTH_L], packet[sdk_p2.PKT_INSTRUCTION] = servo_id, 7, INST_READ
            packet[sdk_p2.PKT_PARAMETER0:sdk_p2.PKT_PARAMETER0 + 4] = [address & 0xFF, address >> 8, size & 0xFF,
                                                                       size >> 8]
        else:
            packet = [0] * 8
            packet[sdk_p1.PKT_ID], packet[sdk_p1.PKT_LENGTH], packet[sdk_p1.PKT_INSTRUCTION] = servo_id, 4, INST_READ
            packet[sdk_p1.PKT_PARAMETER0:sdk_p1.PKT_PARAMETER0 + 2] = [address, size]
        return self._exchange(packet, size)

    def _exchange(self, packet: list[int], count: int) -> tuple[list[int], int, int]:
        """The SDK's txRxPacket (the status with the packet's ID), taken only if it carries
        `count` parameter bytes: (its parameters, result, its error byte)."""
        status, result, error = self.ph.txRxPacket(self.port, packet)
        if result != COMM_SUCCESS:
            return [], result, error
        if self._data_count(status) != count:
            self.counters.misfits += 1
            return [], COMM_RX_CORRUPT, 0
        return list(status[self._data_at:self._data_at + count]), result, status[self._sdk.PKT_ERROR]

    def _data_count(self, status: Sequence[int]) -> int:
        """The parameter bytes a status carries, from its own LENGTH field (P2: instruction,
        error and CRC besides; P1: error and checksum)."""
        if self.protocol == 2:
            return (status[sdk_p2.PKT_LENGTH_L] | status[sdk_p2.PKT_LENGTH_H] << 8) - 4
        return status[sdk_p1.PKT_LENGTH] - 2

    def _discard_late_replies(self) -> None:
        """After a timed-out attempt its reply may still be on its way, and the next request
        would take it for its own: a READ's status names no register (P1 nor P2), so a read
        of another register would return this one's value. Wait one more packet margin for
        it, then drop what came. Only single-servo transactions that timed out and then
        succeeded pay this (set-up, checks, jogs): the cycle's group reads never come here.
        docs/protocol-facts.md §4, hazard 8."""
        time.sleep(self.port.timing.margin_s)
        self.port.clearPort()

    def _send_group_read(self, operation: str, start: int, length: int, ids: Sequence[int]) -> int:
        key = (start, length, tuple(ids))
        group = self._group_reads.get(key)
        if group is None:
            if self.protocol == 2:
                group = GroupSyncRead(self.port, self.ph, start, length)
                for sid in ids:
                    group.addParam(sid)
            else:
                group = BulkRead(self.port, self.ph)
                for sid in ids:
                    group.addParam(sid, start, length)
            self._group_reads[key] = group
        try:
            return group.txPacket()
        except TransportError as e:
            raise CommunicationError(f"{operation}: the link failed: {e}", operation=operation) from e

    def _receive(self, ids: Sequence[int], length: int, between: Callable[[], None] | None = None
                 ) -> tuple[dict[int, tuple[bytes, int]], int]:
        """Statuses in arrival order until every ID has answered or the deadline passed;
        `between` runs after each one that leaves others to come."""
        statuses: dict[int, tuple[bytes, int]] = {}
        result = COMM_SUCCESS
        try:
            for _ in range(2 * len(ids) + 2):  # each pass consumes a packet or ends the wait
                if len(statuses) == len(ids):
                    break
                packet, result = (self.ph.rxPacket(self.port, False) if self.protocol == 2
                                  else self.ph.rxPacket(self.port))
                if result == COMM_RX_TIMEOUT:
                    break
                if result != COMM_SUCCESS:
                    self.counters.corrupt += 1
                    continue
                sid = packet[self._sdk.PKT_ID]
                if self._data_count(packet) != length:  # a single read's late reply: not this block
                    self.counters.misfits += 1
                    continue
                if sid in ids and sid not in statuses:
                    data = bytes(packet[self._data_at : self._data_at + length])
                    statuses[sid] = (data, packet[self._sdk.PKT_ERROR])
                    if between is not None and len(statuses) < len(ids):
                        between()
        except TransportError as e:
            raise CommunicationError(f"group read: the link failed: {e}") from e
        finally:
            self.port.is_using = False  # the transaction ends here even if a status never came
        self.counters.timeouts += len(ids) - len(statuses)
        return statuses, result

    def _device_crc(self, error: int) -> bool:
        crc = (error & P2_ERROR_NUMBER_MASK) == P2_CRC_ERROR if self.protocol == 2 else bool(
            error & P1StatusError.CHECKSUM)
        if crc:
            self.counters.device_crc_errors += 1
        return crc

    def _count(self, result: int, error: int = 0) -> None:
        if result == COMM_RX_TIMEOUT:
            self.counters.timeouts += 1
        elif result == COMM_RX_CORRUPT:
            self.counters.corrupt += 1
        elif result in (COMM_TX_FAIL, COMM_PORT_BUSY):
            self.counters.tx_failures += 1

    def comm_error(self, operation: str, servo_id: int, result: int, attempts: int) -> CommunicationError:
        text = self.ph.getTxRxResult(result)
        cause, fix = _CAUSES.get(result, (f"result {result}", ""))
        fix = fix.format(p=self.protocol, id=servo_id, baud=self.port.getBaudRate())
        message = (f"{operation}: {self.label(servo_id)}: {cause} after {attempts} attempt(s) "
                   f"on {self.port.getPortName()} {text}" + (f"; fix: {fix}" if fix else ""))
        return CommunicationError(message, servo_id=servo_id, joint=self.joints.get(servo_id),
                                  operation=operation, result=result, result_text=text, attempts=attempts)
