"""The socketcand-protocol bus server: stock python-can clients, local ports, bad clients,
faults, statistics; and the same back-to-back tests on python-can's virtual bus and vcan0."""

from __future__ import annotations

import multiprocessing as mp
import os
import socket
import subprocess
import time
from collections.abc import Iterator

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.budget import frame_bits
from drivers.errors import BusError
from sim.bus_server import BusServer, format_frame, parse_send
from sim.local_bus import LocalBus

Frame = tuple[int, bool, bytes]


def expected_frames(base: int, n: int) -> list[Frame]:
    """A deterministic sequence of distinct frames: every DLC, standard and extended ids."""
    out: list[Frame] = []
    for i in range(n):
        ext = i % 7 == 3
        arb = (0x1000000 + base * 0x10000 + i) if ext else (base + i % 0x80)
        data = bytes((i >> (8 * (k % 3)) ^ k) & 0xFF for k in range(i % 9))
        out.append((arb, ext, data))
    return out


def _msg(f: Frame) -> can.Message:
    return can.Message(arbitration_id=f[0], is_extended_id=f[1], data=f[2])


def _key(m: can.Message) -> Frame:
    return (m.arbitration_id, bool(m.is_extended_id), bytes(m.data))


def _socketcand(port: int) -> can.BusABC:
    return can.Bus(
        interface="socketcand", channel="vcan0", host="127.0.0.1", port=port, tcp_tune=True
    )


def _recv_n(bus: can.BusABC, n: int, timeout_s: float = 10.0) -> list[Frame]:
    got: list[Frame] = []
    deadline = time.monotonic() + timeout_s
    while len(got) < n and time.monotonic() < deadline:
        m = bus.recv(0.2)
        if m is not None:
            got.append(_key(m))
    return got


# ----------------------------------------------------------------- separate processes


def _peer(
    bus_kwargs: dict[str, object], base: int, n: int, ready: object, go: object, results: object
) -> None:
    """Child process: join the bus, send n frames, receive the other peer's n frames."""
    bus = can.Bus(**bus_kwargs)  # type: ignore[arg-type]
    try:
        ready.set()  # type: ignore[attr-defined]
        go.wait(10)  # type: ignore[attr-defined]
        for f in expected_frames(base, n):
            bus.send(_msg(f))
        other = 0x200 if base == 0x100 else 0x100
        got = _recv_n(bus, n, timeout_s=20.0)
        extra = bus.recv(0.3)
        results.put((base, other, got, extra is not None))  # type: ignore[attr-defined]
    finally:
        bus.shutdown()


def _exchange_in_two_processes(bus_kwargs: dict[str, object], n: int) -> None:
    ctx = mp.get_context("spawn")
    ready = [ctx.Event(), ctx.Event()]
    go = ctx.Event()
    results = ctx.Queue()
    procs = [
        ctx.Process(target=_peer, args=(bus_kwargs, base, n, ev, go, results))
        for base, ev in zip((0x100, 0x200), ready, strict=True)
    ]
    for p in procs:
        p.start()
    try:
        assert all(ev.wait(30) for ev in ready), "clients did not join"
        go.set()
        outcome = [results.get(timeout=60) for _ in procs]
    finally:
        for p in procs:
            p.join(10)
            if p.is_alive():
                p.kill()
    for _base, other, got, extra in outcome:
        # same list: nothing lost, duplicated, reordered; nothing echoed or invented
        assert got == expected_frames(other, n)
        assert not extra


#: the transport tests below send bursts far beyond what 1 Mbit/s carries (thousands of
#: frames in a few ms); they test the TCP transport, so the bus carries any load. The
#: arbitration model (a saturated bus) is tested in tests/test_wire_load.py.
UNLIMITED = None


def test_two_stock_socketcand_clients_in_separate_processes_lose_nothing() -> None:
    n = 3000
    with BusServer(port=0, arbitration=UNLIMITED) as srv:
        kwargs: dict[str, object] = {
            "interface": "socketcand",
            "channel": "vcan0",
            "host": "127.0.0.1",
            "port": srv.port,
            "tcp_tune": True,
        }
        _exchange_in_two_processes(kwargs, n)
        assert srv.stats().frames_total == 2 * n


