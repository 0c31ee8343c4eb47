"""Bus server benchmark: throughput and one-way latency between two stock python-can
socketcand clients in separate processes, through sim.bus_server.BusServer on loopback.

    .venv/bin/python benchmarks/bench_bus.py            # full run (~60 s)
    .venv/bin/python benchmarks/bench_bus.py --quick    # smaller counts

Throughput: the sender sends N numbered 8-byte frames (paced at a target rate, or flat out);
the receiver checks that every sequence number arrives once and in order, and the rate is
N / (last receive - first receive). Latency: the sender writes its CLOCK_MONOTONIC send
time [ns] into the frame; the receiver subtracts it from its own receive time (same clock,
same machine), so the figure includes both python-can clients, TCP on loopback and the
server. The transport runs use an unlimited bus (``arbitration=None``, ``seeker bus
--no-arbitration``): 20,000 frames/s is far beyond what 1 Mbit/s carries (~7,400 8-byte
frames/s); the flat-out run is repeated and its median reported. One run goes flat out
through the default bus (arbitration at 1 Mbit/s): the server holds the sender back
(back-pressure), so it must deliver every frame at about the bitrate's frame rate.

Load: the server with arbitration at 1 Mbit/s (the default) and eight raw socketcand
clients with the 1 kHz control pattern of the configuration (master: SYNC + torque RPDOs,
both drives: TPDOs; five observers that check every control id arrives complete and in
order) plus a flood client, in two child processes (sim.traffic.run_load_pattern).
"""

from __future__ import annotations

import argparse
import itertools
import multiprocessing as mp
import os
import platform
import statistics
import struct
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import can

from drivers.bus import open_bus, socketcand_spec
from drivers.config import SeekerConfig
from sim.arbitration import ArbitrationSettings
from sim.bus_server import BusServer, BusStats
from sim.traffic import FLOOD_ID, LoadOutcome, run_load_pattern

#: frame data: sequence number u32, low 32 bits of the sender's CLOCK_MONOTONIC [ns]
_LAYOUT = struct.Struct("<II")


def _bus(port: int) -> can.BusABC:
    """python-can's stock socketcand client, opened the way seeker opens it (tcp_tune on;
    the client's per-read "incomplete message" warning silenced)."""
    return open_bus(socketcand_spec("127.0.0.1", port, "vcan0"))


def _receiver(port: int, n: int, ready: Any, results: Any) -> None:
    bus = _bus(port)
    ready.set()
    seqs: list[int] = []
    lat_ns: list[int] = []
    first = last = 0.0
    deadline = time.monotonic() + 120
    while len(seqs) < n and time.monotonic() < deadline:
        m = bus.recv(2.0)
        if m is None:
            if seqs:
                break  # the stream stopped: the rest is lost
            continue
        now_ns = time.monotonic_ns()
        if not seqs:
            first = time.monotonic()
        last = time.monotonic()
        seq, sent_ns = _LAYOUT.unpack(m.data)
        seqs.append(seq)
        lat_ns.append((now_ns - sent_ns) & 0xFFFFFFFF)
    bus.shutdown()
    results.put((seqs, lat_ns, first, last))


def _sender(port: int, n: int, rate_hz: float, go: Any) -> None:
    bus = _bus(port)
    go.wait(30)
    msg = can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8))
    t0 = time.monotonic()
    for i in range(n):
        if rate_hz > 0:
            target = t0 + i / rate_hz
            wait = target - time.monotonic()
            if wait > 0:
                time.sleep(wait)  # no busy-wait: the sender must not steal a core
        msg.data = bytearray(_LAYOUT.pack(i, time.monotonic_ns() & 0xFFFFFFFF))
        bus.send(msg)
    time.sleep(0.5)
    bus.shutdown()


@dataclass
class Result:
    label: str
    sent: int
    received: int
    lost: int
    duplicated: int
    reordered: int
    frames_per_s: float
    lat_median_us: float
    lat_p99_us: float
    lat_max_us: float


