"""The controller's screen between the bus and its decoding: what a frame's COB-ID does not say.

The control loop reads and sends through a :class:`drivers.foreign.GuardedBus`, which drops
the echoes of the loop's own frames whatever the interface's flags say (socketcand: none;
SocketCAN and ``virtual`` with ``receive_own_messages``: ``is_rx=False``; udp_multicast:
``is_rx=True``), and hands every other received frame to :meth:`BusWatch.screen` before
anything is decoded by COB-ID. ``screen`` returns True for a frame that must not be decoded,
having dealt with it:

- an **error frame** (SocketCAN: its id is the error classes, 0x181 = RESTARTED | BUSERROR |
  TX_TIMEOUT would otherwise read as the shoulder's feedback): told to the safety monitor
  (bus-off and a CAN controller restart stop the trial, :class:`~control.safety.StopReason`
  ``BUS_OFF`` / ``CAN_RESTARTED``; the other classes are counted) and logged decoded;
- a **remote frame** (a request, no data): counted and logged;
- a **foreign frame**: data on a COB-ID only this master may send on (SYNC, the drives'
  RPDOs, NMT, SDO requests to its drives) that it did not send
  (:class:`drivers.foreign.OwnFrames`): a controlled stop ``FOREIGN_PRODUCER`` whose one
  line names the COB-ID ("another node sends SYNC (0x080) on this bus"), the first one
  logged with its data.

Error, remote and foreign frames go to the telemetry sink raw, their kind in the SocketCAN
flag bits of the id (:func:`drivers.can_errors.flagged_id`). Logging is sparse: the 1st,
10th, 100th, ... frame of each error class, COB-ID or kind, so a flood of bus errors costs
no more than a few lines. Everything is O(1) and never raises.
"""

from __future__ import annotations

import can

from control.safety import SafetyMonitor
from control.telemetry import LogLevel, TelemetrySink
from drivers.can_errors import FATAL_CLASSES, decode_error_frame, flagged_id
from drivers.config import SeekerConfig
from drivers.foreign import GuardedBus, Produced, produced_cob_ids
from drivers.frames import FunctionCode

_SDO_REQUEST = FunctionCode.SDO_RX.value


class BusWatch:
    """Screens received frames for the control loop (see the module docstring). ``bus``:
    the guarded bus the loop reads (its :attr:`~drivers.foreign.GuardedBus.guard` counts the
    foreign frames and drops the own ones)."""

    def __init__(
        self,
        cfg: SeekerConfig,
        bus: GuardedBus,
        sink: TelemetrySink,
        safety: SafetyMonitor,
    ) -> None:
        self.detector = bus.guard
        self._names = dict(bus.names)
        # while the loop runs: SDO requests to its drives are another master's (the sensor's
        # and the simulation-control node's may come from a tool that reads or injects)
        self._produced: dict[int, tuple[Produced, int]] = {
            _SDO_REQUEST + d.node_id: (Produced.SDO_REQUEST, i) for i, d in enumerate(cfg.drives)
        }
        self._produced.update(produced_cob_ids(cfg))
        self._ids = frozenset(self._produced)
        self._sink = sink
        self._safety = safety
        self.error_frames = 0
        self.remote_frames = 0
        #: frames per error class combination / COB-ID / kind (for sparse logging)
        self._counts: dict[int, int] = {}

    @property
    def own_echoes(self) -> int:
        """Echoes of this process's frames the bus handed back (dropped)."""
        return self.detector.own

    def screen(self, msg: can.Message, cycle: int, ts_ns: int) -> bool:
        """True when ``msg`` must not be decoded (error, remote or foreign frame)."""
        if msg.is_error_frame:
            self._error(msg, cycle, ts_ns)
            return True
        if msg.is_remote_frame:
            self._remote(msg, ts_ns)
            return True
        if msg.is_extended_id or msg.arbitration_id not in self._ids:
            return False  # the common case, a TPDO/EMCY/heartbeat
        self._foreign(msg, cycle, ts_ns)  # own frames never get here (the GuardedBus)
        return True

    def _error(self, msg: can.Message, cycle: int, ts_ns: int) -> None:
        self._sink.can_frame(ts_ns, flagged_id(msg), bytes(msg.data), True)
        classes = msg.arbitration_id & 0x3FF
        self.error_frames += 1
        self._safety.error_frame(cycle, classes)
        n = self._count(0x10000 | classes)
        if n:
            err = decode_error_frame(msg.arbitration_id, msg.data)
            self._sink.event(
                ts_ns,
                LogLevel.ERROR if classes & FATAL_CLASSES else LogLevel.WARNING,
                f"CAN error frame #{n} of class 0x{classes:03X}: {err.text()}",
            )

    def _remote(self, msg: can.Message, ts_ns: int) -> None:
        self._sink.can_frame(ts_ns, flagged_id(msg), bytes(msg.data), True)
        self.remote_frames += 1
        n = self._count(0x20000)
        if n:
            self._sink.event(
                ts_ns,
                LogLevel.WARNING,
                f"remote frame #{n} (on 0x{msg.arbitration_id:03X}) ignored: CANopen "
                "here never answers remote requests",
            )

    def _foreign(self, msg: can.Message, cycle: int, ts_ns: int) -> None:
        self._sink.can_frame(ts_ns, flagged_id(msg), bytes(msg.data), True)
        cob = msg.arbitration_id
        produced, node = self._produced[cob]
        self._safety.foreign_frame(cycle, cob, produced, node)
        n = self._count(cob)
        if n:
            data = bytes(msg.data).hex() or "none"
            self._sink.event(
                ts_ns,
                LogLevel.ERROR,
                f"foreign frame #{n} on 0x{cob:03X} (data {data}): another node sends "
                f"{self._names[cob]} (0x{cob:03X}) on this bus",
            )

    def _count(self, key: int) -> int:
        """Count one frame of ``key``; returns the count when it is 1, 10, 100, ... (log it)
        and 0 otherwise."""
        n = self._counts.get(key, 0) + 1
        self._counts[key] = n
        return n if n in _LOGGED else 0


_LOGGED = frozenset(10**k for k in range(10))
