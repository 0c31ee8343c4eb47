"""Test harness for the simulator: a capturing bus and a scripted master (no threads).

Not a test module (no ``test_`` prefix): tests/test_sim_*.py import it.
"""

from __future__ import annotations

import struct
from typing import Any

import can

from drivers.config import SeekerConfig
from sim.simulator import TICK_S, Simulator


class CaptureBus(can.BusABC):
    """A python-can bus that records what is sent and never receives."""

    def __init__(self, **kwargs: Any) -> None:
        self.sent: list[can.Message] = []
        super().__init__(channel="capture", **kwargs)
        self._is_shutdown = True  # nothing to release (silences python-can's __del__ warning)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


class FakeClock:
    """A wall clock the test moves by hand [ns]."""

    def __init__(self) -> None:
        self.now_ns = 1_000_000_000

    def __call__(self) -> int:
        return self.now_ns


class Master:
    """Feeds frames into Simulator.handle and reads the answers from the capture bus."""

    def __init__(self, cfg: SeekerConfig | None = None, **sim_kwargs: Any) -> None:
        self.cfg = cfg or SeekerConfig()
        self.clock = FakeClock()
        self.sim = Simulator(self.cfg, wall_clock_ns=self.clock, **sim_kwargs)
        self.bus = CaptureBus()
        self.sim.connect(self.bus)

    def idle(self, ms: float) -> None:
        """Let ``ms`` of wall clock pass as the simulator's housekeeping thread sees it: a
        tick every TICK_S (a single jump would be the simulator's own stall)."""
        step_ns = int(TICK_S * 1e9)
        end = self.clock.now_ns + int(ms * 1e6)
        while self.clock.now_ns < end:
            self.clock.now_ns = min(self.clock.now_ns + step_ns, end)
            self.sim.tick()

    def frame(self, cob_id: int, data: bytes = b"") -> None:
        self.sim.handle(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def sync(self, n: int = 1) -> None:
        for _ in range(n):
            self.frame(self.cfg.control.sync_cob_id)

    def nmt(self, command: int, node_id: int = 0) -> None:
        self.frame(0x000, bytes((command, node_id)))

    def controlword(self, node_id: int, cw: int) -> None:
        self.frame(0x300 + node_id, struct.pack("<H", cw))

    def torque(self, node_id: int, permille: int) -> None:
        self.frame(0x200 + node_id, struct.pack("<h", permille))

    def sdo_write(self, node_id: int, index: int, sub: int, data: bytes) -> bytes:
        """Expedited download; returns the server's answer (0x60... or abort 0x80...)."""
        n = len(data)
        cmd = 0x23 | ((4 - n) << 2)
        mark = len(self.bus.sent)
        self.frame(0x600 + node_id, struct.pack("<BHB", cmd, index, sub) + data.ljust(4, b"\0"))
        return self._answer(node_id, mark)

    def sdo_read(self, node_id: int, index: int, sub: int = 0) -> bytes:
        """Expedited upload; returns the server's answer frame data."""
        mark = len(self.bus.sent)
        self.frame(0x600 + node_id, struct.pack("<BHB4x", 0x40, index, sub))
        return self._answer(node_id, mark)

    def _answer(self, node_id: int, mark: int) -> bytes:
        for msg in self.bus.sent[mark:]:
            if msg.arbitration_id == 0x580 + node_id:
                return bytes(msg.data)
        raise AssertionError(f"node {node_id} did not answer the SDO request")

    def sent(self, cob_id: int, since: int = 0) -> list[bytes]:
        return [bytes(m.data) for m in self.bus.sent[since:] if m.arbitration_id == cob_id]

    def mark(self) -> int:
        return len(self.bus.sent)

    def enable(self, *node_ids: int) -> None:
        """NMT start all, then shutdown / switch on / enable operation by RPDO."""
        self.nmt(0x01)
        for nid in node_ids:
            self.sdo_write(nid, 0x6060, 0, bytes((10,)))
            for cw in (0x06, 0x07, 0x0F):
                self.controlword(nid, cw)
