"""Human-readable decoding of CANopen frames for ``seeker dump`` and logs.

:class:`FrameDecoder` knows the configuration: which COB-ID is which PDO of which node, and
how to show CiA 402 fields in units (torque in N·m from the rated torque, joint position
in rad and speed in rad/s from the encoder resolution, gear ratio, direction and offset;
statusword as the drive state). Frames it cannot decode are shown with the reason, never
dropped.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from drivers.cia402 import Obj, command_from_controlword, state_from_statusword
from drivers.config import DriveConfig, PdoConfig, SeekerConfig
from drivers.emcy import decode_emcy
from drivers.errors import FrameError
from drivers.frames import FunctionCode, classify
from drivers.nmt import NmtState, decode_heartbeat, decode_nmt
from drivers.pdo import PdoCodec
from drivers.sdo import decode_sdo, real32_objects
from drivers.sensor_io import DetectionCodec

Formatter = Callable[[int], str]


@dataclass(frozen=True)
class DecodedFrame:
    """A frame explained: service (e.g. TPDO1), what it is (shoulder.tpdo_motion), fields."""

    service: str
    name: str
    fields: str
    ok: bool = True

    def text(self) -> str:
        return " ".join(p for p in (self.service, self.name, self.fields) if p)


def _drive_formatters(d: DriveConfig) -> dict[tuple[int, int], Formatter]:
    per_count = 1.0 / d.counts_per_rad
    torque_per_permille = d.direction * d.gear_ratio * d.rated_torque_nm / 1000.0

    def position(v: int) -> str:
        q = d.direction * v * per_count + d.offset_rad
        return f"position {q:+.5f} rad ({math.degrees(q):+.2f}°, {v} counts)"

    def velocity(v: int) -> str:
        return f"velocity {d.direction * v * per_count:+.4f} rad/s"

    def torque(label: str) -> Formatter:
        return lambda v: f"{label} {v * torque_per_permille:+.3f} N·m ({v} ‰)"

    def statusword(v: int) -> str:
        return f"status 0x{v:04X} {state_from_statusword(v).value}"

    def controlword(v: int) -> str:
        cmd = command_from_controlword(v)
        return f"control 0x{v:04X} {cmd.value if cmd else '?'}"

    return {
        (Obj.POSITION_ACTUAL, 0): position,
        (Obj.VELOCITY_ACTUAL, 0): velocity,
        (Obj.TARGET_TORQUE, 0): torque("target torque"),
        (Obj.TORQUE_ACTUAL, 0): torque("torque"),
        (Obj.STATUSWORD, 0): statusword,
        (Obj.CONTROLWORD, 0): controlword,
        (Obj.MODES_OF_OPERATION_DISPLAY, 0): lambda v: f"mode {v}",
    }


@dataclass(frozen=True)
class _PdoEntry:
    service: str
    name: str
    codec: PdoCodec
    formatters: tuple[Formatter, ...]


def _raw(index: int, sub: int) -> Formatter:
    return lambda v: f"0x{index:04X}:{sub:02X}={v}"


class FrameDecoder:
    """Decodes frames of one configuration into :class:`DecodedFrame`."""

    def __init__(self, cfg: SeekerConfig) -> None:
        self.cfg = cfg
        self.node_names: dict[int, str] = {d.node_id: d.name for d in cfg.drives}
        self.node_names[cfg.sensor.node_id] = "sensor"
        #: node id -> the (index, subindex) of its REAL32 objects (shown as floats)
        self._real32: dict[int, frozenset[tuple[int, int]]] = {}
        if cfg.sim_control.node_id:
            self.node_names[cfg.sim_control.node_id] = "simctl"
            self._real32[cfg.sim_control.node_id] = real32_objects("simctl")
        self._pdos: dict[int, _PdoEntry] = {}
        for d in cfg.drives:
            fmts = _drive_formatters(d)
            for key in ("rpdo_torque", "rpdo_control", "tpdo_motion", "tpdo_status"):
                pdo = getattr(d, key)
                if pdo is not None:
                    self._add_pdo(f"{d.name}.{key}", pdo, fmts)
        self._detection = DetectionCodec.from_config(cfg.sensor)
        self._add_pdo("sensor.tpdo_input", cfg.sensor.tpdo_input, {})

    def _add_pdo(self, name: str, pdo: PdoConfig, fmts: dict[tuple[int, int], Formatter]) -> None:
        codec = PdoCodec.from_config(pdo)
        service = classify(pdo.cob_id)[0].name
        formatters = tuple(fmts.get((i, s), _raw(i, s)) for i, s, _ in pdo.mapping)
        self._pdos[pdo.cob_id] = _PdoEntry(service, name, codec, formatters)

    def node(self, node_id: int) -> str:
        return self.node_names.get(node_id, f"node {node_id}")

    def decode(
        self, arbitration_id: int, data: bytes, is_extended_id: bool = False
    ) -> DecodedFrame:
        """Explain one frame (never raises: undecodable frames come back with ok=False)."""
        fc, node = classify(arbitration_id, is_extended_id)
        try:
            return self._decode(fc, node, arbitration_id, bytes(data), is_extended_id)
        except FrameError as exc:
            name = self._pdos[arbitration_id].name if arbitration_id in self._pdos else ""
            return DecodedFrame(fc.name, name or self.node(node), f"!! {exc}", ok=False)

    def _decode(
        self, fc: FunctionCode, node: int, arb: int, data: bytes, ext: bool
    ) -> DecodedFrame:
        entry = None if ext else self._pdos.get(arb)
        if entry is not None:
            if arb == self._detection.cob_id:
                det = self._detection.decode(data)
                fields = (
                    f"{'DETECTED' if det.detected else 'clear'} inputs 0x{det.inputs:02X} "
                    f"t={det.time_us} µs"
                )
                return DecodedFrame(entry.service, entry.name, fields)
            values = entry.codec.unpack(data)
            fields = "  ".join(f(v) for f, v in zip(entry.formatters, values, strict=True))
            return DecodedFrame(entry.service, entry.name, fields)
        if fc is FunctionCode.NMT:
            cmd, target = decode_nmt(data)
            who = "all nodes" if target == 0 else self.node(target)
            return DecodedFrame("NMT", cmd.name.lower().replace("_", " "), who)
        if fc is FunctionCode.SYNC:
            return DecodedFrame("SYNC", "", f"counter {data[0]}" if len(data) == 1 else "")
        if fc is FunctionCode.EMCY:
            e = decode_emcy(data)
            return DecodedFrame(
                "EMCY",
                self.node(node),
                f"0x{e.error_code:04X} {e.name} register 0x{e.error_register:02X} "
                f"mfr {e.manufacturer.hex().upper()}",
            )
        if fc is FunctionCode.HEARTBEAT:
            state = decode_heartbeat(data, node)
            text = "boot-up" if state is NmtState.BOOT_UP else state.name.lower().replace("_", "-")
            return DecodedFrame("HEARTBEAT", self.node(node), text)
        if fc in (FunctionCode.SDO_RX, FunctionCode.SDO_TX):
            frame = decode_sdo(data, from_server=fc is FunctionCode.SDO_TX)
            arrow = "->" if fc is FunctionCode.SDO_RX else "<-"
            real = (frame.index, frame.subindex) in self._real32.get(node, ())
            return DecodedFrame("SDO", f"{arrow} {self.node(node)}", frame.describe(real))
        if fc is FunctionCode.OTHER:
            return DecodedFrame("CAN", "", "extended id" if ext else "")
        return DecodedFrame(fc.name, self.node(node), "")

    def line(
        self, timestamp_s: float, arbitration_id: int, data: bytes, is_extended_id: bool
    ) -> str:
        """A candump-like line: time, id, [dlc], bytes, then the decoding."""
        ident = f"{arbitration_id:08X}" if is_extended_id else f"{arbitration_id:03X}"
        raw = " ".join(f"{b:02X}" for b in data)
        return (
            f"({timestamp_s:17.6f}) {ident:>8} [{len(data)}] {raw:<23}  "
            f"{self.decode(arbitration_id, data, is_extended_id).text()}"
        )
