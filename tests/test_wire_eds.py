"""The shipped EDS files load with canopen and agree with the default configuration."""

from __future__ import annotations

from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

from drivers.cia402 import Obj
from drivers.config import Identity, PdoConfig, SeekerConfig
from drivers.pdo import PdoCodec
from drivers.sdo import eds_path

CFG = SeekerConfig()
DRIVE_OBJECTS = [
    0x1000,
    0x1001,
    0x1017,
    0x1018,
    0x6040,
    0x6041,
    0x6060,
    0x6061,
    0x6064,
    0x606C,
    0x6071,
    0x6072,
    0x6076,
    0x6077,
    0x6502,
]


def _eds(name: str) -> Path:
    path = eds_path(name)
    assert path.is_file()
    return path


def _var(od: canopen.ObjectDictionary, index: int, sub: int | None = None) -> ODVariable:
    """The variable index (sub None) or index:sub of an object dictionary."""
    obj = od[index]
    if sub is not None:
        assert isinstance(obj, ODRecord | ODArray), f"0x{index:04X} has no sub-indices"
        obj = obj[sub]
    assert isinstance(obj, ODVariable), f"0x{index:04X} is not a variable"
    return obj


def _default(od: canopen.ObjectDictionary, index: int, sub: int | None = None) -> int:
    value = _var(od, index, sub).default
    assert isinstance(value, int)
    return value


def _check_identity(od: canopen.ObjectDictionary, identity: Identity) -> None:
    assert _default(od, 0x1018, 1) == identity.vendor_id
    assert _default(od, 0x1018, 2) == identity.product_code
    assert _default(od, 0x1018, 3) == identity.revision
    assert od.device_information.vendor_number == identity.vendor_id
    assert od.device_information.product_number == identity.product_code


def _check_pdo(od: canopen.ObjectDictionary, comm: int, mapping: int, pdo: PdoConfig) -> None:
    assert _default(od, comm, 1) == pdo.cob_id
    assert _default(od, comm, 2) == pdo.transmission_type
    assert _default(od, mapping, 0) == len(pdo.mapping)
    codec = PdoCodec.from_config(pdo)
    for k, (idx, sub, bits) in enumerate(pdo.mapping, 1):
        assert _default(od, mapping, k) == (idx << 16) | (sub << 8) | bits
        var = _var(od, idx) if sub == 0 and isinstance(od[idx], ODVariable) else _var(od, idx, sub)
        assert var.pdo_mappable
        # the EDS data type agrees with the codec's object-type table
        assert var.data_type == codec.types[k - 1].code


@pytest.mark.parametrize("index", [0, 1])
def test_drive_eds_matches_the_configuration(index: int) -> None:
    d = CFG.drives[index]
    od = canopen.import_od(str(_eds(d.name)), d.node_id)
    for obj in DRIVE_OBJECTS:
        assert obj in od, f"0x{obj:04X} missing from seeker_{d.name}.eds"
    _check_identity(od, d.identity)
    assert _default(od, Obj.PRODUCER_HEARTBEAT_TIME) == d.heartbeat_ms
    assert _default(od, Obj.MAX_TORQUE) == d.max_torque_permille
    assert _default(od, Obj.RATED_TORQUE) == round(d.rated_torque_nm * 1000)  # mN·m
    assert _default(od, Obj.SUPPORTED_DRIVE_MODES) & (1 << 9)  # cyclic synchronous torque
    assert _default(od, Obj.COB_ID_SYNC) == CFG.control.sync_cob_id
    for comm, mapping, pdo in (
        (0x1400, 0x1600, d.rpdo_torque),
        (0x1401, 0x1601, d.rpdo_control),
        (0x1800, 0x1A00, d.tpdo_motion),
        (0x1801, 0x1A01, d.tpdo_status),
    ):
        assert pdo is not None
        _check_pdo(od, comm, mapping, pdo)


def test_sensor_eds_matches_the_configuration() -> None:
    s = CFG.sensor
    od = canopen.import_od(str(_eds("sensor")), s.node_id)
    for obj in (0x1000, 0x1018, 0x1017, 0x6000, 0x2100, 0x1800, 0x1A00):
        assert obj in od
    _check_identity(od, s.identity)
    assert _default(od, 0x1000) & 0xFFFF == 401  # CiA 401 device profile
    _check_pdo(od, 0x1800, 0x1A00, s.tpdo_input)
