"""Own and foreign frames on any bus: what this process sent, what another producer sent.

CANopen allows one SYNC producer, one NMT master and one producer per PDO COB-ID; an SDO
server has one client at a time. A second master, a misconfigured node or a leftover test
tool breaks that. Every python-can interface shows one's own frames in its own way: the
socketcand client never echoes them, SocketCAN and ``virtual`` echo them with
``receive_own_messages`` (marked ``is_rx=False``, as is every frame of another process on
the same host), python-can's ``udp_multicast`` always echoes them (multicast loopback, marked
``is_rx=True``, although it refuses ``receive_own_messages=True``). So nothing here reads a
flag: a frame is **own** when it matches, in order, a frame this process sent and has not
seen back (COB-ID and data; for SYNC, which has no data, by count), and every other frame on
a COB-ID this process produces is **foreign**.

:class:`OwnFrames` keeps, per COB-ID, a FIFO of the frames sent and not seen back, capped
at ``depth``. Whether the bus echoes at all is learned, never assumed (:attr:`OwnFrames.echo`):

- an echo matched while unknown: the bus echoes (the COB-IDs were quiet in the listening
  window before the first frame was sent, so the first match is ours);
- a *reply* to a sent frame arrived while that frame is still outstanding (``replies``: the
  SDO response 0x580 + n to a request 0x600 + n): no echo, because every echoing interface
  delivers the echo before anything the frame caused (udp_multicast loops it back at
  ``sendto``, SocketCAN at the end of its transmission, ``virtual`` at ``send``);
- a FIFO that fills up (``depth`` frames never seen back): no echo.

Once the bus is known not to echo, nothing is remembered any more and every frame on a
produced COB-ID is foreign; while it echoes, the FIFOs stay a few frames deep and a full one
drops its oldest frame. Memory is bounded either way, and a frame that never came back on a
non-echoing bus is never matched later against a foreign one.

:class:`GuardedBus` puts this between a python-can bus and everyone who uses it: every frame
sent through it is remembered, every own frame received is dropped before anyone sees it
(canopen's notifier, the control loop, the probe, the recorder, the simulator's nodes), and
foreign frames on the watched COB-IDs are counted (:attr:`GuardedBus.foreign`) and handed on.
:func:`master_guard` watches what seeker's master produces (:func:`watched_cob_ids`: SYNC,
NMT, the drives' RPDOs, SDO requests to the configured nodes); :func:`listen_for_master`
listens before the first frame and refuses (:class:`ForeignMasterError`) when another master
is active.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from enum import Enum
from typing import Any

import can

from drivers.config import SeekerConfig
from drivers.errors import BusError
from drivers.frames import FunctionCode
from drivers.nmt import NMT_COB_ID

#: depth of the per-COB-ID FIFO of sent frames awaiting their echo
ECHO_DEPTH = 16
#: how long a command listens before its first frame, by default [ms] (bus.listen_first_ms)
LISTEN_FIRST_MS = 300


class FrameKind(Enum):
    """What a received frame is, for the one who produces some COB-IDs."""

    DATA = "data"  #: a data frame on a COB-ID this master does not produce: decode it
    OWN = "own"  #: the echo of a frame this process sent
    FOREIGN = "foreign"  #: a data frame on a produced COB-ID, sent by someone else
    ERROR = "error"  #: an error frame (its id is error classes, see drivers.can_errors)
    REMOTE = "remote"  #: a remote (RTR) frame: a request, no data


class Produced(Enum):
    """What a master produces on a COB-ID (the name of a foreign producer's frames)."""

    SYNC = 0
    TORQUE_RPDO = 1
    CONTROL_RPDO = 2
    NMT = 3
    SDO_REQUEST = 4

    def text(self, who: str = "") -> str:
        """'SYNC', "the shoulder's torque RPDO" (``who`` = the drive), 'NMT commands',
        'SDO requests to the shoulder'."""
        if self is Produced.SYNC:
            return "SYNC"
        if self is Produced.NMT:
            return "NMT commands"
        if self is Produced.SDO_REQUEST:
            return f"SDO requests to the {who}" if who else "SDO requests to its nodes"
        kind = "torque" if self is Produced.TORQUE_RPDO else "control"
        return f"the {who}'s {kind} RPDO" if who else f"a {kind} RPDO"


def produced_cob_ids(cfg: SeekerConfig) -> dict[int, tuple[Produced, int]]:
    """{COB-ID: (what, drive index or -1)} of the cyclic and NMT traffic seeker's master
    produces: SYNC, NMT and every configured RPDO of the drives (the drive's name is
    ``cfg.drives[index].name``)."""
    out: dict[int, tuple[Produced, int]] = {
        cfg.control.sync_cob_id: (Produced.SYNC, -1),
        NMT_COB_ID: (Produced.NMT, -1),
    }
    for i, d in enumerate(cfg.drives):
        if d.rpdo_control is not None:
            out[d.rpdo_control.cob_id] = (Produced.CONTROL_RPDO, i)
        if d.rpdo_torque is not None:
            out[d.rpdo_torque.cob_id] = (Produced.TORQUE_RPDO, i)
    return out


def node_names(cfg: SeekerConfig) -> dict[int, str]:
    """{node id: name} of every configured node (drives, sensor, sim control if present)."""
    out = {d.node_id: d.name for d in cfg.drives}
    out[cfg.sensor.node_id] = "sensor"
    if cfg.sim_control.node_id:
        out[cfg.sim_control.node_id] = "simulation-control node"
    return out


def watched_cob_ids(cfg: SeekerConfig) -> dict[int, str]:
    """{COB-ID: what it carries} of everything only seeker's master may send on this bus:
    :func:`produced_cob_ids` plus the SDO requests (0x600 + node id) to every configured
    node. A frame there that this process did not send is another master's."""
    out: dict[int, str] = {}
    for cob, (what, i) in produced_cob_ids(cfg).items():
        out[cob] = what.text(cfg.drives[i].name if i >= 0 else "")
    for node_id, name in node_names(cfg).items():
        out[FunctionCode.SDO_RX.value + node_id] = Produced.SDO_REQUEST.text(name)
    return out


def sdo_replies(cfg: SeekerConfig) -> dict[int, int]:
    """{SDO response COB-ID: the request COB-ID it answers} of every configured node (the
    master's ``replies`` of :class:`OwnFrames`)."""
    return {FunctionCode.SDO_TX.value + n: FunctionCode.SDO_RX.value + n for n in node_names(cfg)}


class OwnFrames:
    """Recognises the frames this process sent when a bus hands them back (module docstring).

    ``watched``: COB-IDs only this process may send on; a frame there that is not own is
    counted as foreign (:attr:`foreign`, :attr:`foreign_by_cob`, :attr:`first_foreign` =
    (COB-ID, data, is_rx)). ``replies``: {reply COB-ID: request COB-ID} of frames another
    node sends only in answer to one of ours (learning that the bus does not echo).
    ``echo``: None while unknown, then True or False. Thread-safe (a canopen notifier
    receives while another thread sends); :meth:`is_own` allocates nothing for a frame that
    is neither own nor foreign.
    """

    def __init__(
        self,
        watched: Iterable[int] = (),
        *,
        replies: Mapping[int, int] | None = None,
        depth: int = ECHO_DEPTH,
        echo: bool | None = None,
    ) -> None:
        if depth < 1:
            raise ValueError(f"depth {depth}: at least 1")
        self.watched = frozenset(watched)
        self.replies = dict(replies or {})
        self.depth = depth
        self.echo = echo
        self._pending: dict[int, deque[bytes]] = {}
        self._lock = threading.Lock()
        self.own = 0
        self.foreign = 0
        self.foreign_by_cob: dict[int, int] = dict.fromkeys(sorted(self.watched), 0)
        self.first_foreign: tuple[int, bytes, bool] | None = None

    def sent(self, msg: can.Message) -> None:
        """This process sent ``msg`` (remembered unless the bus is known not to echo)."""
        if self.echo is False or msg.is_extended_id or msg.is_remote_frame:
            return
        with self._lock:
            pending = self._pending.get(msg.arbitration_id)
            if pending is None:
                pending = self._pending[msg.arbitration_id] = deque(maxlen=self.depth)
            elif len(pending) == self.depth and self.echo is None:
                self._no_echo()  # `depth` frames never came back: this bus does not echo
                return
            pending.append(bytes(msg.data))

    def unsent(self, msg: can.Message) -> None:
        """Sending ``msg`` failed after :meth:`sent` (it will not come back)."""
        with self._lock:
            pending = self._pending.get(msg.arbitration_id)
            data = bytes(msg.data)
            if pending and pending[-1] == data:
                pending.pop()

    def is_own(self, msg: can.Message) -> bool:
        """True when ``msg`` is the echo of a frame this process sent (consumed); a data frame
        on a watched COB-ID that is not is counted as foreign."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return False
        cob = msg.arbitration_id
        if self.echo is not False and self._pending:
            with self._lock:
                if self.echo is None:
                    request = self.replies.get(cob)
                    if request is not None and self._pending.get(request):
                        self._no_echo()  # the answer came before the request's echo
                pending = self._pending.get(cob)
                if pending and self._match(pending, msg.data):
                    self.echo = True
                    self.own += 1
                    return True
        if cob in self.watched:
            self.foreign += 1
            self.foreign_by_cob[cob] += 1
            if self.first_foreign is None:
                self.first_foreign = (cob, bytes(msg.data), bool(msg.is_rx))
        return False

    def classify(self, msg: can.Message) -> FrameKind:
        """The kind of one received frame (consumes an echo; counts a foreign frame)."""
        if msg.is_error_frame:
            return FrameKind.ERROR
        if msg.is_remote_frame:
            return FrameKind.REMOTE
        if self.is_own(msg):
            return FrameKind.OWN
        if not msg.is_extended_id and msg.arbitration_id in self.watched:
            return FrameKind.FOREIGN
        return FrameKind.DATA

    def foreign_counts(self) -> dict[int, int]:
        """{COB-ID: foreign frames} of the watched COB-IDs that carried any."""
        return {cob: n for cob, n in self.foreign_by_cob.items() if n}

    @staticmethod
    def _match(pending: deque[bytes], data: bytes | bytearray) -> bool:
        """Consume the oldest sent frame with this data; older ones, whose echo never came
        (lost on the way back), are dropped with it."""
        for i, sent in enumerate(pending):
            if sent == data:
                for _ in range(i + 1):
                    pending.popleft()
                return True
        return False

    def _no_echo(self) -> None:
        self.echo = False
        self._pending.clear()


class ForeignMasterError(BusError):
    """Another master is active on the bus (one line naming the COB-IDs; the command that
    raises it sends nothing more)."""


def foreign_text(guard: OwnFrames, names: Mapping[int, str]) -> str:
    """One line, "another master is active on this bus: SYNC (0x080) 12 frame(s), ..." (``names``:
    {COB-ID: what it carries}, :func:`watched_cob_ids`)."""
    parts = [
        f"{names.get(cob, 'frames')} (0x{cob:03X}) {n} frame(s)"
        for cob, n in guard.foreign_counts().items()
    ]
    return "another master is active on this bus: " + ", ".join(parts)


class GuardedBus(can.BusABC):
    """A python-can bus that knows its own frames (see the module docstring).

    Wraps ``bus``: :meth:`send` remembers what it sent, :meth:`recv` drops the echoes of it
    and counts foreign frames on the watched COB-IDs (``guard``; ``names`` says what each
    carries). Everything else is the wrapped bus's (attributes are looked up there). Armed
    (:meth:`arm`), :meth:`send` raises :class:`ForeignMasterError` once a foreign frame was
    seen: bring-up never talks to drives another master is driving.
    """

    def __init__(
        self, bus: can.BusABC, guard: OwnFrames, names: Mapping[int, str] | None = None
    ) -> None:
        # no BusABC.__init__: filters, protocol and state are the wrapped bus's
        self.inner = bus
        self.guard = guard
        self.names = dict(names or {})
        self.channel_info = getattr(bus, "channel_info", "unknown")
        self._refusing: str | None = None
        self._is_shutdown = False

    def __getattr__(self, name: str) -> Any:
        inner = self.__dict__.get("inner")
        if inner is None:
            raise AttributeError(name)
        return getattr(inner, name)

    def arm(self, what: str | None) -> None:
        """From now on refuse to send once a foreign frame was seen (``what``: the command,
        for the message), or no more (None: the control loop brakes under its own control)."""
        self._refusing = what

    def check(self) -> None:
        """Raise :class:`ForeignMasterError` when armed and a foreign frame was seen."""
        if self._refusing is not None and self.guard.foreign:
            raise ForeignMasterError(
                f"{foreign_text(self.guard, self.names)}, seen by {self._refusing} before its "
                "control loop: it stops and sends nothing more"
            )

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._refusing is not None:
            self.check()
        self.guard.sent(msg)  # before: the echo may be read (another thread) before send returns
        try:
            self.inner.send(msg, timeout)
        except BaseException:
            self.guard.unsent(msg)
            raise

    def recv(self, timeout: float | None = None) -> can.Message | None:
        msg = self.inner.recv(timeout)
        if msg is None or not self.guard.is_own(msg):
            return msg
        end = None if timeout is None else time.monotonic() + timeout
        while True:  # an echo of ours: nobody sees it; wait on for the rest of the timeout
            left = None if end is None else max(0.0, end - time.monotonic())
            msg = self.inner.recv(left)
            if msg is None or not self.guard.is_own(msg):
                return msg

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), True

    def set_filters(self, filters: can.typechecking.CanFilters | None = None) -> None:
        self.inner.set_filters(filters)

    def fileno(self) -> int:
        return int(self.inner.fileno())

    @property
    def state(self) -> can.BusState:
        return self.inner.state

    @state.setter
    def state(self, new_state: can.BusState) -> None:
        self.inner.state = new_state

    @property
    def protocol(self) -> can.CanProtocol:
        return self.inner.protocol

    def __del__(self) -> None:
        """Nothing: whoever opened the wrapped bus shuts it down."""

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        self._is_shutdown = True
        self.inner.shutdown()


def master_guard(cfg: SeekerConfig) -> OwnFrames:
    """The own-frame tracker of seeker's master: watches :func:`watched_cob_ids`, learns the
    echo from SDO replies."""
    return OwnFrames(watched_cob_ids(cfg), replies=sdo_replies(cfg))


def guard_bus(bus: can.BusABC, cfg: SeekerConfig) -> GuardedBus:
    """``bus`` behind the master's guard (a GuardedBus is returned as it is)."""
    if isinstance(bus, GuardedBus):
        return bus
    return GuardedBus(bus, master_guard(cfg), watched_cob_ids(cfg))


def listen_for_master(bus: GuardedBus, window_ms: int, what: str) -> None:
    """Listen ``window_ms`` before ``what`` sends its first frame (someone must be reading
    ``bus``: a canopen notifier), then arm ``bus`` (:meth:`GuardedBus.arm`). Raises
    :class:`ForeignMasterError` when another master was active in the window."""
    if window_ms > 0:
        time.sleep(window_ms / 1000.0)
    if bus.guard.foreign:
        raise ForeignMasterError(
            f"{foreign_text(bus.guard, bus.names)} in the {window_ms} ms before {what} sent "
            "anything: stop it first; nothing was sent"
        )
    bus.arm(what)
