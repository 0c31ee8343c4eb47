"""Load (issue 8): the bus server with eight clients carrying the full 1 kHz control traffic,
plus a flood client offering frames at the bitrate's limit.

The server runs in its own process (as ``seeker sim``/``seeker bus`` do), with its default
arbitration at 1 Mbit/s. The control traffic is the stack's: SYNC and two torque RPDOs from
the master, motion TPDOs every period and status TPDOs every second period from two drives,
a sensor TPDO every tenth period, each frame carrying a sequence number; four more clients
only listen. The flood offers 8-byte frames on the lowest-priority id at the rate the wire
can carry alone. Together they offer about 160 % of the bitrate: arbitration must keep every
control frame, in order, released within one period of its offer, and hold the flood
back (the server stops reading it while its own transmit queue is full; nothing is lost).

Timing on the wall clock is not asserted (this machine is shared): "on time" is the server's
own arbitration wait (offer to the model's release time on the bus clock,
sim.arbitration), which is what a real CAN bus would impose: at most the frame in
transmission plus the heads of lower id. That bound is asserted on synthetic time, with the
same traffic fed to the server's arbiter (issue 23: asserted on the end-to-end run it failed
now and then, whenever the host left the Python senders or the server unscheduled for
several periods and a burst of cycles arrived at once); the end-to-end run asserts the
counts (order, no loss, the flood held back) and reports the waits.
"""

from __future__ import annotations

import multiprocessing as mp
import selectors
import socket
import struct
import threading
import time
from collections import defaultdict
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from drivers.budget import WORST_BITS
from drivers.config import SeekerConfig

CFG = SeekerConfig()
BITRATE = CFG.bus.bitrate
PERIOD_S = CFG.control.period_ns / 1e9
#: how long the load runs [s] (wall clock)
RUN_S = 2.0
#: control cycles the generator sends, however long the host takes for them
CYCLES = int(RUN_S / PERIOD_S)
FLOOD_ID = 0x7FF
#: frames per second the wire carries with 8-byte frames alone (worst-case stuffing)
FLOOD_FPS = BITRATE / WORST_BITS[False][8]

pytestmark = pytest.mark.slow


# --------------------------------------------------------------------------- the server process


def _serve(port_q: Any, cmd_q: Any, out_q: Any) -> None:
    from dataclasses import asdict

    from sim.arbitration import ArbitrationSettings
    from sim.bus_server import BusServer

    with BusServer(
        port=0, bitrate=BITRATE, arbitration=ArbitrationSettings.from_config(CFG)
    ) as srv:
        port_q.put(srv.port)
        cmd_q.get()
        out_q.put(asdict(srv.stats()))
        cmd_q.get()


@pytest.fixture(scope="module")
def server() -> Iterator[tuple[int, Any, Any]]:
    ctx = mp.get_context("spawn")
    port_q, cmd_q, out_q = ctx.Queue(), ctx.Queue(), ctx.Queue()
    proc = ctx.Process(target=_serve, args=(port_q, cmd_q, out_q), daemon=True)
    proc.start()
    try:
        yield int(port_q.get(timeout=60)), cmd_q, out_q
    finally:
        cmd_q.put("stop")
        cmd_q.put("stop")
        proc.join(10)
        if proc.is_alive():
            proc.kill()
            proc.join(5)


# --------------------------------------------------------------------------- raw clients


