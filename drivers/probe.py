"""Bus probe: compare what is on a CANopen bus with what a :class:`SeekerConfig` expects.

:func:`probe` is read-only by default. It listens for heartbeats and boot-ups, scans all node
ids with an SDO read of 0x1000 (SDO reads never change a node's state; no NMT command is
sent), then SDO-reads from every node it found: device type 0x1000, identity 0x1018,
heartbeat 0x1017 and the PDO communication/mapping parameters the configuration uses; from
drives also supported modes 0x6502 (must include cyclic synchronous torque, bit 9), mode
0x6060, max torque 0x6072, rated torque 0x6076 and encoder resolution 0x608F. Every
difference becomes a :class:`Finding`; the report also carries the worst-case bus load of the
configured cyclic PDO set (:mod:`drivers.budget`).

With ``write=True`` it configures the expected nodes from the configuration (NMT
pre-operational, then only what differs of 0x6060 = 10, 0x6072, 0x1017 and the PDO
parameters; then back to OPERATIONAL if its heartbeat said so) and reads everything back.
It never writes to a node whose identity, device profile or supported modes contradict the
configuration.

:func:`check_nodes` runs the same per-node checks through nodes someone else already has on
a running network (bring-up refuses to enable on every :func:`refusals` finding).

PDO slots: the configured PDOs of a node occupy the node's RPDOs and TPDOs in the order of
:func:`pdo_slots` (drive: RPDO1 = rpdo_torque, RPDO2 = rpdo_control, TPDO1 = tpdo_motion,
TPDO2 = tpdo_status; sensor: TPDO1 = tpdo_input), as the CiA 301 predefined connection set
numbers their default COB-IDs.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import can
import canopen
from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.budget import BusBudget, budget_from_config
from drivers.cia402 import Obj, OperationMode
from drivers.config import (
    DriveConfig,
    Identity,
    MappingEntry,
    PdoConfig,
    SeekerConfig,
    SimControlConfig,
)
from drivers.errors import BusError, ConfigError
from drivers.nmt import HEARTBEAT_BASE, NmtCommand, NmtState, encode_nmt

#: CiA 402 position encoder resolution: sub 1 encoder increments, sub 2 motor revolutions
ENCODER_RESOLUTION = 0x608F
#: CiA 402 supported drive modes 0x6502: bit 9 = cyclic synchronous torque (mode 10)
CST_SUPPORTED_BIT = 1 << 9
#: device profile number (low 16 bits of 0x1000) of a drive and of the digital-input module
DRIVE_PROFILE = 402
SENSOR_PROFILE = 401
#: PDO COB-ID bit 31: PDO does not exist / is disabled
PDO_INVALID = 1 << 31
SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
#: SDO abort codes that mean "the object is not there" (not a communication problem)
_ABSENT = (0x06020000, 0x06090011)
_ABORT_READ_ONLY = 0x06010002
#: SDO reads are tried this often before a node counts as not answering
READ_ATTEMPTS = 2
#: receive timeout of the probe's notifier thread (bounds how long stopping it takes) [s]
NOTIFIER_RECV_S = 0.02
_SCAN_REQUEST = b"\x40\x00\x10\x00\x00\x00\x00\x00"  # SDO upload 0x1000:00
#: the simulator's simulation-control node id (only for the hint of an unexpected node)
_SIM_CONTROL_NODE_ID = SimControlConfig().node_id


class Severity(Enum):
    """How bad a finding is. ERROR and SETTING make the report not ok."""

    #: the hardware contradicts the configuration: fix the config file or the wiring
    ERROR = "error"
    #: a drive setting differs: ``seeker probe --write`` (or bring-up) sets it
    SETTING = "setting"
    #: could not be verified; not a mismatch
    INFO = "info"


class FindingKind(Enum):
    """What a finding is about."""

    MISSING_NODE = "missing-node"
    UNEXPECTED_NODE = "unexpected-node"
    NODE_SILENT = "node-silent"
    SDO_FAILED = "sdo-failed"
    DEVICE_TYPE_MISMATCH = "device-type-mismatch"
    IDENTITY_MISMATCH = "identity-mismatch"
    CST_UNSUPPORTED = "cst-unsupported"
    RATED_TORQUE_MISMATCH = "rated-torque-mismatch"
    ENCODER_RESOLUTION_MISMATCH = "encoder-resolution-mismatch"
    ENCODER_RESOLUTION_UNKNOWN = "encoder-resolution-unknown"
    MAX_TORQUE_MISMATCH = "max-torque-mismatch"
    HEARTBEAT_MISMATCH = "heartbeat-mismatch"
    PDO_DISABLED = "pdo-disabled"
    PDO_COB_ID_MISMATCH = "pdo-cob-id-mismatch"
    PDO_TRANSMISSION_TYPE_MISMATCH = "pdo-transmission-type-mismatch"
    PDO_MAPPING_MISMATCH = "pdo-mapping-mismatch"
    BUS_LOAD_EXCEEDED = "bus-load-exceeded"
    WRITE_REFUSED = "write-refused"
    WRITE_FAILED = "write-failed"

    @property
    def severity(self) -> Severity:
        return _SEVERITY.get(self, Severity.ERROR)


_SEVERITY: dict[FindingKind, Severity] = {
    FindingKind.ENCODER_RESOLUTION_UNKNOWN: Severity.INFO,
    FindingKind.WRITE_REFUSED: Severity.INFO,
    FindingKind.MAX_TORQUE_MISMATCH: Severity.SETTING,
    FindingKind.HEARTBEAT_MISMATCH: Severity.SETTING,
    FindingKind.PDO_DISABLED: Severity.SETTING,
    FindingKind.PDO_COB_ID_MISMATCH: Severity.SETTING,
    FindingKind.PDO_TRANSMISSION_TYPE_MISMATCH: Severity.SETTING,
    FindingKind.PDO_MAPPING_MISMATCH: Severity.SETTING,
}


@dataclass(frozen=True)
class Finding:
    """One difference between the bus and the configuration (node_id None: the whole bus)."""

    kind: FindingKind
    node_id: int | None
    expected: str
    actual: str
    message: str

    @property
    def severity(self) -> Severity:
        return self.kind.severity

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind.value,
            "severity": self.severity.value,
            "node_id": self.node_id,
            "expected": self.expected,
            "actual": self.actual,
            "message": self.message,
        }


class NodeRole(Enum):
    """What the configuration expects a node id to be."""

    DRIVE = "drive"
    SENSOR = "sensor"
    SIM_CONTROL = "sim-control"
    UNEXPECTED = "unexpected"


class PdoDirection(Enum):
    """RPDO (the node receives; comm 0x1400+n) or TPDO (the node sends; comm 0x1800+n)."""

    RPDO = 0x1400
    TPDO = 0x1800


@dataclass(frozen=True)
class PdoSlot:
    """Where one configured PDO lives in a node's object dictionary."""

    key: str
    direction: PdoDirection
    number: int  # 1-based: RPDO1, TPDO2, ...
    pdo: PdoConfig

    @property
    def name(self) -> str:
        return f"{self.direction.name}{self.number}"

    @property
    def comm_index(self) -> int:
        return self.direction.value + self.number - 1

    @property
    def mapping_index(self) -> int:
        return self.comm_index + 0x200


