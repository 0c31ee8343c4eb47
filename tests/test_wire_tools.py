"""Frame decoding in units, `seeker dump` and `seeker bus` end to end."""

from __future__ import annotations

import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from drivers.cia402 import DriveState, statusword_for
from drivers.config import SeekerConfig
from drivers.decode import FrameDecoder
from drivers.emcy import encode_emcy
from drivers.nmt import NmtCommand, NmtState, encode_heartbeat, encode_nmt
from sim.bus_server import BusServer
from tools.cli import main

CFG = SeekerConfig()
ROOT = Path(__file__).resolve().parents[1]


def _num(text: str, after: str) -> float:
    """The number that follows ``after`` in ``text``."""
    rest = text.split(after, 1)[1].split()[0]
    return float(rest)


def test_pdo_fields_in_units() -> None:
    dec = FrameDecoder(CFG)
    d = CFG.drives[1]  # elbow
    counts, vel = 123_456, -7_890
    f = dec.decode(0x182, struct.pack("<ii", counts, vel))
    assert f.ok and f.name == "elbow.tpdo_motion" and f.service == "TPDO1"
    assert _num(f.fields, "position") == pytest.approx(
        counts * 2 * math.pi / d.encoder_counts_per_rev, abs=1e-5
    )
    assert _num(f.fields, "velocity") == pytest.approx(
        vel * 2 * math.pi / d.encoder_counts_per_rev, abs=1e-4
    )
    f = dec.decode(0x202, struct.pack("<h", 1500))
    assert _num(f.fields, "target torque") == pytest.approx(1.5 * d.rated_torque_nm)
    sw = statusword_for(DriveState.QUICK_STOP_ACTIVE)
    f = dec.decode(0x282, struct.pack("<Hh", sw, -100))
    assert "quick stop active" in f.fields
    assert _num(f.fields, "torque") == pytest.approx(-0.1 * d.rated_torque_nm)


def test_service_frames_and_errors_are_explained() -> None:
    dec = FrameDecoder(CFG)
    assert dec.decode(0x000, encode_nmt(NmtCommand.RESET_NODE, 2)).text() == "NMT reset node elbow"
    assert dec.decode(0x080, b"").service == "SYNC"
    assert "following error" in dec.decode(0x081, encode_emcy(0x8611, 0x20)).fields
    assert (
        dec.decode(0x703, encode_heartbeat(NmtState.BOOT_UP)).text() == "HEARTBEAT sensor boot-up"
    )
    det = dec.decode(0x183, bytes([1]) + struct.pack("<I", 42))
    assert "DETECTED" in det.fields and "42" in det.fields
    bad = dec.decode(0x181, b"\x01\x02")
    assert not bad.ok and "expected 8" in bad.fields
    assert not dec.decode(0x701, b"\x05\x05").ok
    assert dec.decode(0x7E5, b"").service == "CAN"
    line = dec.line(1.5, 0x201, struct.pack("<h", -10), False)
    assert "201 [2] F6 FF" in line and "N·m" in line


def _wait_for_clients(srv: BusServer, n: int) -> None:
    """Until n clients are in rawmode (a connection alone may be open_bus's probe)."""
    deadline = time.monotonic() + 10
    while srv.stats().clients_raw < n and time.monotonic() < deadline:
        time.sleep(0.02)
    assert srv.stats().clients_raw >= n


def test_seeker_dump_prints_decoded_lines(capsys: pytest.CaptureFixture[str]) -> None:
    with BusServer(port=0) as srv:
        rc: list[int] = []
        t = threading.Thread(
            target=lambda: rc.append(
                main(["dump", "--port", str(srv.port), "--count", "3", "--timeout", "10"])
            )
        )
        t.start()
        _wait_for_clients(srv, 1)
        bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=srv.port)
        try:
            bus.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))
            bus.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=bytes(8)))
            bus.send(can.Message(arbitration_id=0x701, is_extended_id=False, data=b"\x05"))
            t.join(20)
        finally:
            bus.shutdown()
    assert rc == [0]
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 3
    assert out[0].endswith("SYNC")
    assert "shoulder.tpdo_motion" in out[1] and "rad" in out[1]
    assert "HEARTBEAT shoulder operational" in out[2]


