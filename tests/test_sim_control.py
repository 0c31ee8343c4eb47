"""sim.sim_control at the SDO level: coin, arm reset, faults, model, true state."""

from __future__ import annotations

import math
import struct

import pytest
from sim_harness import Master

from drivers.config import SeekerConfig
from sim.sim_control import TRUE_STATE_LAYOUT, TrueState

CFG = SeekerConfig()
NODE = CFG.sim_control.node_id


def _abort_code(answer: bytes) -> int | None:
    return struct.unpack_from("<I", answer, 4)[0] if answer[0] == 0x80 else None


def _f32(answer: bytes) -> float:
    return float(struct.unpack_from("<f", answer, 4)[0])


def test_coin_placement_reads_back_and_gives_the_true_distance() -> None:
    m = Master()
    x, y = m.sim.robot.tool_position(m.sim.arm.q_rad)
    assert m.sdo_read(NODE, 0x2001, 3)[4] == 0
    m.sdo_write(NODE, 0x2001, 1, struct.pack("<f", x + 0.03))
    m.sdo_write(NODE, 0x2001, 2, struct.pack("<f", y - 0.04))
    assert m.sim.coin() is None  # nothing happens before "present" is written
    assert _abort_code(m.sdo_write(NODE, 0x2001, 3, b"\x01")) is None
    assert m.sdo_read(NODE, 0x2001, 3)[4] == 1
    assert _f32(m.sdo_read(NODE, 0x2001, 1)) == pytest.approx(x + 0.03, abs=1e-6)
    assert _f32(m.sdo_read(NODE, 0x2010, 7)) == pytest.approx(0.05, abs=1e-6)
    m.sdo_write(NODE, 0x2001, 3, b"\x00")
    assert m.sim.coin() is None
    assert _f32(m.sdo_read(NODE, 0x2010, 7)) == -1.0


@pytest.mark.parametrize(
    ("index", "sub", "data"),
    [
        (0x2001, 1, struct.pack("<f", math.nan)),
        (0x2001, 3, b"\x02"),
        (0x2002, 3, b"\x00"),
        (0x2003, 1, b"\x09"),  # no drive 9
        (0x2003, 2, b"\x05"),
        (0x2003, 4, bytes((NODE,))),  # cannot silence itself
        (0x2003, 7, b"\x40"),  # no node 0x40
        (0x2004, 1, struct.pack("<f", 0.0)),
        (0x2004, 2, struct.pack("<f", -1.0)),
        (0x2010, 1, struct.pack("<f", 1.0)),
    ],
)
def test_bad_values_are_refused_with_an_sdo_abort(index: int, sub: int, data: bytes) -> None:
    m = Master()
    assert _abort_code(m.sdo_write(NODE, index, sub, data)) in (0x06090030, 0x06010002)


def test_bus_faults_need_the_embedded_bus_server() -> None:
    m = Master()  # no bus model behind this simulator
    assert _abort_code(m.sdo_write(NODE, 0x2003, 5, struct.pack("<H", 10))) == 0x08000022
    assert _abort_code(m.sdo_write(NODE, 0x2003, 6, struct.pack("<H", 5))) == 0x08000022


def test_bus_faults_reach_the_bus_model_with_drop_latency_and_silence() -> None:
    calls: list[tuple[float, float, float]] = []
    m = Master(bus_faults=lambda drop, delay, silence: calls.append((drop, delay, silence)))
    m.sdo_write(NODE, 0x2003, 5, struct.pack("<H", 50))
    m.sdo_write(NODE, 0x2003, 8, struct.pack("<I", 2000))
    m.sdo_write(NODE, 0x2003, 6, struct.pack("<H", 5))
    assert calls == [(0.05, 0.0, 0.0), (0.05, 0.002, 0.0), (0.05, 0.002, 5.0)]


def test_arm_reset_puts_the_arm_at_rest_and_drives_report_it() -> None:
    m = Master()
    m.nmt(0x01)
    m.sim.arm.reset((0.0, 1.0), (1.0, 1.0))
    m.sdo_write(NODE, 0x2002, 1, struct.pack("<f", -0.4))
    m.sdo_write(NODE, 0x2002, 2, struct.pack("<f", 1.3))
    m.sdo_write(NODE, 0x2002, 3, b"\x01")
    state = m.sim.true_state()
    assert state.q_rad == pytest.approx((-0.4, 1.3), abs=1e-6)
    assert state.dq_rad_s == (0.0, 0.0)
    mark = m.mark()
    m.sync(3)
    velocities = [struct.unpack("<ii", d)[1] for d in m.sent(0x181, mark)]
    assert velocities == [0, 0, 0]  # no velocity spike from the teleport


def test_model_perturbation_keeps_the_other_scale() -> None:
    m = Master(friction_scale=3.0)
    assert _f32(m.sdo_read(NODE, 0x2004, 2)) == pytest.approx(3.0)
    m.sdo_write(NODE, 0x2004, 1, struct.pack("<f", 1.2))
    assert m.sim.model()[:2] == pytest.approx((1.2, 3.0))
    assert m.sim.robot.coulomb_nm == pytest.approx(
        tuple(3 * c for c in Master().sim.robot.coulomb_nm)
    )


def test_reboot_node_sends_boot_up_and_true_state_counts_time() -> None:
    m = Master()
    m.sync(7)
    mark = m.mark()
    m.sdo_write(NODE, 0x2003, 7, bytes((CFG.sensor.node_id,)))
    assert m.sent(0x700 + CFG.sensor.node_id, mark) == [b"\x00"]
    state = m.sim.true_state()
    assert state.time_ns == 7 * CFG.control.period_ns and state.sync_count == 7
    assert struct.unpack_from("<I", m.sdo_read(NODE, 0x2010, 10), 4)[0] == 7


def test_true_state_packing_round_trips_through_float32() -> None:
    m = Master()
    state = m.sim.true_state()
    back = TrueState.unpack(state.pack())
    assert len(state.pack()) == TRUE_STATE_LAYOUT.size
    assert back.q_rad == pytest.approx(state.q_rad, abs=1e-6)
    assert back.time_ns == state.time_ns and back.sensor_on == state.sensor_on
