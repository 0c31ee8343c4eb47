"""sim.drive / sim.simulator at the frame level: NMT, PDOs, CiA 402, torque path, faults."""

from __future__ import annotations

import math
import struct
from dataclasses import replace

import numpy as np
import pytest
from sim_harness import Master

from drivers.cia402 import SW_FAULT, SW_INTERNAL_LIMIT, DriveState, state_from_statusword
from drivers.config import SeekerConfig
from drivers.emcy import decode_emcy
from drivers.units import counts_from_joint_rad
from tools.trial.twin import build_twin

CFG = SeekerConfig()


def _status(m: Master, node: int) -> list[int]:
    return [struct.unpack("<Hh", d)[0] for d in m.sent(0x280 + node)]


def _motion(m: Master, node: int, since: int = 0) -> list[tuple[int, int]]:
    return [struct.unpack("<ii", d) for d in m.sent(0x180 + node, since)]


def test_boot_up_messages_of_every_node_on_power_on() -> None:
    m = Master()
    boot = [msg.arbitration_id for msg in m.bus.sent if msg.data == b"\x00"]
    assert boot == [0x701, 0x702, 0x703, 0x700 + CFG.sim_control.node_id]
    assert all(n.nmt_state.name == "PRE_OPERATIONAL" for n in m.sim.nodes)


def test_heartbeats_follow_the_bus_clock_and_report_the_nmt_state() -> None:
    m = Master()
    m.sync(250)  # 250 ms of bus time, wall clock frozen
    hb = m.sent(0x701)
    assert hb.count(b"\x7f") == 2  # boot-up excluded: 100 ms heartbeat -> 2 in 250 ms
    m.nmt(0x01)
    mark = m.mark()
    m.sync(100)
    assert m.sent(0x701, mark) == [b"\x05"]


def test_heartbeat_on_the_wall_clock_when_no_sync() -> None:
    m = Master()
    mark = m.mark()
    m.clock.now_ns += 150_000_000
    m.sim.tick()
    assert m.sent(0x701, mark) == [b"\x7f"]
    assert m.sent(0x700 + CFG.sim_control.node_id, mark) == []  # producer time 0 = off


def test_no_pdos_before_nmt_start_then_per_transmission_type() -> None:
    m = Master()
    m.sync(4)
    assert m.sent(0x181) == [] and m.sent(0x281) == []
    m.nmt(0x01)
    mark = m.mark()
    m.sync(6)
    assert len(m.sent(0x181, mark)) == 6  # every SYNC
    assert len(m.sent(0x281, mark)) == 3  # every 2nd SYNC
    m.nmt(0x02)  # stopped: nothing but NMT
    mark = m.mark()
    m.sync(4)
    assert m.sent(0x181, mark) == [] and m.sent(0x701, mark) in ([], [b"\x04"])


def test_state_machine_through_the_rpdo_reaches_operation_enabled() -> None:
    m = Master()
    m.nmt(0x01)
    d = m.sim.drives[0]
    assert d.state is DriveState.SWITCH_ON_DISABLED
    m.sdo_write(1, 0x6060, 0, bytes((10,)))
    seen = []
    for cw in (0x06, 0x07, 0x0F):
        m.controlword(1, cw)
        m.sync(2)
        seen.append(state_from_statusword(_status(m, 1)[-1]))
    assert seen == [
        DriveState.READY_TO_SWITCH_ON,
        DriveState.SWITCHED_ON,
        DriveState.OPERATION_ENABLED,
    ]
    assert m.sdo_read(1, 0x6061)[4] == 10


def test_unsupported_mode_is_refused_by_sdo_abort() -> None:
    m = Master()
    answer = m.sdo_write(1, 0x6060, 0, bytes((8,)))
    assert answer[0] == 0x80 and struct.unpack_from("<I", answer, 4)[0] == 0x06090030


def test_identity_and_position_by_sdo() -> None:
    m = Master()
    product = struct.unpack_from("<I", m.sdo_read(2, 0x1018, 2), 4)[0]
    assert product == CFG.drives[1].identity.product_code
    pos = struct.unpack_from("<i", m.sdo_read(2, 0x6064), 4)[0]
    assert pos == counts_from_joint_rad(CFG.drives[1], float(m.sim.arm.q_rad[1]))


def test_no_torque_unless_operation_enabled() -> None:
    m = Master(friction_scale=0.0)
    m.nmt(0x01)
    q0 = m.sim.arm.q_rad
    m.torque(1, 1000)
    m.sync(20)
    assert np.array_equal(m.sim.arm.q_rad, q0)
    assert all(struct.unpack("<Hh", d)[1] == 0 for d in m.sent(0x281))


