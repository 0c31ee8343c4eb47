"""Load generation for the bus server: raw socketcand peers and the 1 kHz control pattern.

Used by the load tests (tests/test_wire_load.py) and the bus benchmark: :class:`RawPeer` is a
minimal socketcand client (no python-can) whose reader thread records every frame's
(CAN id, sequence number); :func:`control_elements` gives the ``< send >`` elements each
control sender (the master and both drives) emits in cycle k of the configured cyclic
traffic, the cycle number in the data so that a receiver can check order and loss.

:func:`run_senders` and :func:`run_observers` are process entry points (multiprocessing):
the senders (master and drives at 1 kHz, optionally a flood) in one process, the observers
that check what arrived in another, so that neither the Python clients' GIL nor their
parsing starves the bus server or the 1 kHz pacing.
"""

from __future__ import annotations

import multiprocessing as mp
import re
import socket
import struct
import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

from drivers.config import SeekerConfig

_FRAME = re.compile(rb"< frame ([0-9A-F]{3}) [0-9.]+ ([0-9A-F]*) >")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")


def send_element(arbitration_id: int, data: bytes) -> bytes:
    """The socketcand ``< send >`` element of a standard frame."""
    body = " ".join(f"{b:x}" for b in data)
    return f"< send {arbitration_id:03X} {len(data)} {body} >".encode()


def sequence_of(data: bytes) -> int:
    """The sequence number a generated frame carries: the SYNC counter byte (1 data byte),
    a u16 (2 or 3 bytes) or a u32 (4 bytes and more); 0 for an empty frame."""
    if len(data) == 0:
        return 0
    if len(data) == 1:
        return data[0]
    if len(data) < 4:
        return int(_U16.unpack_from(data)[0])
    return int(_U32.unpack_from(data)[0])


def sync_counter(k: int) -> int:
    """CiA 301 SYNC counter of cycle k (1..240)."""
    return k % 240 + 1


def control_elements(cfg: SeekerConfig, k: int) -> dict[str, bytes]:
    """What each control sender ("master", "drive1", "drive2") sends in cycle k: SYNC (with
    its counter) and the torque RPDOs from the master, each drive's synchronous TPDOs (a PDO
    with transmission type n every n-th cycle). Cycle number k in every PDO's first bytes."""
    out = {"master": send_element(cfg.control.sync_cob_id, bytes([sync_counter(k)]))}
    for i, d in enumerate(cfg.drives):
        frames = b""
        for pdo in (d.tpdo_motion, d.tpdo_status):
            assert pdo is not None
            n = pdo.every_n_syncs
            if n is not None and k % n == 0:
                frames += send_element(pdo.cob_id, _payload(k, pdo.data_bytes))
        out[f"drive{i + 1}"] = frames
        assert d.rpdo_torque is not None
        out["master"] += send_element(d.rpdo_torque.cob_id, _payload(k, d.rpdo_torque.data_bytes))
    return out


def _payload(k: int, size: int) -> bytes:
    if size >= 4:
        return _U32.pack(k & 0xFFFFFFFF) + bytes(size - 4)
    if size >= 2:
        return _U16.pack(k & 0xFFFF) + bytes(size - 2)
    return bytes([k & 0xFF])[:size]


class RawPeer:
    """A raw socketcand client on 127.0.0.1:port. raw=True enters rawmode and records every
    received frame in :attr:`seen` ({CAN id: [sequence numbers]}); raw=False opens the bus
    only (it may send, receives nothing, so it never has to read)."""

    def __init__(
        self, port: int, name: str, *, raw: bool = True, record: bool = True, channel: str = "vcan0"
    ) -> None:
        self.name = name
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock.settimeout(5)
        self._expect(b"< hi >")
        self.sock.sendall(f"< open {channel} >".encode())
        self._expect(b"< ok >")
        if raw:
            self.sock.sendall(b"< rawmode >")
            self._expect(b"< ok >")
        host, peer_port = self.sock.getsockname()[:2]
        #: the name the bus server gives this client in its statistics
        self.address = f"{host}:{peer_port}"
        self.seen: dict[int, list[int]] = {}
        self._record = record
        #: monotonic time of the last bytes received
        self.last_rx_s = time.monotonic()
        self._stop = False
        self._reader: threading.Thread | None = None
        if raw:
            self._reader = threading.Thread(target=self._read, name=f"peer-{name}", daemon=True)
            self._reader.start()

    def _expect(self, reply: bytes) -> None:
        got = self.sock.recv(256)
        if got != reply:
            self.sock.close()
            raise ConnectionError(f"{self.name}: expected {reply!r} from the server, got {got!r}")

    def _read(self) -> None:
        buf = b""
        self.sock.settimeout(0.2)
        while not self._stop:
            try:
                chunk = self.sock.recv(1 << 16)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            self.last_rx_s = time.monotonic()
            if not self._record:
                continue  # a sender that only has to keep its socket drained
            buf += chunk
            cut = buf.rfind(b">") + 1
            for ident, data in _FRAME.findall(buf[:cut]):
                seq = sequence_of(bytes.fromhex(data.decode()))
                self.seen.setdefault(int(ident, 16), []).append(seq)
            buf = buf[cut:]

    def send(self, elements: bytes) -> None:
        """Send raw protocol text (one or more elements)."""
        self.sock.sendall(elements)

    def close(self) -> None:
        self._stop = True
        if self._reader is not None:
            self._reader.join(5)
        self.sock.close()


