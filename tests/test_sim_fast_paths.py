"""The cycle's fast paths (issue 27) behave as the general paths they shortcut.

- ``LocalBus.send_frame(cob_id, data)`` (the simulated nodes' Message-free send) puts the
  same frames on the bus as ``send(can.Message(...))``: the same delivered ids, data and
  order, the same load statistics, the same refusal of invalid frames and of a closed port;
- a local port's ``on_data`` (the twin's simulator: no Message per frame) gets what
  ``on_frame`` gets;
- ``LocalBus.recv`` without filters gives what python-can's ``BusABC.recv`` gives, and with
  filters still filters;
- the bus server's delivery straight from its inbox (no fault, delay or arbitration on) and
  its general path (``_dispatch``, taken when a fault is set) deliver the same frames;
- the simulated drive's statusword table and its skipped CiA 402 cycle agree with
  ``drivers.cia402`` for every state and controlword;
- ``ComputedTorque``'s array outputs equal its float outputs.
"""

from __future__ import annotations

import can
import numpy as np
import pytest

from control.computed_torque import ComputedTorque
from drivers.cia402 import DriveState, next_state, statusword_for
from drivers.config import SeekerConfig
from drivers.robot import load_robot
from sim import drive as sim_drive
from sim.bus_server import BusServer
from sim.local_bus import LocalBus
from sim.simulator import Simulator

FRAMES = [(0x181, b"\x01\x02\x03\x04\x05\x06\x07\x08"), (0x281, b"\x27\x06\x10\x00"), (0x701, b"")]


def _server() -> BusServer:
    return BusServer("127.0.0.1", 0, arbitration=None)  # never started: pumped by hand


def _drain(bus: LocalBus) -> list[tuple[int, bytes, bool]]:
    out = []
    while (m := bus.recv(0.0)) is not None:
        out.append((m.arbitration_id, bytes(m.data), m.is_extended_id))
    return out


def _deliveries(use_send_frame: bool) -> tuple[list[tuple[int, bytes, bool]], tuple[int, ...]]:
    srv = _server()
    tx = LocalBus(srv.attach_local("tx"))
    rx = LocalBus(srv.attach_local("rx"))
    for cob, data in FRAMES:
        if use_send_frame:
            tx.send_frame(cob, data)
        else:
            tx.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    srv.pump()
    st = srv.stats()
    return _drain(rx), (st.frames_total, st.bits_worst_total, st.bits_nominal_total, st.bad_total)


def test_send_frame_puts_the_same_frames_on_the_bus_as_send() -> None:
    frames, stats = _deliveries(True)
    assert (frames, stats) == _deliveries(False)
    assert frames == [(cob, data, False) for cob, data in FRAMES]


def test_send_frame_refuses_what_send_refuses() -> None:
    srv = _server()
    tx = LocalBus(srv.attach_local("tx"))
    rx = LocalBus(srv.attach_local("rx"))
    tx.send_frame(0x800, b"")  # not a standard id
    tx.send_frame(0x181, bytes(9))  # more than 8 bytes
    srv.pump()
    assert srv.stats().bad_total == 2 and _drain(rx) == []
    tx.shutdown()
    with pytest.raises(can.CanOperationError):
        tx.send_frame(0x181, b"\x00")


def test_recv_without_filters_is_busabc_recv_and_filters_still_apply() -> None:
    srv = _server()
    tx = LocalBus(srv.attach_local("tx"))
    fast = LocalBus(srv.attach_local("fast"))
    filtered = LocalBus(
        srv.attach_local("filtered"), can_filters=[{"can_id": 0x281, "can_mask": 0x7FF}]
    )
    for cob, data in FRAMES:
        tx.send_frame(cob, data)
    srv.pump()
    got = []
    while (m := fast.recv(0.0)) is not None:
        got.append((m.arbitration_id, bytes(m.data)))
    assert got == FRAMES
    first = filtered.recv(0.05)  # python-can's recv: skips what the filters reject
    assert first is not None and first.arbitration_id == 0x281
    assert filtered.recv(0.05) is None
    assert fast.recv(0.01) is None  # a timeout gives None, as python-can's recv does


def test_the_direct_delivery_equals_the_dispatch_path() -> None:
    """A fault armed with nothing to drop (drop rate 0 but a silence of 0 ms pending) sends
    every frame through _dispatch; the frames delivered are the same as the direct path's."""

    def run(general: bool) -> list[tuple[int, bytes, bool]]:
        srv = _server()
        tx = LocalBus(srv.attach_local("tx"))
        rx = LocalBus(srv.attach_local("rx"))
        if general:
            srv._faults.armed = True  # admit() lets every frame pass: no drop, no silence
        for cob, data in FRAMES:
            tx.send_frame(cob, data)
        srv.pump()
        return _drain(rx)

    assert run(general=True) == run(general=False)


@pytest.mark.parametrize("state", list(DriveState))
def test_statusword_table_is_statusword_for(state: DriveState) -> None:
    assert sim_drive._STATUSWORD[state] == statusword_for(state)


def test_the_skipped_drive_cycle_is_a_fixed_point_of_next_state() -> None:
    """For every state and controlword: the drive skips its cycle only where next_state, with
    the controlword unchanged, keeps the state."""
    d = Simulator(SeekerConfig()).drives[0]
    for state in DriveState:
        for cw in (0x00, 0x06, 0x07, 0x0F, 0x0B, 0x80, 0x8F, 0x02):
            d.state = state
            d._cw = cw
            d.tick()
            d.tick()  # the second cycle with the same controlword may be skipped
            s1 = next_state(state, cw, cw)
            assert d.state is next_state(s1, cw, cw), (state, cw)


def test_computed_torque_arrays_equal_its_floats() -> None:
    cfg = SeekerConfig()
    robot = load_robot(cfg)
    ct = ComputedTorque(robot.model, robot.tool_frame_id, 2500.0, 100.0, (18.0, 9.0))
    ct.update_scalars(0.3, 1.0, 1.0, -1.0, 0.1, 0.4, 0.5, 0.0, 1.0, 0.0)
    assert ct.x_m.tolist() == [ct.tool_x_m, ct.tool_y_m]
    assert ct.v_mps.tolist() == [ct.tool_vx_mps, ct.tool_vy_mps]
    assert ct.tau_nm.tolist() == [ct.tau0_nm, ct.tau1_nm]
    assert ct.ddq_rad_s2.tolist() == [ct.ddq0_rad_s2, ct.ddq1_rad_s2]
    q = np.array([0.3, 1.0])
    dq = np.array([1.0, -1.0])
    status = ct.update(q, dq, np.array([0.1, 0.4]), np.array([0.5, 0.0]), np.array([1.0, 0.0]))
    assert status & ~1 == 0  # nominal or saturated: a torque was commanded
    assert ct.tau_nm.tolist() == [ct.tau0_nm, ct.tau1_nm]


def test_on_data_gets_the_frames_on_frame_gets() -> None:
    srv = _server()
    tx = LocalBus(srv.attach_local("tx"))
    as_msg = LocalBus(srv.attach_local("msg"))
    raw_port = srv.attach_local("raw")
    got: list[tuple[int, bytes, bool]] = []
    raw_port.on_data = lambda cob, ext, data, ts: got.append((cob, bytes(data), ext))
    for cob, data in FRAMES:
        tx.send_frame(cob, data)
    tx.send(can.Message(arbitration_id=0x1ABCDEF, data=b"\x01", is_extended_id=True))
    srv.pump()
    assert got == _drain(as_msg) and len(got) == len(FRAMES) + 1
