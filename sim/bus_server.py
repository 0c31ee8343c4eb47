"""A userspace CAN bus that speaks the socketcand protocol (rawmode): the stand-in for vcan.

Any number of socketcand clients (python-can's stock ``socketcand`` interface, candump-style
tools) join over TCP (:mod:`sim.socketcand`); in-process nodes (the simulator's drives) join
through :meth:`BusServer.attach_local` without a TCP hop. CAN semantics: every frame goes to
every other participant in one global order and never back to its sender. Frame timestamps
are wall-clock seconds (Unix time, as SocketCAN and socketcand give them): the server's
monotonic clock plus the wall-clock offset taken at start, so they never step backwards
inside one run; the bus clock and the arbitration model run on the monotonic clock.

The parts, one module each: :mod:`sim.socketcand` (TCP transport and the socketcand
protocol), :mod:`sim.arbitration` (the bitrate and CAN arbitration on a bus clock),
:mod:`sim.faults` (injected loss, silence and delay), :mod:`sim.bus_stats` (load
statistics). This module composes them: the global order, local ports and the dispatch loop.

Arbitration (on unless ``arbitration=None``): the bus carries at most ``bitrate`` bit/s,
each frame costing its worst-case bit time (:mod:`sim.arbitration`). Below saturation frames
pass at once; when the clients together offer more, each sender's frames wait in its own
transmit queue and the queue heads go out lowest CAN id first. A frame that waited carries
the time it was released as its timestamp.

Back-pressure, never loss: a sender whose transmit queue (frames accepted and not yet on the
wire: arbitration queue and delay line) holds ``max_pending`` frames is held back until the
queue is down to half: a TCP client is no longer read, so its TCP window closes and its
``send()`` blocks, as a blocking SocketCAN write does; a local port's ``send`` raises
python-can's ``CanOperationError`` with ``error_code`` ENOBUFS, as a SocketCAN raw socket
does when its transmit queue is full (it never blocks: it may be called in the dispatch
thread). A flat-out sender is slowed to what the bitrate leaves it and loses nothing. Frames
are lost only to injected faults (:meth:`BusServer.set_faults`). Per-sender statistics
(queued, time held back, injected drops) are in :meth:`BusServer.stats`.

One dispatch thread owns all sockets (a selector loop); local ports' ``on_frame`` callbacks
run in it, synchronously, in the global order, and frames they send are dispatched right
after the frame that triggered them, before the next one: a simulator stepping its physics
inside the callback is deterministic.
"""

from __future__ import annotations

import collections
import errno
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from types import TracebackType

import can

from drivers.budget import NOMINAL_BITS, WORST_BITS
from drivers.errors import BusError
from sim.arbitration import Arbiter, ArbitrationSettings, Offer
from sim.bus_stats import BusStats, LoadCounter, SenderCounters, SenderStats
from sim.faults import DelayLine, FaultInjector
from sim.socketcand import (
    Client,
    ClientState,
    SocketcandTransport,
    format_frame,
    parse_send,
)

__all__ = [
    "DEFAULT_PORT",
    "BusServer",
    "BusStats",
    "ClientState",
    "LocalPort",
    "SenderStats",
    "format_frame",
    "parse_send",
]

log = logging.getLogger(__name__)

DEFAULT_PORT = 29536
#: frames a sender may have in flight when arbitration is off (only a delay line holds them)
DEFAULT_MAX_PENDING = 1024
#: senders kept in the per-sender statistics
MAX_SENDERS = 256


@dataclass(frozen=True)
class _Frame:
    arbitration_id: int
    is_extended_id: bool
    data: bytes
    timestamp_s: float
    origin: Client | LocalPort  # who sent it