def test_torque_received_before_sync_k_plus_1_is_applied_at_k_plus_1() -> None:
    m = Master(friction_scale=0.0)
    m.enable(1, 2)
    m.sync(3)
    q_before = m.sim.arm.q_rad
    m.torque(1, 1000)  # after feedback k: applied from SYNC k+1 on
    assert np.array_equal(m.sim.arm.q_rad, q_before)
    mark = m.mark()
    m.sync(1)  # SYNC k+1: sample (still no torque), then latch and step
    status = [struct.unpack("<Hh", d) for d in m.sent(0x281, mark)]
    m.sync(1)  # SYNC k+2: torque actual = current loop after one period
    status += [struct.unpack("<Hh", d) for d in m.sent(0x281, mark)][len(status) :]
    tau_actual = [t for _, t in status]
    lag = CFG.drives[0].current_loop_tau_s
    expected = round(1000 * (1 - math.exp(-1e-3 / lag)))
    # the status TPDO goes out every 2nd SYNC: whichever of k+1 / k+2 carried it
    assert tau_actual in ([0], [expected], [0, expected])
    assert m.sim.drives[0].demand_permille == 1000
    assert m.sim.arm.dq_rad_s[0] > 0.0


def test_torque_is_limited_by_0x6072_and_overtorque_held_too_long_trips() -> None:
    m = Master()
    m.sdo_write(1, 0x6072, 0, struct.pack("<H", 500))
    m.enable(1)
    mark = m.mark()
    m.torque(1, 1000)
    m.sync(10)
    status = [struct.unpack("<Hh", d) for d in m.sent(0x281, mark)]
    assert status[-1][1] == 500
    assert status[-1][0] & SW_INTERNAL_LIMIT
    hold = CFG.drives[0].overtorque_fault_s
    m.sync(int(hold * 1000) + 5)
    assert m.sim.drives[0].state is DriveState.FAULT
    emcy = [decode_emcy(d) for d in m.sent(0x81, mark)]
    assert [e.error_code for e in emcy] == [0x2310]
    assert m.sim.drives[0].demand_permille == 0


def test_writing_more_than_the_peak_torque_limit_is_refused() -> None:
    m = Master()
    answer = m.sdo_write(1, 0x6072, 0, struct.pack("<H", CFG.drives[0].max_torque_permille + 1))
    assert answer[0] == 0x80


def test_commanded_fault_then_fault_reset_on_the_rising_edge_of_bit_7() -> None:
    m = Master()
    m.enable(1, 2)
    m.sync(2)
    mark = m.mark()
    m.sdo_write(CFG.sim_control.node_id, 0x2003, 1, bytes((2,)))  # drive 2 trips
    m.sync(2)
    assert m.sim.drives[1].state is DriveState.FAULT
    assert m.sim.drives[0].state is DriveState.OPERATION_ENABLED
    assert _status(m, 2)[-1] & SW_FAULT
    assert decode_emcy(m.sent(0x82, mark)[0]).error_code == 0x5000
    assert struct.unpack_from("<H", m.sdo_read(2, 0x603F), 4)[0] == 0x5000
    m.controlword(2, 0x0F)  # no bit 7: stays in fault
    m.sync(2)
    assert m.sim.drives[1].state is DriveState.FAULT
    m.controlword(2, 0x80)  # rising edge
    assert m.sim.drives[1].state is DriveState.SWITCH_ON_DISABLED
    assert decode_emcy(m.sent(0x82, mark)[-1]).error_code == 0x0000
    for cw in (0x06, 0x07, 0x0F):
        m.controlword(2, cw)
    assert m.sim.drives[1].state is DriveState.OPERATION_ENABLED


def test_quick_stop_zeroes_torque_then_disables_once_stopped() -> None:
    m = Master()
    m.enable(1)
    m.torque(1, 500)
    m.sync(20)
    assert abs(m.sim.arm.dq_rad_s[0]) > 0.05
    m.controlword(1, 0x02)
    assert m.sim.drives[0].state is DriveState.QUICK_STOP_ACTIVE
    m.sync(1)
    assert m.sim.drives[0].demand_permille == 0
    for _ in range(30_000):
        m.sync(1)
        if m.sim.drives[0].state is not DriveState.QUICK_STOP_ACTIVE:
            break
    assert m.sim.drives[0].state is DriveState.SWITCH_ON_DISABLED  # 0x605A = 2
    assert abs(m.sim.arm.dq_rad_s[0]) < 0.01


