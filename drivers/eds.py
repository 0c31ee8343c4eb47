"""EDS generator: the electronic data sheets of the simulated devices, from the configuration.

:func:`render_eds` writes the CiA 306 EDS of the shoulder drive, the elbow drive or the
sensor for a :class:`~drivers.config.SeekerConfig`: identity 0x1018, producer heartbeat
0x1017, PDO communication (COB-ID, transmission type) and mapping records, rated torque
0x6076 [mN·m], max torque 0x6072 [per mille], the position encoder resolution 0x608F
(sub 1 encoder increments = ``encoder_counts_per_rev``, sub 2 motor revolutions = 1) and
the SYNC COB-ID 0x1005. A COB-ID equal to its CiA 301 default for the node
(``0x180 + node id`` ...) is written as ``$NODEID+0x180`` so that the file follows the node
id it is loaded with; any other COB-ID is written as it is.

The shipped ``drivers/data/seeker_{shoulder,elbow,sensor}.eds`` are ``render_eds(SeekerConfig())``
(tests/test_wire_eds.py keeps them equal). Regenerate them after changing a default::

    .venv/bin/python -m drivers.eds --write     # rewrite drivers/data/seeker_*.eds
    .venv/bin/python -m drivers.eds --check     # exit 1 when a shipped file is stale

:func:`object_dictionary` parses the rendered text with canopen: the simulator serves the
dictionary of its own configuration, so it can pose as other hardware (other identities,
node ids, encoder resolution, PDO mapping).
"""

from __future__ import annotations

import argparse
import io
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum, IntEnum
from pathlib import Path

from canopen.objectdictionary import ObjectDictionary

from drivers.config import (
    DATA_DIR,
    DriveConfig,
    PdoConfig,
    SeekerConfig,
    check_relations,
    read_config,
)
from drivers.errors import ConfigError
from drivers.pdo import DataType, mapping_word

#: devices with a generated EDS (the sim-control node's EDS is hand-written)
DEVICES = ("shoulder", "elbow", "sensor")

#: CiA 402 device type 0x1000: servo drive profile 402 (bit 17: servo)
_DEVICE_TYPE_DRIVE = 0x00020192
#: CiA 401 device type 0x1000: profile 401, digital inputs (bit 16)
_DEVICE_TYPE_INPUTS = 0x00010191
#: 0x6502 supported drive modes: cyclic synchronous torque (bit 9) only
_SUPPORTED_MODES_CST = 1 << 9
#: 0x605A quick stop option code: slow down on the quick stop ramp, then switch on disabled
_QUICK_STOP_OPTION = 2
#: fixed file dates: the output depends on the configuration only
_DATE = "12-12-2026"
_TIME = "12:00PM"


class ObjectCode(IntEnum):
    """CiA 306 object codes (EDS ``ObjectType=``)."""

    VAR = 0x7
    ARRAY = 0x8
    RECORD = 0x9


class Access(Enum):
    """EDS ``AccessType=`` values."""

    RO = "ro"
    RW = "rw"
    RWW = "rww"  # read-write, written by an RPDO
    CONST = "const"


@dataclass(frozen=True)
class Var:
    """One variable (an object or a sub-index). default is the EDS text (``0x00000080``,
    ``100`` or ``$NODEID+0x180``)."""

    name: str
    data_type: DataType
    access: Access
    default: str
    pdo_mapping: bool = False


@dataclass(frozen=True)
class Entry:
    """One object of the dictionary: a VAR (``var``) or an ARRAY/RECORD (``subs``)."""

    index: int
    name: str
    code: ObjectCode
    var: Var | None = None
    subs: tuple[tuple[int, Var], ...] = ()


def _hex32(value: int) -> str:
    return f"0x{value:08X}"


def _var(index: int, name: str, dt: DataType, access: Access, default: str, pdo: bool) -> Entry:
    return Entry(index, name, ObjectCode.VAR, Var(name, dt, access, default, pdo))


def _sub0(
    count: int, access: Access = Access.CONST, name: str = "Highest sub-index supported"
) -> Var:
    return Var(name, DataType.UNSIGNED8, access, str(count))