@dataclass(frozen=True)
class ExpectedNode:
    """A node the configuration expects on the bus."""

    node_id: int
    name: str
    role: NodeRole
    identity: Identity | None = None
    profile: int | None = None
    heartbeat_ms: int | None = None
    drive: DriveConfig | None = None
    slots: tuple[PdoSlot, ...] = ()


@dataclass
class NodeReport:
    """One node: expected and/or found, its NMT state and the settings read back (text)."""

    node_id: int
    name: str
    role: NodeRole
    found: bool
    nmt_state: NmtState | None = None
    readings: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "node_id": self.node_id,
            "name": self.name,
            "role": self.role.value,
            "found": self.found,
            "nmt_state": None if self.nmt_state is None else self.nmt_state.name,
            "readings": dict(self.readings),
        }


@dataclass
class ProbeReport:
    """Result of :func:`probe`. ok: no ERROR and no SETTING finding."""

    nodes: list[NodeReport]
    findings: list[Finding]
    budget: BusBudget
    wrote: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not any(f.severity is not Severity.INFO for f in self.findings)

    def findings_for(self, node_id: int | None) -> list[Finding]:
        return [f for f in self.findings if f.node_id == node_id]

    def kinds(self) -> set[FindingKind]:
        return {f.kind for f in self.findings}

    def to_dict(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "nodes": [n.to_dict() for n in self.nodes],
            "findings": [f.to_dict() for f in self.findings],
            "budget": budget_dict(self.budget),
            "wrote": list(self.wrote),
        }


# --------------------------------------------------------------------------- expectations


def pdo_slots(cfg: SeekerConfig, node_id: int) -> tuple[PdoSlot, ...]:
    """The configured PDOs of node ``node_id`` and the RPDO/TPDO slot each occupies."""
    for d in cfg.drives:
        if d.node_id == node_id:
            assert d.rpdo_torque and d.rpdo_control and d.tpdo_motion and d.tpdo_status
            return (
                PdoSlot("rpdo_torque", PdoDirection.RPDO, 1, d.rpdo_torque),
                PdoSlot("rpdo_control", PdoDirection.RPDO, 2, d.rpdo_control),
                PdoSlot("tpdo_motion", PdoDirection.TPDO, 1, d.tpdo_motion),
                PdoSlot("tpdo_status", PdoDirection.TPDO, 2, d.tpdo_status),
            )
    if node_id == cfg.sensor.node_id:
        return (PdoSlot("tpdo_input", PdoDirection.TPDO, 1, cfg.sensor.tpdo_input),)
    return ()


def expected_nodes(cfg: SeekerConfig) -> dict[int, ExpectedNode]:
    """node id -> what the configuration expects there (drives, sensor, sim control)."""
    out: dict[int, ExpectedNode] = {}
    for d in cfg.drives:
        out[d.node_id] = ExpectedNode(
            d.node_id,
            d.name,
            NodeRole.DRIVE,
            d.identity,
            DRIVE_PROFILE,
            d.heartbeat_ms,
            d,
            pdo_slots(cfg, d.node_id),
        )
    s = cfg.sensor
    out[s.node_id] = ExpectedNode(
        s.node_id,
        "sensor",
        NodeRole.SENSOR,
        s.identity,
        SENSOR_PROFILE,
        s.heartbeat_ms,
        None,
        pdo_slots(cfg, s.node_id),
    )
    if cfg.sim_control.node_id:
        out[cfg.sim_control.node_id] = ExpectedNode(
            cfg.sim_control.node_id, "sim_control", NodeRole.SIM_CONTROL
        )
    return out