def test_two_socketcan_vcan0_clients_in_separate_processes_lose_nothing() -> None:
    reason = _vcan_reason()
    if reason is not None:
        pytest.skip(reason)
    _exchange_in_two_processes({"interface": "socketcan", "channel": "vcan0"}, 3000)


# ----------------------------------------------------------------- back to back, 3 buses


def _vcan_reason() -> str | None:
    """None when vcan0 is usable here, else why not."""
    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.close()
    except (OSError, AttributeError) as exc:
        return f"SocketCAN unavailable: this kernel has no CAN support (AF_CAN: {exc})"
    if not os.path.exists("/sys/class/net/vcan0"):
        r = subprocess.run(
            ["ip", "link", "add", "dev", "vcan0", "type", "vcan"], capture_output=True, check=False
        )
        if r.returncode != 0:
            return f"cannot create vcan0 ({r.stderr.decode().strip() or 'needs root'})"
        subprocess.run(["ip", "link", "set", "up", "vcan0"], check=False)
    return None


@pytest.fixture(params=["socketcand", "virtual", "socketcan"])
def bus_pair(request: pytest.FixtureRequest) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    kind = request.param
    if kind == "socketcand":
        srv = BusServer(port=0, arbitration=UNLIMITED)
        srv.start()
        a, b = _socketcand(srv.port), _socketcand(srv.port)
        yield a, b
        a.shutdown()
        b.shutdown()
        srv.stop()
    elif kind == "virtual":
        a = can.Bus(interface="virtual", channel="wire_b2b")
        b = can.Bus(interface="virtual", channel="wire_b2b")
        yield a, b
        a.shutdown()
        b.shutdown()
    else:
        reason = _vcan_reason()
        if reason is not None:
            pytest.skip(reason)
        a = can.Bus(interface="socketcan", channel="vcan0")
        b = can.Bus(interface="socketcan", channel="vcan0")
        yield a, b
        a.shutdown()
        b.shutdown()


def test_back_to_back_in_order_without_echo(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = bus_pair
    frames = expected_frames(0x300, 500)
    for f in frames:
        a.send(_msg(f))
    assert _recv_n(b, len(frames)) == frames
    assert a.recv(0.2) is None  # never echoed to the sender
    back = expected_frames(0x400, 50)
    for f in back:
        b.send(_msg(f))
    assert _recv_n(a, len(back)) == back


def test_back_to_back_timestamps_are_monotonic(bus_pair: tuple[can.BusABC, can.BusABC]) -> None:
    a, b = bus_pair
    for f in expected_frames(0x500, 100):
        a.send(_msg(f))
    stamps = []
    for _ in range(100):
        m = b.recv(5)
        assert m is not None
        stamps.append(m.timestamp)
    assert stamps == sorted(stamps)


# ----------------------------------------------------------------- local ports


def test_local_ports_share_the_global_order_and_reply_synchronously() -> None:
    """A local responder answers every SYNC inside the callback; a TCP client sees each
    answer right after its SYNC, before the next SYNC, however fast SYNCs come."""
    with BusServer(port=0) as srv:
        responder = srv.attach_local("drive")
        watcher = LocalBus(srv.attach_local("watcher"))
        seen_by_responder: list[int] = []

        def on_frame(msg: can.Message) -> None:
            seen_by_responder.append(msg.arbitration_id)
            if msg.arbitration_id == 0x080:
                responder.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\1"))

        responder.on_frame = on_frame
        master = _socketcand(srv.port)
        other = _socketcand(srv.port)
        try:
            n = 200
            for _ in range(n):
                master.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))
            expect = [0x080, 0x181] * n
            assert [f[0] for f in _recv_n(master, n)] == [0x181] * n
            assert [f[0] for f in _recv_n(other, 2 * n)] == expect
            assert [f[0] for f in _recv_n(watcher, 2 * n)] == expect
            assert seen_by_responder == [0x080] * n  # never its own replies
        finally:
            master.shutdown()
            other.shutdown()
            watcher.shutdown()


