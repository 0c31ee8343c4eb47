"""Fuzzed socketcand traffic: several hostile clients send arbitrary bytes and element soup
(seeded random) while two stock python-can clients exchange numbered frames through the same
bus server; the server survives and the good clients lose, duplicate and reorder nothing."""

from __future__ import annotations

import random
import socket
import struct
import threading
import time

import can
import pytest

from sim.bus_server import BusServer

#: the good clients' frames carry this prefix, which the fuzzers never produce
MAGIC = b"\xc0\xde"
_SEQ = struct.Struct("<I")
_VOCAB = [
    b"send",
    b"open",
    b"rawmode",
    b"bcmmode",
    b"echo",
    b"frame",
    b"hi",
    b"ok",
    b"error",
    b"vcan0",
    b"can0",
    b"",
    b"<",
    b"\xff\xfe",
    b"-1",
    b"0x10",
    b"1_0",
    "é".encode(),
]


def _token(rng: random.Random) -> bytes:
    pick = rng.random()
    if pick < 0.5:
        return rng.choice(_VOCAB)
    if pick < 0.8:
        return f"{rng.getrandbits(40):x}"[: rng.randint(1, 10)].encode()
    return str(rng.randint(-20, 300)).encode()


def _soup(rng: random.Random) -> bytes:
    """One chunk of hostile input: raw bytes, element soup, or a frame with random fields."""
    kind = rng.random()
    if kind < 0.3:
        return rng.randbytes(rng.randint(1, 600))
    if kind < 0.8:
        parts = []
        for _ in range(rng.randint(1, 12)):
            body = b" ".join(_token(rng) for _ in range(rng.randint(0, 12)))
            end = b" >" if rng.random() < 0.85 else b""
            parts.append(b"< " + body + end)
        return b"".join(parts)
    if kind < 0.95:  # a well-formed frame with random id and data (never the good prefix)
        dlc = rng.randint(0, 8)
        data = bytes([0x00] + [rng.getrandbits(8) for _ in range(dlc - 1)]) if dlc else b""
        ident = f"{rng.randint(0, 0x7FF):03X}"
        return f"< send {ident} {dlc} {' '.join(f'{b:x}' for b in data)} >".encode()
    return b"< send 123 8 " + b"0" * rng.randint(300, 3000)  # over-long element


def _fuzzer(port: int, seed: int, stop: threading.Event, stats: list[int]) -> None:
    """Connect, maybe handshake (fully, partly, wrongly), send soup, vanish; repeat."""
    rng = random.Random(seed)
    while not stop.is_set():
        try:
            s = socket.create_connection(("127.0.0.1", port), timeout=2)
        except OSError:
            continue
        try:
            s.settimeout(0.5)
            stage = rng.random()
            if stage < 0.6:
                s.sendall(b"< open vcan0 >")
                if stage < 0.4:
                    s.sendall(b"< rawmode >")  # then never reads: the backlog bound applies
            elif stage < 0.7:
                s.sendall(b"< open can9 >")
            for _ in range(rng.randint(1, 20)):
                s.sendall(_soup(rng))
                stats[0] += 1
                if rng.random() < 0.3:
                    time.sleep(rng.random() * 0.005)
            if rng.random() < 0.3:  # reset instead of a clean close
                s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        except OSError:
            pass  # the server dropped us: expected for over-long elements
        finally:
            s.close()


def _good(port: int) -> can.BusABC:
    return can.Bus(
        interface="socketcand", channel="vcan0", host="127.0.0.1", port=port, tcp_tune=True
    )


def _talk(bus: can.BusABC, arb: int, n: int, start: threading.Event) -> None:
    start.wait(5)
    for i in range(n):
        bus.send(can.Message(arbitration_id=arb, is_extended_id=False, data=MAGIC + _SEQ.pack(i)))
        if i % 5 == 4:
            time.sleep(0.005)  # <= 1,000 frames/s each: ~25 % of 1 Mbit/s for the pair


def _listen(bus: can.BusABC, arb: int, n: int, got: list[int]) -> None:
    deadline = time.monotonic() + 60
    while len(got) < n and time.monotonic() < deadline:
        m = bus.recv(0.5)
        if m is None:
            continue
        if m.arbitration_id == arb and bytes(m.data[:2]) == MAGIC and len(m.data) == 6:
            got.append(_SEQ.unpack_from(bytes(m.data), 2)[0])


@pytest.mark.parametrize("seed", [1, 2])
def test_good_clients_lose_nothing_while_others_send_garbage(seed: int) -> None:
    n = 1500
    with BusServer(port=0) as srv:
        a, b = _good(srv.port), _good(srv.port)
        stop, start = threading.Event(), threading.Event()
        sent_chunks = [0]
        got_a: list[int] = []
        got_b: list[int] = []
        fuzzers = [
            threading.Thread(target=_fuzzer, args=(srv.port, seed * 100 + i, stop, sent_chunks))
            for i in range(6)
        ]
        workers = [
            threading.Thread(target=_talk, args=(a, 0x301, n, start)),
            threading.Thread(target=_talk, args=(b, 0x302, n, start)),
            threading.Thread(target=_listen, args=(a, 0x302, n, got_a)),
            threading.Thread(target=_listen, args=(b, 0x301, n, got_b)),
        ]
        try:
            for t in fuzzers:
                t.start()
            time.sleep(0.2)  # the storm is on before the good traffic starts
            for t in workers:
                t.start()
            start.set()
            for t in workers:
                t.join(90)
            stop.set()
            for t in fuzzers:
                t.join(10)
            assert srv.running
            st = srv.stats()
            # a client joining after the storm still gets through
            c, d = _good(srv.port), _good(srv.port)
            try:
                c.send(can.Message(arbitration_id=0x303, is_extended_id=False, data=MAGIC))
                m = d.recv(5)
                while m is not None and m.arbitration_id != 0x303:
                    m = d.recv(5)
                assert m is not None and bytes(m.data) == MAGIC
            finally:
                c.shutdown()
                d.shutdown()
        finally:
            stop.set()
            a.shutdown()
            b.shutdown()
    assert got_a == list(range(n)) and got_b == list(range(n))
    assert sent_chunks[0] > 100  # the fuzzers did send a storm
    assert st.bad_total > 0 and st.clients_dropped > 0
    assert st.throttled_total == 0  # the good pair never filled its transmit queue