def test_seeker_dump_without_server_is_a_clear_error(capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    assert main(["dump", "--port", str(port), "--count", "1"]) == 2
    err = capsys.readouterr().err
    assert f"no socketcand server at 127.0.0.1:{port}" in err and "seeker bus" in err


def test_seeker_dump_budget(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dump", "--budget"]) == 0
    assert "cyclic worst case 57.0 %" in capsys.readouterr().out


def test_seeker_bus_serves_reports_and_stops_on_ctrl_c() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "bus", "--port", "0", "--stats-interval", "0.2"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.startswith("seeker bus: socketcand on 127.0.0.1:"), first
        port = int(first.split("127.0.0.1:")[1].split()[0])
        a = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=port)
        b = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=port)
        for i in range(10):
            a.send(can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=b"\x01"))
        got = [b.recv(5) for _ in range(10)]
        assert [m.arbitration_id for m in got if m is not None] == [0x100 + i for i in range(10)]
        a.shutdown()
        b.shutdown()
        stats, deadline = "", time.monotonic() + 60  # a periodic statistics line, then Ctrl-C
        while "frames/s" not in stats:
            assert time.monotonic() < deadline and proc.poll() is None, "no statistics line"
            stats = proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
        out = stats + out
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "frames/s" in out and "load" in out
    assert "stopped; 10 frames" in out


def test_seeker_bus_rejects_bad_values(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bus", "--drop-rate", "2"]) == 2
    assert "--drop-rate" in capsys.readouterr().err
    assert main(["bus", "--max-pending", "0"]) == 2
    assert "--max-pending" in capsys.readouterr().err


def test_seeker_bus_reports_who_was_held_back() -> None:
    """A client that floods a saturated bus is held back, not dropped, and named in the
    final report with its queued frames and the time it was held back."""
    from sim.traffic import RawPeer, send_element

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "tools.cli", "bus", "--port", "0", "--stats-interval", "0"]
    proc = subprocess.Popen(
        [*cmd, "--max-pending", "4"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        port = int(first.split("127.0.0.1:")[1].split()[0])
        assert "arbitration: on" in proc.stdout.readline()
        rx = RawPeer(port, "rx")
        flood = RawPeer(port, "flood", raw=False)
        n = 200  # 27 ms of a 1 Mbit/s bus in one write: the 10 ms window passes ~74, 4 wait
        flood.send(
            b"".join(send_element(0x7F0, i.to_bytes(4, "little") + bytes(4)) for i in range(n))
        )
        deadline = time.monotonic() + 60  # generous: a loaded host delivers them late
        while len(rx.seen.get(0x7F0, [])) < n and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.2)  # not an assertion: a frame too many would arrive meanwhile
        got = rx.seen.get(0x7F0, [])
        address = flood.address
        rx.close()
        flood.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert got == list(range(n))
    assert f"  {address}: {n} frames, queued " in out and "injected drops 0" in out


def test_seeker_dump_filters(capsys: pytest.CaptureFixture[str]) -> None:
    with BusServer(port=0) as srv:
        rc: list[int] = []
        argv = ["dump", "--port", str(srv.port), "--count", "2", "--timeout", "10"]
        t = threading.Thread(
            target=lambda: rc.append(main([*argv, "--filter", "181", "--filter", "700:780"]))
        )
        t.start()
        _wait_for_clients(srv, 1)
        bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=srv.port)
        try:
            for arb, data in ((0x080, b""), (0x182, bytes(8)), (0x181, bytes(8)), (0x702, b"\x05")):
                bus.send(can.Message(arbitration_id=arb, is_extended_id=False, data=data))
            t.join(20)
        finally:
            bus.shutdown()
    assert rc == [0]
    out = capsys.readouterr().out.splitlines()
    assert [line.split(")", 1)[1].split()[0] for line in out] == ["181", "702"]
    assert main(["dump", "--filter", "xyz"]) == 2
    assert "--filter" in capsys.readouterr().err
