"""Bring-up against a simulator posing as other hardware; packaged EDS lookup; RT defaults.

The simulator runs in-process (``sim.simulator.run_embedded`` on a free port) from its own
configuration (what the hardware is); the controller's bring-up keeps the default one.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import can
import pytest

from control.bringup import BringUp
from control.pacing import RealtimeContext
from control.telemetry import NullSink
from drivers.bus import open_bus, socketcand_spec
from drivers.cia402 import DriveState, Obj
from drivers.config import ControlConfig, SeekerConfig
from drivers.errors import DeviceError, IdentityMismatchError
from drivers.validation import load_config
from sim.simulator import EmbeddedSimulator, run_embedded

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = SeekerConfig()


class Sent(can.Listener):
    """A second client on the bus: every frame the bring-up sent."""

    def __init__(self) -> None:
        self.frames: list[tuple[int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((msg.arbitration_id, bytes(msg.data)))

    def enable_commands(self, node_id: int) -> int:
        """SDO downloads of controlword 0x6040 = Enable operation (0x0F) to node_id."""
        index = bytes((Obj.CONTROLWORD & 0xFF, Obj.CONTROLWORD >> 8))
        return sum(
            1
            for cob, data in self.frames
            if cob == 0x600 + node_id and data[1:3] == index and data[4] == 0x0F
        )


@contextmanager
def posing_as(hw: SeekerConfig) -> Iterator[tuple[EmbeddedSimulator, can.BusABC, Sent]]:
    """The simulator built from ``hw``, a bus for the bring-up and a listening second bus."""
    with run_embedded(hw, "127.0.0.1", 0) as emb:
        spec = socketcand_spec("127.0.0.1", emb.port, hw.bus.channel)
        bus = open_bus(spec)
        listen = open_bus(spec)
        sent = Sent()
        notifier = can.Notifier(listen, [sent], 0.05)
        try:
            yield emb, bus, sent
        finally:
            notifier.stop()
            listen.shutdown()
            bus.shutdown()


def _refused(hw: SeekerConfig) -> tuple[DeviceError, list[DriveState], Sent]:
    with posing_as(hw) as (emb, bus, sent):
        bring = BringUp(DEFAULT, bus, NullSink())
        with pytest.raises(DeviceError) as err:
            bring.start()
        states = [d.state for d in emb.simulator.drives]  # before shutdown disables anything
        bring.shutdown()
    return err.value, states, sent


def test_bringup_refuses_another_encoder_resolution() -> None:
    elbow = replace(DEFAULT.drives[1], encoder_counts_per_rev=1 << 17)
    hw = replace(DEFAULT, drives=(DEFAULT.drives[0], elbow))
    err, states, sent = _refused(hw)
    text = str(err)
    assert err.node_id == DEFAULT.drives[1].node_id, text
    assert "0x608F" in text and "nodes.elbow.encoder_counts_per_rev = 1048576" in text, text
    assert "131072 counts/rev" in text and "nothing was enabled" in text, text
    assert not isinstance(err, IdentityMismatchError)
    assert DriveState.OPERATION_ENABLED not in states
    assert all(sent.enable_commands(d.node_id) == 0 for d in DEFAULT.drives)


def test_bringup_lists_every_refusal_and_an_identity_comes_as_identity_error() -> None:
    from drivers.config import Identity

    shoulder = replace(DEFAULT.drives[0], identity=Identity(0x9A, 0x30924, 0x10001))
    elbow = replace(DEFAULT.drives[1], rated_torque_nm=2.0)
    err, states, sent = _refused(replace(DEFAULT, drives=(shoulder, elbow)))
    text = str(err)
    assert isinstance(err, IdentityMismatchError) and err.node_id == 1, text
    assert "[identity-mismatch] node 1 (shoulder)" in text, text
    assert "[rated-torque-mismatch] node 2 (elbow)" in text and "rated_torque_nm" in text, text
    assert DriveState.OPERATION_ENABLED not in states
    assert all(sent.enable_commands(d.node_id) == 0 for d in DEFAULT.drives)


def test_bringup_enables_matching_hardware() -> None:
    """The control case of the refusals above: same harness, nothing posed."""
    with posing_as(DEFAULT) as (emb, bus, sent):
        bring = BringUp(DEFAULT, bus, NullSink())
        try:
            bring.start()
            states = [d.state for d in emb.simulator.drives]
        finally:
            bring.shutdown()
    assert states == [DriveState.OPERATION_ENABLED, DriveState.OPERATION_ENABLED]
    assert all(sent.enable_commands(d.node_id) >= 1 for d in DEFAULT.drives)


def test_shutdown_leaves_the_nodes_pre_operational_for_the_next_tool() -> None:
    """After a trial the nodes answer SDO again (NMT pre-operational, not STOPPED), so
    `seeker probe` and the next bring-up can use them (issue 13 item 3)."""
    from drivers.nmt import NmtCommand, NmtState
    from drivers.probe import probe

    with posing_as(DEFAULT) as (emb, bus, sent):
        bring = BringUp(DEFAULT, bus, NullSink())
        try:
            bring.start()
        finally:
            bring.shutdown()
        nodes = [*emb.simulator.drives, emb.simulator.sensor]
        assert [n.nmt_state for n in nodes] == [NmtState.PRE_OPERATIONAL] * 3
        nmt = [data for cob, data in sent.frames if cob == 0]
        assert bytes((NmtCommand.STOP, 1)) not in nmt
        assert nmt[-3:] == [bytes((NmtCommand.ENTER_PRE_OPERATIONAL, n)) for n in (1, 2, 3)]
        report = probe(bus, DEFAULT, timeout_s=2.0)
    assert report.ok, [f.message for f in report.findings]


def test_bringup_saves_a_differing_pdo_through_canopen() -> None:
    """A device whose TPDO2 has another transmission type is reconfigured (PdoMap.save: the
    PDO disabled first, then type, mapping, enabled again) and reads back as configured."""
    elbow = DEFAULT.drives[1]
    assert elbow.tpdo_status is not None
    other = replace(elbow.tpdo_status, transmission_type=4)
    hw = replace(DEFAULT, drives=(DEFAULT.drives[0], replace(elbow, tpdo_status=other)))
    with posing_as(hw) as (_emb, bus, sent):
        bring = BringUp(DEFAULT, bus, NullSink())
        try:
            bring.start()
        finally:
            bring.shutdown()
    writes = [
        data
        for cob, data in sent.frames
        if cob == 0x602 and data[0] >> 5 == 1 and data[1:4] == bytes((0x01, 0x18, 0x01))
    ]
    cob_words = [int.from_bytes(d[4:8], "little") for d in writes]
    assert cob_words == [elbow.tpdo_status.cob_id | 1 << 31, elbow.tpdo_status.cob_id]
    type_writes = [
        d[4]
        for cob, d in sent.frames
        if cob == 0x602 and d[0] >> 5 == 1 and d[1:4] == b"\x01\x18\x02"
    ]
    assert type_writes == [elbow.tpdo_status.transmission_type]


def test_default_config_takes_no_realtime_priority() -> None:
    c = ControlConfig()
    before = os.sched_getscheduler(0)
    with RealtimeContext(c.rt_priority, False, c.cpu) as rt:
        inside = os.sched_getscheduler(0)
    assert not any(f.startswith("SCHED_FIFO") for f in rt.features), rt.features
    assert inside == before and inside != os.SCHED_FIFO
    # the real arm's example asks for it, and the simulator's file leaves the default
    assert load_config(ROOT / "configs" / "real-arm.example.toml").control.rt_priority == 50
    assert load_config(ROOT / "configs" / "sim.toml").control.rt_priority == c.rt_priority


def test_check_nodes_refuses_a_node_the_configuration_does_not_list() -> None:
    import canopen

    from drivers.cia301 import Device
    from drivers.errors import ConfigError
    from drivers.probe import check_nodes

    simctl = DEFAULT.sim_control.node_id
    with pytest.raises(ConfigError, match="configured drive or of the sensor"):
        check_nodes(DEFAULT, {simctl: Device(canopen.Network(), simctl)})
