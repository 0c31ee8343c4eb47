"""Simulator.attach on a foreign python-can bus (virtual here; socketcan vcan0 where it exists)."""

from __future__ import annotations

import socket
import time
import uuid

import can
import canopen
import pytest

from drivers.config import SeekerConfig
from drivers.sdo import eds_path
from sim.simulator import Simulator

CFG = SeekerConfig()


def _attached_session(sim_bus: can.BusABC, master_bus: can.BusABC) -> None:
    sim = Simulator(CFG)
    sim.attach(sim_bus)
    net = canopen.Network(master_bus)
    net.connect()
    try:
        node = canopen.RemoteNode(CFG.drives[0].node_id, str(eds_path("shoulder")))
        net.add_node(node)
        assert node.nmt.wait_for_heartbeat(timeout=2.0) == "PRE-OPERATIONAL"
        assert node.sdo[0x1018][2].raw == CFG.drives[0].identity.product_code
        node.nmt.state = "OPERATIONAL"
        for _ in range(10):
            master_bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        deadline = time.monotonic() + 2.0
        while sim.sync_count < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sim.sync_count == 10
        assert sim.time_ns == 10 * CFG.control.period_ns
    finally:
        net.disconnect()
        sim.stop()
        sim_bus.shutdown()


def test_attach_to_a_virtual_bus_runs_a_receive_thread() -> None:
    channel = f"sim-{uuid.uuid4().hex}"
    _attached_session(
        can.Bus(interface="virtual", channel=channel), can.Bus(interface="virtual", channel=channel)
    )


def _vcan_available() -> str | None:
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN"
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"this kernel has no SocketCAN ({exc.strerror}); the socketcand bus stands in"
    try:
        s.bind(("vcan0",))
    except OSError as exc:
        return f"no vcan0 interface ({exc.strerror}): ip link add dev vcan0 type vcan"
    finally:
        s.close()
    return None


@pytest.mark.vcan
def test_attach_to_socketcan_vcan0() -> None:
    reason = _vcan_available()
    if reason is not None:
        pytest.skip(reason)
    _attached_session(
        can.Bus(interface="socketcan", channel="vcan0"),
        can.Bus(interface="socketcan", channel="vcan0"),
    )
