"""The socketcand protocol (rawmode) over TCP: the bus server's transport.

Protocol (text, one element per ``< ... >``), as python-can's client expects it::

    server: < hi >                      on connect, on its own
    client: < open vcan0 >     server: < ok >          (another channel: < error ... >)
    client: < rawmode >        server: < ok >          from now on frames flow to the client
    client: < send 123 2 a 1b >         id 3 hex digits (standard) or 8 (extended), DLC, bytes
    server: < frame 123 12.345678 0A1B >   (no data: "< frame 080 12.345678  >", two spaces)
    client: < echo >           server: < echo >

:class:`SocketcandTransport` owns the listening socket, every client socket and the
selector; the bus server runs its dispatch loop around :meth:`SocketcandTransport.poll` and
gets each client's frames through :class:`TransportSink`. Robustness: unknown commands and
malformed frames are counted and ignored (never answered with ``< error ... >`` in rawmode:
python-can parses every ``< error`` as an error frame); an element longer than
``max_line_bytes`` without ``>`` or a client whose unsent backlog exceeds
``max_backlog_bytes`` is disconnected, with the reason logged; nothing a client does stalls
the others. After the rawmode ``< ok >`` frames for that client are held for
``handshake_grace_s`` (or until it sends something) so that its handshake read of the ``ok``
cannot coalesce with traffic.

Back-pressure: when the sink refuses more frames from a client (its transmit queue is full),
the transport stops parsing that client's input and stops reading its socket; its TCP
receive window closes and the client's ``send()`` blocks, as a blocking CAN socket write
does. :meth:`SocketcandTransport.resume` continues with the input already read.
"""

from __future__ import annotations

import contextlib
import errno
import ipaddress
import logging
import selectors
import socket
import time
from enum import Enum
from typing import Protocol

from drivers.errors import BusError
from sim.bus_stats import SenderCounters

log = logging.getLogger(__name__)

#: bytes read from one client per loop iteration (~220 frames): every client with data is
#: read in turn, so a flood's backlog cannot hold another client's frames back for long
RECV_BYTES = 8192


class ClientState(Enum):
    """Where a TCP client is in the socketcand session."""

    NO_BUS = "no bus"  # greeted, waiting for < open channel >
    BCM = "bcm"  # bus open (socketcand's default mode): may send, receives nothing
    RAW = "raw"  # rawmode: receives every frame


def parse_send(tokens: list[bytes]) -> tuple[int, bool, bytes] | None:
    """(id, extended, data) of the tokens of ``< send <id> <dlc> <bytes...> >``, or None
    when malformed (bad hex, id above 0x7FF for 3-digit ids, DLC above 8 or not matching)."""
    if len(tokens) < 3:
        return None
    id_tok, dlc_tok = tokens[1], tokens[2]
    try:
        if not (id_tok.isalnum() and dlc_tok.isalnum()) or len(id_tok) > 8 or len(dlc_tok) > 2:
            return None  # isalnum: no sign, underscore or space that int() would accept
        arb = int(id_tok, 16)
        dlc = int(dlc_tok, 16)
        if dlc > 8:
            return None
        if len(tokens) != 3 + dlc:
            return None
        ext = len(id_tok) == 8
        if arb > (0x1FFFFFFF if ext else 0x7FF):
            return None
        raw = bytearray()
        for t in tokens[3:]:
            if len(t) > 2 or not t.isalnum():
                return None
            raw.append(int(t, 16))
    except ValueError:
        return None
    return arb, ext, bytes(raw)


