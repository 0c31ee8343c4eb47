"""drivers.probe against scripted CANopen devices on python-can's virtual bus.

Each fake device is an expedited SDO server over a dictionary of objects (built from the
configuration the way a conforming drive would hold them), with an optional heartbeat. The
tests then change one thing at a time and check the exact finding. The end-to-end tests
against the simulator are in test_deploy_sim.py.
"""

from __future__ import annotations

import itertools
import json
import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import replace
from pathlib import Path

import can
import pytest

from drivers.config import DriveConfig, PdoConfig, SeekerConfig, SimControlConfig
from drivers.probe import (
    CST_SUPPORTED_BIT,
    ENCODER_RESOLUTION,
    FindingKind,
    NodeRole,
    ProbeReport,
    Severity,
    decode_mapping_entry,
    encode_mapping_entry,
    expected_nodes,
    pdo_slots,
    probe,
)

ROOT = Path(__file__).resolve().parents[1]
_channels = itertools.count()

#: the real-arm shape without a simulation-control node (fakes do not model one)
CFG = replace(SeekerConfig(), sim_control=SimControlConfig(node_id=0))

Objects = dict[tuple[int, int], tuple[bytes, bool]]  # (index, sub) -> (value, writable)


def _u(value: int, size: int, signed: bool = False) -> bytes:
    return value.to_bytes(size, "little", signed=signed)


def _pdo_objects(objs: Objects, comm: int, pdo: PdoConfig) -> None:
    objs[(comm, 1)] = (_u(pdo.cob_id, 4), True)
    objs[(comm, 2)] = (_u(pdo.transmission_type, 1), True)
    objs[(comm + 0x200, 0)] = (_u(len(pdo.mapping), 1), True)
    for i, e in enumerate(pdo.mapping, start=1):
        objs[(comm + 0x200, i)] = (_u(encode_mapping_entry(e), 4), True)