# --------------------------------------------------------------------------- formatting


def _identity_tuple(identity: Identity) -> tuple[int, int, int]:
    return (identity.vendor_id, identity.product_code, identity.revision)


def _identity_text(vendor: int, product: int, revision: int) -> str:
    return f"vendor 0x{vendor:08X} product 0x{product:08X} revision 0x{revision:08X}"


def _entry_text(entry: MappingEntry) -> str:
    index, sub, bits = entry
    return f"{index:04X}:{sub:02X}/{bits}"


def _mapping_text(mapping: tuple[MappingEntry, ...]) -> str:
    return "[" + ", ".join(_entry_text(e) for e in mapping) + "]"


def _pdo_text(cob_id: int, transmission_type: int, mapping: tuple[MappingEntry, ...]) -> str:
    enabled = "" if cob_id & PDO_INVALID == 0 else " (disabled)"
    return f"0x{cob_id & 0x7FF:03X}{enabled} type {transmission_type} {_mapping_text(mapping)}"


def encode_mapping_entry(entry: MappingEntry) -> int:
    """The UNSIGNED32 value of one PDO mapping sub-entry: index << 16 | sub << 8 | bits."""
    index, sub, bits = entry
    return index << 16 | sub << 8 | bits


def decode_mapping_entry(value: int) -> MappingEntry:
    """(index, subindex, bits) of one PDO mapping sub-entry."""
    return (value >> 16 & 0xFFFF, value >> 8 & 0xFF, value & 0xFF)


# --------------------------------------------------------------------------- SDO access


class _SdoFailure:
    """Why an SDO transfer failed (abort code, or None for no answer)."""

    def __init__(self, code: int | None) -> None:
        self.code = code

    @property
    def absent(self) -> bool:
        return self.code in _ABSENT

    def __str__(self) -> str:
        if self.code is None:
            return "no SDO answer"
        meaning = SdoAbortedError.CODES.get(self.code, "unknown abort code")
        return f"SDO abort 0x{self.code:08X} ({meaning})"


class _Node:
    """SDO reads and writes of one node through a canopen RemoteNode (its object dictionary
    is not used: every access names index and subindex)."""

    def __init__(self, node_id: int, remote: canopen.RemoteNode) -> None:
        self.node_id = node_id
        self.remote = remote

    @classmethod
    def add(cls, network: canopen.Network, node_id: int, timeout_s: float) -> _Node:
        """A new RemoteNode (empty object dictionary) for ``node_id`` on ``network``."""
        remote = canopen.RemoteNode(node_id, ObjectDictionary())
        remote.sdo.RESPONSE_TIMEOUT = timeout_s
        network.add_node(remote)
        return cls(node_id, remote)

    def read(
        self, index: int, sub: int, signed: bool = False, attempts: int = READ_ATTEMPTS
    ) -> int | _SdoFailure:
        """The value of index:sub, or why not; a lost answer is asked for again."""
        for _ in range(attempts):
            try:
                data = self.remote.sdo.upload(index, sub)
            except SdoAbortedError as exc:
                return _SdoFailure(exc.code)
            except SdoCommunicationError:
                continue
            return int.from_bytes(data, "little", signed=signed)
        return _SdoFailure(None)

    def write(
        self, index: int, sub: int, value: int, size: int, signed: bool = False
    ) -> _SdoFailure | None:
        data = value.to_bytes(size, "little", signed=signed)
        try:
            self.remote.sdo.download(index, sub, data)
        except SdoAbortedError as exc:
            return _SdoFailure(exc.code)
        except SdoCommunicationError:
            return _SdoFailure(None)
        return None


# --------------------------------------------------------------------------- discovery


class _Discovery:
    """Collects node ids from heartbeats/boot-ups and SDO answers (canopen subscriber)."""

    def __init__(self) -> None:
        self.states: dict[int, NmtState] = {}
        self.sdo_answered: set[int] = set()

    def on_heartbeat(self, can_id: int, data: bytearray, timestamp: float) -> None:
        node_id = can_id - HEARTBEAT_BASE
        if len(data) != 1:
            return
        try:
            state = NmtState(data[0] & 0x7F)
        except ValueError:
            return
        if state is NmtState.BOOT_UP:  # a boot-up message: the node enters pre-operational
            state = NmtState.PRE_OPERATIONAL
        self.states[node_id] = state

    def on_sdo_answer(self, can_id: int, data: bytearray, timestamp: float) -> None:
        self.sdo_answered.add(can_id - SDO_TX_BASE)

    @property
    def found(self) -> set[int]:
        return set(self.states) | self.sdo_answered


def _send(bus: can.BusABC, arbitration_id: int, data: bytes) -> None:
    """Send one frame, retrying briefly on a full transmit queue (small txqueuelen)."""
    msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
    for _ in range(50):
        try:
            bus.send(msg, timeout=0.05)
            return
        except can.CanError:
            time.sleep(0.002)
    raise BusError(f"cannot send 0x{arbitration_id:03X} on the bus: transmit queue stays full")