def format_frame(
    arbitration_id: int, is_extended_id: bool, data: bytes, timestamp_s: float
) -> bytes:
    """The ``< frame ... >`` element for one frame (data as contiguous hex; no data: two
    spaces before ``>``, as python-can's client expects)."""
    ident = f"{arbitration_id:08X}" if is_extended_id else f"{arbitration_id:03X}"
    return f"< frame {ident} {timestamp_s:.6f} {data.hex().upper()} >".encode()


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class Client:
    """One TCP client's session: socket, protocol state, input and output buffers."""

    __slots__ = (
        "addr",
        "bad",
        "grace_until",
        "inbuf",
        "name",
        "out",
        "paused",
        "sock",
        "state",
        "tx",
        "writing",
    )

    def __init__(self, sock: socket.socket, addr: object) -> None:
        self.sock = sock
        self.addr = addr
        self.name = f"{addr[0]}:{addr[1]}" if isinstance(addr, tuple) else str(addr)
        self.state = ClientState.NO_BUS
        self.inbuf = bytearray()
        self.out = bytearray()
        self.grace_until = 0.0
        self.writing = False
        self.paused = False  # back-pressure: its input is not read
        self.bad = 0
        self.tx = SenderCounters(self.name)  # its transmit queue, for the bus

    @property
    def open(self) -> bool:
        return self.sock.fileno() >= 0

    def __repr__(self) -> str:
        return f"Client({self.name})"


class TransportSink(Protocol):
    """What the transport hands to the bus."""

    def on_send(self, client: Client, arb: int, ext: bool, data: bytes, ts_s: float) -> bool:
        """A frame from ``client`` received at monotonic ``ts_s``; False: take no more
        from this client for now (the transport pauses it)."""
        ...

    def on_bad(self, client: Client) -> None:
        """``client`` sent a malformed element."""
        ...

    def on_connect(self, client: Client) -> None:
        """A client connected."""
        ...

    def on_disconnect(self, client: Client) -> None:
        """A client's connection ended (it closed it, it broke, or the server dropped it)."""
        ...


