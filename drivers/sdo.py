"""SDO: the shipped EDS files, a canopen network on any python-can bus, SDO frame decoding.

Transfers themselves go through the ``canopen`` package (:mod:`drivers.cia301`: a
``canopen.Network`` connected on a bus seeker opened, ``RemoteNode`` SDO clients). This
module adds what seeker needs around it: where the EDS files are, and a decoder of single
SDO frames for ``seeker dump`` and logs (CiA 301 §7.2.4.3; abort texts are canopen's
``SdoAbortedError.CODES``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import Enum
from pathlib import Path

import canopen
from canopen.objectdictionary import ODVariable, datatypes
from canopen.sdo.exceptions import SdoAbortedError

from drivers.errors import ConfigError, FrameError

_DATA_DIR = Path(__file__).resolve().parent / "data"
_HEADER = struct.Struct("<BHB")

#: the simulated devices' EDS files by device name
EDS_DEVICES = ("shoulder", "elbow", "sensor", "simctl")


def eds_path(device: str) -> Path:
    """The packaged EDS of ``device`` (shoulder, elbow, sensor, simctl)."""
    if device not in EDS_DEVICES:
        raise ConfigError("eds device", device, f"one of {', '.join(EDS_DEVICES)}")
    return _DATA_DIR / f"seeker_{device}.eds"


class SdoKind(Enum):
    """What an SDO frame is (client request or server response)."""

    READ_REQUEST = "read"  # initiate upload request
    READ_RESPONSE = "read response"  # initiate upload response
    WRITE_REQUEST = "write"  # initiate download request
    WRITE_RESPONSE = "write ok"  # initiate download response
    SEGMENT = "segment"  # segmented transfer, either direction
    BLOCK = "block"  # block transfer, either direction
    ABORT = "abort"


@dataclass(frozen=True)
class SdoFrame:
    """One decoded SDO frame. data: the expedited payload (sized), else b""."""

    kind: SdoKind
    index: int
    subindex: int
    data: bytes
    abort_code: int = 0

    def describe(self, real32: bool = False) -> str:
        """E.g. ``write 0x6060:00 = 0A (10)`` or ``abort 0x6060:00 0x06090030 (value range
        ...)``; ``real32``: the object is a REAL32 (its value shown as the float it is)."""
        where = f"0x{self.index:04X}:{self.subindex:02X}"
        if self.kind is SdoKind.ABORT:
            text = SdoAbortedError.CODES.get(self.abort_code, "unknown abort code")
            return f"abort {where} 0x{self.abort_code:08X} ({text})"
        if self.kind in (SdoKind.SEGMENT, SdoKind.BLOCK):
            return self.kind.value
        if self.data:
            if real32 and len(self.data) == 4:
                shown = f"{struct.unpack('<f', self.data)[0]:.6g}"
            else:
                shown = str(int.from_bytes(self.data, "little"))
            return f"{self.kind.value} {where} = {self.data.hex().upper()} ({shown})"
        return f"{self.kind.value} {where}"


def real32_objects(device: str) -> frozenset[tuple[int, int]]:
    """(index, subindex) of every REAL32 object in the packaged EDS of ``device``."""
    od = canopen.import_od(str(eds_path(device)))
    found = set()
    for obj in od.values():
        for var in [obj] if isinstance(obj, ODVariable) else list(obj.values()):
            if var.data_type == datatypes.REAL32:
                found.add((var.index, var.subindex))
    return frozenset(found)


def decode_sdo(data: bytes | bytearray, from_server: bool) -> SdoFrame:
    """Decode SDO frame data (0x580+n from the server, 0x600+n to it); FrameError unless
    it is 8 bytes."""
    if len(data) != 8:
        raise FrameError(f"SDO frame has {len(data)} data bytes, expected 8")
    cmd, index, sub = _HEADER.unpack_from(bytes(data))
    cs = cmd >> 5
    payload = bytes(data[4:8])
    if cs == 4:
        return SdoFrame(SdoKind.ABORT, index, sub, b"", int.from_bytes(payload, "little"))
    if cs in (5, 6):
        return SdoFrame(SdoKind.BLOCK, index, sub, b"")
    expedited = bool(cmd & 0x02)
    sized = bool(cmd & 0x01)
    size = 4 - ((cmd >> 2) & 0x3) if sized else 4
    value = payload[:size] if expedited else b""
    if from_server:
        kinds = {2: SdoKind.READ_RESPONSE, 3: SdoKind.WRITE_RESPONSE}
        if cs == 3:
            value = b""
    else:
        kinds = {1: SdoKind.WRITE_REQUEST, 2: SdoKind.READ_REQUEST}
        if cs == 2:
            value = b""
    kind = kinds.get(cs)
    if kind is None:
        return SdoFrame(SdoKind.SEGMENT, 0, 0, b"")
    return SdoFrame(kind, index, sub, value)