def test_communication_loss_on_the_wall_clock_trips_with_emcy_8130() -> None:
    m = Master()
    m.enable(1, 2)
    m.sync(5)
    mark = m.mark()
    m.idle(CFG.drives[0].comm_timeout_ms - 50)
    assert m.sim.drives[0].state is DriveState.OPERATION_ENABLED
    m.frame(0x77F, b"\x05")  # a master heartbeat is a life sign too
    m.idle(100)
    assert m.sim.drives[0].state is DriveState.OPERATION_ENABLED
    # and so is an RPDO of the drive's own (a lost SYNC then does not count as silence), for
    # that drive only
    m.idle(CFG.drives[0].comm_timeout_ms - 150)  # 450 ms since the heartbeat
    m.frame(0x201, b"\x00\x00")
    m.idle(100)
    assert [d.state for d in m.sim.drives] == [DriveState.OPERATION_ENABLED, DriveState.FAULT]
    mark = m.mark()
    m.idle(CFG.drives[0].comm_timeout_ms + 20)
    assert [d.state for d in m.sim.drives] == [DriveState.FAULT, DriveState.FAULT]
    assert decode_emcy(m.sent(0x81, mark)[0]).error_code == 0x8130


def test_the_simulators_own_stall_is_no_communication_loss() -> None:
    """A gap between two housekeeping ticks is the simulator itself not running (a loaded
    host did not schedule its process): what the master sent meanwhile waits unread in its
    socket, so that time is not bus silence. Silence while it runs still trips."""
    m = Master()
    m.enable(1, 2)
    m.sync(5)
    m.idle(10)
    m.clock.now_ns += 3 * CFG.drives[0].comm_timeout_ms * 1_000_000  # the process stalled
    m.sim.tick()
    assert [d.state for d in m.sim.drives] == [DriveState.OPERATION_ENABLED] * 2
    m.sync(1)  # the SYNC that waited in the socket
    m.idle(CFG.drives[0].comm_timeout_ms - 50)
    assert [d.state for d in m.sim.drives] == [DriveState.OPERATION_ENABLED] * 2
    mark = m.mark()
    m.idle(100)  # now the master is silent while the simulator runs
    assert [d.state for d in m.sim.drives] == [DriveState.FAULT] * 2
    assert decode_emcy(m.sent(0x81, mark)[0]).error_code == 0x8130


def test_a_lockstep_master_may_stall_until_a_client_leaves() -> None:
    """A master that declared lockstep pacing (sim-control 0x2006:1 = 1) is allowed
    LOCKSTEP_SILENCE_FACTOR times the communication timeout of silence (a loaded host
    stalls it; the bus waits for it); once a client of the bus leaves (a killed master's
    connection closes) the normal timeout counts again, from the last life sign."""
    from sim.simulator import LOCKSTEP_SILENCE_FACTOR

    timeout_ms = CFG.drives[0].comm_timeout_ms
    m = Master()
    simctl = CFG.sim_control.node_id
    assert m.sdo_write(simctl, 0x2006, 1, b"\x01")[0] == 0x60  # accepted
    assert m.sim.lockstep_master
    assert m.sdo_write(simctl, 0x2006, 1, b"\x02")[0] == 0x80  # 0 or 1 only
    m.enable(1, 2)
    m.sync(5)
    m.idle(3 * timeout_ms)  # three timeouts of a stalled lockstep master
    assert [d.state for d in m.sim.drives] == [DriveState.OPERATION_ENABLED] * 2
    m.sim.client_left()
    mark = m.mark()
    m.idle(20)
    assert [d.state for d in m.sim.drives] == [DriveState.FAULT] * 2
    assert decode_emcy(m.sent(0x81, mark)[0]).error_code == 0x8130
    assert not m.sim.lockstep_master
    # still a watchdog while declared: silence beyond the stretched time trips
    m2 = Master()
    m2.sim.set_lockstep_master(True)
    m2.enable(1, 2)
    m2.sync(5)
    m2.idle(LOCKSTEP_SILENCE_FACTOR * timeout_ms - 100)
    assert [d.state for d in m2.sim.drives] == [DriveState.OPERATION_ENABLED] * 2
    m2.idle(200)
    assert [d.state for d in m2.sim.drives] == [DriveState.FAULT] * 2
    # a realtime master: the drives' own timeout, as on real hardware
    m3 = Master()
    assert m3.sdo_write(simctl, 0x2006, 1, b"\x00")[0] == 0x60
    m3.enable(1, 2)
    m3.sync(5)
    m3.idle(timeout_ms + 20)
    assert [d.state for d in m3.sim.drives] == [DriveState.FAULT] * 2