class SocketcandTransport:
    """Listener, client sockets and the selector of the bus server (see the module
    docstring). Every method but :meth:`wake` runs in the dispatch thread."""

    def __init__(
        self,
        host: str,
        port: int,
        channel: str,
        sink: TransportSink,
        *,
        max_backlog_bytes: int,
        max_line_bytes: int,
        handshake_grace_s: float,
        sndbuf_bytes: int | None,
        rcvbuf_bytes: int | None = None,
    ) -> None:
        self.host = host
        self.port = port
        self.channel = channel
        self.sink = sink
        self.max_backlog_bytes = max_backlog_bytes
        self.max_line_bytes = max_line_bytes
        self.handshake_grace_s = handshake_grace_s
        self.sndbuf_bytes = sndbuf_bytes
        self.rcvbuf_bytes = rcvbuf_bytes
        self.clients: dict[int, Client] = {}
        self.kicked = 0
        self._selector: selectors.BaseSelector | None = None
        self._listener: socket.socket | None = None
        self._wake_r: socket.socket | None = None
        self._wake_w: socket.socket | None = None
        self._wake_pending = False

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        """Bind and listen (BusError naming the fix when the address is taken or foreign)."""
        if not is_loopback(self.host):
            log.warning("bus server binds %s: reachable from other machines", self.host)
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        listener = socket.socket(family, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if self.rcvbuf_bytes is not None:  # inherited by accepted sockets (window scaling)
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, self.rcvbuf_bytes)
        try:
            listener.bind((self.host, self.port))
        except OSError as exc:
            listener.close()
            if exc.errno == errno.EADDRINUSE:
                hint = (
                    "is another `seeker bus`/`seeker sim` running? pass --port to use another port"
                )
            else:
                hint = "use an address of this machine, e.g. --host 127.0.0.1"
            raise BusError(
                f"cannot serve the bus on {self.host}:{self.port} ({exc.strerror or exc}): {hint}"
            ) from None
        listener.listen(64)
        listener.setblocking(False)
        self.port = int(listener.getsockname()[1])
        self._listener = listener
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._selector = selectors.DefaultSelector()
        self._selector.register(listener, selectors.EVENT_READ, None)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)

    def close(self) -> None:
        """Disconnect every client and release the port."""
        for client in list(self.clients.values()):
            self.close_client(client, None)
        for s in (self._listener, self._wake_r, self._wake_w):
            if s is not None:
                s.close()
        if self._selector is not None:
            self._selector.close()
        self._listener = self._wake_r = self._wake_w = None
        self._selector = None

    def wake(self) -> None:
        """Interrupt :meth:`poll` (any thread)."""
        if self._wake_pending or self._wake_w is None:
            return
        self._wake_pending = True
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    # ------------------------------------------------------------------ the loop's steps

    def poll(self, timeout: float | None) -> None:
        """Wait up to ``timeout`` for socket events and handle them."""
        sel = self._selector
        assert sel is not None
        for key, events in sel.select(timeout):
            obj = key.fileobj
            if obj is self._listener:
                self._accept()
            elif obj is self._wake_r:
                self._drain_wake()
            else:
                client: Client = key.data
                if events & selectors.EVENT_READ:
                    self._read(client)
                if events & selectors.EVENT_WRITE and client.open:
                    self.flush(client)

    def grace_timeout(self, now: float) -> float | None:
        """Seconds until the earliest handshake grace ends (None: none running)."""
        ends = [c.grace_until for c in self.clients.values() if c.grace_until > 0.0]
        return max(0.0, min(ends) - now) if ends else None

    def end_graces(self, now: float) -> None:
        for client in self.clients.values():
            if 0.0 < client.grace_until <= now:
                client.grace_until = 0.0

    def flush_all(self) -> None:
        for client in list(self.clients.values()):
            if client.out and not client.writing and client.grace_until == 0.0:
                self.flush(client)

    def broadcast(self, origin: object, line_of: tuple[int, bool, bytes, float]) -> None:
        """Queue the frame (id, extended, data, wire timestamp) for every rawmode client but
        ``origin``; a client whose backlog passes the limit is disconnected."""
        line = b""
        limit = self.max_backlog_bytes
        for client in list(self.clients.values()):
            if client is origin or client.state is not ClientState.RAW:
                continue
            if not line:
                line = format_frame(*line_of)
            client.out += line
            if len(client.out) > limit:
                self.close_client(client, f"not reading: backlog above {limit} bytes")

    # ------------------------------------------------------------------ clients

    def _drain_wake(self) -> None:
        assert self._wake_r is not None
        # Drain first, then clear: a waker that finds the flag still set skips its byte, and
        # the work it queued is picked up by the processing that follows this drain. Clearing
        # first could swallow the byte of a waker that came in between and leave the flag set
        # with no byte pending, so the dispatcher would sleep forever.
        with contextlib.suppress(OSError):
            while self._wake_r.recv(4096):
                pass
        self._wake_pending = False

    def _accept(self) -> None:
        assert self._listener is not None and self._selector is not None
        while True:
            try:
                sock, addr = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.warning("accept failed: %s", exc)
                return
            sock.setblocking(False)
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                if self.sndbuf_bytes is not None:
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.sndbuf_bytes)
            client = Client(sock, addr)
            self.clients[sock.fileno()] = client
            self._selector.register(sock, selectors.EVENT_READ, client)
            self.sink.on_connect(client)
            client.out += b"< hi >"
            self.flush(client)

    def close_client(self, client: Client, reason: str | None) -> None:
        """Disconnect ``client`` (a reason: the server dropped it; logged and counted)."""
        known = any(c is client for c in self.clients.values())
        fd = client.sock.fileno()
        if fd >= 0 and self._selector is not None:
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._selector.unregister(client.sock)
        self.clients.pop(fd, None)
        for k, c in list(self.clients.items()):
            if c is client:
                del self.clients[k]
        with contextlib.suppress(OSError):
            client.sock.close()
        if reason is not None:
            self.kicked += 1
            log.warning("bus server dropped client %s: %s", client.name, reason)
        if known:
            self.sink.on_disconnect(client)

    def _read(self, client: Client) -> None:
        if client.paused:
            return
        try:
            chunk = client.sock.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            self.close_client(client, None)
            return
        if not chunk:  # peer closed (possibly mid-element: the partial element is discarded)
            self.close_client(client, None)
            return
        client.inbuf += chunk
        self._parse(client, time.monotonic())

    def _parse(self, client: Client, ts: float) -> None:
        """Handle the complete elements in the client's input (until it is paused)."""
        buf = client.inbuf
        pos = 0
        n = len(buf)
        limit = self.max_line_bytes
        while pos < n and not client.paused:
            start = buf.find(b"<", pos)
            if start < 0:
                pos = n  # garbage without an element start: discard
                break
            end = buf.find(b">", start)
            if end < 0 and n - start <= limit:
                pos = start
                break
            if end < 0 or end - start > limit:
                self.close_client(client, f"element longer than {limit} bytes")
                return
            self._command(client, bytes(buf[start + 1 : end]).split(), ts)
            if not client.open:
                return
            pos = end + 1
        del buf[:pos]

    def pause(self, client: Client) -> None:
        """Stop reading ``client`` (its sends block once the TCP window is full)."""
        if client.paused or not client.open:
            return
        client.paused = True
        self._set_events(client)

    def resume(self, client: Client) -> None:
        """Continue with ``client``'s input already read, then read its socket again."""
        if not client.paused or not client.open:
            return
        client.paused = False
        self._parse(client, time.monotonic())
        if client.open and not client.paused:
            self._set_events(client)

    def _set_events(self, client: Client) -> None:
        if self._selector is None:
            return
        events = (0 if client.paused else selectors.EVENT_READ) | (
            selectors.EVENT_WRITE if client.writing else 0
        )
        with contextlib.suppress(KeyError, ValueError, OSError):
            if events:
                try:
                    self._selector.modify(client.sock, events, client)
                except KeyError:
                    self._selector.register(client.sock, events, client)
            else:
                self._selector.unregister(client.sock)

    def _command(self, client: Client, tokens: list[bytes], ts: float) -> None:
        if not tokens:
            self._count_bad(client)
            return
        verb = tokens[0]
        if client.state is ClientState.RAW and verb != b"rawmode":
            client.grace_until = 0.0  # it talks, so its handshake read is over
        if client.state is not ClientState.NO_BUS and verb == b"send":
            frame = parse_send(tokens)
            if frame is None:
                self._count_bad(client)
            elif not self.sink.on_send(client, *frame, ts):
                self.pause(client)
        elif verb == b"open" and client.state is ClientState.NO_BUS:
            channel = tokens[1].decode("ascii", "replace") if len(tokens) == 2 else ""
            if channel == self.channel:
                client.state = ClientState.BCM
                self._reply(client, b"< ok >")
            else:
                self._reply(
                    client,
                    f"< error could not open bus '{channel}': this server serves "
                    f"'{self.channel}' >".encode("ascii", "replace"),
                )
        elif verb == b"rawmode" and client.state is not ClientState.NO_BUS:
            if client.state is not ClientState.RAW:
                client.state = ClientState.RAW
                client.grace_until = time.monotonic() + self.handshake_grace_s
            self._reply(client, b"< ok >")
        elif verb == b"bcmmode" and client.state is not ClientState.NO_BUS:
            client.state = ClientState.BCM
            self._reply(client, b"< ok >")
        elif verb == b"echo":
            self._reply(client, b"< echo >")
        elif client.state is ClientState.NO_BUS:
            self._count_bad(client)
            self._reply(client, b"< error no bus opened: send < open channel > first >")
        else:
            # never answer with "< error ..." once a bus is open: python-can reads it as an
            # error frame (and fails to parse it)
            self._count_bad(client)

    def _count_bad(self, client: Client) -> None:
        client.bad += 1
        self.sink.on_bad(client)

    def _reply(self, client: Client, line: bytes) -> None:
        # control replies go out immediately and alone (python-can reads them with one recv)
        client.out += line
        if len(client.out) > self.max_backlog_bytes:
            self.close_client(client, f"not reading: backlog above {self.max_backlog_bytes} bytes")
            return
        self.flush(client)

    def flush(self, client: Client) -> None:
        if not client.out or not client.open:
            return
        try:
            sent = client.sock.send(client.out)
        except (BlockingIOError, InterruptedError):
            sent = 0
        except OSError:
            self.close_client(client, None)
            return
        del client.out[:sent]
        want_write = bool(client.out)
        if want_write != client.writing:
            client.writing = want_write
            self._set_events(client)