def test_local_bus_send_from_another_thread_and_invalid_frames() -> None:
    with BusServer(port=0) as srv:
        a = LocalBus(srv.attach_local("a"))
        b = LocalBus(srv.attach_local("b"), receive_own_messages=True)
        client = _socketcand(srv.port)
        try:
            b.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
            got_a = a.recv(2)
            assert got_a is not None and got_a.arbitration_id == 0x123
            own = b.recv(1)
            assert own is not None and own.arbitration_id == 0x123 and not own.is_rx
            assert _recv_n(client, 1) == [(0x123, False, b"\x01")]
            bad_before = srv.stats().bad_total
            b.send(can.Message(arbitration_id=0x900, is_extended_id=False, data=b""))  # > 0x7FF
            b.send(can.Message(arbitration_id=0x10, is_remote_frame=True, is_extended_id=False))
            assert srv.stats().bad_total == bad_before + 2
            assert a.recv(0.2) is None
        finally:
            a.shutdown()
            b.shutdown()
            client.shutdown()


def test_callback_errors_do_not_stop_the_bus() -> None:
    with BusServer(port=0) as srv:
        broken = srv.attach_local("broken")

        def boom(msg: can.Message) -> None:
            raise RuntimeError("simulated bug")

        broken.on_frame = boom
        a, b = _socketcand(srv.port), _socketcand(srv.port)
        try:
            a.send(can.Message(arbitration_id=0x1, is_extended_id=False, data=b""))
            assert _recv_n(b, 1) == [(0x1, False, b"")]
            assert broken.callback_errors == 1
        finally:
            a.shutdown()
            b.shutdown()


# ----------------------------------------------------------------- protocol and bad clients