def run(label: str, n: int, rate_hz: float, arbitration: bool = False) -> Result:
    """Send n frames at rate_hz (0 = flat out) from one stock client to another, through an
    unlimited bus or (arbitration) the default one."""
    ctx = mp.get_context("spawn")
    settings = ArbitrationSettings() if arbitration else None
    with BusServer(port=0, arbitration=settings) as srv:
        ready, go, results = ctx.Event(), ctx.Event(), ctx.Queue()
        rx = ctx.Process(target=_receiver, args=(srv.port, n, ready, results))
        tx = ctx.Process(target=_sender, args=(srv.port, n, rate_hz, go))
        rx.start()
        tx.start()
        ready.wait(30)
        time.sleep(0.2)  # past the server's handshake grace
        go.set()
        seqs, lat_ns, first, last = results.get(timeout=180)
        tx.join(30)
        rx.join(30)
    received = len(seqs)
    unique = len(set(seqs))
    reordered = sum(1 for a, b in itertools.pairwise(seqs) if b < a)
    lat_us = sorted(x / 1e3 for x in lat_ns) or [0.0]
    return Result(
        label=label,
        sent=n,
        received=received,
        lost=n - unique,
        duplicated=received - unique,
        reordered=reordered,
        frames_per_s=received / (last - first) if last > first else 0.0,
        lat_median_us=statistics.median(lat_us),
        lat_p99_us=lat_us[min(len(lat_us) - 1, int(0.99 * len(lat_us)))],
        lat_max_us=lat_us[-1],
    )


def run_flat_out_median(label: str, n: int, runs: int = 3) -> Result:
    """The flat-out transfer on the unlimited bus ``runs`` times: the median run by rate
    (its label names the range of all runs)."""
    rs = sorted((run(label, n, 0.0) for _ in range(runs)), key=lambda r: r.frames_per_s)
    med = rs[len(rs) // 2]
    med.label = (
        f"{label} ({rs[0].frames_per_s:,.0f}-{rs[-1].frames_per_s:,.0f}), "
        f"{sum(r.lost for r in rs)} lost in all"
    )
    return med


def _controller(port: int, cycles: int, results: Any) -> None:
    """Child process: a lockstep master. SYNC, wait for the cycle's TPDOs, send 2 torques."""
    bus = _bus(port)
    time.sleep(0.2)  # past the handshake grace
    sync = can.Message(arbitration_id=0x080, is_extended_id=False, data=b"")
    torques = [
        can.Message(arbitration_id=0x201, is_extended_id=False, data=b"\x00\x00"),
        can.Message(arbitration_id=0x202, is_extended_id=False, data=b"\x00\x00"),
    ]
    cycle_ns: list[int] = []
    for k in range(cycles):
        t0 = time.monotonic_ns()
        bus.send(sync)
        expected = 3 if k % 2 == 0 else 2
        got = 0
        while got < expected:
            m = bus.recv(2.0)
            if m is None:
                break
            got += 1
        for t in torques:
            bus.send(t)
        cycle_ns.append(time.monotonic_ns() - t0)
    bus.shutdown()
    results.put(cycle_ns)


def run_lockstep(cycles: int, arbitration: bool) -> tuple[float, float, float]:
    """Lockstep cycles through socketcand to drives attached in-process (no physics):
    (cycles/s, median cycle µs, p99 cycle µs). With arbitration each SYNC stands for one
    1 ms period of bus time (sim.arbitration), so lockstep is not throttled to real time."""
    ctx = mp.get_context("spawn")
    settings = ArbitrationSettings() if arbitration else None
    with BusServer(port=0, arbitration=settings) as srv:
        port = srv.attach_local("drives")
        motion = [
            can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8)),
            can.Message(arbitration_id=0x182, is_extended_id=False, data=bytes(8)),
        ]
        status = can.Message(arbitration_id=0x281, is_extended_id=False, data=bytes(4))
        count = [0]

        def on_frame(msg: can.Message) -> None:
            if msg.arbitration_id == 0x080:
                for m in motion:
                    port.send(m)
                if count[0] % 2 == 0:
                    port.send(status)
                count[0] += 1

        port.on_frame = on_frame
        results = ctx.Queue()
        proc = ctx.Process(target=_controller, args=(srv.port, cycles, results))
        proc.start()
        cycle_ns = sorted(results.get(timeout=300))
        proc.join(30)
    total_s = sum(cycle_ns) / 1e9
    med = statistics.median(cycle_ns) / 1e3
    p99 = cycle_ns[int(0.99 * (len(cycle_ns) - 1))] / 1e3
    return len(cycle_ns) / total_s, med, p99


