"""Back-pressure instead of loss (issue 14): a sender on a saturated bus is held back, never
dropped; a client that floods and never reads stalls nobody; local ports get ENOBUFS.

Counts and bounds only (this machine is shared): how fast the flat-out transfer goes is in
benchmarks/bench_bus.py; here it must be complete, in order, and no faster than the bitrate.
"""

from __future__ import annotations

import errno
import logging
import multiprocessing as mp
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import can
import pytest

from drivers.budget import WORST_BITS
from sim.arbitration import ArbitrationSettings
from sim.bus_server import BusServer
from sim.local_bus import LocalBus

ROOT = Path(__file__).resolve().parents[1]
_SEQ = struct.Struct("<II")


def _stock(port: int) -> can.BusABC:
    """python-can's own socketcand client, nothing of ours around it."""
    logging.getLogger("can").setLevel(logging.ERROR)  # its per-read "incomplete" warning
    return can.Bus(
        interface="socketcand", channel="vcan0", host="127.0.0.1", port=port, tcp_tune=True
    )


def _receiver(port: int, n: int, ready: Any, results: Any) -> None:
    bus = _stock(port)
    ready.set()
    seqs: list[int] = []
    first = last = 0.0
    deadline = time.monotonic() + 300
    while len(seqs) < n and time.monotonic() < deadline:
        m = bus.recv(5.0)
        if m is None:
            if seqs:
                break  # the stream stopped: the rest is lost
            continue
        last = time.monotonic()
        first = first or last
        seqs.append(_SEQ.unpack(m.data)[0])
    bus.shutdown()
    results.put((seqs, first, last))


def _sender(port: int, n: int, go: Any, results: Any) -> None:
    bus = _stock(port)
    go.wait(30)
    t0 = time.monotonic()
    for i in range(n):  # flat out: python-can's send() is a blocking sendall
        bus.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=_SEQ.pack(i, 0)))
    results.put(("sent", time.monotonic() - t0))
    # not an assertion: the last frames leave before the socket closes
    time.sleep(0.5)
    bus.shutdown()


