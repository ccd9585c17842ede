"""BulkRead: GroupBulkRead that also works on Protocol 1.0.

In dynamixel-sdk 4.1.0, GroupBulkRead.txPacket passes a fourth argument (fast_option) to
Protocol1PacketHandler.bulkReadTx, which takes three, so every P1 bulk read raises
TypeError (docs/protocol-facts.md §4, hazard 4). The parameters it builds for P1,
[len, id, addr] per device, are right; only the call is wrong.
"""

from __future__ import annotations

from dynamixel_sdk import COMM_NOT_AVAILABLE, GroupBulkRead


class BulkRead(GroupBulkRead):
    def txPacket(self) -> int:
        if self.ph.getProtocolVersion() != 1.0:
            return super().txPacket()
        if not self.data_dict:
            return COMM_NOT_AVAILABLE
        if self.is_param_changed or not self.param:
            self.makeParam()
        return self.ph.bulkReadTx(self.port, self.param, len(self.data_dict) * 3)