class LocalPort:
    """An in-process node on the bus. Set :attr:`on_frame`; call :meth:`send`.

    ``on_frame(msg)`` runs in the server's dispatch thread for every frame from anyone else;
    it must not block. The Message object may be shared between ports: do not mutate it.
    """

    def __init__(self, server: BusServer, name: str) -> None:
        self.name = name
        self.on_frame: Callable[[can.Message], None] | None = None
        #: instead of on_frame: called with (COB-ID, extended, data, timestamp [s]) of each
        #: data frame, no Message made (an in-process node that decodes frames itself)
        self.on_data: Callable[[int, bool, bytes, float], None] | None = None
        self._server = server
        self.closed = False
        self.callback_errors = 0
        self.tx = SenderCounters(name)

    def send(self, msg: can.Message) -> None:
        """Put ``msg`` on the bus (copied now; invalid frames are counted, not raised).
        Raises ``can.CanOperationError`` (``error_code`` ENOBUFS) when this port's transmit
        queue is full, as a SocketCAN raw socket does: retry after a while, or drop it."""
        if self.closed:
            return
        self._server._submit_local(self, msg)

    def send_frame(self, cob_id: int, data: bytes) -> None:
        """:meth:`send` of a standard data frame given by COB-ID and data (no Message object:
        the simulated nodes' hot path); the same checks, counts and ENOBUFS."""
        if self.closed:
            return
        self._server._submit_standard(self, cob_id, data)

    def close(self) -> None:
        """Detach from the bus."""
        if not self.closed:
            self.closed = True
            self._server._detach_local(self)

    def __repr__(self) -> str:
        return f"LocalPort({self.name!r})"


