"""Heartbeat consumer (CiA 301 NMT error control) for the 1 kHz loop.

:class:`HeartbeatMonitor` watches the heartbeats (0x700 + node) of the nodes it is given,
with one timeout per node [ns]. It is allocation- and exception-free after construction:
feed every heartbeat frame to :meth:`HeartbeatMonitor.on_frame` and call
:meth:`HeartbeatMonitor.first_expired` once per cycle. Time is whatever clock the caller
uses, in integer nanoseconds (the bus clock in lockstep, the wall clock in realtime).
"""

from __future__ import annotations

from drivers.errors import ConfigError
from drivers.nmt import HEARTBEAT_BASE, NmtState

_NEVER = -1
_STATES: dict[int, NmtState] = {s.value: s for s in NmtState}


class HeartbeatMonitor:
    """Last heartbeat time and NMT state of each watched node."""

    def __init__(self, timeouts_ns: dict[int, int]) -> None:
        for node, t in timeouts_ns.items():
            if not 1 <= node <= 127:
                raise ConfigError("heartbeat node id", node, "1..127")
            if t <= 0:
                raise ConfigError(f"heartbeat timeout of node {node}", t, "a positive time in ns")
        self._nodes = tuple(sorted(timeouts_ns))
        self._timeout_ns = [0] * 128
        for node, t in timeouts_ns.items():
            self._timeout_ns[node] = t
        self._last_ns = [_NEVER] * 128
        self._state: list[NmtState | None] = [None] * 128
        self._start_ns = 0
        self.invalid_frames = 0
        self.boot_ups = 0

    def start(self, now_ns: int) -> None:
        """Start (or restart) the watch: every node must be heard within its timeout from now."""
        self._start_ns = now_ns
        for node in self._nodes:
            self._last_ns[node] = _NEVER

    def on_frame(self, arbitration_id: int, data: bytes | bytearray, now_ns: int) -> bool:
        """Record a frame if it is a heartbeat of a watched node; True when it was one.
        Malformed heartbeats are counted in ``invalid_frames``, never raised."""
        node = arbitration_id - HEARTBEAT_BASE
        if not 1 <= node <= 127 or self._timeout_ns[node] == 0:
            return False
        state = _STATES.get(data[0] & 0x7F) if len(data) == 1 else None
        if state is None:
            self.invalid_frames += 1
            return True
        if state is NmtState.BOOT_UP:
            self.boot_ups += 1
        self._last_ns[node] = now_ns
        self._state[node] = state
        return True

    def state(self, node_id: int) -> NmtState | None:
        """The last reported NMT state of a node (None: never heard)."""
        return self._state[node_id] if 0 <= node_id <= 127 else None

    def last_seen_ns(self, node_id: int) -> int | None:
        """When the node's last heartbeat arrived (None: not since start)."""
        t = self._last_ns[node_id] if 0 <= node_id <= 127 else _NEVER
        return None if t == _NEVER else t

    def first_expired(self, now_ns: int) -> int:
        """The lowest node id whose heartbeat is overdue at now_ns, or 0 when all are fine."""
        for node in self._nodes:
            last = self._last_ns[node]
            ref = self._start_ns if last == _NEVER else last
            if now_ns - ref > self._timeout_ns[node]:
                return node
        return 0
