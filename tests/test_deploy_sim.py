"""The simulator poses as unknown hardware; probe (and bring-up) must say exactly what differs.

The simulator runs in-process (``sim.embedded.run_embedded`` on a free port) with its own
SeekerConfig (``hw``, what the "hardware" is); probe and bring-up get another one (``cfg``,
what the configuration file claims), through python-can's socketcand client to its server.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import can
import pytest

from drivers.bus import open_bus, socketcand_spec
from drivers.config import DriveConfig, Identity, PdoConfig, SeekerConfig, SimControlConfig
from drivers.probe import FindingKind, ProbeReport, Severity, probe
from sim.embedded import EmbeddedSimulator, run_embedded

DEFAULT = SeekerConfig()
#: generous: a loaded 2-core machine can delay the simulator's answers by a second
SDO_TIMEOUT_S = 2.0
NO_SIMCTL = SimControlConfig(node_id=0)


@contextmanager
def simulated(hw: SeekerConfig) -> Iterator[tuple[EmbeddedSimulator, can.BusABC]]:
    """The simulator built from ``hw`` and a bus to it for the probe."""
    with run_embedded(hw, "127.0.0.1", 0) as emb:
        # python-can's socketcand client, as `seeker probe` / `seeker trial` use it
        bus = open_bus(socketcand_spec("127.0.0.1", emb.port, hw.bus.channel))
        try:
            yield emb, bus
        finally:
            bus.shutdown()


def run_probe(hw: SeekerConfig, cfg: SeekerConfig = DEFAULT, **kw: bool) -> ProbeReport:
    with simulated(hw) as (_, bus):
        return probe(bus, cfg, listen_s=0.25, timeout_s=SDO_TIMEOUT_S, **kw)


def errors(report: ProbeReport) -> dict[FindingKind, list[str]]:
    """Non-info findings by kind."""
    out: dict[FindingKind, list[str]] = {}
    for f in report.findings:
        if f.severity is not Severity.INFO:
            out.setdefault(f.kind, []).append(f.message)
    return out


def with_drive(cfg: SeekerConfig, index: int, drive: DriveConfig) -> SeekerConfig:
    drives = list(cfg.drives)
    drives[index] = drive
    return replace(cfg, drives=(drives[0], drives[1]))


def test_default_simulator_matches_the_default_configuration() -> None:
    with simulated(DEFAULT) as (emb, bus):
        report = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S)
        true_q = emb.simulator.true_state().q_rad
    assert report.ok, [f.message for f in report.findings]
    assert [(n.node_id, n.found) for n in report.nodes] == [
        (1, True),
        (2, True),
        (3, True),
        (0x7D, True),
    ]
    assert report.nodes[0].readings["rated torque"] == "6.000 N·m"
    assert report.nodes[1].readings["TPDO1"] == "0x182 type 1 [6064:00/32, 606C:00/32]"
    # the position read back, converted with the configured encoder: the arm's true angles
    for node, q in zip(report.nodes[:2], true_q, strict=True):
        rad = float(node.readings["position"].split(" = ")[1].split(" rad")[0])
        assert rad == pytest.approx(q, abs=1e-4)


def test_real_hardware_has_no_simulation_control_node() -> None:
    report = run_probe(replace(DEFAULT, sim_control=NO_SIMCTL))
    assert list(errors(report)) == [FindingKind.MISSING_NODE]
    (msg,) = errors(report)[FindingKind.MISSING_NODE]
    assert msg.startswith("node 125 (sim_control) is not on the bus")
    assert "set sim_control.node_id = 0" in msg


def test_a_real_arm_configuration_sees_the_simulators_extra_node() -> None:
    report = run_probe(DEFAULT, replace(DEFAULT, sim_control=NO_SIMCTL))
    assert list(errors(report)) == [FindingKind.UNEXPECTED_NODE]
    (msg,) = errors(report)[FindingKind.UNEXPECTED_NODE]
    assert "node 125 is on the bus but not in the configuration" in msg
    assert "set sim_control.node_id = 125" in msg


def test_other_identity() -> None:
    d = DEFAULT.drives[1]
    other = replace(d, identity=Identity(0x0000009A, 0x00030923, 0x00010001))
    report = run_probe(with_drive(DEFAULT, 1, other))
    assert list(errors(report)) == [FindingKind.IDENTITY_MISMATCH]
    (f,) = [f for f in report.findings if f.kind is FindingKind.IDENTITY_MISMATCH]
    assert f.node_id == 2
    assert "differs in vendor_id, product_code, revision" in f.message
    assert f.actual == "vendor 0x0000009A product 0x00030923 revision 0x00010001"


def test_missing_node_and_the_same_drive_at_another_id() -> None:
    d = DEFAULT.drives[1]
    moved = replace(
        d, node_id=6, rpdo_torque=None, rpdo_control=None, tpdo_motion=None, tpdo_status=None
    )
    report = run_probe(with_drive(DEFAULT, 1, moved))
    found = errors(report)
    assert set(found) == {FindingKind.MISSING_NODE, FindingKind.UNEXPECTED_NODE}
    assert found[FindingKind.MISSING_NODE] == [
        "node 2 (elbow) is not on the bus (no heartbeat, no SDO answer); node 6 has its "
        "identity: set nodes.elbow.node_id = 6"
    ]
    assert "set nodes.elbow.node_id = 6" in found[FindingKind.UNEXPECTED_NODE][0]


def test_silenced_node_is_missing() -> None:
    with simulated(DEFAULT) as (emb, bus):
        assert emb.simulator.silence_node(3)
        report = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S)
    assert list(errors(report)) == [FindingKind.MISSING_NODE]
    assert errors(report)[FindingKind.MISSING_NODE][0].startswith(
        "node 3 (sensor) is not on the bus"
    )


def test_wrong_pdo_mapping_is_found_and_write_fixes_it() -> None:
    d = DEFAULT.drives[0]
    assert d.tpdo_status is not None
    status = PdoConfig(d.tpdo_status.cob_id, 2, ((0x6041, 0, 16), (0x603F, 0, 16)))
    hw = with_drive(DEFAULT, 0, replace(d, tpdo_status=status))
    with simulated(hw) as (emb, bus):
        report = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S)
        written = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S, write=True)
        again = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S)
        stored = [int(emb.simulator.drives[0].stored(0x1A01, sub)) for sub in (0, 1, 2)]
    assert list(errors(report)) == [FindingKind.PDO_MAPPING_MISMATCH]
    (f,) = [f for f in report.findings if f.kind is FindingKind.PDO_MAPPING_MISMATCH]
    assert f.node_id == 1 and "TPDO2 (tpdo_status)" in f.message
    assert (f.expected, f.actual) == ("[6041:00/16, 6077:00/16]", "[6041:00/16, 603F:00/16]")
    assert written.ok and again.ok, [x.message for x in written.findings + again.findings]
    assert "node 1 (shoulder): 0x1A01:02 = 0x60770010 (TPDO2 entry 2)" in written.wrote
    assert stored == [2, 0x60410010, 0x60770010]


def test_rated_torque_mismatch() -> None:
    hw = with_drive(DEFAULT, 0, replace(DEFAULT.drives[0], rated_torque_nm=4.5))
    report = run_probe(hw)
    assert list(errors(report)) == [FindingKind.RATED_TORQUE_MISMATCH]
    assert "0x6076 = 4.500 N·m" in errors(report)[FindingKind.RATED_TORQUE_MISMATCH][0]


def test_other_encoder_resolution() -> None:
    hw = with_drive(DEFAULT, 1, replace(DEFAULT.drives[1], encoder_counts_per_rev=1 << 17))
    report = run_probe(hw)
    assert list(errors(report)) == [FindingKind.ENCODER_RESOLUTION_MISMATCH]
    assert "131072 counts/rev" in errors(report)[FindingKind.ENCODER_RESOLUTION_MISMATCH][0]


def test_write_sets_the_mode_and_probe_never_changes_nmt_state() -> None:
    with simulated(DEFAULT) as (emb, bus):
        states = [n.nmt_state for n in emb.simulator.nodes]
        modes = [drv.mode for drv in emb.simulator.drives]
        report = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S)
        assert [n.nmt_state for n in emb.simulator.nodes] == states
        assert [drv.mode for drv in emb.simulator.drives] == modes == [0, 0]
        written = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S, write=True)
        assert [drv.mode for drv in emb.simulator.drives] == [10, 10]
    assert report.ok and written.ok
    assert written.wrote == [
        "node 1 (shoulder): 0x6060:00 = 0xa (mode CST)",
        "node 2 (elbow): 0x6060:00 = 0xa (mode CST)",
    ]


def test_cli_over_socketcand(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main

    real = tmp_path / "real.toml"
    sim_toml = Path(__file__).resolve().parents[1] / "configs" / "sim.toml"
    real.write_text(sim_toml.read_text(encoding="utf-8").replace("node_id = 0x7D", "node_id = 0"))
    with run_embedded(DEFAULT, "127.0.0.1", 0) as emb:
        port = str(emb.port)
        assert main(["probe", "--port", port, "--listen", "0.25"]) == 0
        ok_out = capsys.readouterr().out
        assert main(["probe", "--port", port, "--config", str(real), "--json"]) == 1
        doc = json.loads(capsys.readouterr().out)
    assert f"socketcand vcan0@127.0.0.1:{port}" in ok_out and "OK: the bus matches" in ok_out
    assert [(f["kind"], f["node_id"]) for f in doc["findings"] if f["severity"] != "info"] == [
        ("unexpected-node", 125)
    ]