#: GIL switch interval of the load processes [s] (CPython's 5 ms would let one busy thread
#: hold the 1 kHz sender back for several periods)
_SWITCH_S = 0.0002
#: the flood's CAN id: below every control frame in priority
FLOOD_ID = 0x7F0
#: flood frames per sendall at most
_FLOOD_CHUNK = 200
#: the clients of the load pattern besides the three control senders
OBSERVERS = ("sensor", "logger", "dump", "probe", "monitor")
SENDERS = ("master", "drive1", "drive2")


def expected_control(cfg: SeekerConfig, cycles: int) -> dict[str, dict[int, list[int]]]:
    """By sender: {CAN id: sequence numbers} that :func:`control_elements` emits in
    ``cycles`` cycles."""
    out: dict[str, dict[int, list[int]]] = {
        "master": {cfg.control.sync_cob_id: [sync_counter(k) for k in range(cycles)]}
    }
    for i, d in enumerate(cfg.drives):
        own: dict[int, list[int]] = {}
        for pdo in (d.tpdo_motion, d.tpdo_status):
            assert pdo is not None
            n = pdo.every_n_syncs
            if n is not None:
                own[pdo.cob_id] = list(range(0, cycles, n))
        out[f"drive{i + 1}"] = own
        assert d.rpdo_torque is not None
        out["master"][d.rpdo_torque.cob_id] = list(range(cycles))
    return out


def run_senders(
    port: int, cfg: SeekerConfig, cycles: int, flood_hz: float, start: Any, results: Any
) -> None:
    """Process entry: master and drives send ``cycles`` cycles at the configured period
    (absolute deadlines; after falling behind by more than a period the schedule shifts
    instead of sending the missed cycles in a burst; no cycle is skipped) while a flood client
    sends 8-byte frames at ``flood_hz`` (0 = none; held back by the bus, it sends less).
    Puts ("senders", flood frames sent, the flood client's address, max and p99 lateness
    of a cycle's send [s], flood frames its schedule offered) on ``results``.
    Waits for ``start`` (an Event) first."""
    sys.setswitchinterval(_SWITCH_S)
    period_s = cfg.control.period_ns / 1e9
    peers = {n: RawPeer(port, n, record=False) for n in SENDERS}
    flooder = RawPeer(port, "flood", raw=False)
    start.wait(30)
    time.sleep(0.1)  # past the server's handshake grace
    t0 = time.monotonic()
    sent = [0]
    running = threading.Event()
    running.set()

    late_s: list[float] = []

    anchor = [t0]

    def control() -> None:
        for k in range(cycles):
            due_s = anchor[0] + k * period_s
            wait = due_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            late = time.monotonic() - due_s
            late_s.append(late)
            if late > period_s:  # fell behind: shift the schedule, as a controller would,
                anchor[0] += late  # rather than send the missed cycles in one burst
            elements = control_elements(cfg, k)
            for name in SENDERS:
                if elements[name]:
                    peers[name].send(elements[name])

    offered = [0]

    def flood() -> None:
        # the schedule offers flood_hz; a sender the bus holds back blocks in sendall and
        # sends less (in chunks, so that it stops soon after the control traffic ends)
        while running.is_set():
            offered[0] = int((time.monotonic() - t0) * flood_hz)
            due = min(offered[0] - sent[0], _FLOOD_CHUNK)
            if due > 0:
                base = sent[0]
                flooder.send(
                    b"".join(
                        send_element(FLOOD_ID, _U32.pack(base + i) + bytes(4)) for i in range(due)
                    )
                )
                sent[0] += due
            if offered[0] - sent[0] <= 0:
                time.sleep(period_s)

    sender = threading.Thread(target=control, name="control")
    flooding = threading.Thread(target=flood, name="flood")
    sender.start()
    if flood_hz > 0:
        flooding.start()
    sender.join()
    running.clear()
    if flood_hz > 0:
        flooding.join()
    time.sleep(0.2)
    address = flooder.address
    for p in (*peers.values(), flooder):
        p.close()
    late_s.sort()
    late = (late_s[-1], late_s[int(0.99 * (len(late_s) - 1))]) if late_s else (0.0, 0.0)
    results.put(("senders", sent[0], address, *late, offered[0]))


