"""The simulation-control node's foreign producers (object 0x2005, issue 19): another node
sending SYNC, or on a drive's torque RPDO. Their frames go on the bus and reach the simulated
nodes as any other node's would (the drives answer the foreign SYNCs, latch the foreign
torque)."""

from __future__ import annotations

import struct
import time
from collections.abc import Callable

from sim_harness import Master

from sim.sim_control import OBJ_FOREIGN

SIMCTL = 0x7D
NMT_START = 0x01


def _u16(v: int) -> bytes:
    return struct.pack("<H", v)


def _wait(cond: Callable[[], bool], timeout_s: float = 5.0) -> bool:
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def _sent(m: Master, cob: int) -> list[bytes]:
    return [bytes(f.data) for f in list(m.bus.sent) if f.arbitration_id == cob]


def test_a_foreign_sync_producer_reaches_the_bus_and_the_nodes() -> None:
    m = Master()
    try:
        assert m.sdo_write(SIMCTL, OBJ_FOREIGN, 1, _u16(2))[0] == 0x60
        assert _wait(lambda: len(_sent(m, 0x080)) >= 10)
        assert m.sdo_write(SIMCTL, OBJ_FOREIGN, 1, _u16(0))[0] == 0x60
        producer_gone = _wait(lambda: "sync" not in m.sim.simctl.foreign)  # type: ignore[union-attr]
        assert producer_gone
        n = len(_sent(m, 0x080))
        # every foreign SYNC also clocked the simulated nodes (waited for: the last one may
        # still be on its way through the bus when the producer is gone)
        assert _wait(lambda: m.sim.sync_count == len(_sent(m, 0x080)), 60.0), (
            m.sim.sync_count,
            n,
        )
        n = len(_sent(m, 0x080))
        # not an assertion: a frame sent meanwhile would fail below (slow host: fewer)
        time.sleep(0.05)
        assert len(_sent(m, 0x080)) == n  # stopped
    finally:
        m.sim.stop()


def test_a_foreign_torque_rpdo_is_latched_by_the_drive() -> None:
    m = Master()
    try:
        m.nmt(NMT_START)
        shoulder = m.sim.drives[0]
        assert shoulder.target_permille == 0
        assert m.sdo_write(SIMCTL, OBJ_FOREIGN, 3, struct.pack("<h", -750))[0] == 0x60
        assert m.sdo_write(SIMCTL, OBJ_FOREIGN, 4, _u16(3))[0] == 0x60
        assert m.sdo_write(SIMCTL, OBJ_FOREIGN, 2, _u16(0x201))[0] == 0x60
        assert _wait(lambda: len(_sent(m, 0x201)) >= 5)
        assert set(_sent(m, 0x201)) == {struct.pack("<h", -750)}
        assert shoulder.target_permille == -750
    finally:
        m.sim.stop()
    assert not m.sim.simctl.foreign  # type: ignore[union-attr]


def test_a_foreign_producer_ends_after_its_duration_and_bad_values_are_refused() -> None:
    m = Master()
    try:
        assert m.sdo_write(SIMCTL, OBJ_FOREIGN, 5, struct.pack("<I", 60))[0] == 0x60
        assert m.sdo_write(SIMCTL, OBJ_FOREIGN, 1, _u16(5))[0] == 0x60
        producer = m.sim.simctl.foreign["sync"]  # type: ignore[union-attr]
        assert _wait(lambda: not producer.running, 2.0)
        assert 3 <= producer.sent <= 13  # 60 ms at 5 ms (a loaded machine sends fewer)
        refused = m.sdo_write(SIMCTL, OBJ_FOREIGN, 2, _u16(0x800))  # not an 11-bit COB-ID
        assert refused[0] == 0x80 and struct.unpack_from("<I", refused, 4)[0] == 0x06090030
        m.sdo_write(SIMCTL, OBJ_FOREIGN, 4, _u16(0))
        refused = m.sdo_write(SIMCTL, OBJ_FOREIGN, 2, _u16(0x201))  # period 0
        assert refused[0] == 0x80
        assert "rpdo" not in m.sim.simctl.foreign  # type: ignore[union-attr]
    finally:
        m.sim.stop()
