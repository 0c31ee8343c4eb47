"""What the probe reports: findings (kind, severity), node reports and the whole report."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any

from drivers.budget import BusBudget
from drivers.nmt import NmtState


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
    NODE_STOPPED = "node-stopped"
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
    FOREIGN_SYNC_PRODUCER = "foreign-sync-producer"
    FOREIGN_PDO_TRAFFIC = "foreign-pdo-traffic"
    FOREIGN_NMT_MASTER = "foreign-nmt-master"
    WRITE_REFUSED = "write-refused"
    WRITE_FAILED = "write-failed"

    @property
    def severity(self) -> Severity:
        return _SEVERITY.get(self, Severity.ERROR)


_SEVERITY: dict[FindingKind, Severity] = {
    FindingKind.ENCODER_RESOLUTION_UNKNOWN: Severity.INFO,
    FindingKind.WRITE_REFUSED: Severity.INFO,
    FindingKind.NODE_STOPPED: Severity.SETTING,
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
    """Result of :func:`drivers.probe.probe`. ok: no ERROR and no SETTING finding.
    traffic: frames seen per COB-ID this master produces while the probe listened first."""

    nodes: list[NodeReport]
    findings: list[Finding]
    budget: BusBudget
    wrote: list[str] = field(default_factory=list)
    traffic: dict[int, int] = field(default_factory=dict)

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
            "budget": self.budget.to_dict(),
            "traffic": {f"0x{cob:03X}": n for cob, n in sorted(self.traffic.items())},
            "wrote": list(self.wrote),
        }


def refusals(findings: list[Finding]) -> list[Finding]:
    """The findings that forbid enabling the drives: every ERROR-severity one (the hardware
    contradicts the configuration; SETTING findings are fixed by writing, INFO ones are
    unverifiable)."""
    return [f for f in findings if f.severity is Severity.ERROR]