class Client:
    """A minimal socketcand client (rawmode unless ``listen=False``)."""

    def __init__(self, port: int, *, listen: bool = True) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=10.0)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        assert self.sock.recv(256) == b"< hi >"
        self.sock.sendall(b"< open vcan0 >")
        assert self.sock.recv(256) == b"< ok >"
        if listen:
            self.sock.sendall(b"< rawmode >")
            assert self.sock.recv(256) == b"< ok >"
        host, port_ = self.sock.getsockname()[:2]
        self.name = f"{host}:{port_}"
        self.rx = bytearray()

    @staticmethod
    def line(cob_id: int, data: bytes) -> bytes:
        return (
            f"< send {cob_id:03X} {len(data)} " + " ".join(f"{b:02X}" for b in data) + " >"
        ).encode()

    def frames(self) -> list[tuple[int, float, bytes]]:
        """(id, server timestamp [s], data) of everything received, in order."""
        out = []
        for el in bytes(self.rx).split(b">"):
            parts = el.split()
            if len(parts) >= 3 and parts[0] == b"<" and parts[1] == b"frame":
                data = bytes.fromhex(parts[4].decode()) if len(parts) > 4 else b""
                out.append((int(parts[2], 16), float(parts[3]), data))
        return out

    def close(self) -> None:
        self.sock.close()


def _reader(clients: list[Client], stop: threading.Event) -> None:
    sel = selectors.DefaultSelector()
    for c in clients:
        c.sock.setblocking(False)
        sel.register(c.sock, selectors.EVENT_READ, c)
    try:
        while not stop.is_set():
            for key, _ in sel.select(0.05):
                c = key.data
                try:
                    chunk = c.sock.recv(1 << 16)
                except BlockingIOError:
                    continue
                if chunk:
                    c.rx += chunk
    finally:
        sel.close()


@dataclass
class Traffic:
    """What was offered."""

    cycles: int = 0
    #: cycles after which the generator re-anchored its deadlines (it fell behind)
    late_cycles: int = 0
    flood_offered: int = 0
    #: (sender name, id) -> number of frames sent
    sent: dict[tuple[str, int], int] | None = None


def _control(senders: dict[str, Client], stop: threading.Event, t: Traffic) -> None:
    """The 1 kHz control traffic, paced on absolute deadlines, sequence numbers in the data."""
    m, d1, d2, s = senders["master"], senders["drive1"], senders["drive2"], senders["sensor"]
    sent: dict[tuple[str, int], int] = defaultdict(int)
    late = [0]
    k = 0
    t0 = time.monotonic()
    while k < CYCLES:  # a count, not a wall-clock span: a loaded host only takes longer
        seq = struct.pack("<H", k & 0xFFFF)
        m.sock.sendall(
            Client.line(0x080, bytes((k & 0xFF,)))
            + Client.line(0x201, seq)
            + Client.line(0x202, seq)
        )
        for c, cob_m, cob_s in ((d1, 0x181, 0x281), (d2, 0x182, 0x282)):
            blob = Client.line(cob_m, seq + b"\0" * 6)
            sent[(c.name, cob_m)] += 1
            if k % 2 == 0:
                blob += Client.line(cob_s, seq + b"\0\0")
                sent[(c.name, cob_s)] += 1
            c.sock.sendall(blob)
        for cob in (0x080, 0x201, 0x202):
            sent[(m.name, cob)] += 1
        if k % 10 == 0:
            s.sock.sendall(Client.line(0x183, seq + b"\0\0\0"))
            sent[(s.name, 0x183)] += 1
        k += 1
        delay = t0 + k * PERIOD_S - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -PERIOD_S:  # fell behind: re-anchor rather than send a burst
            t0 -= delay
            late[0] += 1
    t.cycles = k
    t.late_cycles = late[0]
    t.sent = dict(sent)
    stop.set()  # the flood stops with the control traffic


def _flood(c: Client, stop: threading.Event, t: Traffic) -> None:
    """8-byte frames on FLOOD_ID at FLOOD_FPS, written in 1 ms batches."""
    frame = Client.line(FLOOD_ID, b"\xaa" * 8)
    n = 0
    t0 = time.monotonic()
    while not stop.is_set():
        due = int((time.monotonic() - t0) * FLOOD_FPS) - n
        if due > 0:
            c.sock.sendall(frame * due)
            n += due
        time.sleep(PERIOD_S)
    t.flood_offered = n


