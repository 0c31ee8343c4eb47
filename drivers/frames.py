"""CiA 301 predefined connection set: what a COB-ID is (function code) and whose (node id).

An 11-bit COB-ID is ``function code << 7 | node id``. SYNC (0x080) and EMCY (0x081..0x0FF)
share function code 1; NMT is 0x000. Extended (29-bit) ids are not CANopen: ``OTHER``.
"""

from __future__ import annotations

from enum import Enum

from drivers.errors import ConfigError


class FunctionCode(Enum):
    """CANopen services by COB-ID base (value = the base COB-ID of the service)."""

    NMT = 0x000
    SYNC = 0x080
    EMCY = 0x081  # 0x080 + node (1..127)
    TIME = 0x100
    TPDO1 = 0x180
    RPDO1 = 0x200
    TPDO2 = 0x280
    RPDO2 = 0x300
    TPDO3 = 0x380
    RPDO3 = 0x400
    TPDO4 = 0x480
    RPDO4 = 0x500
    SDO_TX = 0x580  # server -> client (the node answers)
    SDO_RX = 0x600  # client -> server (requests to the node)
    HEARTBEAT = 0x700  # NMT error control (heartbeat, boot-up)
    OTHER = -1  # not in the predefined connection set (e.g. LSS 0x7E4/0x7E5, extended ids)

    @property
    def base(self) -> int:
        """The COB-ID of node 0 of this service (0x080 for EMCY and SYNC)."""
        return 0x080 if self is FunctionCode.EMCY else self.value


_BY_FUNCTION_BITS: dict[int, FunctionCode] = {
    0x0: FunctionCode.NMT,
    0x2: FunctionCode.TIME,
    0x3: FunctionCode.TPDO1,
    0x4: FunctionCode.RPDO1,
    0x5: FunctionCode.TPDO2,
    0x6: FunctionCode.RPDO2,
    0x7: FunctionCode.TPDO3,
    0x8: FunctionCode.RPDO3,
    0x9: FunctionCode.TPDO4,
    0xA: FunctionCode.RPDO4,
    0xB: FunctionCode.SDO_TX,
    0xC: FunctionCode.SDO_RX,
    0xE: FunctionCode.HEARTBEAT,
}

#: 2048 entries, one per 11-bit id: (function code, node id)
_TABLE: tuple[tuple[FunctionCode, int], ...] = tuple(
    (
        (FunctionCode.SYNC, 0)
        if cob == 0x080
        else (FunctionCode.EMCY, cob & 0x7F)
        if cob >> 7 == 0x1
        else (FunctionCode.OTHER, 0)
        if cob in (0x7E4, 0x7E5) or (cob >> 7 == 0x0 and cob != 0)
        else (_BY_FUNCTION_BITS.get(cob >> 7, FunctionCode.OTHER), cob & 0x7F)
    )
    for cob in range(0x800)
)


def classify(arbitration_id: int, is_extended_id: bool = False) -> tuple[FunctionCode, int]:
    """(service, node id) of a CAN identifier. Node id 0 for NMT/SYNC/TIME and OTHER."""
    if is_extended_id or not 0 <= arbitration_id <= 0x7FF:
        return (FunctionCode.OTHER, 0)
    return _TABLE[arbitration_id]


def cob_id(function: FunctionCode, node_id: int = 0) -> int:
    """The COB-ID of ``function`` for ``node_id`` (node ignored for NMT and SYNC)."""
    if function in (FunctionCode.NMT, FunctionCode.SYNC):
        return function.value
    if function is FunctionCode.OTHER:
        raise ConfigError("function", function.name, "a CANopen service with a COB-ID (not OTHER)")
    return function.base + node_id
