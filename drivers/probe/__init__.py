"""Bus probe: compare what is on a CANopen bus with what a :class:`SeekerConfig` expects.

:func:`probe` is read-only by default. It first listens (:data:`traffic.LISTEN_FIRST_S`) for
frames on the COB-IDs this master produces (SYNC, the drives' RPDOs, NMT): any is a foreign
producer (:mod:`~drivers.probe.traffic`). Then it listens for heartbeats and boot-ups, scans
all node ids with an SDO read of 0x1000 (SDO reads never change a node's state; no NMT
command is sent; :mod:`~drivers.probe.scan`), then SDO-reads from every node it found:
device type 0x1000, identity 0x1018, heartbeat 0x1017 (:mod:`~drivers.probe.identity`), the
PDO communication/mapping parameters the configuration uses (:mod:`~drivers.probe.pdos`);
from drivers also supported modes 0x6502 (must include cyclic synchronous torque, bit 9),
mode 0x6060, max torque 0x6072, rated torque 0x6076 and encoder resolution 0x608F
(:mod:`~drivers.probe.drive`). A node whose heartbeat says NMT STOPPED answers nothing but
NMT: it is one ``node-stopped`` finding. Every difference becomes a
:class:`~drivers.probe.report.Finding`; the report also carries the worst-case bus load of
the configured cyclic PDO set (:mod:`drivers.budget`).

With ``write=True`` it first sends NMT pre-operational to every expected node that is
STOPPED or silent, then configures the expected nodes from the configuration (NMT
pre-operational, then only what differs of 0x6060 = 10, 0x6072, 0x1017 and the PDO
parameters; then back to OPERATIONAL if its heartbeat said so; :mod:`~drivers.probe.write`)
and reads everything back. It never writes to a node whose identity, device profile or
supported modes contradict the configuration.

:func:`check_nodes` runs the same per-node checks through nodes someone else already has on
a running network (bring-up refuses to enable on every :func:`refusals` finding). SDO, NMT
and PDO access is :mod:`drivers.cia301`'s, on canopen's objects.
"""

from __future__ import annotations

import time

import can

from drivers.budget import budget_from_config
from drivers.cia301 import (
    PdoDirection,
    PdoSlot,
    connect_network,
    pdo_slots,
    release_network,
)
from drivers.config import SeekerConfig
from drivers.errors import BusError
from drivers.pdo import mapping_entry, mapping_word
from drivers.probe.checker import READ_ATTEMPTS
from drivers.probe.drive import CST_SUPPORTED_BIT, ENCODER_RESOLUTION
from drivers.probe.expected import DRIVE_PROFILE, SENSOR_PROFILE, ExpectedNode, expected_nodes
from drivers.probe.nodes import check_nodes, inspect
from drivers.probe.report import (
    Finding,
    FindingKind,
    NodeReport,
    NodeRole,
    ProbeReport,
    Severity,
    refusals,
)
from drivers.probe.scan import confirm_missing, scan, wake
from drivers.probe.scan import listen_s as heartbeat_window_s
from drivers.probe.traffic import (
    LISTEN_FIRST_S,
    budget_findings,
    foreign_findings,
    listen_for_producers,
    master_cob_ids,
)
from drivers.probe.write import write_all

#: the mapping word codec (one encoder: :func:`drivers.pdo.mapping_word`)
encode_mapping_entry = mapping_word
decode_mapping_entry = mapping_entry

__all__ = [
    "CST_SUPPORTED_BIT",
    "DRIVE_PROFILE",
    "ENCODER_RESOLUTION",
    "LISTEN_FIRST_S",
    "READ_ATTEMPTS",
    "SENSOR_PROFILE",
    "ExpectedNode",
    "Finding",
    "FindingKind",
    "NodeReport",
    "NodeRole",
    "PdoDirection",
    "PdoSlot",
    "ProbeReport",
    "Severity",
    "check_nodes",
    "decode_mapping_entry",
    "encode_mapping_entry",
    "expected_nodes",
    "pdo_slots",
    "probe",
    "refusals",
]


def probe(
    bus: can.BusABC,
    cfg: SeekerConfig,
    *,
    write: bool = False,
    timeout_s: float = 0.3,
    listen_s: float | None = None,
    listen_first_s: float = LISTEN_FIRST_S,
) -> ProbeReport:
    """Scan ``bus`` and compare it with ``cfg`` (see the module docstring).

    bus: an open python-can bus nobody else is reading during the probe (it stays open).
    timeout_s: SDO answer timeout per transfer [s]. listen_s: how long to listen for
    heartbeats [s] (default: 2.5 configured heartbeat periods, at least 0.25 s).
    listen_first_s: how long to listen for foreign producers before sending anything [s].
    Raises BusError when the bus fails; every mismatch is a finding, not an exception.
    """
    window = heartbeat_window_s(cfg) if listen_s is None else listen_s
    try:
        # canopen's notifier on a short receive cycle: release_network() must really end
        # its thread, or it would steal frames from whoever reads the bus next
        network = connect_network(bus)
    except (can.CanError, ValueError) as exc:
        raise BusError(f"cannot listen on the bus: {exc}") from exc
    try:
        traffic = listen_for_producers(network, master_cob_ids(cfg), listen_first_s)
        disc = scan(bus, network, window)
        confirm_missing(network, cfg, disc, timeout_s)
        wrote = wake(network, cfg, disc, timeout_s) if write else []
        reports, findings, handles = inspect(network, cfg, disc, timeout_s)
        if write:
            actions, failures = write_all(cfg, disc, handles)
            wrote += actions
            time.sleep(0.05)
            for stale in list(network.nodes):
                del network[stale]
            reports, findings, _ = inspect(network, cfg, disc, timeout_s)
            findings = failures + findings
    except can.CanError as exc:
        raise BusError(f"the bus failed during the probe: {exc}") from exc
    finally:
        release_network(network)
        for node_id in list(network.nodes):
            del network[node_id]
    budget = budget_from_config(cfg)
    findings = foreign_findings(cfg, traffic, listen_first_s) + findings
    return ProbeReport(reports, findings + budget_findings(budget), budget, wrote, traffic)