def run_observers(
    port: int, names: tuple[str, ...], ready: Any, results: Any, idle_s: float = 0.5
) -> None:
    """Process entry: raw clients that record every frame; once connected they set
    ``ready``; after traffic started they stop when nothing arrived for ``idle_s`` and put
    ("observers", {name: {CAN id: sequence numbers}}) on ``results``."""
    sys.setswitchinterval(_SWITCH_S)
    peers = {n: RawPeer(port, n) for n in names}
    ready.set()
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline:
        time.sleep(0.05)
        started = all(p.seen for p in peers.values())
        idle = min(time.monotonic() - p.last_rx_s for p in peers.values())
        if started and idle > idle_s:
            break
    for p in peers.values():
        p.close()
    results.put(("observers", {n: p.seen for n, p in peers.items()}))


@dataclass(frozen=True)
class LoadOutcome:
    """What :func:`run_load_pattern` saw: the flood's frames sent and its client address,
    and every observer's received frames {name: {CAN id: sequence numbers}}."""

    cycles: int
    flood_sent: int
    flood_address: str
    seen: dict[str, dict[int, list[int]]]
    #: how late the senders' cycles went out, max and p99 [s] (their catch-up bursts queue)
    late_max_s: float = 0.0
    late_p99_s: float = 0.0
    #: flood frames the schedule wanted to send (flood_hz x the run): more than flood_sent
    #: when the bus held the flood client back
    flood_offered: int = 0

    def control_faults(self, cfg: SeekerConfig) -> list[str]:
        """One "observer: 0x181" entry per control id an observer did not get complete and
        in order (empty: nothing lost, duplicated or reordered)."""
        expected = expected_control(cfg, self.cycles)
        return [
            f"{name}: 0x{cob:03X}"
            for name, seen in self.seen.items()
            for own in expected.values()
            for cob, seqs in own.items()
            if seen.get(cob) != seqs
        ]

    def flood_received(self) -> list[int]:
        """Flood frames each observer got (one count per observer)."""
        return [len(seen.get(FLOOD_ID, [])) for seen in self.seen.values()]


def run_load_pattern(
    port: int,
    cfg: SeekerConfig,
    cycles: int,
    flood_hz: float,
    observers: tuple[str, ...] = OBSERVERS,
) -> LoadOutcome:
    """The 1 kHz control pattern of ``cfg`` (+ a flood at ``flood_hz``) through the bus
    server on 127.0.0.1:``port``: three senders and the observers in two child processes."""
    ctx = mp.get_context("spawn")
    ready, start = ctx.Event(), ctx.Event()
    results = ctx.Queue()
    obs = ctx.Process(target=run_observers, args=(port, observers, ready, results, 1.0))
    snd = ctx.Process(target=run_senders, args=(port, cfg, cycles, flood_hz, start, results))
    obs.start()
    snd.start()
    try:
        if not ready.wait(60):
            raise TimeoutError("the observer clients did not connect within 60 s")
        start.set()
        outcome: dict[str, Any] = {}
        for _ in range(2):
            item = results.get(timeout=120 + cycles * 0.01)
            outcome[item[0]] = item[1:]
    finally:
        for p in (snd, obs):
            p.join(30)
            if p.is_alive():
                p.kill()
    flood_sent, address, late_max_s, late_p99_s, offered = outcome["senders"]
    (seen,) = outcome["observers"]
    return LoadOutcome(cycles, flood_sent, address, seen, late_max_s, late_p99_s, offered)
