"""Finding the nodes: heartbeats/boot-ups and an SDO read of 0x1000 to every node id, the
nodes' NMT states, and (only with ``--write``) NMT pre-operational for stopped or silent ones.

The scan itself sends no NMT command and changes no node's state (SDO reads never do).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

import can
import canopen

from drivers.cia301 import Device
from drivers.cia402 import Obj
from drivers.config import SeekerConfig
from drivers.errors import BusError
from drivers.link import listen_alive
from drivers.nmt import HEARTBEAT_BASE, NmtCommand, NmtState
from drivers.probe.checker import SdoFailure, read
from drivers.probe.expected import expected_nodes
from drivers.probe.report import NodeRole

SDO_TX_BASE = 0x580
SDO_RX_BASE = 0x600
_SCAN_REQUEST = b"\x40\x00\x10\x00\x00\x00\x00\x00"  # SDO upload 0x1000:00
#: wait after NMT pre-operational for the nodes to act on it [s]
NMT_SETTLE_S = 0.05


class Discovery:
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

    def stopped(self, node_id: int) -> bool:
        """Heard in NMT STOPPED (it answers NMT only) and no SDO answer."""
        return self.states.get(node_id) is NmtState.STOPPED and node_id not in self.sdo_answered


def send(bus: can.BusABC, arbitration_id: int, data: bytes) -> None:
    """Send one frame, retrying briefly on a full transmit queue (small txqueuelen)."""
    msg = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False)
    for _ in range(50):
        try:
            bus.send(msg, timeout=0.05)
            return
        except can.CanError:
            time.sleep(0.002)
    raise BusError(f"cannot send 0x{arbitration_id:03X} on the bus: transmit queue stays full")


def listen_s(cfg: SeekerConfig) -> float:
    """Long enough to see every configured heartbeat 2.5 times (at least 0.25 s)."""
    periods_ms = [d.heartbeat_ms for d in cfg.drives] + [cfg.sensor.heartbeat_ms]
    return min(3.0, max(0.25, 2.5 * max(periods_ms) / 1000.0))


def scan(bus: can.BusABC, network: canopen.Network, window_s: float) -> Discovery:
    """Listen for heartbeats and send one SDO read of 0x1000 to every node id 1..127."""
    disc = Discovery()
    for node_id in range(1, 128):
        network.subscribe(HEARTBEAT_BASE + node_id, disc.on_heartbeat)
        network.subscribe(SDO_TX_BASE + node_id, disc.on_sdo_answer)
    try:
        for node_id in range(1, 128):
            send(bus, SDO_RX_BASE + node_id, _SCAN_REQUEST)
        listen_alive(bus, window_s)
    finally:
        for node_id in range(1, 128):
            network.unsubscribe(HEARTBEAT_BASE + node_id, disc.on_heartbeat)
            network.unsubscribe(SDO_TX_BASE + node_id, disc.on_sdo_answer)
    return disc


def answers(
    network: canopen.Network, node_id: int, timeout_s: float, nmt: NmtCommand | None = None
) -> bool:
    """True when ``node_id`` answers one SDO read of 0x1000 (a value or an abort); with
    ``nmt``, that NMT command (canopen's NmtMaster) goes to the node first."""
    device = Device(network, node_id, timeout_s=timeout_s, attempts=1)
    try:
        if nmt is not None:
            device.nmt(nmt)
            time.sleep(NMT_SETTLE_S)
        answer = read(device, Obj.DEVICE_TYPE, 0)
    finally:
        device.remove()
    return not isinstance(answer, SdoFailure) or answer.code is not None


def confirm_missing(
    network: canopen.Network, cfg: SeekerConfig, disc: Discovery, timeout_s: float
) -> None:
    """Ask every expected node not heard from once more, with the full SDO timeout (a slow
    or loaded bus may answer the scan after the listening window): all at once, so that
    three missing nodes cost one timeout, not three."""
    missing = [node_id for node_id in expected_nodes(cfg) if node_id not in disc.found]
    if not missing:
        return
    with ThreadPoolExecutor(len(missing), thread_name_prefix="probe-sdo") as pool:
        answered = list(pool.map(lambda n: answers(network, n, timeout_s), missing))
    disc.sdo_answered.update(n for n, ok in zip(missing, answered, strict=True) if ok)


def wake(
    network: canopen.Network, cfg: SeekerConfig, disc: Discovery, timeout_s: float
) -> list[str]:
    """--write: NMT pre-operational to every expected drive/sensor that is STOPPED or not
    heard at all (a stopped node with its heartbeat off), then ask it again. Returns the
    actions taken."""
    actions: list[str] = []
    for node_id, exp in expected_nodes(cfg).items():
        if exp.role is NodeRole.SIM_CONTROL:
            continue
        if not disc.stopped(node_id) and node_id in disc.found:
            continue
        was = "STOPPED" if disc.stopped(node_id) else "silent"
        if answers(network, node_id, timeout_s, NmtCommand.ENTER_PRE_OPERATIONAL):
            disc.sdo_answered.add(node_id)
            disc.states[node_id] = NmtState.PRE_OPERATIONAL
            actions.append(f"{exp.label}: was {was}, NMT enter pre-operational: it answers")
        else:
            actions.append(f"{exp.label}: was {was}, NMT enter pre-operational: still silent")
    return actions