class RawClient:
    """A hand-written socketcand client for protocol and misbehaviour tests."""

    def __init__(self, port: int, rcvbuf: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.settimeout(5)
        self.sock.connect(("127.0.0.1", port))
        self.buf = b""

    def read_element(self) -> bytes:
        while b">" not in self.buf:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("closed")
            self.buf += chunk
        end = self.buf.index(b">") + 1
        el, self.buf = self.buf[:end], self.buf[end:]
        return el.strip()

    def handshake(self, channel: str = "vcan0") -> None:
        assert self.sock.recv(256) == b"< hi >"
        self.sock.sendall(f"< open {channel} >".encode())
        assert self.sock.recv(256) == b"< ok >"
        self.sock.sendall(b"< rawmode >")
        assert self.sock.recv(256) == b"< ok >"

    def closed_by_server(self, timeout_s: float = 5.0) -> bool:
        self.sock.settimeout(timeout_s)
        try:
            while True:
                chunk = self.sock.recv(65536)
                if not chunk:
                    return True
        except (ConnectionResetError, BrokenPipeError):
            return True
        except TimeoutError:
            return False

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def server() -> Iterator[BusServer]:
    with BusServer(port=0) as srv:
        yield srv


def test_handshake_replies_come_alone_and_empty_data_has_two_spaces(server: BusServer) -> None:
    c = RawClient(server.port)
    c.handshake()
    sender = _socketcand(server.port)
    try:
        sender.send(can.Message(arbitration_id=0x080, is_extended_id=False, data=b""))
        sender.send(can.Message(arbitration_id=0x181, is_extended_id=False, data=b"\x0a\xff"))
        sync = c.read_element().decode()
        assert sync.startswith("< frame 080 ") and sync.endswith("  >")
        ts = float(sync.split()[3])
        assert ts > 0
        pdo = c.read_element().decode()
        assert pdo.startswith("< frame 181 ") and pdo.endswith(" 0AFF >")
        c.sock.sendall(b"< echo >")
        assert c.read_element() == b"< echo >"
    finally:
        sender.shutdown()
        c.close()


def test_no_traffic_before_rawmode(server: BusServer) -> None:
    bcm = RawClient(server.port)
    assert bcm.sock.recv(256) == b"< hi >"
    bcm.sock.sendall(b"< open vcan0 >")
    assert bcm.sock.recv(256) == b"< ok >"
    a, b = _socketcand(server.port), _socketcand(server.port)
    try:
        a.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01"))
        assert _recv_n(b, 1) == [(0x101, False, b"\x01")]
        # a client that opened the bus but is not in rawmode may send, but receives nothing
        bcm.sock.sendall(b"< send 102 1 2 >")
        assert _recv_n(b, 1) == [(0x102, False, b"\x02")]
        bcm.sock.settimeout(0.3)
        with pytest.raises(TimeoutError):
            bcm.sock.recv(256)
    finally:
        a.shutdown()
        b.shutdown()
        bcm.close()


def test_wrong_channel_is_refused_with_a_clear_error(server: BusServer) -> None:
    with pytest.raises(can.CanError, match="this server serves 'vcan0'"):
        can.Bus(interface="socketcand", channel="can7", host="127.0.0.1", port=server.port)
    c = RawClient(server.port)
    assert c.sock.recv(256) == b"< hi >"
    c.sock.sendall(b"< rawmode >")  # before open
    assert c.read_element().startswith(b"< error ")
    c.close()


@pytest.mark.parametrize(
    "garbage",
    [
        b"hello world\n",
        b"\xff\xfe\x00<<<>>>",
        b"< frobnicate >",
        b"< send >",
        b"< send 12G 1 00 >",  # bad hex id
        b"< send 800 1 00 >",  # standard id above 0x7FF
        b"< send 123456789 1 00 >",  # id too long
        b"< send 123 9 0 0 0 0 0 0 0 0 0 >",  # DLC 9
        b"< send 123 2 00 >",  # DLC says 2, one byte given
        b"< send 123 1 zz >",  # bad hex byte
        b"< send 123 1 100 >",  # byte with 3 digits
        b"<>",
    ],
)
def test_garbage_is_ignored_and_disturbs_nobody(server: BusServer, garbage: bytes) -> None:
    bad = RawClient(server.port)
    bad.handshake()
    a, b = _socketcand(server.port), _socketcand(server.port)
    try:
        before = server.stats().bad_total
        bad.sock.sendall(garbage)
        bad.sock.sendall(b"< send 321 1 7 >")  # a good frame after the garbage still works
        assert _recv_n(b, 1) == [(0x321, False, b"\x07")]
        a.send(can.Message(arbitration_id=0x322, is_extended_id=False, data=b""))
        assert _recv_n(b, 1) == [(0x322, False, b"")]
        assert bad.read_element().startswith(b"< frame 322 ")  # and it still receives
        after = server.stats()
        has_element = b"<" in garbage and b">" in garbage
        assert after.bad_total > before or not has_element
        assert after.clients == 3
    finally:
        a.shutdown()
        b.shutdown()
        bad.close()


def test_overlong_element_gets_the_client_dropped(server: BusServer) -> None:
    bad = RawClient(server.port)
    bad.handshake()
    a, b = _socketcand(server.port), _socketcand(server.port)
    try:
        bad.sock.sendall(b"< send 123 8 " + b"0" * 5000)
        assert bad.closed_by_server()
        a.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=b"\x01"))
        assert _recv_n(b, 1) == [(0x10, False, b"\x01")]
        assert server.stats().clients_dropped == 1
    finally:
        a.shutdown()
        b.shutdown()
        bad.close()


def test_closing_mid_frame_is_harmless(server: BusServer) -> None:
    a, b = _socketcand(server.port), _socketcand(server.port)
    try:
        for _ in range(5):
            c = RawClient(server.port)
            c.handshake()
            c.sock.sendall(b"< send 123 8 01 02 0")
            c.close()
        probe = socket.create_connection(("127.0.0.1", server.port))  # connect and vanish
        probe.close()
        a.send(can.Message(arbitration_id=0x11, is_extended_id=False, data=b""))
        assert _recv_n(b, 1) == [(0x11, False, b"")]
        deadline = time.monotonic() + 5
        while server.stats().clients != 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.stats().clients == 2
    finally:
        a.shutdown()
        b.shutdown()


