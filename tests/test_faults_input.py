"""Bad input (issue 8): hostile socketcand sessions, malformed CANopen frames during a trial,
invalid configuration files and CLI values, corrupt MCAP files.

Whatever comes in, nothing crashes and nothing is lost: the bus server keeps serving its
well-behaved clients in order, a trial with garbage on its bus completes and counts the bad
frames, and every command refuses bad input with exit code 2 and one message that names the
value and the fix, never a traceback.
"""

from __future__ import annotations

import shutil
import socket
import struct
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_faults_matrix import (
    CFG,
    Injector,
    SimProcess,
    TriggerSink,
    assert_disabled,
    mcap_fault,
    rx_times_ns,
)

from control.coins import CoinOnPath
from control.safety import StopReason
from sim.bus_server import BusServer
from tools.cli import main as cli_main
from tools.recording.mcap_read import McapReadError, read_mcap
from tools.trial.runner import TrialRequest, run_trial

# --------------------------------------------------------------------------- the bus server

#: ids only the well-behaved clients use (the fuzzer's frames are filtered out by id)
GOOD_IDS = range(0x7E0, 0x7F0)


def _good_bus(port: int) -> can.BusABC:
    bus = can.Bus(
        interface="socketcand", channel="vcan0", host="127.0.0.1", port=port, tcp_tune=True
    )
    bus.set_filters([{"can_id": 0x7E0, "can_mask": 0x7F0, "extended": False}])
    return bus


@pytest.fixture(scope="module")
def server() -> Iterator[BusServer]:
    with BusServer(port=0) as srv:
        yield srv


@pytest.fixture(scope="module")
def good_pair(server: BusServer) -> Iterator[tuple[can.BusABC, can.BusABC]]:
    a, b = _good_bus(server.port), _good_bus(server.port)
    try:
        yield a, b
    finally:
        a.shutdown()
        b.shutdown()


def _exchange(a: can.BusABC, b: can.BusABC, tag: int, n: int = 12) -> None:
    """a sends n frames (every DLC), b must receive exactly those, in order, and then nothing."""
    sent: list[tuple[int, bytes]] = []
    for i in range(n):
        data = bytes((tag + i + k) & 0xFF for k in range(i % 9))
        sent.append((GOOD_IDS[i % len(GOOD_IDS)], data))
        a.send(can.Message(arbitration_id=sent[-1][0], data=data, is_extended_id=False))
    got: list[tuple[int, bytes]] = []
    deadline = time.monotonic() + 10.0
    while len(got) < n and time.monotonic() < deadline:
        m = b.recv(0.2)
        if m is not None:
            got.append((m.arbitration_id, bytes(m.data)))
    assert got == sent
    assert b.recv(0.0) is None


_TOKEN = st.one_of(
    st.sampled_from(
        [b"send", b"open", b"rawmode", b"bcmmode", b"echo", b"frame", b"vcan0", b"error", b"hi"]
    ),
    st.integers(0, 0x1FFFFFFF).map(lambda v: f"{v:x}".encode()),
    st.binary(min_size=1, max_size=12).map(lambda b: b.replace(b">", b"").replace(b"<", b"")),
)
_ELEMENT = st.one_of(
    st.lists(_TOKEN, max_size=12).map(lambda ts: b"< " + b" ".join(ts) + b" >"),
    st.builds(
        lambda i, d, bs: f"< send {i} {d} {' '.join(bs)} >".encode(),
        st.one_of(
            st.integers(0, 0xFFF).map(lambda v: f"{v ^ 0x100 if v in GOOD_IDS else v:03x}"),
            st.integers(0, 0xFFFFFFFF).map(lambda v: f"{v:08x}"),
            st.text("0123456789abcdefgxyz-+_ ", max_size=9),
        ),
        st.one_of(st.integers(0, 16).map(str), st.text("0123456789abcdef-", max_size=3)),
        st.lists(st.text("0123456789abcdefxyz", min_size=0, max_size=3), max_size=10),
    ),
    st.binary(max_size=300),
)
_SESSION = st.tuples(
    st.sampled_from(["none", "open", "rawmode", "wrong-channel"]),
    st.lists(_ELEMENT, max_size=20),
    st.integers(1, 64),  # write chunk size (elements split across TCP segments)
    st.booleans(),  # close abruptly (RST) instead of leaving cleanly
)