def test_a_host_stall_is_no_communication_loss_in_the_twin() -> None:
    """The in-process twin steps the simulator in the controller's own thread: a stalled
    host stalls the bus with it, so its drives keep no wall-clock watchdog (the wire's
    simulator, a process of its own, does: the test above)."""
    m = Master(comm_watchdog=False)
    m.enable(1, 2)
    m.sync(5)
    mark = m.mark()
    m.clock.now_ns += 3 * CFG.drives[0].comm_timeout_ms * 1_000_000
    m.sim.tick()
    m.sim.tick()
    assert [d.state for d in m.sim.drives] == [DriveState.OPERATION_ENABLED] * 2
    assert m.sent(0x81, mark) == [] and m.sent(0x82, mark) == []
    m.sync(3)  # and the next SYNC goes on as if the host had never stopped
    assert [d.state for d in m.sim.drives] == [DriveState.OPERATION_ENABLED] * 2


def test_the_twin_builds_its_simulator_without_the_wall_clock_watchdog() -> None:
    twin = build_twin(CFG)
    try:
        assert twin.simulator.comm_watchdog is False
    finally:
        twin.close()


def test_wrong_length_rpdo_is_answered_with_emcy_8210_without_fault() -> None:
    m = Master()
    m.enable(1)
    mark = m.mark()
    m.frame(0x201, b"\x01\x02\x03")
    assert decode_emcy(m.sent(0x81, mark)[0]).error_code == 0x8210
    assert m.sim.drives[0].state is DriveState.OPERATION_ENABLED


def test_encoder_is_20_bit_and_velocity_is_estimated_from_counts() -> None:
    m = Master(friction_scale=0.0)
    m.nmt(0x01)
    m.sim.arm.reset((0.1, 0.0), (2.0, 0.0))  # straight arm spinning: a steady motion
    m.sim.drives[0].resync(0.1)
    mark = m.mark()
    m.sync(20)
    motion = _motion(m, 1, mark)
    lsb = 2 * math.pi / CFG.drives[0].encoder_counts_per_rev
    expected_cps = 2.0 / lsb
    assert motion[-1][1] == pytest.approx(expected_cps, rel=2e-3)
    q_end = float(m.sim.arm.q_rad[0]) - 2.0 * 1e-3  # the last TPDO sampled one period earlier
    assert abs(motion[-1][0] * lsb - q_end) <= lsb


def test_nmt_reset_node_reboots_one_drive() -> None:
    m = Master()
    m.enable(1, 2)
    mark = m.mark()
    m.nmt(0x81, 2)
    assert m.sent(0x702, mark) == [b"\x00"]
    assert m.sim.drives[1].state is DriveState.SWITCH_ON_DISABLED
    assert m.sim.drives[1].nmt_state.name == "PRE_OPERATIONAL"
    assert m.sim.drives[0].state is DriveState.OPERATION_ENABLED


def test_silenced_node_sends_nothing_until_unsilenced() -> None:
    m = Master()
    m.nmt(0x01)
    m.sdo_write(CFG.sim_control.node_id, 0x2003, 4, bytes((2,)))
    mark = m.mark()
    m.sync(300)
    assert all(msg.arbitration_id & 0x7F != 2 for msg in m.bus.sent[mark:])
    assert m.sent(0x181, mark)
    m.sdo_write(CFG.sim_control.node_id, 0x2003, 4, bytes((0,)))
    mark = m.mark()
    m.sync(2)
    assert m.sent(0x182, mark)


def _scripted_run(seed: int) -> list[tuple[int, bytes]]:
    m = Master(seed=seed)
    m.enable(1, 2)
    rng = np.random.default_rng(3)
    for k in range(400):
        m.sync(1)
        m.torque(1, int(rng.integers(-800, 800)))
        m.torque(2, int(rng.integers(-400, 400)))
        if k == 200:
            m.sdo_write(CFG.sim_control.node_id, 0x2004, 2, struct.pack("<f", 2.0))
    return [
        (msg.arbitration_id, bytes(msg.data))
        for msg in m.bus.sent
        if 0x180 <= msg.arbitration_id < 0x300
    ]