def _cob_text(cob_id: int, base: int, node_id: int) -> str:
    """``$NODEID+0x180`` when cob_id is the node's default at ``base``, else the COB-ID."""
    return f"$NODEID+0x{base:X}" if cob_id == base + node_id else _hex32(cob_id)


def _pdo_entries(pdo: PdoConfig, number: int, is_rpdo: bool, node_id: int) -> tuple[Entry, Entry]:
    """Communication and mapping records of RPDO/TPDO ``number`` (1-based)."""
    kind = "Receive" if is_rpdo else "Transmit"
    comm_index = (0x1400 if is_rpdo else 0x1800) + number - 1
    base = (0x200 if is_rpdo else 0x180) + 0x100 * (number - 1)
    comm_subs: list[tuple[int, Var]] = [
        (0, _sub0(2 if is_rpdo else 5)),
        (1, Var("COB-ID", DataType.UNSIGNED32, Access.RW, _cob_text(pdo.cob_id, base, node_id))),
        (2, Var("Transmission type", DataType.UNSIGNED8, Access.RW, str(pdo.transmission_type))),
    ]
    if not is_rpdo:
        comm_subs.append((3, Var("Inhibit time", DataType.UNSIGNED16, Access.RW, "0")))
        comm_subs.append((5, Var("Event timer", DataType.UNSIGNED16, Access.RW, "0")))
    comm = Entry(
        comm_index,
        f"{kind} PDO {number} communication parameter",
        ObjectCode.RECORD,
        subs=tuple(comm_subs),
    )
    map_subs: list[tuple[int, Var]] = [
        (0, _sub0(len(pdo.mapping), Access.RW, "Number of mapped objects"))
    ]
    for k, (idx, sub, bits) in enumerate(pdo.mapping, 1):
        raw = mapping_word((idx, sub, bits))
        map_subs.append((k, Var(f"Mapped object {k}", DataType.UNSIGNED32, Access.RW, _hex32(raw))))
    mapping = Entry(
        comm_index + 0x200,
        f"{kind} PDO {number} mapping parameter",
        ObjectCode.RECORD,
        subs=tuple(map_subs),
    )
    return comm, mapping


def _common(
    device_type: int, heartbeat_ms: int, vendor: int, product: int, rev: int
) -> list[Entry]:
    """0x1000, 0x1001, 0x1018 (mandatory), 0x1014, 0x1017."""
    identity = (
        (0, _sub0(4)),
        (1, Var("Vendor-ID", DataType.UNSIGNED32, Access.RO, _hex32(vendor))),
        (2, Var("Product code", DataType.UNSIGNED32, Access.RO, _hex32(product))),
        (3, Var("Revision number", DataType.UNSIGNED32, Access.RO, _hex32(rev))),
        (4, Var("Serial number", DataType.UNSIGNED32, Access.RO, _hex32(0))),
    )
    return [
        _var(0x1000, "Device type", DataType.UNSIGNED32, Access.RO, _hex32(device_type), False),
        _var(0x1001, "Error register", DataType.UNSIGNED8, Access.RO, "0", False),
        Entry(0x1018, "Identity object", ObjectCode.RECORD, subs=identity),
        _var(0x1014, "COB-ID EMCY", DataType.UNSIGNED32, Access.RO, "$NODEID+0x80", False),
        _var(
            0x1017,
            "Producer heartbeat time",
            DataType.UNSIGNED16,
            Access.RW,
            str(heartbeat_ms),
            False,
        ),
    ]