def _hostile_session(port: int, session: tuple[str, list[bytes], int, bool]) -> None:
    start, elements, chunk, reset = session
    s = socket.create_connection(("127.0.0.1", port), timeout=5.0)
    try:
        assert s.recv(256) == b"< hi >"
        if start != "none":
            s.sendall(b"< open can9 >" if start == "wrong-channel" else b"< open vcan0 >")
            s.recv(256)
        if start == "rawmode":
            s.sendall(b"< rawmode >")
            s.recv(256)
        blob = b"".join(elements)
        for i in range(0, len(blob), chunk):
            try:
                s.sendall(blob[i : i + chunk])
            except OSError:  # dropped by the server (overlong element): allowed
                break
    finally:
        if reset:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        s.close()


@settings(
    max_examples=120,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(session=_SESSION)
def test_fuzzed_sessions_never_disturb_a_well_behaved_pair(
    server: BusServer, good_pair: tuple[can.BusABC, can.BusABC], session: tuple
) -> None:
    a, b = good_pair
    _hostile_session(server.port, session)
    _exchange(a, b, tag=len(session[1]))
    _exchange(b, a, tag=session[2])
    assert server.running


def test_hostile_clients_in_parallel_with_traffic(
    server: BusServer, good_pair: tuple[can.BusABC, can.BusABC]
) -> None:
    """Eight hostile clients hammer the server (garbage, overlong elements, connect-and-vanish,
    slow partial elements) while the good pair exchanges 600 frames: none lost or reordered."""
    a, b = good_pair
    stop = threading.Event()
    errors: list[BaseException] = []

    def hammer(k: int) -> None:
        patterns = [
            b"\xff\x00<<<< >>>> < send 7e0 8 >",
            b"< send 123 8 " + b"0" * 400,  # overlong: the server drops this client
            b"< send 1FFFFFFFF 1 00 > < send 7e1 1 zz > < open vcan0 > < rawmode >",
            b"<" * 100,
        ]
        try:
            while not stop.is_set():
                with socket.create_connection(("127.0.0.1", server.port), timeout=5.0) as s:
                    s.recv(256)
                    if k % 2:
                        s.sendall(b"< open vcan0 >")
                        s.recv(256)
                    for byte in patterns[k % len(patterns)][: 40 if k == 3 else None]:
                        s.send(bytes((byte,)))  # one byte per segment: a slow client
                        if stop.is_set():
                            break
        except OSError:
            pass  # being dropped is the expected answer to some patterns
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=hammer, args=(k,), daemon=True) for k in range(8)]
    for t in threads:
        t.start()
    try:
        for round_ in range(50):
            _exchange(a, b, tag=round_)
            _exchange(b, a, tag=round_ + 100)
    finally:
        stop.set()
        for t in threads:
            t.join(10.0)
    assert not errors
    stats = server.stats()
    assert server.running and stats.bad_total > 0 and stats.clients_dropped > 0


# --------------------------------------------------------------------------- a trial's bus


@pytest.fixture(scope="module")
def sim() -> Iterator[SimProcess]:
    s = SimProcess()
    try:
        yield s
    finally:
        assert s.alive()
        assert s.stop() == 0


@pytest.fixture(scope="module")
def injector(sim: SimProcess) -> Iterator[Injector]:
    inj = Injector(sim.spec)
    try:
        yield inj
    finally:
        inj.close()


#: wrong-length frames on ids the controller decodes: (COB-ID, data)
BAD_LENGTH = [
    (0x181, b"\x01\x02\x03"),  # motion TPDO, 8 bytes expected
    (0x282, b"\x37"),  # status TPDO, 4 expected
    (0x183, b"\x01\x00"),  # sensor TPDO, 5 expected
    (0x703, b"\x05\x05"),  # heartbeat, 1 expected
    (0x082, b"\x00\x10\x01"),  # EMCY, 8 expected
]
#: frames nobody in the stack uses: (COB-ID, extended, data)
UNKNOWN = [(0x555, False, b"\xde\xad"), (0x1ABCDEF, True, b"\x01"), (0x7E5, False, b"")]
REPEAT = 20