def _listen_s(cfg: SeekerConfig) -> float:
    """Long enough to see every configured heartbeat 2.5 times (at least 0.25 s)."""
    periods_ms = [d.heartbeat_ms for d in cfg.drives] + [cfg.sensor.heartbeat_ms]
    return min(3.0, max(0.25, 2.5 * max(periods_ms) / 1000.0))


# --------------------------------------------------------------------------- checks


class _Checker:
    """Reads one node and turns every difference from the configuration into findings."""

    def __init__(self, node: _Node, report: NodeReport, findings: list[Finding]) -> None:
        self.node = node
        self.report = report
        self.findings = findings
        #: what --write has to set on this node: "mode", "max_torque", "heartbeat", PDO keys
        self.dirty: set[str] = set()

    def add(self, kind: FindingKind, expected: str, actual: str, message: str) -> None:
        self.findings.append(Finding(kind, self.node.node_id, expected, actual, message))

    def read(
        self, label: str, index: int, sub: int, *, required: bool = True, signed: bool = False
    ) -> int | None:
        value = self.node.read(index, sub, signed)
        if isinstance(value, _SdoFailure):
            self.report.readings[label] = str(value)
            if required:
                self.add(
                    FindingKind.SDO_FAILED,
                    f"0x{index:04X}:{sub:02X} readable",
                    str(value),
                    f"node {self.node.node_id} {self.report.name}: reading {label} "
                    f"0x{index:04X}:{sub:02X} failed: {value}",
                )
            return None
        return value

    def identity(self) -> tuple[int, int, int] | None:
        parts = [self.read("identity", Obj.IDENTITY, sub) for sub in (1, 2, 3)]
        if any(p is None for p in parts):
            return None
        vendor, product, revision = (int(p) for p in parts if p is not None)
        self.report.readings["identity"] = _identity_text(vendor, product, revision)
        return vendor, product, revision

    def check_expected(self, exp: ExpectedNode, pdos: bool = True) -> bool:
        """Every check of an expected node (PDOs only with ``pdos``). False: not writable."""
        writable = self.check_common(exp)
        if exp.drive is not None:
            writable = self.check_drive(exp, exp.drive) and writable
        if pdos:
            for slot in exp.slots:
                self.check_pdo(exp, slot)
        return writable

    def check_common(self, exp: ExpectedNode) -> bool:
        """Device type, identity, heartbeat. Returns False when the node must not be written."""
        writable = True
        name = f"node {exp.node_id} ({exp.name})"
        device_type = self.read("device type", Obj.DEVICE_TYPE, 0)
        if device_type is not None:
            profile = device_type & 0xFFFF
            self.report.readings["device type"] = f"0x{device_type:08X} (CiA {profile})"
            if exp.profile is not None and profile != exp.profile:
                writable = False
                self.add(
                    FindingKind.DEVICE_TYPE_MISMATCH,
                    f"CiA {exp.profile}",
                    f"CiA {profile}",
                    f"{name}: device profile CiA {profile} (0x1000 = 0x{device_type:08X}), "
                    f"expected CiA {exp.profile}; is the node id right?",
                )
        ident = self.identity()
        if exp.identity is not None:
            if ident is None:
                writable = False
            else:
                want = _identity_tuple(exp.identity)
                if ident != want:
                    writable = False
                    fields = [
                        n
                        for n, a, b in zip(
                            ("vendor_id", "product_code", "revision"), ident, want, strict=True
                        )
                        if a != b
                    ]
                    self.add(
                        FindingKind.IDENTITY_MISMATCH,
                        _identity_text(*want),
                        _identity_text(*ident),
                        f"{name}: identity 0x1018 differs in {', '.join(fields)} "
                        f"(read {_identity_text(*ident)}); set the identity of [{_section(exp)}] "
                        "if this is the right device",
                    )
        if exp.heartbeat_ms is not None:
            hb = self.read("heartbeat", Obj.PRODUCER_HEARTBEAT_TIME, 0)
            if hb is not None:
                self.report.readings["heartbeat"] = f"{hb} ms"
                if hb != exp.heartbeat_ms:
                    self.dirty.add("heartbeat")
                    self.add(
                        FindingKind.HEARTBEAT_MISMATCH,
                        f"{exp.heartbeat_ms} ms",
                        f"{hb} ms",
                        f"{name}: producer heartbeat 0x1017 = {hb} ms, configured "
                        f"{exp.heartbeat_ms} ms",
                    )
        return writable

    def check_drive(self, exp: ExpectedNode, drive: DriveConfig) -> bool:
        """Supported modes, rated/max torque, encoder. Returns False when not writable."""
        writable = True
        name = f"node {exp.node_id} ({exp.name})"
        modes = self.read("supported modes", Obj.SUPPORTED_DRIVE_MODES, 0)
        if modes is not None:
            cst = bool(modes & CST_SUPPORTED_BIT)
            self.report.readings["supported modes"] = (
                f"0x{modes:08X} (CST {'yes' if cst else 'no'})"
            )
            if not cst:
                writable = False
                self.add(
                    FindingKind.CST_UNSUPPORTED,
                    "bit 9 set (cyclic synchronous torque)",
                    f"0x{modes:08X}",
                    f"{name}: supported drive modes 0x6502 = 0x{modes:08X} lacks cyclic "
                    "synchronous torque (bit 9); seeker needs mode 10",
                )
        else:
            writable = False
        mode = self.read("mode", Obj.MODES_OF_OPERATION, 0, required=False, signed=True)
        if mode is not None:
            try:
                mode_name = OperationMode(mode).name
            except ValueError:
                mode_name = "manufacturer-specific"
            self.report.readings["mode"] = f"{mode} ({mode_name})"
            if mode != OperationMode.CYCLIC_SYNC_TORQUE:
                self.dirty.add("mode")
        rated = self.read("rated torque", Obj.RATED_TORQUE, 0)
        want_rated = round(drive.rated_torque_nm * 1000)
        if rated is not None:
            self.report.readings["rated torque"] = f"{rated / 1000:.3f} N·m"
            if rated != want_rated:
                self.add(
                    FindingKind.RATED_TORQUE_MISMATCH,
                    f"{want_rated} mN·m",
                    f"{rated} mN·m",
                    f"{name}: rated torque 0x6076 = {rated / 1000:.3f} N·m, configured "
                    f"nodes.{exp.name}.rated_torque_nm = {drive.rated_torque_nm}; torque commands "
                    "would be scaled wrongly",
                )
        max_t = self.read("max torque", Obj.MAX_TORQUE, 0)
        if max_t is not None:
            self.report.readings["max torque"] = f"{max_t} ‰"
            if max_t != drive.max_torque_permille:
                self.dirty.add("max_torque")
                self.add(
                    FindingKind.MAX_TORQUE_MISMATCH,
                    f"{drive.max_torque_permille} ‰",
                    f"{max_t} ‰",
                    f"{name}: max torque 0x6072 = {max_t} ‰ of rated, configured "
                    f"{drive.max_torque_permille} ‰",
                )
        self.check_encoder(exp, drive)
        counts = self.read("position", Obj.POSITION_ACTUAL, 0, required=False, signed=True)
        if counts is not None:
            from drivers.robot import joint_rad_from_counts  # Pinocchio: only when needed

            q_rad = joint_rad_from_counts(drive, counts)
            self.report.readings["position"] = (
                f"{counts} counts = {q_rad:+.4f} rad ({math.degrees(q_rad):+.2f}°) with the "
                "configured encoder, direction and offset"
            )
        return writable

    def check_encoder(self, exp: ExpectedNode, drive: DriveConfig) -> None:
        name = f"node {exp.node_id} ({exp.name})"
        inc = self.node.read(ENCODER_RESOLUTION, 1)
        revs = self.node.read(ENCODER_RESOLUTION, 2)
        if isinstance(inc, _SdoFailure) or isinstance(revs, _SdoFailure) or revs == 0:
            why = str(inc if isinstance(inc, _SdoFailure) else revs)
            self.report.readings["encoder"] = f"unknown ({why})"
            self.add(
                FindingKind.ENCODER_RESOLUTION_UNKNOWN,
                f"{drive.encoder_counts_per_rev} counts/rev",
                "unknown",
                f"{name}: encoder resolution 0x608F not readable ({why}); check "
                f"nodes.{exp.name}.encoder_counts_per_rev against the drive's manual",
            )
            return
        counts = inc / revs
        shown = f"{inc // revs}" if inc % revs == 0 else f"{counts:.3f}"
        self.report.readings["encoder"] = f"{shown} counts/rev"
        if counts != drive.encoder_counts_per_rev:
            self.add(
                FindingKind.ENCODER_RESOLUTION_MISMATCH,
                f"{drive.encoder_counts_per_rev} counts/rev",
                f"{shown} counts/rev",
                f"{name}: encoder resolution 0x608F = {inc}/{revs} = {shown} counts/rev, "
                "configured "
                f"nodes.{exp.name}.encoder_counts_per_rev = {drive.encoder_counts_per_rev}",
            )

    def check_pdo(self, exp: ExpectedNode, slot: PdoSlot) -> None:
        name = f"node {exp.node_id} ({exp.name}) {slot.name} ({slot.key})"
        cob = self.read(slot.name, slot.comm_index, 1)
        ttype = self.read(slot.name, slot.comm_index, 2)
        count = self.read(slot.name, slot.mapping_index, 0)
        if cob is None or ttype is None or count is None:
            return
        entries: list[MappingEntry] = []
        for sub in range(1, min(count, 64) + 1):
            raw = self.read(slot.name, slot.mapping_index, sub)
            if raw is None:
                return
            entries.append(decode_mapping_entry(raw))
        mapping = tuple(entries)
        want = slot.pdo
        self.report.readings[slot.name] = _pdo_text(cob, ttype, mapping)
        if (cob, ttype, mapping) != (want.cob_id, want.transmission_type, tuple(want.mapping)):
            self.dirty.add(slot.key)
        comm = f"0x{slot.comm_index:04X}"
        if cob & PDO_INVALID:
            self.add(
                FindingKind.PDO_DISABLED,
                "enabled",
                "disabled (COB-ID bit 31)",
                f"{name}: {comm}:01 = 0x{cob:08X} marks the PDO disabled",
            )
        if cob & 0x1FFFFFFF != want.cob_id:
            self.add(
                FindingKind.PDO_COB_ID_MISMATCH,
                f"0x{want.cob_id:03X}",
                f"0x{cob & 0x1FFFFFFF:03X}",
                f"{name}: COB-ID {comm}:01 = 0x{cob & 0x1FFFFFFF:03X}, configured "
                f"0x{want.cob_id:03X}",
            )
        if ttype != want.transmission_type:
            self.add(
                FindingKind.PDO_TRANSMISSION_TYPE_MISMATCH,
                str(want.transmission_type),
                str(ttype),
                f"{name}: transmission type {comm}:02 = {ttype}, configured "
                f"{want.transmission_type}",
            )
        if mapping != tuple(want.mapping):
            self.add(
                FindingKind.PDO_MAPPING_MISMATCH,
                _mapping_text(want.mapping),
                _mapping_text(mapping),
                f"{name}: mapping 0x{slot.mapping_index:04X} = {_mapping_text(mapping)}, "
                f"configured {_mapping_text(want.mapping)}",
            )