@pytest.fixture(scope="module")
def loaded(
    server: tuple[int, Any, Any],
) -> Iterator[tuple[dict[str, Client], Traffic, dict[str, Any]]]:
    port, cmd_q, out_q = server
    names = ["master", "drive1", "drive2", "sensor", "log1", "log2", "log3", "log4"]
    clients = {n: Client(port) for n in names}
    flood = Client(port, listen=False)  # sends only: it never reads, it must not be kicked
    stop, stop_rx = threading.Event(), threading.Event()
    traffic = Traffic()
    rx = threading.Thread(target=_reader, args=(list(clients.values()), stop_rx), daemon=True)
    rx.start()
    time.sleep(0.1)  # not an assertion: past the rawmode handshake grace
    workers = [
        threading.Thread(target=_control, args=(clients, stop, traffic), daemon=True),
        threading.Thread(target=_flood, args=(flood, stop, traffic), daemon=True),
    ]
    for w in workers:
        w.start()
    for w in workers:  # the control generator sends CYCLES cycles, then stops the flood
        w.join(600)
        assert not w.is_alive(), f"{w.name} did not finish"
    # let the backlog drain: the flood's held-back frames go out at the bitrate
    size, quiet_since = -1, time.monotonic()
    deadline = quiet_since + 30
    while time.monotonic() - quiet_since < 0.5 and time.monotonic() < deadline:
        time.sleep(0.1)
        if len(clients["log1"].rx) != size:
            size, quiet_since = len(clients["log1"].rx), time.monotonic()
    stop_rx.set()
    rx.join(10)
    cmd_q.put("stats")
    stats = out_q.get(timeout=30)
    clients["flood"] = flood
    yield clients, traffic, stats
    for c in clients.values():
        c.close()


CONTROL_IDS = {
    "master": (0x080, 0x201, 0x202),
    "drive1": (0x181, 0x281),
    "drive2": (0x182, 0x282),
    "sensor": (0x183,),
}


def test_every_control_frame_arrives_in_order_at_every_client(loaded: Any) -> None:
    clients, traffic, _ = loaded
    assert traffic.cycles == CYCLES  # every cycle sent (late ones re-anchored, none skipped)
    for rx_name, rx in clients.items():
        if rx_name == "flood":
            continue
        got: dict[int, list[int]] = defaultdict(list)
        for cob, _, data in rx.frames():
            if cob != FLOOD_ID:
                got[cob].append(data[0] if cob == 0x080 else struct.unpack_from("<H", data)[0])
        for sender, ids in CONTROL_IDS.items():
            if sender == rx_name:  # never echoed to its sender
                assert all(not got[cob] for cob in ids)
                continue
            for cob in ids:
                n = traffic.sent[(clients[sender].name, cob)]
                step = {0x281: 2, 0x282: 2, 0x183: 10}.get(cob, 1)
                expect = [(i * step) & (0xFF if cob == 0x080 else 0xFFFF) for i in range(n)]
                assert got[cob] == expect, f"{rx_name}: frames of 0x{cob:03X} lost or reordered"


def test_the_server_arbitrated_the_saturated_bus(loaded: Any) -> None:
    """Counts only: the bus was saturated (frames waited) and every control id went through
    arbitration. How long they waited depends on when this loaded host ran the Python
    senders and the server (a sender or a server late by several periods offers a burst of
    cycles at once); the bound on the bus clock is asserted on synthetic time below."""
    _, traffic, stats = loaded
    assert stats["arbitration"]
    assert stats["queued_total"] > 0  # the bus was saturated: frames did wait
    waits = dict(stats["max_wait_us_by_id"])
    assert FLOOD_ID in waits  # the flood is what waited
    print(
        f"host release lateness: max {stats['max_release_late_us']:.0f} us; control waits "
        + ", ".join(
            f"0x{c:03X} {waits.get(c, 0.0):.0f} us" for ids in CONTROL_IDS.values() for c in ids
        )
        + f"; generator re-anchored {traffic.late_cycles} times"
    )