def _drive_entries(cfg: SeekerConfig, d: DriveConfig) -> list[Entry]:
    i = d.identity
    out = _common(_DEVICE_TYPE_DRIVE, d.heartbeat_ms, i.vendor_id, i.product_code, i.revision)
    consumer = (
        (0, _sub0(1)),
        (1, Var("Consumer heartbeat time 1", DataType.UNSIGNED32, Access.RW, _hex32(0))),
    )
    out += [
        _var(
            0x1005,
            "COB-ID SYNC",
            DataType.UNSIGNED32,
            Access.RW,
            _hex32(cfg.control.sync_cob_id),
            False,
        ),
        Entry(0x1016, "Consumer heartbeat time", ObjectCode.ARRAY, subs=consumer),
    ]
    assert d.rpdo_torque and d.rpdo_control and d.tpdo_motion and d.tpdo_status
    for n, pdo in enumerate((d.rpdo_torque, d.rpdo_control), 1):
        out += _pdo_entries(pdo, n, True, d.node_id)
    for n, pdo in enumerate((d.tpdo_motion, d.tpdo_status), 1):
        out += _pdo_entries(pdo, n, False, d.node_id)
    resolution = (
        (0, _sub0(2)),
        (
            1,
            Var(
                "Encoder increments", DataType.UNSIGNED32, Access.RO, str(d.encoder_counts_per_rev)
            ),
        ),
        (2, Var("Motor revolutions", DataType.UNSIGNED32, Access.RO, "1")),
    )
    i16, i32, u16 = DataType.INTEGER16, DataType.INTEGER32, DataType.UNSIGNED16
    ro, rw, rww = Access.RO, Access.RW, Access.RWW
    out += [
        _var(0x603F, "Error code", u16, ro, "0", True),
        _var(0x6040, "Controlword", u16, rww, "0", True),
        _var(0x6041, "Statusword", u16, ro, "0", True),
        _var(0x605A, "Quick stop option code", i16, rw, str(_QUICK_STOP_OPTION), False),
        _var(0x6060, "Modes of operation", DataType.INTEGER8, rw, "0", True),
        _var(0x6061, "Modes of operation display", DataType.INTEGER8, ro, "0", True),
        _var(0x6064, "Position actual value", i32, ro, "0", True),
        _var(0x606C, "Velocity actual value", i32, ro, "0", True),
        _var(0x6071, "Target torque", i16, rww, "0", True),
        _var(0x6072, "Max torque", u16, rw, str(d.max_torque_permille), False),
        _var(
            0x6076,
            "Rated torque",
            DataType.UNSIGNED32,
            rw,
            str(round(d.rated_torque_nm * 1000)),
            False,
        ),
        _var(0x6077, "Torque actual value", i16, ro, "0", True),
        Entry(0x608F, "Position encoder resolution", ObjectCode.ARRAY, subs=resolution),
        _var(
            0x6502,
            "Supported drive modes",
            DataType.UNSIGNED32,
            ro,
            _hex32(_SUPPORTED_MODES_CST),
            False,
        ),
    ]
    return out


def _sensor_entries(cfg: SeekerConfig) -> list[Entry]:
    s = cfg.sensor
    i = s.identity
    out = _common(_DEVICE_TYPE_INPUTS, s.heartbeat_ms, i.vendor_id, i.product_code, i.revision)
    out += _pdo_entries(s.tpdo_input, 1, False, s.node_id)
    inputs = (
        (0, _sub0(1)),
        (1, Var("Read input 0x1 to 0x8", DataType.UNSIGNED8, Access.RO, "0", True)),
    )
    out += [
        _var(0x2100, "Detection time us", DataType.UNSIGNED32, Access.RO, "0", True),
        Entry(0x6000, "Read input 8-bit", ObjectCode.ARRAY, subs=inputs),
    ]
    return out


def _mappable(objs: Sequence[Entry]) -> dict[tuple[int, int], Var]:
    """The PDO-mappable variables of a dictionary by (index, sub)."""
    out: dict[tuple[int, int], Var] = {}
    for e in objs:
        subs = ((0, e.var),) if e.var is not None else e.subs
        for sub, var in subs:
            if var.pdo_mapping:
                out[(e.index, sub)] = var
    return out


def _check_mapping(
    device: str, objs: Sequence[Entry], pdos: Sequence[tuple[str, PdoConfig]]
) -> None:
    """Every mapped object exists in the dictionary, is PDO-mappable and has the mapped size."""
    mappable = _mappable(objs)
    for key, pdo in pdos:
        for idx, sub, bits in pdo.mapping:
            var = mappable.get((idx, sub))
            if var is None or var.data_type.bits != bits:
                allowed = ", ".join(
                    f"0x{i:04X}:{s:02X}/{v.data_type.bits}" for (i, s), v in mappable.items()
                )
                raise ConfigError(
                    f"{key}.mapping",
                    f"0x{idx:04X}:{sub:02X}/{bits}",
                    f"an object the {device} can map, with its size in bits: {allowed}",
                )