def _section(exp: ExpectedNode) -> str:
    if exp.role is NodeRole.DRIVE:
        return f"nodes.{exp.name}"
    return exp.name


# --------------------------------------------------------------------------- writing


def _write_node(
    node: _Node, exp: ExpectedNode, dirty: set[str], prior: NmtState | None, bus: can.BusABC
) -> tuple[list[str], list[Finding]]:
    """Set what differs (``dirty``) on one node over SDO. Returns (actions, failures).

    Only differing objects are written, so drives with a static (read-only) PDO mapping that
    already matches are left alone.
    """
    if not dirty:
        return [], []
    actions: list[str] = []
    failures: list[Finding] = []
    name = f"node {exp.node_id} ({exp.name})"

    def put(label: str, index: int, sub: int, value: int, size: int, signed: bool = False) -> bool:
        err = node.write(index, sub, value, size, signed)
        if err is None:
            actions.append(f"{name}: 0x{index:04X}:{sub:02X} = {value:#x} ({label})")
            return True
        hint = ""
        if err.code == _ABORT_READ_ONLY:
            hint = "; the object is read-only in this device: make the configuration match it"
        failures.append(
            Finding(
                FindingKind.WRITE_FAILED,
                exp.node_id,
                f"0x{index:04X}:{sub:02X} = {value:#x}",
                str(err),
                f"{name}: writing {label} 0x{index:04X}:{sub:02X} = {value:#x} failed: {err}{hint}",
            )
        )
        return False

    if prior is not NmtState.PRE_OPERATIONAL:
        _send(bus, 0x000, encode_nmt(NmtCommand.ENTER_PRE_OPERATIONAL, exp.node_id))
        actions.append(f"{name}: NMT enter pre-operational")
        time.sleep(0.02)
    d = exp.drive
    if d is not None and "mode" in dirty:
        put(
            "mode CST",
            Obj.MODES_OF_OPERATION,
            0,
            int(OperationMode.CYCLIC_SYNC_TORQUE),
            1,
            signed=True,
        )
    if d is not None and "max_torque" in dirty:
        put("max torque ‰", Obj.MAX_TORQUE, 0, d.max_torque_permille, 2)
    if exp.heartbeat_ms is not None and "heartbeat" in dirty:
        put("producer heartbeat ms", Obj.PRODUCER_HEARTBEAT_TIME, 0, exp.heartbeat_ms, 2)
    for slot in exp.slots:
        if slot.key not in dirty:
            continue
        pdo = slot.pdo
        # CiA 301 sequence: disable, set type, clear mapping, write entries, set count, enable.
        if not put(f"{slot.name} disable", slot.comm_index, 1, PDO_INVALID | pdo.cob_id, 4):
            continue
        put(f"{slot.name} transmission type", slot.comm_index, 2, pdo.transmission_type, 1)
        if not put(f"{slot.name} clear mapping", slot.mapping_index, 0, 0, 1):
            continue
        ok = all(
            put(f"{slot.name} entry {i}", slot.mapping_index, i, encode_mapping_entry(e), 4)
            for i, e in enumerate(pdo.mapping, start=1)
        )
        if ok and put(f"{slot.name} entry count", slot.mapping_index, 0, len(pdo.mapping), 1):
            put(f"{slot.name} enable", slot.comm_index, 1, pdo.cob_id, 4)
    if prior is NmtState.OPERATIONAL:
        _send(bus, 0x000, encode_nmt(NmtCommand.START, exp.node_id))
        actions.append(f"{name}: NMT start (back to operational)")
    return actions, failures