def test_same_frame_sequence_gives_identical_tpdo_bytes() -> None:
    first = _scripted_run(0)
    second = _scripted_run(0)
    assert len(first) > 1000
    assert first == second
    positions = {struct.unpack("<ii", d)[0] for cob, d in first if cob == 0x181}
    assert len(positions) > 100  # the arm really moved


def test_config_with_a_mapped_object_the_drive_cannot_serve_is_rejected() -> None:
    from drivers.config import PdoConfig
    from drivers.errors import ConfigError
    from sim.simulator import Simulator

    bad = replace(CFG.drives[0], tpdo_motion=PdoConfig(0x181, 1, ((0x6072, 0, 16),)))
    with pytest.raises(ConfigError, match="0x6072"):
        Simulator(replace(CFG, drives=(bad, CFG.drives[1])))


def test_heartbeat_consumer_0x1016_trips_when_the_master_heartbeat_stops() -> None:
    m = Master()
    m.sdo_write(1, 0x1016, 1, struct.pack("<I", (0x7F << 16) | 150))
    m.enable(1, 2)
    mark = m.mark()
    m.frame(0x77F, b"\x05")  # arms the consumer
    for _ in range(5):  # SYNCs keep the generic watchdog quiet; only the heartbeat stops
        m.idle(40)
        m.sync(1)
    assert m.sim.drives[0].state is DriveState.FAULT
    assert m.sim.drives[1].state is DriveState.OPERATION_ENABLED  # no consumer configured
    assert decode_emcy(m.sent(0x81, mark)[0]).error_code == 0x8130


def test_master_can_remap_a_tpdo_in_pre_operational() -> None:
    m = Master()
    u32 = struct.Struct("<I")
    assert m.sdo_write(1, 0x1801, 1, u32.pack(0x8000_0281))[0] == 0x60  # disable
    assert m.sdo_write(1, 0x1A01, 0, b"\x00")[0] == 0x60
    refused = m.sdo_write(1, 0x1A01, 1, u32.pack(0x6072_0010))  # max torque: not mappable
    assert struct.unpack_from("<I", refused, 4)[0] == 0x06040041
    m.sdo_write(1, 0x1A01, 1, u32.pack(0x6041_0010))
    m.sdo_write(1, 0x1A01, 2, u32.pack(0x6061_0008))
    m.sdo_write(1, 0x1A01, 0, b"\x02")
    m.sdo_write(1, 0x1801, 2, b"\x01")  # every SYNC
    m.sdo_write(1, 0x1801, 1, u32.pack(0x0000_0281))
    m.nmt(0x01)
    m.sdo_write(1, 0x6060, 0, b"\x0a")
    mark = m.mark()
    m.sync(3)
    frames = m.sent(0x281, mark)
    assert len(frames) == 3
    sw, mode = struct.unpack("<Hb", frames[-1])
    assert state_from_statusword(sw) is DriveState.SWITCH_ON_DISABLED and mode == 10
    in_op = m.sdo_write(1, 0x1801, 2, b"\x02")
    assert struct.unpack_from("<I", in_op, 4)[0] == 0x08000022
    m.nmt(0x82, 1)  # reset communication: back to the configured mapping
    m.nmt(0x01)
    mark = m.mark()
    m.sync(2)
    assert [len(d) for d in m.sent(0x281, mark)] == [4]


@pytest.mark.parametrize(
    ("q", "dq", "code"),
    [
        ((0.5, 1.0), (CFG.drives[0].overspeed_rad_s + 1.0, 0.0), 0x8400),  # over-speed
        ((0.5, CFG.arm.joint_limits_rad[1][1] + 0.01), (0.0, 0.0), 0xFF01),  # joint limit
    ],
)
def test_motion_monitoring_trips_a_powered_drive(
    q: tuple[float, float], dq: tuple[float, float], code: int
) -> None:
    m = Master()
    m.enable(1, 2)
    m.sync(2)
    mark = m.mark()
    m.sim.arm.reset(q, dq)
    m.sync(2)
    tripped = [d for d in m.sim.drives if d.state is DriveState.FAULT]
    assert len(tripped) == 1
    assert decode_emcy(m.sent(0x80 + tripped[0].node_id, mark)[0]).error_code == code
    untouched = Master()
    untouched.sim.arm.reset(q, dq)  # not enabled: nothing to protect, no fault
    untouched.sync(2)
    assert all(d.state is DriveState.SWITCH_ON_DISABLED for d in untouched.sim.drives)