def entries(cfg: SeekerConfig, device: str) -> list[Entry]:
    """The object dictionary of ``device`` (shoulder, elbow, sensor) for ``cfg``, in the
    order the EDS lists its optional objects. ConfigError for an unknown device or a PDO
    mapping of an object the device does not have."""
    if device == "sensor":
        out = _sensor_entries(cfg)
        _check_mapping(device, out, (("sensor.tpdo_input", cfg.sensor.tpdo_input),))
        return out
    if device not in DEVICES:
        raise ConfigError("eds device", device, f"one of {', '.join(DEVICES)}")
    d = cfg.drive(device)
    out = _drive_entries(cfg, d)
    pdos = []
    for key in ("rpdo_torque", "rpdo_control", "tpdo_motion", "tpdo_status"):
        pdo = getattr(d, key)
        assert isinstance(pdo, PdoConfig)
        pdos.append((f"nodes.{device}.{key}", pdo))
    _check_mapping(device, out, pdos)
    return out


def _section(lines: list[str], header: str, var: Var, code: ObjectCode = ObjectCode.VAR) -> None:
    lines += [
        f"[{header}]",
        f"ParameterName={var.name}",
        f"ObjectType=0x{code:X}",
        f"DataType=0x{var.data_type:04X}",
        f"AccessType={var.access.value}",
        f"DefaultValue={var.default}",
        f"PDOMapping={int(var.pdo_mapping)}",
        "",
    ]


_MANDATORY = (0x1000, 0x1001, 0x1018)


def _is_manufacturer(index: int) -> bool:
    return 0x2000 <= index < 0x6000


def _object_list(lines: list[str], name: str, indices: list[int]) -> None:
    lines += [f"[{name}]", f"SupportedObjects={len(indices)}"]
    lines += [f"{k}=0x{idx:04X}" for k, idx in enumerate(indices, 1)]
    lines.append("")


def render_eds(cfg: SeekerConfig, device: str) -> str:
    """The EDS text of ``device`` ("shoulder", "elbow" or "sensor") for ``cfg``."""
    cfg = check_relations(cfg)
    objs = entries(cfg, device)
    is_drive = device != "sensor"
    if is_drive:
        ident = cfg.drive(device).identity
        description = f"seeker {device} servo drive, CiA 402 cyclic synchronous torque"
        product = f"seeker {device} drive"
    else:
        ident = cfg.sensor.identity
        description = "seeker inductive proximity sensor, CiA 401-style digital input"
        product = "seeker proximity sensor"
    n_rx = sum(1 for e in objs if 0x1400 <= e.index < 0x1600)
    n_tx = sum(1 for e in objs if 0x1800 <= e.index < 0x1A00)
    lines = [
        "[FileInfo]",
        f"FileName=seeker_{device}.eds",
        "FileVersion=1",
        "FileRevision=0",
        "EDSVersion=4.0",
        f"Description={description}",
        f"CreationTime={_TIME}",
        f"CreationDate={_DATE}",
        "CreatedBy=seeker",
        f"ModificationTime={_TIME}",
        f"ModificationDate={_DATE}",
        "ModifiedBy=seeker",
        "",
        "[DeviceInfo]",
        "VendorName=seeker simulated devices",
        f"VendorNumber={_hex32(ident.vendor_id)}",
        f"ProductName={product}",
        f"ProductNumber={_hex32(ident.product_code)}",
        f"RevisionNumber={_hex32(ident.revision)}",
        f"OrderCode=seeker_{device}",
        *(f"BaudRate_{k}={int(k >= 125)}" for k in (10, 20, 50, 125, 250, 500, 800, 1000)),
        "SimpleBootUpMaster=0",
        "SimpleBootUpSlave=1",
        "Granularity=8",
        "DynamicChannelsSupported=0",
        "GroupMessaging=0",
        f"NrOfRXPDO={n_rx}",
        f"NrOfTXPDO={n_tx}",
        "LSS_Supported=0",
        "",
        "[DummyUsage]",
        *(f"Dummy000{k}=0" for k in range(1, 8)),
        "",
        "[Comments]",
        "Lines=2",
        "Line1=Simulated device of the seeker project (sim/), rendered from drivers/config.py.",
        "Line2=Generated by drivers/eds.py (python -m drivers.eds --write); do not edit.",
        "",
    ]
    _object_list(
        lines, "MandatoryObjects", [i for i in _MANDATORY if any(e.index == i for e in objs)]
    )
    _object_list(
        lines,
        "OptionalObjects",
        [e.index for e in objs if e.index not in _MANDATORY and not _is_manufacturer(e.index)],
    )
    _object_list(lines, "ManufacturerObjects", [e.index for e in objs if _is_manufacturer(e.index)])
    for e in sorted(objs, key=lambda x: x.index):
        if e.var is not None:
            _section(lines, f"{e.index:04X}", e.var)
            continue
        lines += [
            f"[{e.index:04X}]",
            f"ParameterName={e.name}",
            f"ObjectType=0x{e.code:X}",
            f"SubNumber={len(e.subs)}",
            "",
        ]
        for sub, var in e.subs:
            _section(lines, f"{e.index:04X}sub{sub:X}", var)
    while lines and lines[-1] == "":
        lines.pop()
    return "\n".join(lines) + "\n"


