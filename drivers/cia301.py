"""CiA 301 node configuration on canopen's objects: the one service bring-up and the probe use.

- :func:`connect_network` / :func:`release_network`: a ``canopen.Network`` on a bus seeker
  opened, with canopen's own notifier (``Network(bus)`` + ``Network.connect()``) on a short
  receive cycle, and stopping that notifier (the bus stays open for the control loop);
- :class:`Device`: one ``canopen.RemoteNode`` with the object dictionary of what seeker
  touches (:func:`object_dictionary`), SDO answer timeout and retries set on canopen's
  ``SdoClient`` (``RESPONSE_TIMEOUT``, ``MAX_RETRIES``), NMT through canopen's ``NmtMaster``;
- PDOs through canopen's ``PdoMap``: :meth:`Device.read_pdo` (``PdoMap.read()``) and
  :meth:`Device.save_pdo` (``PdoMap.save()``: disable, transmission type, mapping, enable, in
  canopen's order);
- :func:`pdo_slots`: which RPDO/TPDO of a node carries which configured PDO (drive: RPDO1 =
  rpdo_torque, RPDO2 = rpdo_control, TPDO1 = tpdo_motion, TPDO2 = tpdo_status; sensor:
  TPDO1 = tpdo_input), as the CiA 301 predefined connection set numbers their COB-IDs.

canopen's SDO client logs every timeout it aborts at ERROR level ("Transfer aborted by
client ..."), and its network logs "An error has caused receiving of messages to stop" before
raising the notifier's error; seeker reports those failures itself, so :func:`connect_network`
quiets them.
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable
from canopen.pdo.base import PdoMap
from canopen.sdo.base import SdoVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError, SdoError

from drivers.cia402 import Obj
from drivers.config import MappingEntry, PdoConfig, SeekerConfig
from drivers.nmt import NmtCommand
from drivers.pdo import OBJECT_TYPES, DataType, mapping_entry, object_type

#: receive cycle of the canopen notifier (bounds how long stopping it takes) [s]
NOTIFIER_CYCLE_S = 0.02
#: the same on a bus that dispatches synchronously (``bus.dispatches_synchronously``, the
#: in-process twin: a recv costs no system call, and a trial stops its notifier several times)
SYNCHRONOUS_NOTIFIER_CYCLE_S = 0.005
#: PDO COB-ID bit 31: PDO does not exist / is disabled
PDO_INVALID = 1 << 31
#: RPDOs/TPDOs 1..PDO_SLOTS are in the object dictionary of every Device
PDO_SLOTS = 4
#: mapping entries per PDO (CiA 301: at most 64; 8 bytes hold at most 8 useful ones here)
MAPPING_ENTRIES = 8

__all__ = [
    "PDO_INVALID",
    "Device",
    "PdoDirection",
    "PdoReading",
    "PdoSlot",
    "SdoAbortedError",
    "SdoCommunicationError",
    "SdoError",
    "connect_network",
    "object_dictionary",
    "pdo_slots",
    "release_network",
]


def _without_receive_stopped(record: logging.LogRecord) -> bool:
    """Drop canopen's "An error has caused receiving of messages to stop": the error it
    raises right after is reported by the command, in one line (a lost link, say)."""
    return not str(record.msg).startswith("An error has caused receiving of messages to stop")


def connect_network(bus: can.BusABC, cycle_s: float | None = None) -> canopen.Network:
    """A ``canopen.Network`` on the opened ``bus``, connected (canopen's notifier runs).
    ``cycle_s``: the notifier's receive cycle (default: by the kind of bus, see above)."""
    for name in ("canopen.sdo.client", "canopen.pdo.base"):
        logging.getLogger(name).setLevel(logging.CRITICAL)
    logging.getLogger("canopen.network").addFilter(_without_receive_stopped)
    if cycle_s is None:
        synchronous = getattr(bus, "dispatches_synchronously", False)
        cycle_s = SYNCHRONOUS_NOTIFIER_CYCLE_S if synchronous else NOTIFIER_CYCLE_S
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = cycle_s
    return network.connect()


def resume_network(network: canopen.Network) -> None:
    """Start the notifier of a released network again on its bus."""
    if network.notifier is None:
        network.connect()


def release_network(network: canopen.Network, timeout_s: float = 1.0) -> None:
    """Stop the network's notifier (its thread ends within one cycle); the bus stays open,
    for whoever reads it next (the control loop). Idempotent."""
    if network.notifier is not None:
        network.notifier.stop(timeout_s + 10 * network.NOTIFIER_CYCLE)
        network.notifier = None


# --------------------------------------------------------------------------- dictionary


def _variable(index: int, sub: int, data_type: int, name: str) -> ODVariable:
    var = ODVariable(name, index, sub)
    var.data_type = data_type
    var.access_type = "rw"
    return var


def _record(index: int, name: str, subs: Mapping[int, int]) -> ODRecord:
    record = ODRecord(name, index)
    for sub, data_type in subs.items():
        record.add_member(_variable(index, sub, data_type, f"{name} {sub}"))
    return record


_U8, _U16, _U32 = DataType.UNSIGNED8, DataType.UNSIGNED16, DataType.UNSIGNED32


def object_dictionary(mapped: tuple[MappingEntry, ...] = ()) -> ObjectDictionary:
    """The objects seeker reads and writes on its drives and sensor: device type, identity,
    heartbeat, RPDO/TPDO 1..4 communication and mapping records, the CiA 402/401 objects of
    :data:`drivers.pdo.OBJECT_TYPES`, the encoder resolution 0x608F and the supported modes
    0x6502, plus every object in ``mapped`` (the configured PDO mappings; an unknown one is
    UNSIGNED of its mapped width)."""
    od = ObjectDictionary()
    od.add_object(_variable(Obj.DEVICE_TYPE, 0, _U32, "Device type"))
    od.add_object(_variable(Obj.PRODUCER_HEARTBEAT_TIME, 0, _U16, "Producer heartbeat time"))
    od.add_object(_record(Obj.IDENTITY, "Identity", {0: _U8, 1: _U32, 2: _U32, 3: _U32, 4: _U32}))
    for comm, mapping, label in (
        (Obj.RPDO1_COMM, Obj.RPDO1_MAPPING, "RPDO"),
        (Obj.TPDO1_COMM, Obj.TPDO1_MAPPING, "TPDO"),
    ):
        for n in range(PDO_SLOTS):
            od.add_object(_record(comm + n, f"{label}{n + 1} communication", {1: _U32, 2: _U8}))
            entries = {0: _U8} | {k: _U32 for k in range(1, MAPPING_ENTRIES + 1)}
            od.add_object(_record(mapping + n, f"{label}{n + 1} mapping", entries))
    od.add_object(_record(0x608F, "Position encoder resolution", {0: _U8, 1: _U32, 2: _U32}))
    od.add_object(_variable(Obj.SUPPORTED_DRIVE_MODES, 0, _U32, "Supported drive modes"))
    types = dict(OBJECT_TYPES)
    for entry in mapped:
        types.setdefault((entry[0], entry[1]), object_type(entry))
    records: dict[int, dict[int, int]] = {}
    for (index, sub), data_type in types.items():
        if sub == 0:
            od.add_object(_variable(index, 0, data_type, f"0x{index:04X}"))
        else:
            records.setdefault(index, {0: _U8})[sub] = data_type
    for index, subs in records.items():
        od.add_object(_record(index, f"0x{index:04X}", subs))
    return od


def configured_mappings(cfg: SeekerConfig) -> tuple[MappingEntry, ...]:
    """Every object the configuration maps into a PDO."""
    pdos = [p for d in cfg.drives for p in (d.rpdo_torque, d.rpdo_control) if p is not None]
    pdos += [p for d in cfg.drives for p in (d.tpdo_motion, d.tpdo_status) if p is not None]
    pdos.append(cfg.sensor.tpdo_input)
    return tuple(e for p in pdos for e in p.mapping)


# --------------------------------------------------------------------------- PDO slots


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


@dataclass(frozen=True)
class PdoReading:
    """A PDO's parameters as read from the node: the raw COB-ID entry (bit 31 = disabled),
    the transmission type and the mapping (entries canopen could not resolve included)."""

    cob_word: int
    transmission_type: int
    mapping: tuple[MappingEntry, ...]

    @property
    def enabled(self) -> bool:
        return not self.cob_word & PDO_INVALID

    @property
    def cob_id(self) -> int:
        return self.cob_word & 0x1FFFFFFF

    def matches(self, pdo: PdoConfig) -> bool:
        """Enabled, with the configured COB-ID, transmission type and mapping."""
        return self.enabled and (self.cob_id, self.transmission_type, self.mapping) == (
            pdo.cob_id,
            pdo.transmission_type,
            tuple(pdo.mapping),
        )


# --------------------------------------------------------------------------- one device


class Device:
    """One remote node seeker configures: a canopen RemoteNode on ``network`` whose SDO
    client waits ``timeout_s`` per answer and sends each request up to ``attempts`` times.

    Reads and writes raise canopen's ``SdoAbortedError`` (the device said no) and
    ``SdoCommunicationError`` (no valid answer, also for an answer of the wrong size)."""

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        *,
        od: ObjectDictionary | None = None,
        timeout_s: float = 0.3,
        attempts: int = 2,
    ) -> None:
        self.node_id = node_id
        self.node = canopen.RemoteNode(node_id, od if od is not None else object_dictionary())
        self.node.sdo.RESPONSE_TIMEOUT = timeout_s
        self.node.sdo.MAX_RETRIES = max(1, attempts)
        self.network = network
        #: (index, subindex) of the last SDO download (names the object a PdoMap.save failed on)
        self.last_access: tuple[int, int] = (0, 0)
        #: every SDO download that succeeded: (index, subindex, data)
        self.downloads: list[tuple[int, int, bytes]] = []
        download = self.node.sdo.download

        def tracked_download(index: int, subindex: int, data: bytes, force: bool = False) -> None:
            self.last_access = (index, subindex)
            download(index, subindex, data, force)
            self.downloads.append((index, subindex, bytes(data)))

        self.node.sdo.download = tracked_download
        network.add_node(self.node)

    def remove(self) -> None:
        """Take the node off the network (its SDO/heartbeat subscriptions go with it)."""
        if self.node_id in self.network:
            del self.network[self.node_id]

    def _var(self, index: int, sub: int) -> SdoVariable:
        obj = self.node.sdo[index]
        return obj if isinstance(obj, SdoVariable) else obj[sub]

    def read(self, index: int, sub: int = 0) -> int:
        """The value of index:sub, decoded with its data type (signed where it is)."""
        try:
            return int(self._var(index, sub).raw)
        except struct.error as exc:
            raise SdoCommunicationError(f"answer of the wrong size: {exc}") from None

    def write(self, index: int, sub: int, value: int) -> None:
        """Write index:sub = value (encoded with its data type)."""
        try:
            self._var(index, sub).raw = value
        except struct.error as exc:
            raise SdoAbortedError(0x06070010) from exc  # value does not fit the data type

    def nmt(self, command: NmtCommand) -> None:
        """Send an NMT command to this node (canopen's NmtMaster)."""
        self.node.nmt.send_command(int(command))

    def _map(self, slot: PdoSlot) -> PdoMap:
        maps = self.node.rpdo if slot.direction is PdoDirection.RPDO else self.node.tpdo
        return maps[slot.number]

    def read_pdo(self, slot: PdoSlot) -> PdoReading:
        """The PDO's parameters (``PdoMap.read()``, plus the entry count for objects it could
        not resolve, which are then read as raw mapping words)."""
        pdo_map = self._map(slot)
        pdo_map.read()
        count = int(pdo_map.map_array[0].raw)
        mapping = tuple((v.index, v.subindex, v.length) for v in pdo_map.map)
        if count != len(mapping):
            words = [self.read(slot.mapping_index, k) for k in range(1, min(count, 64) + 1)]
            mapping = tuple(mapping_entry(w) for w in words)
        assert pdo_map.cob_id is not None and pdo_map.trans_type is not None
        cob_word = pdo_map.cob_id | (0 if pdo_map.enabled else PDO_INVALID)
        return PdoReading(cob_word, int(pdo_map.trans_type), mapping)

    def save_pdo(self, slot: PdoSlot) -> None:
        """Configure the PDO as ``slot.pdo`` says (``PdoMap.save()``: disable, transmission
        type, mapping, enable)."""
        pdo_map = self._map(slot)
        pdo_map.clear()
        pdo_map.cob_id = slot.pdo.cob_id
        pdo_map.trans_type = slot.pdo.transmission_type
        pdo_map.enabled = True
        for index, sub, bits in slot.pdo.mapping:
            pdo_map.add_variable(index, sub, bits)
        pdo_map.save()

    def configure_pdo(self, slot: PdoSlot) -> bool:
        """Read the PDO; save the configured one when it differs. True when it was written."""
        if self.read_pdo(slot).matches(slot.pdo):
            return False
        self.save_pdo(slot)
        return True