def test_stock_clients_flat_out_through_the_default_bus_lose_nothing() -> None:
    """20,000 frames from one stock client to another, separate processes, through
    `seeker bus` as it starts by default: all arrive, in order, at most at the bitrate."""
    n = 20_000
    bus_cmd = [sys.executable, "-m", "tools.cli", "bus", "--port", "0", "--stats-interval", "0"]
    server = subprocess.Popen(
        bus_cmd,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    ctx = mp.get_context("spawn")
    procs: list[Any] = []
    try:
        assert server.stdout is not None
        port = int(server.stdout.readline().split("127.0.0.1:")[1].split()[0])
        ready, go, results, sent_q = ctx.Event(), ctx.Event(), ctx.Queue(), ctx.Queue()
        procs = [
            ctx.Process(target=_receiver, args=(port, n, ready, results)),
            ctx.Process(target=_sender, args=(port, n, go, sent_q)),
        ]
        for p in procs:
            p.start()
        assert ready.wait(60)
        time.sleep(0.2)  # not an assertion: past the handshake grace
        go.set()
        seqs, first, last = results.get(timeout=400)
        sent_q.get(timeout=60)
        for p in procs:
            p.join(30)
        server.send_signal(signal.SIGINT)
        out, err = server.communicate(timeout=30)
    finally:
        for p in procs:
            if p.is_alive():
                p.kill()
        if server.poll() is None:
            server.kill()
            server.communicate(timeout=10)
    assert seqs == list(range(n))  # zero loss, in order, no duplicates
    # no faster than the wire: after the first window's worth, one worst-case frame time each
    frame_s = WORST_BITS[False][8] / 1_000_000
    window_s = ArbitrationSettings().window_s + ArbitrationSettings().preempt_s
    assert last - first >= 0.95 * (n * frame_s - window_s)
    assert server.returncode == 0, err
    assert f"stopped; {n} frames, 0 dropped (injected)" in out
    (sender_line,) = [line for line in out.splitlines() if f": {n} frames, queued" in line]
    assert "injected drops 0" in sender_line and "held back 0.000 s" not in sender_line


class _Flooder:
    """A rawmode client that sends flat out from a thread and never reads."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        assert self.sock.recv(256) == b"< hi >"
        self.sock.sendall(b"< open vcan0 >")
        assert self.sock.recv(256) == b"< ok >"
        self.sock.sendall(b"< rawmode >")
        assert self.sock.recv(256) == b"< ok >"
        self.sent = 0
        self.error: OSError | None = None
        self.thread = threading.Thread(target=self._flood, daemon=True)
        self.thread.start()

    def _flood(self) -> None:
        batch = b"< send 7F0 8 1 2 3 4 5 6 7 8 >" * 100
        try:
            while True:
                self.sock.sendall(batch)  # blocks while the server holds it back
                self.sent += 100
        except OSError as exc:  # the server cut it off
            self.error = exc


def test_a_client_that_floods_and_never_reads_stalls_nobody(
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.WARNING, logger="sim.socketcand")
    with BusServer(port=0, max_backlog_bytes=64 * 1024, sndbuf_bytes=16 * 1024) as srv:
        flooder = _Flooder(srv.port)
        a, b = _stock(srv.port), _stock(srv.port)
        try:
            frames = [(0x100 + i % 0x80, bytes([i & 0xFF, i >> 8])) for i in range(6000)]
            got: list[tuple[int, bytes]] = []
            deadline = time.monotonic() + 120
            for i, (cob, data) in enumerate(frames):
                a.send(can.Message(arbitration_id=cob, is_extended_id=False, data=data))
                while len(got) < i - 100 and time.monotonic() < deadline:  # b keeps up
                    m = b.recv(1.0)
                    if m is not None and m.arbitration_id != 0x7F0:
                        got.append((m.arbitration_id, bytes(m.data)))
            while len(got) < len(frames) and time.monotonic() < deadline:
                m = b.recv(1.0)
                if m is not None and m.arbitration_id != 0x7F0:
                    got.append((m.arbitration_id, bytes(m.data)))
            flooder.thread.join(30)
            st = srv.stats()
        finally:
            a.shutdown()
            b.shutdown()
            flooder.sock.close()
    # the well-behaved pair lost nothing, though it shared the bus with the flood
    assert got == frames
    # the flooder was held back, then cut off for not reading, with the reason logged
    assert flooder.error is not None and not flooder.thread.is_alive()
    assert st.clients_dropped == 1 and st.dropped_total == 0
    reasons = [r.getMessage() for r in caplog.records if "dropped client" in r.getMessage()]
    assert len(reasons) == 1 and "not reading: backlog above 65536 bytes" in reasons[0]
    held = [s for s in st.senders if s.holds]
    assert len(held) == 1 and held[0].frames <= flooder.sent


def test_a_full_local_port_raises_enobufs_and_loses_nothing() -> None:
    settings = ArbitrationSettings(max_pending=8)
    with BusServer(port=0, arbitration=settings) as srv:
        tx = LocalBus(srv.attach_local("tx"))
        rx = LocalBus(srv.attach_local("rx"))
        accepted: list[int] = []
        refused = 0
        try:
            i = 0
            deadline = time.monotonic() + 30
            while refused == 0 and time.monotonic() < deadline:
                msg = can.Message(arbitration_id=0x300, is_extended_id=False, data=_SEQ.pack(i, 0))
                try:
                    tx.send(msg)
                    accepted.append(i)
                except can.CanOperationError as exc:
                    assert exc.error_code == errno.ENOBUFS and "transmit queue full" in str(exc)
                    refused += 1
                i += 1
            got: list[int] = []
            while len(got) < len(accepted):
                m = rx.recv(5.0)
                assert m is not None, f"{len(got)} of {len(accepted)} arrived"
                got.append(_SEQ.unpack(m.data)[0])
            st = srv.stats()
        finally:
            tx.shutdown()
            rx.shutdown()
    assert refused == 1 and got == accepted  # what was accepted all arrived, in order
    (sender,) = [s for s in st.senders if s.name == "tx"]
    assert sender.refused == 1 and sender.frames == len(accepted) and sender.dropped == 0
    assert "refused (ENOBUFS) 1" in sender.line()