# --------------------------------------------------------------------------- the probe


def _scan(bus: can.BusABC, network: canopen.Network, listen_s: float) -> _Discovery:
    """Listen for heartbeats and send one SDO read of 0x1000 to every node id 1..127."""
    disc = _Discovery()
    for node_id in range(1, 128):
        network.subscribe(HEARTBEAT_BASE + node_id, disc.on_heartbeat)
        network.subscribe(SDO_TX_BASE + node_id, disc.on_sdo_answer)
    try:
        for node_id in range(1, 128):
            _send(bus, SDO_RX_BASE + node_id, _SCAN_REQUEST)
        time.sleep(listen_s)
    finally:
        for node_id in range(1, 128):
            network.unsubscribe(HEARTBEAT_BASE + node_id, disc.on_heartbeat)
            network.unsubscribe(SDO_TX_BASE + node_id, disc.on_sdo_answer)
    return disc


def _confirm_missing(
    network: canopen.Network, cfg: SeekerConfig, disc: _Discovery, timeout_s: float
) -> None:
    """Ask every expected node not heard from once more, with the full SDO timeout (a slow
    or loaded bus may answer the scan after the listening window)."""
    for node_id in expected_nodes(cfg):
        if node_id in disc.found:
            continue
        node = _Node.add(network, node_id, timeout_s)
        answer = node.read(Obj.DEVICE_TYPE, 0, attempts=1)  # the scan asked already
        if not isinstance(answer, _SdoFailure) or answer.code is not None:
            disc.sdo_answered.add(node_id)  # a value or an abort: the node is there
        del network[node_id]