def drive_objects(d: DriveConfig) -> Objects:
    """What a conforming drive for ``d`` holds."""
    objs: Objects = {
        (0x1000, 0): (_u(0x00020192, 4), False),  # CiA 402
        (0x1017, 0): (_u(d.heartbeat_ms, 2), True),
        (0x1018, 1): (_u(d.identity.vendor_id, 4), False),
        (0x1018, 2): (_u(d.identity.product_code, 4), False),
        (0x1018, 3): (_u(d.identity.revision, 4), False),
        (0x6060, 0): (_u(0, 1), True),
        (0x6064, 0): (_u(-(d.encoder_counts_per_rev // 4), 4, signed=True), False),
        (0x6072, 0): (_u(d.max_torque_permille, 2), True),
        (0x6076, 0): (_u(round(d.rated_torque_nm * 1000), 4), False),
        (0x6502, 0): (_u(CST_SUPPORTED_BIT | 0x80, 4), False),
        (ENCODER_RESOLUTION, 1): (_u(d.encoder_counts_per_rev, 4), False),
        (ENCODER_RESOLUTION, 2): (_u(1, 4), False),
    }
    assert d.rpdo_torque and d.rpdo_control and d.tpdo_motion and d.tpdo_status
    _pdo_objects(objs, 0x1400, d.rpdo_torque)
    _pdo_objects(objs, 0x1401, d.rpdo_control)
    _pdo_objects(objs, 0x1800, d.tpdo_motion)
    _pdo_objects(objs, 0x1801, d.tpdo_status)
    return objs


def sensor_objects(cfg: SeekerConfig) -> Objects:
    s = cfg.sensor
    objs: Objects = {
        (0x1000, 0): (_u(0x00010191, 4), False),  # CiA 401
        (0x1017, 0): (_u(s.heartbeat_ms, 2), True),
        (0x1018, 1): (_u(s.identity.vendor_id, 4), False),
        (0x1018, 2): (_u(s.identity.product_code, 4), False),
        (0x1018, 3): (_u(s.identity.revision, 4), False),
    }
    _pdo_objects(objs, 0x1800, s.tpdo_input)
    return objs


class FakeNode:
    """An expedited SDO server (and heartbeat producer) for one node id."""

    def __init__(
        self, node_id: int, objects: Objects, *, heartbeat: bool = True, sdo: bool = True
    ) -> None:
        self.node_id = node_id
        self.objects = objects
        self.heartbeat = heartbeat
        self.sdo = sdo
        self.nmt_state = 0x7F
        self.nmt_commands: list[int] = []

    def value(self, index: int, sub: int) -> int:
        return int.from_bytes(self.objects[(index, sub)][0], "little")

    def on_frame(self, msg: can.Message, send: Callable[[int, bytes], None]) -> None:
        cob = msg.arbitration_id
        if cob == 0 and len(msg.data) == 2 and msg.data[1] in (0, self.node_id):
            self.nmt_commands.append(msg.data[0])
            self.nmt_state = {0x01: 0x05, 0x02: 0x04, 0x80: 0x7F}.get(msg.data[0], self.nmt_state)
            return
        if cob != 0x600 + self.node_id or not self.sdo or self.nmt_state == 0x04:
            return
        data = bytes(msg.data)
        ccs = data[0] >> 5
        index, sub = struct.unpack_from("<HB", data, 1)
        key = (index, sub)
        if ccs == 2:  # upload
            if key not in self.objects:
                send(0x580 + self.node_id, self._abort(index, sub, 0x06020000))
                return
            value = self.objects[key][0]
            n = len(value)
            send(
                0x580 + self.node_id,
                bytes([0x43 | (4 - n) << 2]) + data[1:4] + value + bytes(4 - n),
            )
        elif ccs == 1:  # expedited download
            n = 4 - (data[0] >> 2 & 3) if data[0] & 0x01 else 4
            if key not in self.objects:
                send(0x580 + self.node_id, self._abort(index, sub, 0x06020000))
            elif not self.objects[key][1]:
                send(0x580 + self.node_id, self._abort(index, sub, 0x06010002))
            else:
                self.objects[key] = (data[4 : 4 + n], True)
                send(0x580 + self.node_id, bytes([0x60]) + data[1:4] + bytes(4))

    @staticmethod
    def _abort(index: int, sub: int, code: int) -> bytes:
        return bytes([0x80]) + struct.pack("<HBI", index, sub, code)


class FakeBus:
    """Fake nodes behind one end of a virtual bus; the probe gets the other end."""

    def __init__(self, nodes: list[FakeNode]) -> None:
        channel = f"probe-test-{next(_channels)}"
        self.channel = channel
        self.device_bus = can.Bus(interface="virtual", channel=channel)
        self.probe_bus = can.Bus(interface="virtual", channel=channel)
        self.nodes = nodes
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._hb_thread = threading.Thread(target=self._beat, daemon=True)
        #: every frame the probe sent (what the nodes received)
        self.heard: list[can.Message] = []

    def send(self, cob: int, data: bytes) -> None:
        self.device_bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))

    def _serve(self) -> None:
        while not self._stop.is_set():
            msg = self.device_bus.recv(0.05)
            if msg is not None:
                self.heard.append(msg)
                for n in self.nodes:
                    n.on_frame(msg, self.send)

    def _beat(self) -> None:
        while not self._stop.wait(0.05):
            for n in self.nodes:
                if n.heartbeat:
                    self.send(0x700 + n.node_id, bytes([n.nmt_state]))

    def __enter__(self) -> FakeBus:
        self._thread.start()
        self._hb_thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self._hb_thread.join()
        self.device_bus.shutdown()
        self.probe_bus.shutdown()

    def probe(self, cfg: SeekerConfig = CFG, **kw: object) -> ProbeReport:
        return probe(self.probe_bus, cfg, timeout_s=1.0, listen_s=0.15, **kw)  # type: ignore[arg-type]


def conforming(cfg: SeekerConfig = CFG) -> list[FakeNode]:
    return [
        FakeNode(cfg.drives[0].node_id, drive_objects(cfg.drives[0])),
        FakeNode(cfg.drives[1].node_id, drive_objects(cfg.drives[1])),
        FakeNode(cfg.sensor.node_id, sensor_objects(cfg)),
    ]


@pytest.fixture
def nodes() -> Iterator[list[FakeNode]]:
    yield conforming()


def only(report: ProbeReport, kind: FindingKind) -> list[str]:
    """Messages of findings of ``kind``; asserts no finding of another non-info kind."""
    others = [f for f in report.findings if f.kind is not kind and f.severity is not Severity.INFO]
    assert not others, [f.message for f in others]
    return [f.message for f in report.findings if f.kind is kind]


# --------------------------------------------------------------------------- pure helpers


def test_mapping_entry_round_trip() -> None:
    for entry in [(0x6064, 0, 32), (0x6000, 1, 8), (0x2100, 0, 32)]:
        assert decode_mapping_entry(encode_mapping_entry(entry)) == entry
    assert encode_mapping_entry((0x6064, 0, 32)) == 0x60640020


def test_expected_nodes_and_slots_follow_the_configuration() -> None:
    cfg = SeekerConfig()
    exp = expected_nodes(cfg)
    assert {n: e.role for n, e in exp.items()} == {
        1: NodeRole.DRIVE,
        2: NodeRole.DRIVE,
        3: NodeRole.SENSOR,
        0x7D: NodeRole.SIM_CONTROL,
    }
    slots = pdo_slots(cfg, 2)
    assert [(s.key, s.comm_index, s.mapping_index) for s in slots] == [
        ("rpdo_torque", 0x1400, 0x1600),
        ("rpdo_control", 0x1401, 0x1601),
        ("tpdo_motion", 0x1800, 0x1A00),
        ("tpdo_status", 0x1801, 0x1A01),
    ]
    assert slots[2].pdo.cob_id == 0x182
    assert 0x7D not in expected_nodes(CFG)


# --------------------------------------------------------------------------- probe


def test_conforming_devices_are_ok(nodes: list[FakeNode]) -> None:
    with FakeBus(nodes) as bus:
        report = bus.probe()
    assert report.ok, [f.message for f in report.findings]
    assert [n.node_id for n in report.nodes if n.found] == [1, 2, 3]
    assert report.nodes[0].readings["encoder"] == "1048576 counts/rev"
    assert "CST yes" in report.nodes[0].readings["supported modes"]
    assert report.nodes[1].readings["position"].startswith("-262144 counts = -1.5708 rad (-90.00°)")
    assert report.budget.fits
    # read-only: no NMT command was sent
    assert all(not n.nmt_commands for n in nodes)


def test_missing_node_is_reported(nodes: list[FakeNode]) -> None:
    with FakeBus(nodes[:1] + nodes[2:]) as bus:
        report = bus.probe()
    assert not report.ok
    (msg,) = only(report, FindingKind.MISSING_NODE)
    assert "node 2 (elbow) is not on the bus" in msg


def test_node_found_by_sdo_without_heartbeat(nodes: list[FakeNode]) -> None:
    nodes[1].heartbeat = False
    with FakeBus(nodes) as bus:
        report = bus.probe()
    assert report.ok, [f.message for f in report.findings]
    assert report.nodes[1].nmt_state is None and report.nodes[1].found


def test_unexpected_node_with_a_drives_identity_hints_the_id(nodes: list[FakeNode]) -> None:
    nodes[1].node_id = 6
    with FakeBus(nodes) as bus:
        report = bus.probe()
    kinds = report.kinds()
    assert kinds == {FindingKind.MISSING_NODE, FindingKind.UNEXPECTED_NODE}
    unexpected = next(f for f in report.findings if f.kind is FindingKind.UNEXPECTED_NODE)
    assert unexpected.node_id == 6
    assert "set nodes.elbow.node_id = 6" in unexpected.message
    missing = next(f for f in report.findings if f.kind is FindingKind.MISSING_NODE)
    assert "node 6 has its identity" in missing.message


def test_identity_mismatch_names_the_field(nodes: list[FakeNode]) -> None:
    nodes[0].objects[(0x1018, 3)] = (_u(0x00020000, 4), False)
    with FakeBus(nodes) as bus:
        report = bus.probe()
    (msg,) = only(report, FindingKind.IDENTITY_MISMATCH)
    assert "node 1 (shoulder)" in msg and "differs in revision" in msg
    f = report.findings_for(1)[0]
    assert f.expected.endswith("revision 0x00010000") and f.actual.endswith("revision 0x00020000")


def test_drive_without_cst_mode(nodes: list[FakeNode]) -> None:
    nodes[1].objects[(0x6502, 0)] = (_u(0x000000FF, 4), False)  # pp..csv, no cst
    with FakeBus(nodes) as bus:
        report = bus.probe()
    (msg,) = only(report, FindingKind.CST_UNSUPPORTED)
    assert "0x6502 = 0x000000FF" in msg and "node 2" in msg


def test_wrong_device_profile(nodes: list[FakeNode]) -> None:
    nodes[2].objects[(0x1000, 0)] = (_u(0x00020192, 4), False)  # a drive where the sensor is
    with FakeBus(nodes) as bus:
        report = bus.probe()
    (msg,) = only(report, FindingKind.DEVICE_TYPE_MISMATCH)
    assert "CiA 402" in msg and "expected CiA 401" in msg


def test_rated_torque_mismatch(nodes: list[FakeNode]) -> None:
    nodes[0].objects[(0x6076, 0)] = (_u(5500, 4), False)
    with FakeBus(nodes) as bus:
        report = bus.probe()
    (msg,) = only(report, FindingKind.RATED_TORQUE_MISMATCH)
    assert "5.500 N·m" in msg and "rated_torque_nm = 6.0" in msg


def test_encoder_resolution_mismatch_and_unknown(nodes: list[FakeNode]) -> None:
    nodes[0].objects[(ENCODER_RESOLUTION, 1)] = (_u(1 << 17, 4), False)
    del nodes[1].objects[(ENCODER_RESOLUTION, 1)]
    with FakeBus(nodes) as bus:
        report = bus.probe()
    (msg,) = only(report, FindingKind.ENCODER_RESOLUTION_MISMATCH)
    assert "131072 counts/rev" in msg and "encoder_counts_per_rev = 1048576" in msg
    unknown = [f for f in report.findings if f.kind is FindingKind.ENCODER_RESOLUTION_UNKNOWN]
    assert [f.node_id for f in unknown] == [2] and unknown[0].severity is Severity.INFO


def test_pdo_mismatches_are_settings(nodes: list[FakeNode]) -> None:
    nodes[0].objects[(0x1A00, 1)] = (_u(encode_mapping_entry((0x6063, 0, 32)), 4), True)
    nodes[1].objects[(0x1801, 1)] = (_u(0x80000282, 4), True)
    nodes[1].objects[(0x1801, 2)] = (_u(1, 1), True)
    with FakeBus(nodes) as bus:
        report = bus.probe()
    assert not report.ok
    assert all(f.severity is Severity.SETTING for f in report.findings)
    by_kind = {f.kind: f for f in report.findings}
    assert set(by_kind) == {
        FindingKind.PDO_MAPPING_MISMATCH,
        FindingKind.PDO_DISABLED,
        FindingKind.PDO_TRANSMISSION_TYPE_MISMATCH,
    }
    m = by_kind[FindingKind.PDO_MAPPING_MISMATCH]
    assert m.node_id == 1 and "TPDO1 (tpdo_motion)" in m.message
    assert m.actual == "[6063:00/32, 606C:00/32]" and m.expected == "[6064:00/32, 606C:00/32]"
    t = by_kind[FindingKind.PDO_TRANSMISSION_TYPE_MISMATCH]
    assert (t.node_id, t.expected, t.actual) == (2, "2", "1")


def test_stopped_node_is_one_finding_and_write_wakes_it(nodes: list[FakeNode]) -> None:
    """A node left NMT STOPPED (e.g. by an old trial) answers NMT only: read-only, one clear
    finding (no SDO timeouts per object); --write sends NMT pre-operational and checks it."""
    nodes[2].nmt_state = 0x04  # STOPPED: heartbeats only
    with FakeBus(nodes) as bus:
        report = bus.probe()
        assert nodes[2].nmt_commands == []  # read-only: no NMT command
        (msg,) = only(report, FindingKind.NODE_STOPPED)
        assert "node 3 (sensor) is NMT STOPPED" in msg and "--write" in msg
        assert not report.ok and report.findings_for(3)[0].severity is Severity.SETTING
        assert "identity" not in report.nodes[2].readings  # nothing else was asked
        fixed = bus.probe(write=True)
    assert fixed.ok, [f.message for f in fixed.findings]
    assert nodes[2].nmt_commands == [0x80] and nodes[2].nmt_state == 0x7F
    assert any("was STOPPED, NMT enter pre-operational: it answers" in w for w in fixed.wrote)


def test_node_without_heartbeat_silent_to_sdo(nodes: list[FakeNode]) -> None:
    nodes[2].heartbeat = False
    nodes[2].nmt_state = 0x04  # stopped, heartbeat off: looks missing; --write wakes it
    with FakeBus(nodes) as bus:
        (msg,) = only(bus.probe(), FindingKind.MISSING_NODE)
        assert "node 3 (sensor) is not on the bus" in msg
        fixed = bus.probe(write=True)
    assert fixed.ok, [f.message for f in fixed.findings]
    assert any("was silent, NMT enter pre-operational: it answers" in w for w in fixed.wrote)


def _chatter(bus: FakeBus, cob: int, data: bytes, stop: threading.Event) -> None:
    while not stop.wait(0.005):
        bus.send(cob, data)


@pytest.mark.parametrize(
    ("cob", "data", "kind", "text"),
    [
        (0x080, b"", FindingKind.FOREIGN_SYNC_PRODUCER, "another node sends SYNC (0x080)"),
        (
            0x201,
            b"\xe8\x03",
            FindingKind.FOREIGN_PDO_TRAFFIC,
            "another node sends on the shoulder's torque RPDO (0x201)",
        ),
        (0x000, b"\x01\x00", FindingKind.FOREIGN_NMT_MASTER, "another NMT master"),
        (
            0x602,
            b"\x40\x00\x10\x00\x00\x00\x00\x00",
            FindingKind.FOREIGN_SDO_CLIENT,
            "another SDO client sends SDO requests to the elbow (0x602)",
        ),
    ],
)
def test_foreign_producer_is_found_before_anything_is_sent(
    nodes: list[FakeNode], cob: int, data: bytes, kind: FindingKind, text: str
) -> None:
    """The probe listens first: frames on a COB-ID this master produces are a finding."""
    stop = threading.Event()
    with FakeBus(nodes) as bus:
        chatter = threading.Thread(target=_chatter, args=(bus, cob, data, stop), daemon=True)
        chatter.start()
        try:
            report = bus.probe()
        finally:
            stop.set()
            chatter.join()
    found = [f for f in report.findings if f.kind is kind]
    assert len(found) == 1 and text in found[0].message, [f.message for f in report.findings]
    assert found[0].severity is Severity.ERROR and not report.ok
    assert report.traffic[cob] >= 1
    assert all(n == 0 for c, n in report.traffic.items() if c != cob)


def test_probe_write_refuses_another_master_and_sends_nothing(nodes: list[FakeNode]) -> None:
    """``probe --write`` while another master sends SYNC: ForeignMasterError (one line, exit
    2 in the CLI) naming the COB-ID, and not one frame from the probe reached the nodes."""
    from drivers.foreign import ForeignMasterError

    stop = threading.Event()
    with FakeBus(nodes) as bus:
        chatter = threading.Thread(target=_chatter, args=(bus, 0x080, b"", stop), daemon=True)
        chatter.start()
        try:
            with pytest.raises(ForeignMasterError) as err:
                bus.probe(write=True)
        finally:
            stop.set()
            chatter.join()
        text = str(err.value)
        assert "\n" not in text
        assert text.startswith("another master is active on this bus: SYNC (0x080) ")
        assert text.endswith(
            "before seeker probe --write sent anything: stop it first; nothing was sent"
        )
        assert bus.heard == []


def test_a_quiet_bus_has_no_foreign_producer(nodes: list[FakeNode]) -> None:
    with FakeBus(nodes) as bus:
        report = bus.probe()
    sdo_requests = {0x600 + n.node_id for n in nodes}
    assert report.ok
    assert set(report.traffic) == {0x000, 0x080, 0x201, 0x202, 0x301, 0x302} | sdo_requests
    assert not any(report.traffic.values())


def test_bus_load_budget_exceeded() -> None:
    cfg = CFG
    every_sync = [
        PdoConfig(d.tpdo_status.cob_id, 1, d.tpdo_status.mapping)
        for d in cfg.drives
        if d.tpdo_status
    ]
    drives = (
        replace(cfg.drives[0], tpdo_status=every_sync[0]),
        replace(cfg.drives[1], tpdo_status=every_sync[1]),
    )
    heavy = replace(cfg, bus=replace(cfg.bus, bitrate=500_000), drives=drives)
    with FakeBus(conforming(heavy)) as bus:
        report = bus.probe(heavy)
    (msg,) = only(report, FindingKind.BUS_LOAD_EXCEEDED)
    assert not report.budget.fits
    assert f"{report.budget.cyclic_percent:.1f} %" in msg


def test_write_sets_only_what_differs_and_reads_back(nodes: list[FakeNode]) -> None:
    nodes[0].objects[(0x6072, 0)] = (_u(500, 2), True)
    nodes[1].objects[(0x1A01, 2)] = (_u(encode_mapping_entry((0x603F, 0, 16)), 4), True)
    nodes[1].nmt_state = 0x05
    with FakeBus(nodes) as bus:
        before = bus.probe()
        after = bus.probe(write=True)
    assert before.kinds() == {FindingKind.MAX_TORQUE_MISMATCH, FindingKind.PDO_MAPPING_MISMATCH}
    assert after.ok, [f.message for f in after.findings]
    assert nodes[0].value(0x6072, 0) == 3000
    assert nodes[1].value(0x1A01, 2) == encode_mapping_entry((0x6077, 0, 16))
    assert nodes[0].value(0x6060, 0) == 10 and nodes[1].value(0x6060, 0) == 10
    # node 2 was operational: pre-operational for the write, then started again
    assert nodes[1].nmt_commands == [0x80, 0x01]
    # the sensor matched: nothing written, no NMT
    assert nodes[2].nmt_commands == []
    assert not any("node 3" in w for w in after.wrote)


def test_write_refuses_a_mismatching_identity_and_reports_read_only(nodes: list[FakeNode]) -> None:
    nodes[0].objects[(0x1018, 2)] = (_u(0x1234, 4), False)
    nodes[0].objects[(0x6072, 0)] = (_u(500, 2), True)
    nodes[1].objects[(0x1400, 2)] = (_u(255, 1), False)  # static PDO parameters
    with FakeBus(nodes) as bus:
        report = bus.probe(write=True)
    assert nodes[0].value(0x6072, 0) == 500  # untouched
    assert nodes[0].nmt_commands == []
    refused = [f for f in report.findings if f.kind is FindingKind.WRITE_REFUSED]
    assert [f.node_id for f in refused] == [1]
    failed = [f for f in report.findings if f.kind is FindingKind.WRITE_FAILED]
    assert failed and all(f.node_id == 2 for f in failed)
    assert "read-only" in failed[0].message and "0x1400:02" in failed[0].message


# --------------------------------------------------------------------------- seeker probe


def _cli(bus: FakeBus, *extra: str) -> int:
    from tools.cli import main

    return main(["probe", "-i", "virtual", "-c", bus.channel, "--listen", "0.15", *extra])


def _real_arm_toml(tmp_path: Path) -> Path:
    """configs/sim.toml with no simulation-control node (the fakes model real hardware)."""
    text = (ROOT / "configs" / "sim.toml").read_text(encoding="utf-8")
    text = text.replace("node_id = 0x7D", "node_id = 0")
    path = tmp_path / "arm.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_cli_exit_codes_and_table(
    nodes: list[FakeNode], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg_path = str(_real_arm_toml(tmp_path))
    with FakeBus(nodes) as bus:
        assert _cli(bus, "--config", cfg_path) == 0
        ok_out = capsys.readouterr().out
        nodes[1].objects[(0x6076, 0)] = (_u(2500, 4), False)
        assert _cli(bus, "--config", cfg_path) == 1
        bad_out = capsys.readouterr().out
    assert "OK: the bus matches the configuration" in ok_out
    assert "   2  elbow" in ok_out and "cyclic worst case" in ok_out
    assert "rated-torque-mismatch" in bad_out and "MISMATCH: 1 error(s)" in bad_out


def test_cli_json(
    nodes: list[FakeNode], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    del nodes[2]
    with FakeBus(nodes) as bus:
        assert _cli(bus, "--config", str(_real_arm_toml(tmp_path)), "--json") == 1
    doc = json.loads(capsys.readouterr().out)
    assert doc["ok"] is False
    assert [f["kind"] for f in doc["findings"]] == ["missing-node"]
    assert doc["findings"][0]["node_id"] == 3
    assert doc["budget"]["fits"] is True and doc["budget"]["cyclic_percent"] > 0


def test_cli_bad_input_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main

    assert main(["probe", "--sdo-timeout", "0"]) == 2
    assert "--sdo-timeout = 0.0 is invalid" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # python-can's -i choices: argparse says it
        main(["probe", "-i", "no-such-interface"])
    assert exc.value.code == 2
    assert "invalid choice: 'no-such-interface'" in capsys.readouterr().err
