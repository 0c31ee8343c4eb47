"""A stock canopen master (RemoteNode + BaseNode402, not our controller) over `seeker sim`.

The simulator is served by the socketcand bus server (in this process, or `seeker sim` in
another process for the slow test); the master joins with python-can's socketcand client.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import canopen
import pytest

from drivers.config import SeekerConfig
from drivers.sdo import eds_path
from drivers.units import joint_rad_from_counts
from sim.embedded import EmbeddedSimulator, run_embedded
from sim.sim_control import SimControlClient

CFG = SeekerConfig()
ROOT = Path(__file__).resolve().parents[1]


def _client_bus(port: int) -> can.BusABC:
    return can.Bus(
        interface="socketcand", channel=CFG.bus.channel, host="127.0.0.1", port=port, tcp_tune=True
    )


@pytest.fixture
def embedded() -> Iterator[EmbeddedSimulator]:
    with run_embedded(CFG, "127.0.0.1", 0) as emb:
        yield emb


@contextlib.contextmanager
def _master(port: int) -> Iterator[tuple[canopen.Network, list[canopen.BaseNode402]]]:
    net = canopen.Network(_client_bus(port))
    net.connect()
    nodes = [canopen.BaseNode402(d.node_id, str(eds_path(d.name))) for d in CFG.drives]
    for n in nodes:
        net.add_node(n)
    try:
        yield net, nodes
    finally:
        net.sync.stop()
        net.disconnect()


def _bring_up(net: canopen.Network, nodes: list[canopen.BaseNode402]) -> None:
    net.sync.start(0.005)
    for n in nodes:
        n.nmt.state = "PRE-OPERATIONAL"
        n.setup_402_state_machine(read_pdos=True)
        n.sdo[0x6072].raw = CFG.drives[n.id - 1].max_torque_permille
        n.nmt.state = "OPERATIONAL"
        n.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        n.state = "OPERATION ENABLED"


def _check_master_session(port: int) -> None:
    with _master(port) as (net, nodes):
        for n, d in zip(nodes, CFG.drives, strict=True):
            assert n.sdo[0x1018][1].raw == d.identity.vendor_id
            assert n.sdo[0x1018][2].raw == d.identity.product_code
            assert n.nmt.wait_for_heartbeat(timeout=2.0) == "PRE-OPERATIONAL"
        _bring_up(net, nodes)
        for n in nodes:
            assert n.state == "OPERATION ENABLED"
            assert n.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
            assert n.nmt.wait_for_heartbeat(timeout=2.0) == "OPERATIONAL"
        with SimControlClient(net, CFG.sim_control.node_id) as simctl:
            truth = simctl.true_state()
            for i, n in enumerate(nodes):
                q = joint_rad_from_counts(CFG.drives[i], n.sdo[0x6064].raw)
                assert q == pytest.approx(truth.q_rad[i], abs=1e-5)
            assert truth.sync_count > 0
            # fault -> fault reset
            simctl.inject(drive_fault=1)
            nodes[0].emcy.wait(0x5000, timeout=2.0)
            deadline = time.monotonic() + 2.0
            while not nodes[0].is_faulted() and time.monotonic() < deadline:
                time.sleep(0.01)
            assert nodes[0].is_faulted()
            assert nodes[1].state == "OPERATION ENABLED"
            nodes[0].reset_from_fault()
            assert not nodes[0].is_faulted()
            assert nodes[0].state == "OPERATION ENABLED"


def test_stock_master_brings_both_drives_up_over_the_embedded_socketcand_bus(
    embedded: EmbeddedSimulator,
) -> None:
    _check_master_session(embedded.port)


def test_sim_control_client_places_the_coin_and_resets_the_arm(embedded: EmbeddedSimulator) -> None:
    bus = _client_bus(embedded.port)
    try:
        with SimControlClient(bus, CFG.sim_control.node_id) as simctl:
            simctl.reset_arm(0.2, 1.1)
            state = simctl.true_state()
            assert state.q_rad == pytest.approx((0.2, 1.1), abs=1e-6)
            assert state.dq_rad_s == (0.0, 0.0)
            x, y = state.tool_m
            simctl.place_coin(x + 0.01, y)
            state = simctl.true_state()
            assert state.coin_distance_m == pytest.approx(0.01, abs=1e-6)
            simctl.remove_coin()
            assert simctl.true_state().coin_distance_m == -1.0
            simctl.set_model(mass_scale=1.2, friction_scale=3.0)
            assert embedded.simulator.mass_scale == pytest.approx(1.2)
            assert embedded.simulator.friction_scale == pytest.approx(3.0)
            dropped = embedded.server.stats().dropped_total
            simctl.inject(drop_rate_permille=300)  # the bus model drops 30 % of the frames
            for _ in range(40):
                bus.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
            deadline = time.monotonic() + 30.0  # until the bus model has dropped some
            while embedded.server.stats().dropped_total <= dropped:
                assert time.monotonic() < deadline, "no frame dropped at 30 %"
                time.sleep(0.01)
            simctl.inject(drop_rate_permille=0)
            with pytest.raises(Exception, match="0x2003"):
                simctl.inject(drop_rate_permille=1001)
            with pytest.raises(Exception, match="0x2003"):
                simctl.inject(drive_fault=9)
    finally:
        bus.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_stock_master_over_seeker_sim_in_another_process() -> None:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "sim", "--port", str(port)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert f"listening on 127.0.0.1:{port}" in line
        _check_master_session(port)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert rc == 0


def test_a_taken_port_is_a_clear_error_not_a_traceback(embedded: EmbeddedSimulator) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "tools.cli", "sim", "--port", str(embedded.port)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert str(embedded.port) in proc.stderr and "--port" in proc.stderr