def _inspect(
    network: canopen.Network,
    cfg: SeekerConfig,
    disc: _Discovery,
    timeout_s: float,
) -> tuple[list[NodeReport], list[Finding], dict[int, tuple[_Node, bool, set[str]]]]:
    """Read every found node; returns node reports, findings and {id: (node, writable)}."""
    expected = expected_nodes(cfg)
    found = disc.found
    reports: list[NodeReport] = []
    findings: list[Finding] = []
    handles: dict[int, tuple[_Node, bool, set[str]]] = {}
    unexpected_identities: dict[int, tuple[int, int, int] | None] = {}
    for node_id in sorted(set(expected) | found):
        exp = expected.get(node_id)
        rep = NodeReport(
            node_id,
            exp.name if exp else "?",
            exp.role if exp else NodeRole.UNEXPECTED,
            node_id in found,
            disc.states.get(node_id),
        )
        reports.append(rep)
        if node_id not in found:
            continue
        node = _Node.add(network, node_id, timeout_s)
        checker = _Checker(node, rep, findings)
        # liveness first: a node that does not answer now is reported once, not per object
        alive = node.read(Obj.DEVICE_TYPE, 0)
        if isinstance(alive, _SdoFailure) and alive.code is None:
            state = rep.nmt_state.name if rep.nmt_state else "unknown"
            heard = f"heartbeat (NMT {state})" if rep.nmt_state else "an answer to the scan"
            findings.append(
                Finding(
                    FindingKind.NODE_SILENT,
                    node_id,
                    "SDO answers",
                    f"{heard} only",
                    f"node {node_id}: sent {heard} but does not answer SDO within "
                    f"{READ_ATTEMPTS} x {timeout_s:g} s; a STOPPED node answers only NMT: "
                    "power-cycle it or send NMT pre-operational; else check the bus load",
                )
            )
            continue
        if exp is None:
            unexpected_identities[node_id] = checker.identity()
            continue
        writable = checker.check_expected(exp)
        handles[node_id] = (node, writable, checker.dirty)
    for node_id, exp in expected.items():
        if node_id in found:
            continue
        hint = ""
        for other, ident in unexpected_identities.items():
            if exp.identity and ident == _identity_tuple(exp.identity):
                hint = f"; node {other} has its identity: set {_section(exp)}.node_id = {other}"
        if exp.role is NodeRole.SIM_CONTROL and not hint:
            hint = "; on real hardware set sim_control.node_id = 0"
        findings.append(
            Finding(
                FindingKind.MISSING_NODE,
                node_id,
                f"node {node_id} ({exp.name})",
                "no heartbeat, no SDO answer",
                f"node {node_id} ({exp.name}) is not on the bus (no heartbeat, no SDO "
                f"answer){hint}",
            )
        )
    for node_id, ident in unexpected_identities.items():
        text = _identity_text(*ident) if ident else "identity unreadable"
        hint = ""
        if node_id == _SIM_CONTROL_NODE_ID:
            hint = f"; a simulator's simulation-control node: set sim_control.node_id = {node_id}"
        for exp in expected.values():
            if exp.identity and ident == _identity_tuple(exp.identity):
                hint = (
                    f"; it has the identity of {exp.name}: set {_section(exp)}.node_id = {node_id}"
                )
        findings.append(
            Finding(
                FindingKind.UNEXPECTED_NODE,
                node_id,
                "absent",
                f"node {node_id} ({text})",
                f"node {node_id} is on the bus but not in the configuration ({text}){hint}",
            )
        )
    return reports, findings, handles


def check_nodes(
    cfg: SeekerConfig, remotes: Mapping[int, canopen.RemoteNode], *, pdos: bool = True
) -> tuple[list[NodeReport], list[Finding]]:
    """Check configured nodes that are known to answer, through canopen RemoteNodes already
    on a network whose notifier runs (bring-up's nodes): the same checks and messages as
    :func:`probe` (device type, identity, heartbeat; drives: supported modes, rated and max
    torque, encoder resolution 0x608F; the PDOs only with ``pdos``), without the bus scan.

    ``remotes``: node id -> RemoteNode, each id a configured drive or the sensor (else
    ConfigError). Returns the node reports and the findings (see :func:`refusals`).
    """
    expected = expected_nodes(cfg)
    reports: list[NodeReport] = []
    findings: list[Finding] = []
    for node_id, remote in remotes.items():
        exp = expected.get(node_id)
        if exp is None or exp.role is NodeRole.SIM_CONTROL:
            raise ConfigError(
                "node id", node_id, "a node id of a configured drive or of the sensor"
            )
        rep = NodeReport(node_id, exp.name, exp.role, True)
        reports.append(rep)
        _Checker(_Node(node_id, remote), rep, findings).check_expected(exp, pdos)
    return reports, findings