def test_a_client_that_stops_reading_is_dropped_without_stalling_the_bus() -> None:
    with BusServer(port=0, max_backlog_bytes=64 * 1024, sndbuf_bytes=16 * 1024) as srv:
        sleeper = RawClient(srv.port, rcvbuf=4096)
        sleeper.handshake()
        a, b = _socketcand(srv.port), _socketcand(srv.port)
        try:
            frames = expected_frames(0x600, 8000)
            got: list[Frame] = []
            for i, f in enumerate(frames):
                a.send(_msg(f))
                if i % 200 == 199:
                    got += _recv_n(b, 200)
            got += _recv_n(b, len(frames) - len(got))
            assert got == frames  # the reader lost nothing while the sleeper was dropped
            assert srv.stats().clients_dropped == 1
            assert sleeper.closed_by_server()
        finally:
            a.shutdown()
            b.shutdown()
            sleeper.close()


def test_server_binds_loopback_by_default_and_reports_busy_ports() -> None:
    with BusServer(port=0) as srv:
        assert srv.host == "127.0.0.1"
        with pytest.raises(BusError, match="pass --port"):
            BusServer(port=srv.port).start()


# ----------------------------------------------------------------- faults and statistics


def _run_with_drop(seed: int, n: int) -> list[Frame]:
    with BusServer(port=0, arbitration=UNLIMITED) as srv:
        a, b = _socketcand(srv.port), _socketcand(srv.port)
        try:
            srv.set_faults(drop_rate=0.3, seed=seed)
            for f in expected_frames(0x100, n):
                a.send(_msg(f))
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline:  # until the server has seen all n frames
                st = srv.stats()
                if st.frames_total + st.dropped_total == n:
                    break
                time.sleep(0.01)
            srv.set_faults()  # the end marker must arrive
            a.send(can.Message(arbitration_id=0x7FE, is_extended_id=False, data=b""))
            got: list[Frame] = []
            while True:
                m = b.recv(5)
                assert m is not None
                if m.arbitration_id == 0x7FE:
                    break
                got.append(_key(m))
            assert srv.stats().dropped_total == n - len(got)
            return got
        finally:
            a.shutdown()
            b.shutdown()


def test_drop_rate_is_seeded_and_reproducible() -> None:
    n = 400
    first = _run_with_drop(7, n)
    again = _run_with_drop(7, n)
    other = _run_with_drop(8, n)
    full = expected_frames(0x100, n)
    assert first == again
    assert first != other
    assert 0.5 * n < len(first) < 0.9 * n
    # what arrives is an in-order subsequence of what was sent
    it = iter(full)
    assert all(any(f == g for g in it) for f in first)


def _until_one_passes(a: can.BusABC, b: can.BusABC, cob: int, deadline_s: float = 30.0) -> int:
    """Send ``cob`` (its sequence number in the data) every 50 ms until one arrives; how
    many of them the silence took. A silence ends on the server's wall clock: waiting a
    fixed time past it fails whenever the host ran the server late, so this waits for the
    event. The bus keeps the order, so the frames before the first one to arrive were lost
    and every later one arrives."""
    sent = 0
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        a.send(can.Message(arbitration_id=cob, is_extended_id=False, data=bytes([sent])))
        sent += 1
        m = b.recv(0.05)
        if m is not None:
            assert m.arbitration_id == cob, hex(m.arbitration_id)
            first = m.data[0]
            rest = _recv_n(b, sent - 1 - first)
            assert [(f[0], f[2]) for f in rest] == [
                (cob, bytes([k])) for k in range(first + 1, sent)
            ]
            return first
    pytest.fail(f"no 0x{cob:X} frame passed within {deadline_s} s of the silence")


def test_silence_and_delay() -> None:
    with BusServer(port=0) as srv:
        a, b = _socketcand(srv.port), _socketcand(srv.port)
        try:
            srv.set_faults(silence_ms=400)
            a.send(can.Message(arbitration_id=0x20, is_extended_id=False, data=b""))
            assert b.recv(0.1) is None
            time.sleep(0.4)  # not an assertion: the frames below are sent until one passes
            lost_after = _until_one_passes(a, b, 0x21)  # 0x20 was lost in the silence
            assert srv.stats().dropped_total == 1 + lost_after
            srv.set_faults(delay_s=0.3)
            t0 = time.monotonic()
            for i in range(3):
                a.send(can.Message(arbitration_id=0x30 + i, is_extended_id=False, data=b""))
            assert [f[0] for f in _recv_n(b, 3)] == [0x30, 0x31, 0x32]
            assert time.monotonic() - t0 >= 0.3  # held back (a lower bound: load only adds)
            with pytest.raises(BusError):
                srv.set_faults(drop_rate=1.5)
        finally:
            a.shutdown()
            b.shutdown()


