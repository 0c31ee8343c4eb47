"""A second master never gets in (issue 24): two `seeker trial` against one `seeker sim`.

The second trial starts 0.1, 0.3, 0.7, 1.0 or 2.0 s after the first. Those offsets only
spread the cases (both inside each other's listening window, the second while the first
brings the drives up, while it runs, after it ended); no assertion depends on them. What is
asserted is what must hold at any offset, from the two outcomes and from the frames a third,
passive client saw on the bus in the bus's own order:

- never a tracking error; each trial completes, stops as ``foreign_producer``, or refuses in
  one line (exit 2) naming another master, before its first frame ("nothing was sent") or
  at its next one ("sends nothing more");
- never both drive: while a drive is enabled (from controlword *enable operation* until the
  next other controlword on its RPDO), nobody sends NMT commands or SDO requests to a drive
  or the sensor: nobody else's bring-up reaches drives someone drives.
"""

from __future__ import annotations

import json
import subprocess
import threading
from collections.abc import Iterator

import can
import pytest
from cli_procs import running, seeker, stop

from drivers.bus import open_bus, socketcand_spec
from drivers.config import SeekerConfig

pytestmark = pytest.mark.slow

CFG = SeekerConfig()
#: controlword RPDO COB-ID -> drive node id, and the drives' SDO request COB-IDs -> node id
CONTROL = {d.rpdo_control.cob_id: d.node_id for d in CFG.drives if d.rpdo_control}
DRIVE_SDO = {0x600 + d.node_id: d.node_id for d in CFG.drives}
#: SDO requests to the drives and the sensor
SDO_REQUESTS = set(DRIVE_SDO) | {0x600 + CFG.sensor.node_id}
ENABLE_OPERATION = 0x000F
#: an SDO expedited download of the controlword 0x6040:00 (command byte 0x2B)
CONTROLWORD_WRITE = bytes((0x2B, 0x40, 0x60, 0x00))


class Observer:
    """A passive socketcand client recording every frame (COB-ID, data) in bus order."""

    def __init__(self, port: int) -> None:
        self.bus = open_bus(socketcand_spec("127.0.0.1", port, CFG.bus.channel))
        self.frames: list[tuple[int, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.1)
            except can.CanError:
                return
            if msg is not None and not msg.is_error_frame:
                self.frames.append((msg.arbitration_id, bytes(msg.data)))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.bus.shutdown()


def intrusions(frames: list[tuple[int, bytes]]) -> tuple[int, list[str]]:
    """(how many times both drives became enabled, every NMT command or SDO download to a
    drive or the sensor sent while both were). A drive is enabled from the controlword
    *enable operation* (by SDO, as bring-up writes it, or by RPDO) until its next other
    controlword; one trial sends neither NMT nor SDO downloads while it drives."""
    controlword = dict.fromkeys(DRIVE_SDO.values(), 0)
    enables = 0
    bad = []
    for i, (cob, data) in enumerate(frames):
        both = all(cw & 0x8F == ENABLE_OPERATION for cw in controlword.values())
        download = cob in SDO_REQUESTS and len(data) == 8 and data[0] & 0xE0 == 0x20
        if both and (cob == 0x000 or download):
            bad.append(f"#{i}: 0x{cob:03X} {data.hex()} while both drives are enabled")
        if cob in CONTROL and len(data) >= 2:
            controlword[CONTROL[cob]] = int.from_bytes(data[:2], "little")
        elif cob in DRIVE_SDO and download and data[:4] == CONTROLWORD_WRITE:
            controlword[DRIVE_SDO[cob]] = int.from_bytes(data[4:6], "little")
        now = all(cw & 0x8F == ENABLE_OPERATION for cw in controlword.values())
        enables += now and not both
    return enables, bad


@pytest.fixture(scope="module")
def sim_port() -> Iterator[int]:
    with running("sim", "--port", "0", ready="listening on") as (_, line):
        yield int(line.split("listening on ")[1].split()[0].rsplit(":", 1)[1])


def _outcome(proc: subprocess.Popen[str]) -> tuple[int, str, str]:
    try:
        out, err = proc.communicate(timeout=110)
    except subprocess.TimeoutExpired:
        stop(proc)
        raise
    return proc.returncode, out, err


@pytest.mark.parametrize("offset_s", [0.1, 0.3, 0.7, 1.0, 2.0])
def test_a_second_trial_never_drives_with_the_first(sim_port: int, offset_s: float) -> None:
    observer = Observer(sim_port)
    bus = ["-i", "socketcand", "--port", str(sim_port), "--json"]
    try:
        first = seeker("trial", *bus, "--coin", "0.3")
        try:
            threading.Event().wait(offset_s)
            second = seeker("trial", *bus, "--coin", "0.2")
            outcomes = [_outcome(first), _outcome(second)]
        finally:
            stop(first)
    finally:
        observer.close()
    completed = 0
    for rc, out, err in outcomes:
        assert "tracking error" not in err, err
        if rc == 2:
            assert out == "" and err.count("\n") == 1, err
            assert "another master is active on this bus: " in err, err
            assert err.rstrip().endswith(("nothing was sent", "sends nothing more")), err
            continue
        result = json.loads(out)
        expected = "completed_found" if rc == 0 else "foreign_producer"
        assert result["stop_reason"] == expected, (rc, result["stop_message"])
        completed += rc == 0
    enables, bad = intrusions(observer.frames)
    assert bad == [], bad[:5]
    assert enables >= completed  # every completed trial enabled both drives
    assert any(rc != 2 for rc, _, _ in outcomes) or enables == 0