def refusals(findings: list[Finding]) -> list[Finding]:
    """The findings that forbid enabling the drives: every ERROR-severity one (the hardware
    contradicts the configuration; SETTING findings are fixed by writing, INFO ones are
    unverifiable)."""
    return [f for f in findings if f.severity is Severity.ERROR]


def budget_dict(budget: BusBudget) -> dict[str, Any]:
    """The budget as plain data (for ``--json``): loads in percent of the bitrate."""
    return {
        "bitrate": budget.bitrate,
        "period_ns": budget.period_ns,
        "cyclic_percent": round(budget.cyclic_percent, 3),
        "total_percent": round(budget.total_percent, 3),
        "limit_percent": budget.limit_percent,
        "fits": budget.fits,
        "rows": [
            {
                "name": r.name,
                "cob_id": r.cob_id,
                "data_bytes": r.data_bytes,
                "kind": r.kind.value,
                "frames_per_s": r.frames_per_s,
                "bits_worst": r.bits_worst,
            }
            for r in budget.rows
        ],
    }


def _budget_findings(budget: BusBudget) -> list[Finding]:
    if budget.fits:
        return []
    return [
        Finding(
            FindingKind.BUS_LOAD_EXCEEDED,
            None,
            f"<= {budget.limit_percent:g} %",
            f"{budget.cyclic_percent:.1f} %",
            f"SYNC + cyclic PDOs need {budget.cyclic_percent:.1f} % worst-case bus load at "
            f"{budget.bitrate} bit/s, above the {budget.limit_percent:g} % limit; raise the "
            "transmission type (send less often) of status PDOs or shorten their mapping",
        )
    ]


def _write_all(
    bus: can.BusABC,
    cfg: SeekerConfig,
    disc: _Discovery,
    handles: dict[int, tuple[_Node, bool, set[str]]],
) -> tuple[list[str], list[Finding]]:
    """--write: configure every found, matching node; refuse the contradicting ones."""
    expected = expected_nodes(cfg)
    wrote: list[str] = []
    failures: list[Finding] = []
    for node_id, (node, writable, dirty) in handles.items():
        exp = expected[node_id]
        if exp.role is NodeRole.SIM_CONTROL:
            continue
        if not writable:
            failures.append(
                Finding(
                    FindingKind.WRITE_REFUSED,
                    node_id,
                    "a node matching the configuration",
                    "mismatch (see above)",
                    f"node {node_id} ({exp.name}): not written, its "
                    "identity/profile/modes contradict the configuration",
                )
            )
            continue
        actions, errs = _write_node(node, exp, dirty, disc.states.get(node_id), bus)
        wrote.extend(actions)
        failures.extend(errs)
    return wrote, failures


def probe(
    bus: can.BusABC,
    cfg: SeekerConfig,
    *,
    write: bool = False,
    timeout_s: float = 0.3,
    listen_s: float | None = None,
) -> ProbeReport:
    """Scan ``bus`` and compare it with ``cfg`` (see the module docstring).

    bus: an open python-can bus nobody else is reading during the probe (it stays open).
    timeout_s: SDO answer timeout per transfer [s]. listen_s: how long to listen for
    heartbeats [s] (default: 2.5 configured heartbeat periods, at least 0.25 s).
    Raises BusError when the bus fails; every mismatch is a finding, not an exception.
    """
    network = canopen.Network(bus)
    # own notifier with a short receive timeout: stop() below must really end its thread, or
    # it would steal frames from whoever reads the bus next (bring-up, the control loop)
    try:
        network.notifier = can.Notifier(bus, network.listeners, NOTIFIER_RECV_S)
    except (can.CanError, ValueError) as exc:
        raise BusError(f"cannot listen on the bus: {exc}") from exc
    try:
        disc = _scan(bus, network, _listen_s(cfg) if listen_s is None else listen_s)
        _confirm_missing(network, cfg, disc, timeout_s)
        reports, findings, handles = _inspect(network, cfg, disc, timeout_s)
        wrote: list[str] = []
        if write:
            wrote, failures = _write_all(bus, cfg, disc, handles)
            time.sleep(0.05)
            for stale in list(network.nodes):
                del network[stale]
            reports, findings, _ = _inspect(network, cfg, disc, timeout_s)
            findings = failures + findings
    except can.CanError as exc:
        raise BusError(f"the bus failed during the probe: {exc}") from exc
    finally:
        network.notifier.stop(1.0 + 10 * NOTIFIER_RECV_S)
        for node_id in list(network.nodes):
            del network[node_id]
    budget = budget_from_config(cfg)
    return ProbeReport(reports, findings + _budget_findings(budget), budget, wrote)
