"""dynamixel-sdk on our transports, with the SDK 4.1.0 bugs fixed at the port.

    port = TransportPortHandler.from_url("pty:///dev/pts/3", 1_000_000, protocol_version=2.0)
    port.openPort()
    ph = dynamixel_sdk.PacketHandler(2.0)
    value, result, error = ph.read4ByteTxRx(port, 1, 132)
"""

from mobets.drivers.dynamixel.bulk_read import BulkRead
from mobets.drivers.dynamixel.counters import PortCounters
from mobets.drivers.dynamixel.port import TransportPortHandler
from mobets.drivers.dynamixel.timing import PacketTiming

__all__ = ["BulkRead", "PacketTiming", "PortCounters", "TransportPortHandler"]