def test_a_silence_burst_begins_with_the_next_frame() -> None:
    """Requested while the bus is quiet for longer than the burst, it still hits the next
    frame, and lasts silence_ms from there."""
    with BusServer(port=0) as srv:
        a, b = _socketcand(srv.port), _socketcand(srv.port)
        try:
            srv.set_faults(silence_ms=100)
            time.sleep(0.3)  # not an assertion: longer than the burst, nothing sent
            a.send(can.Message(arbitration_id=0x40, is_extended_id=False, data=b""))
            a.send(can.Message(arbitration_id=0x41, is_extended_id=False, data=b""))
            lost_after = _until_one_passes(a, b, 0x42)  # neither 0x40 nor 0x41 arrives
            assert srv.stats().dropped_total == 2 + lost_after  # the burst began with 0x40
        finally:
            a.shutdown()
            b.shutdown()


def test_stats_count_frame_bits() -> None:
    with BusServer(port=0, bitrate=500_000) as srv:
        a, b = _socketcand(srv.port), _socketcand(srv.port)
        try:
            frames = expected_frames(0x100, 90)
            for f in frames:
                a.send(_msg(f))
            assert _recv_n(b, len(frames)) == frames
            st = srv.stats()
            worst = sum(frame_bits(len(f[2]), extended=f[1]) for f in frames)
            nominal = sum(frame_bits(len(f[2]), extended=f[1], worst_case=False) for f in frames)
            assert st.frames_total == 90
            assert st.bits_worst_total == worst and st.bits_nominal_total == nominal
            assert st.bits_per_s == pytest.approx(worst / st.interval_s)
            assert st.load_percent == pytest.approx(100 * st.bits_per_s / 500_000)
            assert srv.stats().frames_per_s == 0.0  # nothing since the previous call
            assert "frames/s" in st.line()
        finally:
            a.shutdown()
            b.shutdown()


def test_stop_disconnects_clients() -> None:
    srv = BusServer(port=0)
    srv.start()
    c = RawClient(srv.port)
    c.handshake()
    srv.stop()
    assert c.closed_by_server()
    assert not srv.running
    c.close()


# ----------------------------------------------------------------- protocol text, fuzzed


frames_st = st.one_of(
    st.tuples(st.integers(0, 0x7FF), st.just(False), st.binary(max_size=8)),
    st.tuples(st.integers(0, 0x1FFFFFFF), st.just(True), st.binary(max_size=8)),
)


@given(frames_st)
def test_python_can_send_text_parses_back(frame: Frame) -> None:
    text = convert_can_message_to_ascii_message(_msg(frame))
    assert text.startswith("<") and text.endswith(">")
    assert parse_send(text[1:-1].encode().split()) == frame


@given(frames_st, st.floats(0, 1e7, allow_nan=False))
def test_frame_text_parses_with_python_can(frame: Frame, ts: float) -> None:
    msg = convert_ascii_message_to_can_message(format_frame(*frame, ts).decode())
    assert msg is not None
    assert _key(msg) == frame
    assert msg.timestamp == pytest.approx(ts, abs=1e-6)


@settings(max_examples=300)
@given(st.lists(st.binary(max_size=12), max_size=12))
def test_parse_send_never_raises(tokens: list[bytes]) -> None:
    result = parse_send([b"send", *tokens])
    if result is not None:
        arb, ext, data = result
        assert len(data) <= 8 and arb <= (0x1FFFFFFF if ext else 0x7FF)


def test_local_bus_after_shutdown_refuses_to_send() -> None:
    with BusServer(port=0) as srv:
        bus = LocalBus(srv.attach_local("x"))
        assert srv.stats().local_ports == 1
        bus.shutdown()
        assert srv.stats().local_ports == 0
        with pytest.raises(can.CanOperationError, match="closed"):
            bus.send(can.Message(arbitration_id=1, is_extended_id=False, data=b""))
