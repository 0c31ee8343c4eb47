"""python-can's own multi-process bus, udp_multicast, end to end (issue 24).

It is the one bus here not written by us, and it hands every sender its own frames back,
marked ``is_rx=True``. Each test uses a multicast group and port of its own (loopback).

- a lockstep trial on udp_multicast (`seeker sim -i udp_multicast`) gives the result of the
  same trial on the twin and on the socketcand wire, field for field, for each policy;
- `seeker sim -i udp_multicast` serves `seeker trial`, `seeker probe` (and ``--write``) and
  `seeker dump` as the README prints them;
- a real foreign SYNC producer (another process on the group) still stops the trial as
  ``foreign_producer``: recognising one's own echoes must not blind the detector;
- python-can's own ``python -m can.logger -i udp_multicast`` records a trial.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from collections import Counter
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import can
import pytest
from cli_procs import ROOT, ready_line, running, seeker, stop, udp_group
from test_twin_equivalence import _frames, lockstep_held

from control.bringup import SHUTDOWN_SYNCS
from control.coins import CoinOnPath
from control.loop import Pacing
from drivers.bus import BusSpec
from drivers.config import SeekerConfig
from tools.trial.runner import TrialRequest, TrialResult, run_trial

pytestmark = pytest.mark.slow

#: as tests/test_twin_equivalence.py: the wire's lockstep needs 100 ms for the second drive
CFG = replace(
    SeekerConfig(), control=replace(SeekerConfig().control, lockstep_partial_timeout_ms=100.0)
)
#: the fields the issue compares
FIELDS = (
    "found",
    "detect_time_s",
    "total_time_s",
    "final_error_m",
    "coin_estimate_m",
    "cycles",
    "stop_reason",
    "stop_message",
)


def _fields(r: TrialResult) -> dict[str, object]:
    d = r.to_json_dict()
    return {k: d[k] for k in FIELDS}


def _udp_args(group: str, port: int) -> list[str]:
    return ["-i", "udp_multicast", "-c", group, "--bus-kwargs", f"port={port}"]


#: the EMCY of a simulated drive that heard no SYNC or RPDO for comm_timeout_ms of wall clock
COMM_LOST = "error code 0x8130"


def _held(req: TrialRequest, path: Path) -> TrialResult:
    """The trial, run again (at most twice) when the loaded host broke the lockstep of a
    simulator process: a cycle without both motion TPDOs (tests/test_twin_equivalence.py:
    lockstep_held), or a drive that the host did not let hear the controller for its
    wall-clock communication timeout (EMCY 0x8130)."""
    req = replace(req, out_path=str(path))
    for _ in range(3):
        result = run_trial(req)
        if lockstep_held(_frames(path)) and COMM_LOST not in result.stop_message:
            break
        print(f"the host broke the lockstep ({result.stop_message}); running it again")
    return result


@pytest.mark.parametrize(
    ("policy", "coin_s_m", "seed"),
    [("optimal", 0.31, 1), ("bang-bang", 0.12, 2), ("certainty-equivalence", 0.43, 3)],
)
def test_udp_multicast_equals_the_wire_and_the_twin(
    policy: str, coin_s_m: float, seed: int, tmp_path: Path
) -> None:
    """The same lockstep trial with the simulator in-process (twin), as a `seeker sim`
    subprocess on socketcand (wire) and as a `seeker sim -i udp_multicast` subprocess."""
    req = TrialRequest(policy, CoinOnPath(coin_s_m), pace=Pacing.LOCKSTEP, config=CFG, seed=seed)
    twin = run_trial(replace(req, twin=True))
    wire = _held(req, tmp_path / "wire.mcap")
    group, port = udp_group()
    with running("sim", *_udp_args(group, port), "--seed", str(seed), ready="attached to"):
        spec = BusSpec("udp_multicast", group, {"port": port})
        udp = _held(replace(req, bus=spec), tmp_path / "udp.mcap")
    assert twin.found and twin.stop_reason.completed, twin.stop_message
    assert _fields(udp) == _fields(twin)
    assert _fields(wire) == _fields(twin)


@pytest.fixture(scope="module")
def udp_sim() -> Iterator[list[str]]:
    """`seeker sim -i udp_multicast -c GROUP --bus-kwargs port=PORT`; yields the bus options."""
    group, port = udp_group()
    args = _udp_args(group, port)
    with running("sim", *args, ready="attached to"):
        yield args


def _run(*args: str) -> tuple[int, str, str]:
    proc = seeker(*args)
    try:
        out, err = proc.communicate(timeout=100)
    finally:
        stop(proc)
    return proc.returncode, out, err


def test_trial_probe_and_dump_on_udp_multicast(udp_sim: list[str]) -> None:
    rc, out, err = _run("trial", *udp_sim, "--coin", "0.3", "--json")
    assert rc == 0, err
    result = json.loads(out)
    assert result["stop_reason"] == "completed_found", result["stop_message"]
    assert result["final_error_m"] < CFG.control.found_tolerance_m
    for write in ((), ("--write",)):
        rc, out, err = _run("probe", *udp_sim, *write)
        assert rc == 0, out + err
        assert "OK: the bus matches the configuration" in out
    rc, out, err = _run("dump", *udp_sim, "--count", "3")
    assert rc == 0, err
    assert len(out.splitlines()) == 3 and all("HEARTBEAT" in line for line in out.splitlines())


#: another process on the group: once 100 torque RPDOs say a trial's loop runs (bring-up
#: sends one), it sends SYNC every millisecond (for at most 20 s)
ROGUE = textwrap.dedent(
    """
    import sys, time
    import can
    bus = can.Bus(interface="udp_multicast", channel=sys.argv[1], port=int(sys.argv[2]))
    print("ready", flush=True)
    seen = 0
    while seen < 100 and (msg := bus.recv(30.0)) is not None:
        seen += msg.arbitration_id == 0x201
    sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
    end = time.monotonic() + 20.0
    while time.monotonic() < end:
        bus.send(sync)
        time.sleep(0.001)
    """
)


def test_a_foreign_sync_process_on_udp_multicast_stops_the_trial(udp_sim: list[str]) -> None:
    group, port = udp_sim[3], int(udp_sim[5].split("=")[1])
    rogue = subprocess.Popen(
        [sys.executable, "-c", ROGUE, group, str(port)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        ready_line(rogue, "ready")
        rc, out, err = _run("trial", *udp_sim, "--coin", "0.3", "--json")
    finally:
        stop(rogue)
    assert rc == 1, err
    result = json.loads(out)
    assert result["stop_reason"] == "foreign_producer"
    assert result["stop_message"].startswith("another node sends SYNC (0x080) on this bus: ")
    # it stopped from inside its loop (no tracking error is asserted: every foreign SYNC also
    # steps the simulated physics one period, so the arm runs at twice the controller's rate
    # while it brakes, an artefact of physics stepped per SYNC)
    assert result["cycles"] > 100


def test_python_can_logger_records_a_trial_on_udp_multicast(
    udp_sim: list[str], tmp_path: Path
) -> None:
    log = tmp_path / "trial.log"
    logger = subprocess.Popen(
        [sys.executable, "-u", "-m", "can.logger", *udp_sim, "-f", str(log)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    try:
        ready_line(logger, "Connected to UdpMulticastBus")
        rc, out, err = _run("trial", *udp_sim, "--coin", "0.2", "--json")
    finally:
        stop(logger)  # SIGINT: can.logger closes its file
    assert rc == 0, err
    result = json.loads(out)
    counts = Counter(m.arbitration_id for m in can.LogReader(str(log)))
    # every cycle sends a SYNC and both torque RPDOs and receives both motion TPDOs; the
    # shutdown's braking SYNCs come on top. udp_multicast does not promise delivery: the
    # logger's socket buffer (net.core.rmem_default, 208 KiB here: ~270 datagrams) holds
    # about 30 ms of a lockstep trial's ~10 000 frames/s, and a datagram that came while this
    # loaded machine did not run the logger is gone (a third was, once, in a full -n 2 run;
    # all were there in most runs). What must hold: no frame the trial did not send, and
    # every kind of its frames recorded
    n = result["cycles"]
    assert n // 4 <= counts[0x080] <= n + SHUTDOWN_SYNCS, (n, sorted(counts.items()))
    for cob in (0x181, 0x182, 0x201, 0x202):
        assert counts[cob] >= n // 4, (hex(cob), n, sorted(counts.items()))
    assert counts[0x67D] > 0 and counts[0x000] > 0  # staging over SDO, NMT of bring-up