def node_id_of(cfg: SeekerConfig, device: str) -> int:
    """The node id of ``device`` in ``cfg``."""
    return cfg.sensor.node_id if device == "sensor" else cfg.drive(device).node_id


def object_dictionary(cfg: SeekerConfig, device: str) -> ObjectDictionary:
    """canopen's object dictionary of the rendered EDS, for the device's node id."""
    import canopen

    source = io.StringIO(render_eds(cfg, device))
    source.name = f"seeker_{device}.eds"  # canopen picks the parser by the suffix
    return canopen.import_od(source, node_id_of(cfg, device))


def shipped_path(device: str, directory: Path = DATA_DIR) -> Path:
    """Where the packaged EDS of ``device`` lives."""
    return directory / f"seeker_{device}.eds"


def stale_files(cfg: SeekerConfig, directory: Path = DATA_DIR) -> list[Path]:
    """The shipped EDS files that differ from (or are missing for) ``render_eds(cfg, ...)``."""
    out = []
    for device in DEVICES:
        path = shipped_path(device, directory)
        try:
            current = path.read_text(encoding="ascii")
        except OSError:
            current = None
        if current != render_eds(cfg, device):
            out.append(path)
    return out


def write_files(cfg: SeekerConfig, directory: Path = DATA_DIR) -> list[Path]:
    """Write ``seeker_<device>.eds`` for every device into ``directory``; the paths written."""
    out = []
    for device in DEVICES:
        path = shipped_path(device, directory)
        path.write_text(render_eds(cfg, device), encoding="ascii", newline="\n")
        out.append(path)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m drivers.eds [--write | --check] [--config FILE] [--dir DIR]``."""
    p = argparse.ArgumentParser(prog="python -m drivers.eds", description=__doc__.splitlines()[0])
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--write", action="store_true", help="rewrite the EDS files")
    mode.add_argument("--check", action="store_true", help="exit 1 when a file is stale")
    mode.add_argument("--show", choices=DEVICES, help="print one device's EDS")
    p.add_argument("--config", default=None, metavar="FILE", help="seeker TOML configuration")
    p.add_argument("--dir", default=str(DATA_DIR), help="directory of the EDS files")
    args = p.parse_args(argv)
    try:
        cfg = read_config(args.config)
        directory = Path(args.dir)
        if args.show:
            sys.stdout.write(render_eds(cfg, args.show))
            return 0
        if args.write:
            if not directory.is_dir():
                raise ConfigError("--dir", str(directory), "an existing directory")
            for path in write_files(cfg, directory):
                print(f"wrote {path}")
            return 0
        stale = stale_files(cfg, directory)
        for path in stale:
            print(f"stale: {path} (regenerate: python -m drivers.eds --write)")
        if not stale:
            print(f"up to date: {', '.join(str(shipped_path(d, directory)) for d in DEVICES)}")
        return 1 if stale else 0
    except ConfigError as exc:
        print(f"python -m drivers.eds: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