def test_control_frames_wait_at_most_one_period_for_arbitration() -> None:
    """The bound on the bus clock, deterministic: the load above (control traffic of both
    drives and the sensor, a flood at the wire's limit held back by the server's
    back-pressure) fed to the server's arbiter on synthetic time, read the way a server
    process on a loaded host reads it: mostly every period, but after seeded gaps of up to
    three periods in which it did not run (the frames of those cycles then arrive at once,
    stamped with the read time; the preemption margin, five periods of backlog, is sized for
    such bursts). Every control frame is released within one period of its offer (the
    arbiter's own wait statistic, the one the server reports). A server the host did not run
    for five periods or more sees bursts of five cycles and more: their frames do wait
    longer, which is why the end-to-end run above cannot assert the bound."""
    import random

    from sim.arbitration import Arbiter, ArbitrationSettings, Offer
    from tests.test_wire_load import Tx, control_cycle

    settings = ArbitrationSettings.from_config(CFG)
    arb: Arbiter[Tx] = Arbiter(BITRATE, settings)
    rng = random.Random(8)
    cycles = int(RUN_S / PERIOD_S)
    offers = sorted((tx for k in range(cycles) for tx in control_cycle(k)), key=lambda x: x.t_s)
    for k in range(cycles):
        if k % 10 == 0:
            offers.append(Tx(0x183, False, bytes(5), "sensor", k * PERIOD_S + 20e-6, k))
    offers.sort(key=lambda x: x.t_s)
    limit, resume_below = settings.max_pending, settings.max_pending // 2
    flood_n, in_flight, held, oi = 0, 0, False, 0
    released_ctl = 0
    now = 0.0
    while now < RUN_S or arb.pending:
        while (frame := arb.pop_ready(now)) is not None:  # what has won by now
            if frame.origin == "flood":
                in_flight -= 1
            else:
                released_ctl += 1
        held = held and in_flight >= resume_below
        while oi < len(offers) and offers[oi].t_s <= now:  # what arrived meanwhile
            if arb.offer(offers[oi], now) is Offer.QUEUED:
                pass  # waits: released by pop_ready, the wait counted by the arbiter
            oi += 1
        due = int(min(now, RUN_S) * FLOOD_FPS)
        while not held and flood_n < due:
            v = arb.offer(Tx(FLOOD_ID, False, bytes(8), "flood", now, flood_n), now)
            assert v is not Offer.DROPPED  # held back before its queue is full
            flood_n += 1
            in_flight += v is Offer.QUEUED
            held = in_flight >= limit
        # the next read: one period on, or after a gap the host did not run the server
        gap = rng.choice((1,) * 12 + (2, 3)) if now < RUN_S else 1
        now += gap * PERIOD_S
    st = arb.stats()
    assert st.queued_total > 0 and st.dropped_total == 0  # saturated, nothing lost
    waits = dict(st.max_wait_by_id)
    assert waits.get(FLOOD_ID, 0.0) > PERIOD_S  # the flood waited, for many periods
    for ids in CONTROL_IDS.values():
        for cob in ids:
            assert waits.get(cob, 0.0) <= PERIOD_S, (hex(cob), waits.get(cob))


def test_the_flood_is_held_back_not_dropped(loaded: Any) -> None:
    clients, traffic, stats = loaded
    senders = {st["name"]: st for st in stats["senders"]}
    flood = senders[clients["flood"].name]
    assert flood["holds"] > 0 and flood["held_s"] > 0  # the server stopped reading it
    for name, c in clients.items():
        if name != "flood" and c.name in senders:
            assert senders[c.name]["holds"] == 0, name
    # every listener got the whole flood, in order: slowed to what the wire had room for,
    # nothing lost (the frames carry no sequence: count them)
    for name in ("log1", "log2", "log3", "log4"):
        delivered = sum(1 for cob, _, _ in clients[name].frames() if cob == FLOOD_ID)
        assert delivered == traffic.flood_offered, name
    assert stats["throttled_total"] == 0 and stats["dropped_total"] == 0
    assert stats["clients_dropped"] == 0  # nobody kicked: the flood is held back, not cut off
    assert stats["bad_total"] == 0