def _raw_peer(port: int, role: str, n: int, results: Any) -> None:
    """Child process: a minimal socketcand client (no python-can), to load the server alone."""
    import socket

    s = socket.create_connection(("127.0.0.1", port))
    s.recv(256)
    s.sendall(b"< open vcan0 >")
    s.recv(256)
    s.sendall(b"< rawmode >")
    s.recv(256)
    time.sleep(0.3)
    if role == "tx":
        batch = b"< send 181 8 1 2 3 4 5 6 7 8 >" * 100
        for _ in range(n // 100):
            s.sendall(batch)
        time.sleep(1.0)
    else:
        count = 0
        while count < n:
            count += s.recv(65536).count(b">")
        results.put(count)
    s.close()


def run_server_cost(n: int) -> tuple[float, float]:
    """Server CPU per frame [µs] and its rate [frames/s] between two raw clients."""
    ctx = mp.get_context("spawn")
    with BusServer(port=0, arbitration=None) as srv:
        results = ctx.Queue()
        rx = ctx.Process(target=_raw_peer, args=(srv.port, "rx", n, results))
        tx = ctx.Process(target=_raw_peer, args=(srv.port, "tx", n, results))
        rx.start()
        time.sleep(0.5)
        c0, t0 = time.process_time(), time.monotonic()
        tx.start()
        count = results.get(timeout=120)
        c1, t1 = time.process_time(), time.monotonic()
        tx.join(30)
        rx.join(30)
    return (c1 - c0) / count * 1e6, count / (t1 - t0)


@dataclass
class LoadResult:
    label: str
    outcome: LoadOutcome
    faults: list[str]  # observer/id with a lost, duplicated or reordered control frame
    stats: BusStats

    def control_wait_us(self) -> float:
        return max((w for cob, w in self.stats.max_wait_us_by_id if cob != FLOOD_ID), default=0.0)

    @property
    def flood_held_s(self) -> float:
        """How long the server held the flood client back (its send blocked)."""
        return sum(
            s.held_s for s in self.stats.senders if s.name == self.outcome.flood_address
        )

    @property
    def flood_received(self) -> int:
        """Flood frames every observer received (the smallest count)."""
        return min(self.outcome.flood_received(), default=0)

    @property
    def flood_sent(self) -> int:
        return self.outcome.flood_sent

    @property
    def bad(self) -> list[str]:
        """Same as faults (the name tools/cli/bench.py reads)."""
        return self.faults


def run_load(label: str, cycles: int, flood_hz: float, arbitration: bool = True) -> LoadResult:
    """The 1 kHz control pattern on 8 clients (+ a flood) through the bus server."""
    cfg = SeekerConfig()
    settings = ArbitrationSettings.from_config(cfg) if arbitration else None
    with BusServer(port=0, arbitration=settings) as srv:
        out = run_load_pattern(srv.port, cfg, cycles, flood_hz)
        stats = srv.stats()
    return LoadResult(label, out, out.control_faults(cfg), stats)


def load_markdown(rows: list[LoadResult]) -> str:
    lines = [
        "| run | cycles | control ids lost/reordered | flood offered | flood sent "
        "| flood delivered | flood lost | flood held back s | frames queued "
        "| longest control wait µs | sender lateness max / p99 µs | longest wait µs by id |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        st, out = r.stats, r.outcome
        by_id = ", ".join(f"{cob:03X} {w:.0f}" for cob, w in st.max_wait_us_by_id)
        lost = out.flood_sent - r.flood_received
        lines.append(
            f"| {r.label} | {out.cycles} | {len(r.faults)} | {out.flood_offered} "
            f"| {out.flood_sent} | {r.flood_received} | {lost} | {r.flood_held_s:.2f} "
            f"| {st.queued_total} | {r.control_wait_us():.0f} | {out.late_max_s * 1e6:.0f} / "
            f"{out.late_p99_s * 1e6:.0f} | {by_id or '-'} |"
        )
    return "\n".join(lines)


def markdown(results: list[Result], load_before: float, load_after: float) -> str:
    cpu = platform.processor() or platform.machine()
    lines = [
        "## Bus",
        "",
        f"Machine: {platform.node()}, {cpu}, {os.cpu_count()} cores (shared), Linux "
        f"{platform.release()}, Python {platform.python_version()}, python-can {can.__version__}. "
        f"Date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}. "
        "Command: `.venv/bin/python benchmarks/bench_bus.py`. "
        f"1-minute load average {load_before:.1f} before, {load_after:.1f} after.",
        "",
        "Two stock python-can `socketcand` clients in separate processes (opened with "
        "`drivers.bus.open_bus`: tcp_tune on, the client's per-read warning silenced), "
        "through `sim.bus_server.BusServer` on 127.0.0.1. One-way latency = receiver "
        "CLOCK_MONOTONIC minus the sender's, written into the frame.",
        "",
        "| run | sent | received | lost | dup | reordered | frames/s "
        "| median µs | p99 µs | max µs |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r.label} | {r.sent} | {r.received} | {r.lost} | {r.duplicated} | {r.reordered} "
            f"| {r.frames_per_s:,.0f} | {r.lat_median_us:.0f} | {r.lat_p99_us:.0f} "
            f"| {r.lat_max_us:.0f} |"
        )
    return "\n".join(lines)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="smaller counts")
    args = p.parse_args()
    k = 5 if args.quick else 1
    load_before = os.getloadavg()[0]
    plan = [
        ("1 kHz (control-loop rate)", 5000 // k, 1000.0, False),
        ("paced 20,000 frames/s", 100_000 // k, 20_000.0, False),
        ("paced 25,000 frames/s", 100_000 // k, 25_000.0, False),
        ("flat out, median of 3", 100_000 // k, 0.0, False),
        ("flat out, default bus (1 Mbit/s)", 20_000 // k, 0.0, True),
    ]
    results = []
    for label, n, rate, arbitration in plan:
        r = run_flat_out_median(label, n) if label.startswith("flat out, median") else None
        r = r or run(label, n, rate, arbitration)
        print(
            f"{label:28} {r.received}/{r.sent} lost {r.lost} dup {r.duplicated} "
            f"reord {r.reordered} {r.frames_per_s:9,.0f} frames/s  latency median "
            f"{r.lat_median_us:.0f} µs p99 {r.lat_p99_us:.0f} µs max {r.lat_max_us:.0f} µs",
            flush=True,
        )
        results.append(r)
    cycles = 20_000 // k
    lockstep = {}
    for arbitration in (True, False):
        rate, med, p99 = run_lockstep(cycles, arbitration)
        lockstep[arbitration] = (rate, med, p99)
        print(
            f"lockstep round trip ({cycles} cycles, arbitration {'on' if arbitration else 'off'}):"
            f" {rate:,.0f} cycles/s, cycle median {med:.0f} µs p99 {p99:.0f} µs",
            flush=True,
        )
    flood_hz = 1_000_000 / 135  # 8-byte frames back to back at 1 Mbit/s
    load_cycles = 5000 // k
    loads = [
        run_load("control alone (57 % load)", load_cycles, 0.0),
        run_load("control + flood at the bitrate", load_cycles, flood_hz),
        run_load("control + flood at 2x the bitrate", load_cycles, 2 * flood_hz),
        run_load("same, arbitration off (unlimited bus)", load_cycles, 2 * flood_hz, False),
    ]
    for lr in loads:
        print(
            f"load {lr.label}: control faults {lr.faults} flood "
            f"{lr.flood_received}/{lr.outcome.flood_sent} (offered {lr.outcome.flood_offered}) "
            f"held back {lr.flood_held_s:.2f} s queued {lr.stats.queued_total} control wait "
            f"{lr.control_wait_us():.0f} µs "
            f"(senders late max {lr.outcome.late_max_s * 1e6:.0f} µs)",
            flush=True,
        )
    cost_us, server_rate = run_server_cost(200_000 // k)
    print(f"server alone: {cost_us:.1f} µs CPU per frame, {server_rate:,.0f} frames/s", flush=True)
    print()
    print(markdown(results, load_before, os.getloadavg()[0]))
    print()
    print(load_markdown(loads))
    on, off = lockstep[True], lockstep[False]
    print(
        f"\nLockstep round trip ({cycles} cycles; stock client as master, drives as a local "
        f"port, no physics): arbitration on {on[0]:,.0f} cycles/s (median {on[1]:.0f} µs, "
        f"p99 {on[2]:.0f} µs); off {off[0]:,.0f} cycles/s (median {off[1]:.0f} µs, "
        f"p99 {off[2]:.0f} µs)."
        f"\nServer alone (two raw-socket clients, 8-byte frames): {cost_us:.1f} µs CPU per frame, "
        f"{server_rate:,.0f} frames/s."
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