class BusServer:
    """The socketcand-protocol bus server (see the module docstring).

    host: interface to bind; loopback by default. Binding anything else needs it spelled
    out (``host="0.0.0.0"``) and logs a warning. port 0 picks a free port (read
    :attr:`port` after :meth:`start`). bitrate [bit/s] scales the load statistics and, with
    ``arbitration`` settings (the default; :class:`~sim.arbitration.ArbitrationSettings`,
    ``.from_config(cfg)`` for a configuration's SYNC), limits what the bus carries.
    ``arbitration=None`` models an unlimited bus (transport benchmarks).
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        channel: str = "vcan0",
        bitrate: int = 1_000_000,
        *,
        max_backlog_bytes: int = 1 << 20,
        max_line_bytes: int = 256,
        handshake_grace_s: float = 0.05,
        sndbuf_bytes: int | None = None,
        rcvbuf_bytes: int | None = 64 * 1024,
        seed: int = 0,
        arbitration: ArbitrationSettings | None = ArbitrationSettings(),  # noqa: B008 (frozen)
        max_pending: int | None = None,
    ) -> None:
        if not 0 <= port < 65536:
            raise BusError(f"bus server port {port} is outside 0..65535 (0 = any free port)")
        if bitrate <= 0:
            raise BusError(f"bus server bitrate {bitrate} must be positive (bit/s)")
        if max_backlog_bytes < 4096 or max_line_bytes < 32:
            raise BusError("max_backlog_bytes must be >= 4096 and max_line_bytes >= 32")
        self.host = host
        self.channel = channel
        self.bitrate = bitrate
        self._transport = SocketcandTransport(
            host,
            port,
            channel,
            self,
            max_backlog_bytes=max_backlog_bytes,
            max_line_bytes=max_line_bytes,
            handshake_grace_s=handshake_grace_s,
            sndbuf_bytes=sndbuf_bytes,
            rcvbuf_bytes=rcvbuf_bytes,
        )
        if max_pending is None:
            max_pending = arbitration.max_pending if arbitration else DEFAULT_MAX_PENDING
        if max_pending < 1:
            raise BusError(f"max_pending {max_pending} must be at least 1 frame per sender")
        if arbitration is not None and max_pending > arbitration.max_pending:
            raise BusError(
                f"max_pending {max_pending} is above the arbitration queue of "
                f"{arbitration.max_pending} frames: pass the same value to both"
            )
        #: a sender with this many frames in flight is held back ...
        self.max_pending = max_pending
        #: ... until it has fewer than this
        self._resume_below = max(1, max_pending // 2)
        self._held: dict[Client, SenderCounters] = {}
        self._senders: list[SenderCounters] = []
        self._wall_offset_s = 0.0
        self._arbiter: Arbiter[_Frame] | None = (
            Arbiter(bitrate, arbitration) if arbitration is not None else None
        )
        self._faults = FaultInjector(seed)
        self._delayed: DelayLine[_Frame] = DelayLine()
        self._last_ts = 0.0
        self._releasing = False  # _release_arbitrated is running (frames it triggers queue)
        # (port, id, extended, data, monotonic time of the send [s])
        self._inbox: collections.deque[tuple[LocalPort, int, bool, bytes, float]] = (
            collections.deque()
        )
        self._ports: tuple[LocalPort, ...] = ()
        self._ports_lock = threading.Lock()
        self._submit_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._thread_id = 0
        self._running = False
        self._stopped = False
        self._load = LoadCounter()
        self._bad = 0
        #: called in the dispatch thread when a client leaves (Simulator.client_left)
        self.client_left: list[Callable[[], None]] = []

    # ------------------------------------------------------------------ lifecycle

    @property
    def port(self) -> int:
        """The TCP port clients connect to (the real one once started)."""
        return self._transport.port

    @property
    def running(self) -> bool:
        return self._running

    @property
    def max_backlog_bytes(self) -> int:
        return self._transport.max_backlog_bytes

    @property
    def max_line_bytes(self) -> int:
        return self._transport.max_line_bytes

    def start(self) -> None:
        """Bind, listen and run the dispatch loop in a background thread."""
        if self._running:
            return
        self._transport.open()
        self._load.reset(time.monotonic())
        self._wall_offset_s = time.time() - time.monotonic()
        self._stopped = False
        self._running = True
        self._thread = threading.Thread(
            target=self._loop, name=f"bus-server:{self.port}", daemon=True
        )
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop, disconnect every client, release the port."""
        if not self._running:
            return
        self._running = False
        self._stopped = True
        self._transport.wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._transport.close()

    def __enter__(self) -> BusServer:
        self.start()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    # ------------------------------------------------------------------ public controls

    def set_faults(
        self,
        drop_rate: float = 0.0,
        delay_s: float = 0.0,
        silence_ms: float = 0.0,
        seed: int | None = None,
    ) -> None:
        """Inject wire faults (:mod:`sim.faults`): drop each frame with probability
        ``drop_rate`` (seeded RNG), deliver every frame ``delay_s`` late, and drop everything
        for ``silence_ms`` milliseconds from the next frame sent (a burst of silence that
        hits traffic). Zeros switch a fault off."""
        self._faults.set_drop_rate(drop_rate, seed)
        self._delayed.set_delay(delay_s)
        self._faults.silence(silence_ms, time.monotonic_ns())

    def pump(self) -> None:
        """Dispatch what local ports sent, in the caller's thread: the bus of an in-process
        twin (tools.trial.twin), a server that is never started (no sockets, no dispatch thread).
        The same routing, fault injection and arbitration as the dispatch loop; call it from
        one thread at a time."""
        if self._inbox:
            self._drain_inbox()
        if self._delayed.pending:
            self._release_delayed()
        if self._arbiter is not None:
            self._release_arbitrated()

    def idle(self) -> bool:
        """Nothing to dispatch: no frame sent and not yet dispatched, none delayed or
        waiting for arbitration (a :meth:`pump` now would do nothing)."""
        arb = self._arbiter
        return not (self._inbox or self._delayed.pending or (arb is not None and arb.pending))

    def attach_local(self, name: str) -> LocalPort:
        """A new in-process node on this bus (see :class:`LocalPort`)."""
        port = LocalPort(self, name)
        with self._ports_lock:
            self._ports = (*self._ports, port)
        self._register(port.tx)
        return port

    def stats(self) -> BusStats:
        """Bus-load statistics since the previous call (see :class:`BusStats`)."""
        dt, fps, bps, nbps = self._load.snapshot()
        arb = self._arbiter.stats() if self._arbiter is not None else None
        clients = list(self._transport.clients.values())
        now_ns = time.monotonic_ns()
        with self._ports_lock:
            senders = [c.snapshot(now_ns) for c in self._senders]
        senders.sort(key=lambda s: (-s.held_s, -s.queued_total, s.name))
        return BusStats(
            interval_s=dt,
            frames_per_s=fps,
            bits_per_s=bps,
            nominal_bits_per_s=nbps,
            load_percent=100.0 * bps / self.bitrate,
            nominal_load_percent=100.0 * nbps / self.bitrate,
            bitrate=self.bitrate,
            frames_total=self._load.frames,
            bits_worst_total=self._load.bits_worst,
            bits_nominal_total=self._load.bits_nominal,
            dropped_total=self._faults.dropped,
            bad_total=self._bad,
            clients=len(clients),
            clients_raw=sum(1 for c in clients if c.state is ClientState.RAW),
            clients_dropped=self._transport.kicked,
            local_ports=len(self._ports),
            arbitration=arb is not None,
            queued_total=arb.queued_total if arb else 0,
            throttled_total=arb.dropped_total if arb else 0,
            pending_frames=arb.pending if arb else 0,
            max_wait_us=arb.max_wait_s * 1e6 if arb else 0.0,
            max_wait_us_by_id=tuple((i, w * 1e6) for i, w in arb.max_wait_by_id) if arb else (),
            max_release_late_us=arb.max_release_late_s * 1e6 if arb else 0.0,
            held_total_s=sum(s.held_s for s in senders),
            senders=tuple(senders),
        )

    # ------------------------------------------------------------------ transport sink

    def on_send(self, client: Client, arb: int, ext: bool, data: bytes, ts_s: float) -> bool:
        """A client's frame: accepted; False holds the client back (its queue is full)."""
        tx = client.tx
        if not tx.accepted:
            self._register(tx)
        tx.accepted += 1
        self._dispatch(_Frame(arb, ext, data, ts_s, client))
        self._drain_inbox()
        if tx.in_flight < self.max_pending:
            return True
        tx.hold(time.monotonic_ns())
        self._held[client] = tx
        return False

    def on_bad(self, client: Client) -> None:
        self._bad += 1

    def on_connect(self, client: Client) -> None:
        pass

    def on_disconnect(self, client: Client) -> None:
        for listener in self.client_left:  # each returns at once and never raises
            listener()

    def _register(self, tx: SenderCounters) -> None:
        """Keep ``tx`` in the per-sender statistics (the most recent MAX_SENDERS that sent;
        an older one leaves once nothing of it is in flight or held)."""
        with self._ports_lock:
            self._senders.append(tx)
            if len(self._senders) > MAX_SENDERS:
                for i, old in enumerate(self._senders):
                    if old.in_flight <= 0 and not old.held_since_ns:
                        del self._senders[i]
                        break

    def _resume_held(self) -> None:
        """Read again from held-back clients whose transmit queue is down to half."""
        if not self._held:
            return
        for client, tx in list(self._held.items()):
            if client.open and tx.in_flight >= self._resume_below:
                continue
            del self._held[client]
            tx.release(time.monotonic_ns())
            self._transport.resume(client)  # may hold it again (on_send)

    # ------------------------------------------------------------------ local ports

    def _submit_local(self, port: LocalPort, msg: can.Message) -> None:
        if self._stopped:
            return  # the bus is gone: like a cable pulled
        dlc = len(msg.data)
        if msg.is_remote_frame or msg.is_error_frame or msg.is_fd or dlc > 8:
            self._bad += 1
            return
        ext = bool(msg.is_extended_id)
        if msg.arbitration_id < 0 or msg.arbitration_id > (0x1FFFFFFF if ext else 0x7FF):
            self._bad += 1
            return
        self._enqueue(port, msg.arbitration_id, ext, bytes(msg.data))

    def _submit_standard(self, port: LocalPort, cob_id: int, data: bytes) -> None:
        """:meth:`_submit_local` of a standard data frame (COB-ID, data)."""
        if self._stopped:
            return
        if len(data) > 8 or cob_id < 0 or cob_id > 0x7FF:
            self._bad += 1
            return
        self._enqueue(port, cob_id, False, bytes(data))

    def _enqueue(self, port: LocalPort, arb: int, ext: bool, data: bytes) -> None:
        tx = port.tx
        with self._submit_lock:  # a port may send from several threads
            if tx.in_flight >= self.max_pending:
                tx.refused += 1
                raise can.CanOperationError(
                    f"local port {port.name!r}: transmit queue full ({self.max_pending} "
                    "frames waiting for the bus)",
                    error_code=errno.ENOBUFS,
                )
            tx.accepted += 1
            self._inbox.append((port, arb, ext, data, time.monotonic()))
        if self._running and threading.get_ident() != self._thread_id:
            self._transport.wake()  # a started server's dispatch thread takes it

    def _detach_local(self, port: LocalPort) -> None:
        with self._ports_lock:
            self._ports = tuple(p for p in self._ports if p is not port)

    # ------------------------------------------------------------------ dispatch loop

    def _next_timeout(self) -> float | None:
        now = time.monotonic()
        candidates = [self._transport.grace_timeout(now)]
        due_ns = self._delayed.next_due_ns()
        if due_ns is not None:
            candidates.append(max(0.0, due_ns / 1e9 - now))
        if self._arbiter is not None:
            candidates.append(self._arbiter.wait_s(now))
        waits = [c for c in candidates if c is not None]
        return min(waits) if waits else None

    def _loop(self) -> None:
        self._thread_id = threading.get_ident()
        transport = self._transport
        try:
            self._drain_inbox()
            while self._running:
                transport.poll(self._next_timeout())
                self._drain_inbox()
                self._release_delayed()
                self._release_arbitrated()
                self._resume_held()
                transport.end_graces(time.monotonic())
                transport.flush_all()
        except Exception:  # the dispatch thread must never die silently
            log.exception("bus server dispatch loop failed")
            self._running = False

    # ------------------------------------------------------------------ frames

    def _dispatch(self, frame: _Frame) -> None:
        """A frame arrives on the wire: apply faults, then deliver (now or later)."""
        faults = self._faults
        if faults.armed and not faults.admit(int(frame.timestamp_s * 1e9)):
            tx = frame.origin.tx
            tx.dropped += 1
            tx.done += 1
            return
        if self._delayed.active:
            self._delayed.push(frame, time.monotonic_ns())
            return
        self._offer(frame)

    def _offer(self, frame: _Frame) -> None:
        """The frame competes for the wire: delivered now or queued (never more than
        max_pending per sender: the sender is held back before)."""
        arb = self._arbiter
        if arb is None:
            self._deliver(frame)
            return
        verdict = arb.offer(frame, time.monotonic())
        if verdict is Offer.NOW:
            self._deliver(frame)
            return
        tx = frame.origin.tx
        if verdict is Offer.QUEUED:
            tx.queued += 1
        else:  # the arbiter's own bound (max_pending below the server's): cannot happen
            tx.done += 1
            log.error("bus server: frame of %s lost to a full arbitration queue", tx.name)
        # the bus is saturated: release what has won by now (a flood's chunk of frames must
        # not hold the queued frames back)
        self._release_arbitrated()

    def _release_arbitrated(self) -> None:
        """Deliver the waiting frames that have won arbitration by now (time-stamped now)."""
        arb = self._arbiter
        if arb is None or not arb.pending or self._releasing:
            return
        self._releasing = True
        try:
            while True:
                now = time.monotonic()
                frame = arb.pop_ready(now)
                if frame is None:
                    return
                self._deliver(replace(frame, timestamp_s=now))
                self._drain_inbox()  # replies of local ports compete in the same loop
        finally:
            self._releasing = False

    def _release_delayed(self) -> None:
        while True:
            frame = self._delayed.pop_due(time.monotonic_ns())
            if frame is None:
                return
            self._offer(frame)
            self._drain_inbox()

    def _drain_inbox(self) -> None:
        inbox = self._inbox
        faults, delayed = self._faults, self._delayed
        while inbox:
            port, arb, ext, data, ts = inbox.popleft()
            if self._arbiter is None and not faults.armed and not delayed.active:
                self._deliver_now(arb, ext, data, ts, port)  # _dispatch's path, no fault on
            else:
                self._dispatch(_Frame(arb, ext, data, ts, port))

    def _deliver(self, frame: _Frame) -> None:
        self._deliver_now(
            frame.arbitration_id, frame.is_extended_id, frame.data, frame.timestamp_s, frame.origin
        )

    def _deliver_now(
        self, arb_id: int, ext: bool, data: bytes, ts: float, origin: Client | LocalPort
    ) -> None:
        """The frame is on the wire at ``ts`` [monotonic s]: to every other participant."""
        if ts < self._last_ts:  # a frame released by arbitration went out before it
            ts = self._last_ts
        self._last_ts = ts
        load = self._load  # LoadCounter.count, inline
        n = len(data)
        load.frames += 1
        load.bits_worst += WORST_BITS[ext][n]
        load.bits_nominal += NOMINAL_BITS[ext][n]
        origin.tx.done += 1
        ts += self._wall_offset_s  # on the wire: wall-clock time
        transport = self._transport
        if transport.clients:  # no socketcand client (the twin): no line to format
            transport.broadcast(origin, (arb_id, ext, data, ts))
        msg = None  # one Message for every local port, made for the first one
        for port in self._ports:
            if port is origin or port.closed:
                continue
            on_data = port.on_data
            if on_data is not None:
                try:
                    on_data(arb_id, ext, data, ts)
                except Exception:
                    port.callback_errors += 1
                    log.exception("local port %s: on_data failed", port.name)
                continue
            on_frame = port.on_frame
            if on_frame is None:
                continue
            if msg is None:
                msg = can.Message(
                    timestamp=ts,
                    arbitration_id=arb_id,
                    is_extended_id=ext,
                    data=data,
                    is_rx=True,
                    channel=self.channel,
                )
            try:
                on_frame(msg)
            except Exception:
                port.callback_errors += 1
                log.exception("local port %s: on_frame failed", port.name)
