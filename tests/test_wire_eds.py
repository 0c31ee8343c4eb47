"""The EDS generator (drivers.eds): the shipped files are its output for the defaults, they
load with canopen and agree with the configuration, and a simulator built from another
configuration serves the object dictionary of that configuration over SDO."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import canopen
import pytest
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

from drivers.cia301 import connect_network as network_on
from drivers.cia402 import Obj
from drivers.config import DriveConfig, Identity, PdoConfig, SeekerConfig
from drivers.eds import DEVICES, main, object_dictionary, render_eds, stale_files
from drivers.errors import ConfigError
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
    0x608F,
    0x6502,
]
ENCODER_RESOLUTION = 0x608F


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


def _check_drive(od: canopen.ObjectDictionary, cfg: SeekerConfig, d: DriveConfig) -> None:
    for obj in DRIVE_OBJECTS:
        assert obj in od, f"0x{obj:04X} missing from seeker_{d.name}.eds"
    _check_identity(od, d.identity)
    assert _default(od, Obj.PRODUCER_HEARTBEAT_TIME) == d.heartbeat_ms
    assert _default(od, Obj.MAX_TORQUE) == d.max_torque_permille
    assert _default(od, Obj.RATED_TORQUE) == round(d.rated_torque_nm * 1000)  # mN·m
    assert _default(od, Obj.SUPPORTED_DRIVE_MODES) & (1 << 9)  # cyclic synchronous torque
    assert _default(od, ENCODER_RESOLUTION, 1) == d.encoder_counts_per_rev
    assert _default(od, ENCODER_RESOLUTION, 2) == 1  # motor revolutions (gear ratio 1)
    assert _default(od, Obj.COB_ID_SYNC) == cfg.control.sync_cob_id
    for comm, mapping, pdo in (
        (0x1400, 0x1600, d.rpdo_torque),
        (0x1401, 0x1601, d.rpdo_control),
        (0x1800, 0x1A00, d.tpdo_motion),
        (0x1801, 0x1A01, d.tpdo_status),
    ):
        assert pdo is not None
        _check_pdo(od, comm, mapping, pdo)


def _check_sensor(od: canopen.ObjectDictionary, cfg: SeekerConfig) -> None:
    s = cfg.sensor
    for obj in (0x1000, 0x1018, 0x1017, 0x6000, 0x2100, 0x1800, 0x1A00):
        assert obj in od
    _check_identity(od, s.identity)
    assert _default(od, 0x1000) & 0xFFFF == 401  # CiA 401 device profile
    _check_pdo(od, 0x1800, 0x1A00, s.tpdo_input)


@pytest.mark.parametrize("index", [0, 1])
def test_shipped_drive_eds_matches_the_configuration(index: int) -> None:
    d = CFG.drives[index]
    _check_drive(canopen.import_od(str(_eds(d.name)), d.node_id), CFG, d)


def test_shipped_sensor_eds_matches_the_configuration() -> None:
    _check_sensor(canopen.import_od(str(_eds("sensor")), CFG.sensor.node_id), CFG)


@pytest.mark.parametrize("device", DEVICES)
def test_shipped_files_are_the_generator_output(device: str) -> None:
    shipped = _eds(device).read_text(encoding="ascii")
    assert shipped == render_eds(CFG, device), (
        f"drivers/data/seeker_{device}.eds is stale: run `python -m drivers.eds --write`"
    )


def test_check_and_write_round_trip(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--check", "--dir", str(tmp_path)]) == 1  # nothing there yet
    assert "stale" in capsys.readouterr().out
    assert main(["--write", "--dir", str(tmp_path)]) == 0
    assert stale_files(CFG, tmp_path) == []
    assert main(["--check", "--dir", str(tmp_path)]) == 0
    (tmp_path / "seeker_elbow.eds").write_text("[FileInfo]\n", encoding="ascii")
    assert stale_files(CFG, tmp_path) == [tmp_path / "seeker_elbow.eds"]
    assert main(["--write", "--dir", str(tmp_path / "missing")]) == 2
    assert "--dir" in capsys.readouterr().err


def _other_hardware() -> SeekerConfig:
    """Other node ids, identities, encoder resolutions, heartbeat, a TPDO with another
    COB-ID and the status TPDO mapping the error code instead of the torque."""
    sh, el = CFG.drives
    shoulder = DriveConfig(
        name="shoulder",
        node_id=5,
        identity=Identity(0x0000029C, 0x00012345, 0x00020003),
        rated_torque_nm=4.5,
        max_torque_permille=2500,
        encoder_counts_per_rev=1 << 17,
        heartbeat_ms=50,
        tpdo_motion=PdoConfig(0x190, 1, ((0x6064, 0, 32), (0x606C, 0, 32))),
    )
    elbow = replace(
        DriveConfig(
            name="elbow",
            node_id=6,
            identity=Identity(0x0000029C, 0x00012346, 0x00020003),
            rated_torque_nm=el.rated_torque_nm,
            max_torque_permille=el.max_torque_permille,
            encoder_counts_per_rev=4096,
        ),
        tpdo_status=PdoConfig(0x286, 2, ((0x6041, 0, 16), (0x603F, 0, 16))),
    )
    sensor = replace(
        CFG.sensor,
        node_id=7,
        identity=Identity(0x0000029C, 0x00000777, 0x00000001),
        tpdo_input=PdoConfig(0x187, 255, ((0x6000, 1, 8), (0x2100, 0, 32))),
    )
    assert sh.node_id != shoulder.node_id
    return replace(CFG, drives=(shoulder, elbow), sensor=sensor)


def test_rendered_eds_follows_another_configuration() -> None:
    hw = _other_hardware()
    for d in hw.drives:
        od = object_dictionary(hw, d.name)
        _check_drive(od, hw, d)
        assert _default(od, Obj.COB_ID_EMCY) == 0x80 + d.node_id
    _check_sensor(object_dictionary(hw, "sensor"), hw)
    text = render_eds(hw, "shoulder")
    assert "DefaultValue=0x00000190" in text  # not the node's default: written as it is
    assert "DefaultValue=$NODEID+0x280" in text  # the default follows the node id


def test_mapping_an_object_the_device_lacks_is_refused() -> None:
    bad = PdoConfig(0x281, 2, ((0x6041, 0, 16), (0x6078, 0, 16)))
    hw = replace(CFG, drives=(replace(CFG.drives[0], tpdo_status=bad), CFG.drives[1]))
    with pytest.raises(ConfigError, match=r"nodes.shoulder.tpdo_status.mapping.*0x6078:00/16"):
        render_eds(hw, "shoulder")
    wrong_size = PdoConfig(0x183, 255, ((0x6000, 1, 16),))
    with pytest.raises(ConfigError, match=r"sensor\.tpdo_input\.mapping"):
        render_eds(replace(CFG, sensor=replace(CFG.sensor, tpdo_input=wrong_size)), "sensor")
    with pytest.raises(ConfigError, match="eds device"):
        render_eds(CFG, "wrist")


def _u32(node: canopen.RemoteNode, index: int, sub: int) -> int:
    raw = node.sdo.upload(index, sub)
    return int.from_bytes(raw, "little")


def test_simulator_serves_the_dictionary_of_its_configuration() -> None:
    """SDO reads from a simulator built with other hardware return that hardware's values;
    the master uses an empty dictionary, so nothing comes from the rendered EDS itself."""
    from sim.embedded import run_embedded
    from sim.local_bus import LocalBus

    hw = _other_hardware()
    with run_embedded(hw, "127.0.0.1", 0) as emb:
        bus = LocalBus(emb.server.attach_local("master"))
        network = network_on(bus)
        try:
            for d in hw.drives:
                node = network.add_node(d.node_id, canopen.ObjectDictionary())
                assert _u32(node, Obj.IDENTITY, 1) == d.identity.vendor_id
                assert _u32(node, Obj.IDENTITY, 2) == d.identity.product_code
                assert _u32(node, Obj.IDENTITY, 3) == d.identity.revision
                assert _u32(node, ENCODER_RESOLUTION, 1) == d.encoder_counts_per_rev
                assert _u32(node, ENCODER_RESOLUTION, 2) == 1
                assert _u32(node, Obj.PRODUCER_HEARTBEAT_TIME, 0) == d.heartbeat_ms
                assert _u32(node, Obj.RATED_TORQUE, 0) == round(d.rated_torque_nm * 1000)
                assert _u32(node, Obj.MAX_TORQUE, 0) == d.max_torque_permille
                assert _u32(node, Obj.COB_ID_EMCY, 0) == 0x80 + d.node_id
                for comm, pdo in ((0x1800, d.tpdo_motion), (0x1801, d.tpdo_status)):
                    assert pdo is not None
                    assert _u32(node, comm, 1) == pdo.cob_id
                    assert _u32(node, comm + 0x200, 0) == len(pdo.mapping)
                    for k, (idx, sub, bits) in enumerate(pdo.mapping, 1):
                        assert _u32(node, comm + 0x200, k) == (idx << 16) | (sub << 8) | bits
            s = hw.sensor
            sensor = network.add_node(s.node_id, canopen.ObjectDictionary())
            assert _u32(sensor, Obj.IDENTITY, 2) == s.identity.product_code
            assert _u32(sensor, Obj.TPDO1_COMM, 1) == s.tpdo_input.cob_id
            # no device answers at the default node ids any more
            ghost = network.add_node(CFG.drives[0].node_id, canopen.ObjectDictionary())
            ghost.sdo.RESPONSE_TIMEOUT = 0.2
            ghost.sdo.MAX_RETRIES = 1  # one attempt (0 would retry forever)
            with pytest.raises(canopen.SdoCommunicationError):
                ghost.sdo.upload(Obj.IDENTITY, 1)
        finally:
            network.disconnect()
            bus.shutdown()
