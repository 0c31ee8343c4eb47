"""A bus that goes away reads as one line (drivers.link), python-can's own tools record the
simulator with wall-clock times, and ``seeker sim --port 0`` picks a free port.

Everything here runs the real commands in subprocesses, as a user types them."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from drivers.bus import open_bus, socketcand_spec
from drivers.link import LinkLost, link_failure, listen_alive, route_python_can_logs
from sim.bus_server import BusServer

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
SEEKER = [sys.executable, "-m", "tools.cli"]
TRIAL = ["trial", "--policy", "optimal", "--coin", "0.45", "--pace", "lockstep"]
CAN_LOGGER = [sys.executable, "-m", "can.logger", "-i", "socketcand", "-c", "vcan0"]


def _start_sim() -> tuple[subprocess.Popen[str], int]:
    """``seeker sim --port 0``; returns the process and the port its ready line names."""
    proc = subprocess.Popen(
        [*SEEKER, "sim", "--port", "0"],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    assert "listening on 127.0.0.1:" in line, line + (proc.stderr.read() if proc.stderr else "")
    port = int(line.split("127.0.0.1:")[1].split()[0])
    assert port > 0
    return proc, port


@pytest.fixture
def sim() -> Iterator[tuple[subprocess.Popen[str], int]]:
    proc, port = _start_sim()
    try:
        yield proc, port
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)


def test_sim_port_0_takes_a_free_port_and_serves_it(sim: tuple[subprocess.Popen[str], int]) -> None:
    _, port = sim
    bus = open_bus(socketcand_spec("127.0.0.1", port, "vcan0"))
    try:
        msg = bus.recv(5.0)  # the simulated nodes' heartbeats
        assert msg is not None and 0x700 < msg.arbitration_id <= 0x77F
    finally:
        bus.shutdown()


def test_sim_port_0_is_refused_for_a_foreign_bus(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import main

    assert main(["sim", "--port", "0", "-i", "virtual", "-c", "x"]) == 2
    err = capsys.readouterr().err
    assert "--port" in err and "not -i virtual" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_dump_exits_with_one_line_when_the_simulator_dies(sig: signal.Signals) -> None:
    sim, port = _start_sim()
    dump = subprocess.Popen(
        [*SEEKER, "dump", "--port", str(port)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert dump.stdout is not None
        first = dump.stdout.readline()  # a heartbeat: dump is reading the bus
        assert first.startswith("("), first
        sim.send_signal(sig)
        sim.communicate(timeout=20)
        _, err = dump.communicate(timeout=20)  # it notices, rather than spinning forever
    finally:
        for p in (dump, sim):
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=10)
    assert dump.returncode == 1
    lines = err.strip().splitlines()
    assert lines[0].startswith("# listening on socketcand vcan0@127.0.0.1:")
    assert len(lines) == 2, err
    head = f"seeker dump: connection to the socketcand server 127.0.0.1:{port} "
    assert lines[1].startswith(head)
    assert lines[1].split(f"{port} ")[1].split()[0] in ("closed", "reset")
    assert "Traceback" not in err


def test_trial_stop_reason_says_which_connection_failed() -> None:
    """The simulator is killed while a trial runs: the trial stops as bus_error, the reason
    names the connection, and no traceback from python-can reaches stderr."""
    sim, port = _start_sim()
    trial = subprocess.Popen(
        [*SEEKER, *TRIAL, "--port", str(port)],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    watcher = open_bus(socketcand_spec("127.0.0.1", port, "vcan0"))
    try:
        deadline = time.monotonic() + 60
        syncs = 0
        while syncs < 100 and time.monotonic() < deadline:  # the control loop is running
            msg = watcher.recv(1.0)
            if msg is not None and msg.arbitration_id == 0x080:
                syncs += 1
        if syncs < 100:
            trial.kill()
            pytest.fail(f"the trial never ran its cycle: {syncs} SYNCs; {trial.communicate()}")
        sim.kill()
        sim.communicate(timeout=20)
        out, err = trial.communicate(timeout=60)
    finally:
        watcher.shutdown()
        for p in (trial, sim):
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=10)
    assert trial.returncode == 1, out + err
    assert "bus_error" in out
    assert f"connection to the socketcand server 127.0.0.1:{port} " in out
    assert "Traceback" not in err and "Failed to receive" not in err
    assert len(err.strip().splitlines()) == 1, err  # the stop reason, once


def test_python_can_records_go_to_our_log_in_one_line(
    caplog: pytest.LogCaptureFixture, capfd: pytest.CaptureFixture[str]
) -> None:
    route_python_can_logs()
    caplog.set_level(logging.DEBUG, logger="drivers.link")
    caplog.set_level(logging.DEBUG, logger="can")  # whatever other tests set it to
    client_log = logging.getLogger("can.interfaces.socketcand.socketcand")
    client_log.error("Failed to receive: boom  Traceback (most recent call last):\n  File x\n")
    logging.getLogger("can.notifier").warning("something odd\nsecond line")
    assert "Traceback" not in capfd.readouterr().err
    ours = [r for r in caplog.records if r.name == "drivers.link"]
    assert [r.levelno for r in ours] == [logging.DEBUG, logging.WARNING]
    assert all("\n" not in r.getMessage() for r in ours)
    assert ours[1].getMessage().endswith("something odd")


def test_a_closed_server_raises_link_lost_instead_of_spinning() -> None:
    srv = BusServer(port=0)
    srv.start()
    bus = open_bus(socketcand_spec("127.0.0.1", srv.port, "vcan0"))
    try:
        srv.stop()
        t0 = time.process_time()
        with pytest.raises(LinkLost, match=f"127.0.0.1:{srv.port} (closed|reset)"):
            for _ in range(50):
                bus.recv(0.1)
        assert time.process_time() - t0 < 2.0  # no spinning through the timeouts
        assert link_failure(bus) is not None
        with pytest.raises(can.CanOperationError):
            bus.send(can.Message(arbitration_id=1, is_extended_id=False, data=b""))
    finally:
        bus.shutdown()


def test_can_logger_records_seeker_sim_with_todays_date(
    sim: tuple[subprocess.Popen[str], int], tmp_path: Path
) -> None:
    """python-can's own ``can.logger`` on ``seeker sim``: its ASC file is dated today (the
    wire carries wall-clock timestamps, as SocketCAN and socketcand do)."""
    _, port = sim
    out = tmp_path / "sim.asc"
    logger = subprocess.Popen(
        [*CAN_LOGGER, "-f", str(out), "--bus-kwargs", "host=127.0.0.1", f"port={port}"],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and (
            not out.exists() or "Rx" not in out.read_text(errors="replace")
        ):
            time.sleep(0.2)
        time.sleep(1.5)  # not an assertion: a few heartbeats more
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=20)
    finally:
        if logger.poll() is None:
            logger.kill()
            logger.communicate(timeout=10)
    text = out.read_text()
    begin = next(line for line in text.splitlines() if line.startswith("Begin Triggerblock"))
    today = time.localtime()
    assert time.strftime("%b %d", today) in begin and str(today.tm_year) in begin, begin
    assert " Rx " in text or "Rx" in text


def _established_to(port: int) -> bool:
    """Whether some TCP connection to 127.0.0.1:port is established (/proc/net/tcp)."""
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            lines = Path(table).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            remote, state = fields[2], fields[3]
            if state == "01" and int(remote.rsplit(":", 1)[1], 16) == port:
                return True
    return False


def test_probe_exits_with_one_line_when_the_simulator_dies() -> None:
    sim, port = _start_sim()
    probe = subprocess.Popen(
        # a listening window longer than the wait below: the probe must end it when its
        # link fails, not when the window is over
        [*SEEKER, "probe", "--port", str(port), "--listen", "60"],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        # connected (an established TCP connection to the simulator's port: a fixed 3 s was
        # not always enough on a loaded machine, and the probe then found no server), then
        # a second for its handshake; a probe that finished meanwhile fails below
        deadline = time.monotonic() + 60
        while not _established_to(port) and probe.poll() is None:
            assert time.monotonic() < deadline, "the probe never connected"
            time.sleep(0.05)
        time.sleep(1.0)  # not an assertion: the handshake and the listening start
        sim.kill()
        sim.communicate(timeout=20)
        out, err = probe.communicate(timeout=45)
    finally:
        for p in (probe, sim):
            if p.poll() is None:
                p.kill()
                p.communicate(timeout=10)
    # like every bus failure of probe: one line, exit 2 (drivers.probe raises BusError)
    assert probe.returncode == 2, out + err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    head = "seeker probe: error: the bus failed during the probe: connection to the socketcand "
    assert lines[0].startswith(f"{head}server 127.0.0.1:{port} "), err
    assert lines[0].rsplit(" ", 1)[-1] in ("closed", "reset"), err


def test_sim_on_a_bus_that_dies_exits() -> None:
    """`seeker sim` joined to a `seeker bus` notices when that bus goes away and exits 1."""
    bus = subprocess.Popen(
        [*SEEKER, "bus", "--port", "0", "--stats-interval", "0"],
        cwd=ROOT,
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    sim: subprocess.Popen[str] | None = None
    try:
        assert bus.stdout is not None
        port = int(bus.stdout.readline().split("127.0.0.1:")[1].split()[0])
        sim = subprocess.Popen(
            [*SEEKER, "sim", "-i", "socketcand", "--host", "127.0.0.1", "--port", str(port)],
            cwd=ROOT,
            env=ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert sim.stdout is not None
        assert "attached to socketcand" in sim.stdout.readline()
        bus.kill()
        bus.communicate(timeout=20)
        _, err = sim.communicate(timeout=30)
    finally:
        for p in (sim, bus):
            if p is not None and p.poll() is None:
                p.kill()
                p.communicate(timeout=10)
    assert sim.returncode == 1, err
    assert f"seeker sim: connection to the socketcand server 127.0.0.1:{port} " in err
    assert "Traceback" not in err


def test_a_listening_window_ends_when_its_link_fails() -> None:
    """listen_alive: the whole window on a healthy link, LinkLost with the link's text once
    another thread records the failure (what a notifier does when the server goes away)."""
    import threading

    class Link:
        link_failure: str | None = None

    link = Link()
    listen_alive(link, 0.01)  # healthy: returns after the window
    failed = threading.Event()

    def fail() -> None:
        failed.wait(60)
        link.link_failure = "connection to the socketcand server 127.0.0.1:1 closed"

    t = threading.Thread(target=fail)
    t.start()
    failed.set()
    with pytest.raises(LinkLost, match=r"127\.0\.0\.1:1 closed"):
        listen_alive(link, 600.0)  # a window the test could never wait out
    t.join()