def _spray(inj: Injector, frames: list[tuple[int, bool, bytes]]) -> None:
    for _ in range(REPEAT):
        for cob, ext, data in frames:
            inj.bus.send(can.Message(arbitration_id=cob, is_extended_id=ext, data=data))


def test_malformed_canopen_frames_during_a_trial_are_counted(
    sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    injector.clear()
    out = tmp_path / "garbage.mcap"
    frames = [(c, False, d) for c, d in BAD_LENGTH] + UNKNOWN
    sink = TriggerSink(0.1, lambda: _spray(injector, frames))
    result = run_trial(
        TrialRequest("bang-bang", CoinOnPath(0.3), bus=sim.spec, out_path=str(out)), sink=sink
    )
    sink.join()
    assert result.stop_reason is StopReason.COMPLETED_FOUND, result.stop_message
    assert result.exit_code == 0
    assert result.final_error_m is not None and result.final_error_m < 0.005
    assert result.outcome is not None
    assert result.outcome.bad_frames == REPEAT * len(BAD_LENGTH)
    c = mcap_fault(out, StopReason.COMPLETED_FOUND)
    assert len(rx_times_ns(c, 0x555)) == REPEAT  # every raw frame is in the file
    assert_disabled(injector)


def test_wrong_length_rpdo_makes_the_drive_object_and_the_trial_stop(
    sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    """A torque RPDO of the wrong length, sent by another client: the drive ignores it and
    sends EMCY 0x8210 (CiA 301 PDO length error). The controller sees the frame first, on a
    COB-ID it produces itself, and stops on that (issue 19: a foreign producer, exit 1); the
    drive's EMCY follows and is in the MCAP."""
    injector.clear()
    out = tmp_path / "rpdo.mcap"
    sink = TriggerSink(
        0.2,
        lambda: injector.bus.send(
            can.Message(arbitration_id=0x202, data=b"\x01\x02\x03", is_extended_id=False)
        ),
    )
    result = run_trial(
        TrialRequest("bang-bang", CoinOnPath(0.3), bus=sim.spec, out_path=str(out)), sink=sink
    )
    sink.join()
    assert result.stop_reason is StopReason.FOREIGN_PRODUCER, result.stop_message
    assert result.exit_code == 1
    assert "another node sends the elbow's torque RPDO (0x202) on this bus" in result.stop_message
    c = mcap_fault(out, StopReason.FOREIGN_PRODUCER)
    emcy = [m.data for m in c.topic("/can/raw") if m.data["id"] == 0x082]
    assert any(f["direction"] == "rx" and f["data"].startswith("1082") for f in emcy), emcy
    assert_disabled(injector)


# --------------------------------------------------------------------------- CLI and files


def _cli(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    try:
        code = cli_main(argv)
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    err = capsys.readouterr().err
    return code, err


BAD_TOML = {
    "missing.toml": None,  # no such file
    "syntax.toml": "[bus\nbitrate = 1",
    "section.toml": "[warp]\nspeed = 9\n",
    "key.toml": "[control]\nkp = 1.0\n",
    "type.toml": '[bus]\nbitrate = "fast"\n',
    "range.toml": "[bus]\nbitrate = 123\n",
    "node.toml": "[nodes.shoulder]\nnode_id = 200\n",
    "duplicate.toml": "[sensor]\nnode_id = 1\n",
    "path.toml": "[path]\nsearch_length_m = 5.0\n",
    "period.toml": "[control]\nperiod_ns = 5\n",
}
#: what the message must name for each file
BAD_TOML_NAMES = {
    "missing.toml": "missing.toml",
    "syntax.toml": "not valid TOML",
    "section.toml": "warp",
    "key.toml": "control.kp",
    "type.toml": "bus.bitrate",
    "range.toml": "bus.bitrate",
    "node.toml": "nodes.shoulder",
    "duplicate.toml": "sensor.node_id",
    "path.toml": "path.search_length_m",
    "period.toml": "control.period_ns",
}
CONFIG_COMMANDS = [
    ["trial", "--policy", "optimal", "--coin", "0.3"],
    ["sim"],
    ["bus", "--port", "0"],
    ["dump"],
    ["probe"],
    ["campaign", "--out", "{tmp}/campaign"],
]


@pytest.mark.parametrize("name", sorted(BAD_TOML))
@pytest.mark.parametrize("command", CONFIG_COMMANDS, ids=lambda c: c[0])
def test_invalid_configuration_files_exit_2_naming_the_key(
    name: str, command: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / name
    if BAD_TOML[name] is not None:
        path.write_text(BAD_TOML[name] or "")
    argv = [a.replace("{tmp}", str(tmp_path)) for a in command] + ["--config", str(path)]
    code, err = _cli(argv, capsys)
    assert code == 2, err
    assert BAD_TOML_NAMES[name] in err, err
    assert "Traceback" not in err
    assert len([ln for ln in err.splitlines() if "error" in ln]) == 1, err


BAD_VALUES = [
    (["trial", "--policy", "optimal", "--coin", "nan"], "--coin"),
    (["trial", "--policy", "optimal", "--coin", "abc"], "abc"),
    (["trial", "--policy", "optimal", "--coin", "0.7"], "0.7"),
    (["trial", "--policy", "optimal", "--coin", "-0.1"], "-0.1"),
    (["trial", "--policy", "sideways", "--coin", "0.3"], "sideways"),
    (["trial", "--policy", "optimal", "--coin", "0.3", "--pace", "warp"], "warp"),
    (["trial", "--policy", "optimal", "--coin", "0.3", "--out", "x.txt"], "x.txt"),
    (["trial", "--policy", "optimal", "--coin", "0.3", "--port", "70000"], "70000"),
    (["trial", "--policy", "optimal", "--coin", "0.3", "--bus-kwargs", "{oops"], "--bus-kwargs"),
    (["trial", "--policy", "optimal", "--coin", "0.3", "-i", "nosuchbus"], "nosuchbus"),
    (["trial", "--policy", "optimal", "--coin", "0.3", "--bitrate", "-5"], "-5"),
    (["sim", "--mass-scale", "-1"], "-1"),
    (["sim", "--mass-scale", "0"], "--mass-scale"),
    (["sim", "--friction-scale", "nan"], "nan"),
    (["sim", "--port", "99999"], "99999"),
    (["bus", "--port", "-3"], "-3"),
    (["bus", "--drop-rate", "1.5"], "1.5"),
    (["plan", "--accel", "-2"], "-2"),
    (["plan", "--length", "0"], "--length"),
    (["plan", "--density", "/nonexistent/d.csv"], "/nonexistent/d.csv"),
    (["campaign", "--out", "{tmp}/c", "--targets", "0"], "--targets"),
    (["campaign", "--out", "{tmp}/c", "--policies", "optimal,nope"], "nope"),
    (["campaign", "--out", "{tmp}/c", "--workers", "0"], "--workers"),
    (["report", "{tmp}/nowhere"], "nowhere"),
    (["bench", "--out", "{tmp}/no/such/dir/B.md"], "no/such/dir"),
    (["bench", "--out", "{tmp}/B.txt"], "B.txt"),
    (["bench", "--only", "planner,warp", "--out", "{tmp}/B.md"], "planner,warp"),
]


@pytest.mark.parametrize(("argv", "needle"), BAD_VALUES, ids=[" ".join(a) for a, _ in BAD_VALUES])
def test_invalid_cli_values_exit_2_naming_the_value(
    argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    code, err = _cli(argv, capsys)
    assert code == 2, err
    assert needle.replace("{tmp}", str(tmp_path)) in err, err
    assert "Traceback" not in err


# --------------------------------------------------------------------------- MCAP files


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from test_log_campaign import CFG as CAMPAIGN_CFG
    from test_log_campaign import POLICIES, fake_trial

    from tools.campaign.run import run_campaign
    from tools.campaign.spec import plan_campaign

    out = tmp_path_factory.mktemp("faults_campaign")
    run_campaign(
        plan_campaign(POLICIES, 5, 1, 3, True, CAMPAIGN_CFG),
        out,
        cfg=CAMPAIGN_CFG,
        workers=1,
        run_fn=fake_trial,
        progress=False,
    )
    return out


def _damage(kind: str, data: bytes) -> bytes:
    n = len(data)
    if kind == "empty":
        return b""
    if kind == "garbage":
        return bytes((i * 37) & 0xFF for i in range(4096))
    if kind == "magic":
        return b"\x00" * 8 + data[8:]
    if kind.startswith("cut"):
        return data[: n * int(kind[3:]) // 100]
    if kind.startswith("flip"):
        at = n * int(kind[4:]) // 100
        return data[:at] + bytes(b ^ 0xFF for b in data[at : at + 64]) + data[at + 64 :]
    raise AssertionError(kind)


DAMAGE = ["empty", "garbage", "magic", "cut5", "cut50", "cut95", "flip20", "flip60"]


@pytest.mark.parametrize("kind", DAMAGE)
def test_report_on_a_damaged_mcap_exits_2_naming_the_file(
    kind: str, campaign: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    copy = tmp_path / "c"
    shutil.copytree(campaign, copy)
    victim = copy / "optimal" / "t002_r00.mcap"
    assert victim.is_file()
    victim.write_bytes(_damage(kind, victim.read_bytes()))
    code, err = _cli(["report", str(copy), "--target", "2"], capsys)
    assert code == 2, err
    assert "t002_r00.mcap" in err
    assert "Traceback" not in err


def test_report_given_an_mcap_file_instead_of_a_directory(
    campaign: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A trial's MCAP file is a report of its own (issue 13 item 8), not an error."""
    f = campaign / "optimal" / "t002_r00.mcap"
    code, err = _cli(["report", str(f)], capsys)
    assert code == 0, err
    assert "Traceback" not in err and (f.parent / "t002_r00_report" / "speed.png").is_file()


@pytest.mark.parametrize("percent", [10, 30, 50, 70, 90, 99])
def test_a_truncated_recording_loses_nothing_before_the_cut(campaign: Path, percent: int) -> None:
    """Recover mode returns exactly the messages of the intact file that precede the cut."""
    f = campaign / "optimal" / "t002_r00.mcap"
    full = read_mcap(f)
    data = f.read_bytes()
    cut = f.with_name(f"cut{percent}.mcap")
    cut.write_bytes(data[: len(data) * percent // 100])
    try:
        with pytest.raises(McapReadError, match=r"truncated or corrupt|summary"):
            read_mcap(cut)
        part = read_mcap(cut, recover=True)
    finally:
        cut.unlink()
    assert not part.complete
    n = len(part.messages)
    assert [m.data for m in part.messages] == [m.data for m in full.messages[:n]]
    # small chunks: at most a couple of chunks' worth is lost at the cut
    assert n >= len(full.messages) * percent / 100 - 600


def test_real_trial_file_read_back_after_truncation(
    sim: SimProcess, injector: Injector, tmp_path: Path
) -> None:
    """The file of a real trial, cut like a SIGKILL would, still names the trial and holds
    every CAN frame up to the cut, in order."""
    injector.clear()
    out = tmp_path / "real.mcap"
    result = run_trial(TrialRequest("optimal", CoinOnPath(0.25), bus=sim.spec, out_path=str(out)))
    assert result.stop_reason is StopReason.COMPLETED_FOUND
    full = read_mcap(out)
    data = out.read_bytes()
    out.write_bytes(data[: len(data) // 2])
    part = read_mcap(out, recover=True)
    assert part.trial_meta()["policy"] == "optimal"
    frames = [m.data for m in part.topic("/can/raw")]
    assert frames and frames == [m.data for m in full.topic("/can/raw")][: len(frames)]
    assert CFG.control.sync_cob_id in {f["id"] for f in frames}


def test_bench_rewrites_only_its_own_section(tmp_path: Path) -> None:
    from tools.cli.bench import SECTION_TITLE, Row, rewrite, table

    md = tmp_path / "BENCHMARKS.md"
    md.write_text("# Benchmarks\n\nIntro.\n\n## Bus\n\nbus figures\n\n## Planner\n\nplanner\n")
    for value in (1.0, 2.5):
        text = f"{SECTION_TITLE}\n\n" + table([Row("x", "figure", value, "µs", "ratio")]) + "\n"
        rewrite(md, text)
    out = md.read_text()
    assert out.count(SECTION_TITLE) == 1
    assert "| x | figure | 2.5 | µs | ratio |  |" in out and "| 1 |" not in out
    assert out.index("Intro.") < out.index(SECTION_TITLE) < out.index("## Bus")
    assert "## Bus\n\nbus figures\n\n## Planner\n\nplanner\n" in out
