"""Frames that are not what their COB-ID says (issue 19): error frames, remote frames, foreign
producers, and the echo of one's own frames.

The control loop runs against a scripted bus (two drives and the sensor answering every SYNC,
no simulator), which also delivers, at given SYNCs, what a real SocketCAN bus can deliver:
error frames whose id is the error classes (0x081 = BUSERROR | TX_TIMEOUT reads as the
shoulder's EMCY, 0x181 = RESTARTED | BUSERROR | TX_TIMEOUT as its motion TPDO, 0x183 as the
sensor's edge), remote frames on the TPDO ids, foreign producers, and the echo of every frame
the controller sent in each of the ways python-can's interfaces do it: none (socketcand),
marked ``is_rx=False`` (SocketCAN, ``virtual`` with ``receive_own_messages``), marked
``is_rx=True`` (udp_multicast). The motion TPDO carries the SYNC's number as its velocity, so
the loop's own feedback shows whether it ever read anything else. The own-frame guard itself
is also run on python-can's ``virtual`` bus with and without ``receive_own_messages`` and on
``udp_multicast``.
"""

from __future__ import annotations

import collections
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import can
import canopen
import pytest

from control.actuator import actuator_for
from control.bus_watch import BusWatch
from control.coins import CoinOnPath
from control.loop import LoopOutcome, Pacing
from control.safety import StopReason
from control.telemetry import CycleRecord, LogLevel, NullSink
from control.trial import build_loop, plan_trial
from drivers.can_errors import (
    CAN_ERR_FLAG,
    CAN_RTR_FLAG,
    ControllerStatus,
    ErrorClass,
    ProtocolError,
    decode_error_frame,
    flagged_id,
    split_flags,
)
from drivers.cia402 import DriveState, Obj
from drivers.config import SeekerConfig
from drivers.foreign import (
    FrameKind,
    OwnFrames,
    Produced,
    guard_bus,
    produced_cob_ids,
    watched_cob_ids,
)
from drivers.pdo import PdoCodec
from drivers.robot import load_robot
from sim.simulator import Simulator
from tools.recording.mcap_read import read_mcap
from tools.recording.recorder import open_recorder

SW_ENABLED = 0x0027
#: data of the injected error frames: as an EMCY it would be error code 0x1000 (a trip), as a
#: motion TPDO a velocity of 0x7F7F0000 counts/s (never a SYNC number)
ERR_DATA = bytes((0x00, 0x10, 0x00, 0x00, 0x00, 0x00, 0x7F, 0x7F))
#: the TPDOs of the default configuration: motion 0x181/0x182, status 0x281/0x282, sensor 0x183
TPDO_IDS = (0x181, 0x182, 0x281, 0x282, 0x183)


def error_frame(classes: int, data: bytes = ERR_DATA) -> can.Message:
    """An error frame as python-can's SocketCAN interface delivers it."""
    return can.Message(
        arbitration_id=classes, data=data, is_error_frame=True, is_extended_id=False, is_rx=True
    )


def remote_frame(cob_id: int, dlc: int = 8) -> can.Message:
    return can.Message(
        arbitration_id=cob_id, is_remote_frame=True, dlc=dlc, is_extended_id=False, is_rx=True
    )


#: how a python-can interface hands a sender its own frames: not at all (socketcand), marked
#: is_rx False (SocketCAN, virtual with receive_own_messages), marked is_rx True (udp_multicast)
ECHOES = {"no echo": None, "echo is_rx=False": False, "echo is_rx=True": True}


class ScriptedBus(can.BusABC):
    """Both drives answer every SYNC (motion TPDO: home position, velocity = the SYNC's number;
    status TPDO: enabled), the sensor reports 'off'; ``extra[k]`` frames are delivered right
    after SYNC k, before its answers. ``echo``: None, or every sent frame comes back at once
    with ``is_rx`` = echo."""

    def __init__(
        self,
        cfg: SeekerConfig,
        home_counts: tuple[int, int],
        extra: dict[int, list[can.Message]] | None = None,
        echo: bool | None = None,
    ) -> None:
        super().__init__(channel="scripted")
        self._is_shutdown = True
        self.cfg = cfg
        self.echo = echo
        d0, d1 = cfg.drives
        assert d0.tpdo_motion and d1.tpdo_motion and d0.tpdo_status and d1.tpdo_status
        self.motion = (PdoCodec.from_config(d0.tpdo_motion), PdoCodec.from_config(d1.tpdo_motion))
        self.status = (PdoCodec.from_config(d0.tpdo_status), PdoCodec.from_config(d1.tpdo_status))
        self.sensor = PdoCodec.from_config(cfg.sensor.tpdo_input)
        self.home = home_counts
        self.extra = extra or {}
        self.rx: collections.deque[can.Message] = collections.deque()
        self.syncs = 0

    def _frame(self, cob: int, data: bytes) -> can.Message:
        return can.Message(arbitration_id=cob, data=data, is_extended_id=False, is_rx=True)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.echo is not None:
            echo = can.Message(
                arbitration_id=msg.arbitration_id,
                data=bytes(msg.data),
                is_extended_id=msg.is_extended_id,
                is_rx=self.echo,
            )
            self.rx.append(echo)
        if msg.arbitration_id != self.cfg.control.sync_cob_id:
            return
        self.syncs += 1
        k = self.syncs
        self.rx.extend(self.extra.get(k, ()))
        for i in range(2):
            codec = self.motion[i]
            values = [0] * len(codec.mapping)
            values[codec.index_of(Obj.POSITION_ACTUAL)] = self.home[i]
            values[codec.index_of(Obj.VELOCITY_ACTUAL)] = k
            self.rx.append(self._frame(codec.cob_id, codec.pack(*values)))
        for i in range(2):
            codec = self.status[i]
            values = [0] * len(codec.mapping)
            values[codec.index_of(Obj.STATUSWORD)] = SW_ENABLED
            self.rx.append(self._frame(codec.cob_id, codec.pack(*values)))
        if k % 10 == 0:
            self.rx.append(self._frame(self.sensor.cob_id, bytes(self.sensor.size)))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.rx:
            return self.rx.popleft(), False
        if timeout:
            # not an assertion: the scripted bus yields the CPU as a real recv would
            time.sleep(min(timeout, 0.0002))
        return None, False


class Telemetry(NullSink):
    """Keeps velocities per cycle, raw frames, edges and events."""

    def __init__(self) -> None:
        self.dq: list[tuple[float, float]] = []
        self.frames: list[tuple[int, bytes, bool]] = []
        self.edges = 0
        self.events: list[tuple[LogLevel, str]] = []

    def cycle(self, rec: CycleRecord) -> None:
        self.dq.append((rec.dq1_rad_s, rec.dq2_rad_s))

    def can_frame(self, ts_ns: int, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        self.frames.append((arbitration_id, data, is_rx))

    def sensor_edge(self, *args: Any) -> None:
        self.edges += 1

    def event(self, ts_ns: int, level: LogLevel, text: str) -> None:
        self.events.append((level, text))


def run_loop(
    extra: dict[int, list[can.Message]] | None = None,
    *,
    echo: bool | None = None,
    pacing: Pacing = Pacing.LOCKSTEP,
    max_trial_s: float = 0.3,
    dry_run: bool = True,
) -> tuple[LoopOutcome, Telemetry, Any, ScriptedBus]:
    base = SeekerConfig()
    cfg = replace(base, control=replace(base.control, max_trial_s=max_trial_s, rt_priority=0))
    robot = load_robot(cfg)
    tp = plan_trial(cfg, robot, "optimal", CoinOnPath(0.5))
    q_home = robot.ik(*cfg.path.start_m, cfg.arm.elbow_sign)
    d = robot.drives
    home = tuple(
        round((q_home[i] - d[i].offset_rad) / d[i].direction * d[i].counts_per_rad)
        for i in range(2)
    )
    bus = ScriptedBus(cfg, (home[0], home[1]), extra, echo)
    log = Telemetry()
    loop = build_loop(cfg, robot, bus, tp, pacing, log, actuator_for(dry_run))
    outcome = loop.run()
    return outcome, log, loop, bus


def velocity_counts(log: Telemetry) -> list[tuple[int, int]]:
    """The drives' velocities of every cycle in counts/s (the SYNC number they answered)."""
    d = load_robot(SeekerConfig()).drives
    return [
        (
            round(dq[0] / d[0].direction * d[0].counts_per_rad),
            round(dq[1] / d[1].direction * d[1].counts_per_rad),
        )
        for dq in log.dq
    ]


# --------------------------------------------------------------------------- the loop


@pytest.fixture(scope="module")
def baseline() -> LoopOutcome:
    outcome, _, _, _ = run_loop()
    return outcome


@pytest.mark.parametrize("pacing", [Pacing.LOCKSTEP, Pacing.REALTIME])
def test_error_and_remote_frames_are_never_feedback_emcy_or_an_edge(
    pacing: Pacing, baseline: LoopOutcome
) -> None:
    """Every SYNC from 5 to 120 brings a non-fatal error frame 0x081 (BUSERROR | TX_TIMEOUT,
    data that reads as EMCY 0x1000) and remote frames on every TPDO id; SYNC 60 brings a
    CRTL error frame (error passive). The trial ends as the same run without them does: no
    EMCY, no feedback but the drives' own (velocity = SYNC number), no sensor edge, no bad
    frame; the error frames are counted, logged decoded and recorded with their flag."""
    extra: dict[int, list[can.Message]] = {
        k: [error_frame(0x081), *(remote_frame(c) for c in TPDO_IDS)] for k in range(5, 121)
    }
    passive = bytes(
        (0, ControllerStatus.TX_PASSIVE | ControllerStatus.RX_WARNING, 0, 0, 0, 0, 130, 96)
    )
    extra[60].append(error_frame(ErrorClass.CRTL | ErrorClass.CNT, passive))
    outcome, log, loop, _ = run_loop(extra, pacing=pacing)
    assert outcome.reason is baseline.reason, outcome.message
    assert outcome.bad_frames == 0
    assert log.edges == 0
    counts = velocity_counts(log)
    assert len(counts) > 150
    for i, (v0, v1) in enumerate(counts):  # only ever a SYNC number (the drives' answers)
        assert 0 < v0 <= i + 1 and 0 < v1 <= i + 1, (i, v0, v1)
    if pacing is Pacing.LOCKSTEP:
        assert counts == [(k, k) for k in range(1, len(counts) + 1)]
    assert loop.safety.error_frames == 117
    assert loop.bus_watch.remote_frames == 116 * len(TPDO_IDS)
    raw = [f for f in log.frames if f[0] & CAN_ERR_FLAG]
    assert len(raw) == 117 and raw[0] == (CAN_ERR_FLAG | 0x081, ERR_DATA, True)
    assert sum(1 for f in log.frames if f[0] & CAN_RTR_FLAG) == 116 * len(TPDO_IDS)
    texts = [t for _, t in log.events]
    assert any(
        t.startswith("CAN error frame #1 of class 0x081: TX timeout, bus error") for t in texts
    )
    assert any("#10 of class 0x081" in t for t in texts) and any(
        "#100 of class 0x081" in t for t in texts
    )
    assert not any("#2 of class" in t for t in texts)  # sparse: 1, 10, 100, ...
    assert any("TX error passive" in t and "TEC 130, REC 96" in t for t in texts)
    assert any(t.startswith("remote frame #1 (on 0x181) ignored") for t in texts)


@pytest.mark.parametrize("classes", [0x181, 0x183])
def test_a_controller_restart_stops_the_trial_and_is_not_feedback(classes: int) -> None:
    """0x181 / 0x183 (RESTARTED | BUSERROR | TX_TIMEOUT [| LOSTARB]) at SYNC 40: the trial
    stops on that SYNC as can_restarted (frames were lost), a hard stop; the frame was not
    the shoulder's feedback nor the sensor's edge."""
    outcome, log, _, _ = run_loop({40: [error_frame(classes)]})
    assert outcome.reason is StopReason.CAN_RESTARTED, outcome.message
    assert outcome.message.startswith(
        f"CAN controller restarted: an error frame (class 0x{classes:03X})"
    )
    assert outcome.message.endswith("at t = 0.039 s says frames were lost")
    assert outcome.cycles == 40  # ends at once: not a controlled stop
    assert outcome.bad_frames == 0 and log.edges == 0
    assert velocity_counts(log) == [(k, k) for k in range(1, 41)]


@pytest.mark.parametrize("pacing", [Pacing.LOCKSTEP, Pacing.REALTIME])
def test_bus_off_stops_the_trial_with_its_reason(pacing: Pacing) -> None:
    outcome, log, _, _ = run_loop({50: [error_frame(ErrorClass.BUSOFF, bytes(8))]}, pacing=pacing)
    assert outcome.reason is StopReason.BUS_OFF, outcome.message
    assert outcome.reason.exit_code == 1 and not outcome.reason.controlled_stop
    assert outcome.message.startswith("bus-off: an error frame (class 0x040) says this node's CAN")
    assert 50 <= outcome.cycles <= 52  # at once (realtime may see it one cycle later)
    assert any(
        lvl is LogLevel.ERROR and "CAN error frame #1 of class 0x040: bus-off" in t
        for lvl, t in log.events
    )


def test_a_foreign_sync_is_a_controlled_stop_naming_the_cob_id(baseline: LoopOutcome) -> None:
    """A second SYNC producer (from the wire, is_rx True) from SYNC 30 on, every 2nd SYNC,
    while the controller commands torque (not a dry run): it brakes to rest (the scripted
    drives do not move, so at once) counting every foreign frame, and says so."""
    foreign = {
        k: [can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)]
        for k in range(30, 200, 2)
    }
    outcome, log, loop, _ = run_loop(foreign, dry_run=False)
    assert outcome.reason is StopReason.FOREIGN_PRODUCER, outcome.message
    assert outcome.reason.controlled_stop and outcome.reason.exit_code == 1
    assert outcome.message.startswith("another node sends SYNC (0x080) on this bus: ")
    assert outcome.message.endswith("foreign frames, the first at t = 0.029 s")
    n = int(outcome.message.split(": ")[1].split()[0])
    assert n == loop.safety.foreign_frames == loop.bus_watch.detector.foreign > 1
    assert outcome.cycles > 31  # braked, not cut off
    first = [t for lvl, t in log.events if t.startswith("foreign frame #1 ")]
    assert first == [
        "foreign frame #1 on 0x080 (data none): another node sends SYNC (0x080) on this bus"
    ]
    assert loop.bus_watch.detector.first_foreign == (0x080, b"", True)


def test_a_foreign_torque_rpdo_names_the_drive() -> None:
    outcome, log, _, _ = run_loop(
        {20: [can.Message(arbitration_id=0x201, data=b"\xe8\x03", is_extended_id=False)]}
    )
    assert outcome.reason is StopReason.FOREIGN_PRODUCER, outcome.message
    assert outcome.message.startswith(
        "another node sends the shoulder's torque RPDO (0x201) on this bus: 1 foreign frame, "
        "the first at t = 0.019 s"
    )
    assert any("data e803" in t for _, t in log.events)


def _frame(cob: int, data: bytes, rx: bool = True) -> can.Message:
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False, is_rx=rx)


#: a foreign producer at a SYNC (after the guard learned whether the bus echoes: 16 SYNCs
#: never seen back say it does not), and the one line the trial stops with
FOREIGN = {
    "none": None,
    "SYNC": (30, _frame(0x080, b""), "another node sends SYNC (0x080) on this bus: "),
    "NMT": (40, _frame(0x000, b"\x80\x00"), "another node sends NMT commands (0x000)"),
    "torque RPDO": (
        20,
        _frame(0x202, b"\x00\x00"),
        "another node sends the elbow's torque RPDO (0x202) on this bus",
    ),
    "SDO request": (
        35,
        _frame(0x601, b"\x40\x41\x60\x00\x00\x00\x00\x00"),
        "another node sends SDO requests to the shoulder (0x601) on this bus",
    ),
}


@pytest.mark.parametrize("foreign", list(FOREIGN), ids=[f"foreign {f}" for f in FOREIGN])
@pytest.mark.parametrize("echo", list(ECHOES.values()), ids=list(ECHOES))
def test_own_frames_on_every_kind_of_echo(
    echo: bool | None, foreign: str, baseline: LoopOutcome
) -> None:
    """Whatever the bus does with the controller's own frames (nothing, or back with is_rx
    False, or with is_rx True), they are never foreign: the trial ends as on the bus without
    echo, every echo dropped before decoding. A foreign producer (SYNC by count, NMT, a
    torque RPDO with the controller's own data, an SDO request to a drive) stops the trial
    as foreign_producer at that SYNC, naming the COB-ID, whichever the echo."""
    plan = FOREIGN[foreign]
    extra = {} if plan is None else {plan[0]: [plan[1]]}
    outcome, log, loop, _ = run_loop(extra, echo=echo, dry_run=plan is None)
    guard = loop.bus.guard
    if plan is None:
        assert outcome.reason is baseline.reason, outcome.message
        assert outcome.cycles == baseline.cycles
        assert guard.foreign == 0
        # SYNC and 2 torque RPDOs per cycle; the last RPDOs come back after the loop ended
        assert loop.bus_watch.own_echoes == (0 if echo is None else 3 * outcome.cycles - 2)
        assert guard.echo is (echo is not None)
        assert all(f[2] is False for f in log.frames if f[0] in watched_cob_ids(SeekerConfig()))
        return
    k, frame, text = plan
    assert outcome.reason is StopReason.FOREIGN_PRODUCER, outcome.message
    assert outcome.message.startswith(text), outcome.message
    assert f"the first at t = {(k - 1) / 1000:.3f} s" in outcome.message
    assert guard.foreign == loop.safety.foreign_frames == 1
    assert guard.first_foreign == (frame.arbitration_id, bytes(frame.data), True)
    assert (frame.arbitration_id | 0, bytes(frame.data), True) in log.frames  # recorded as rx


def test_a_local_frame_identical_to_an_echo_is_counted_not_matched() -> None:
    """On a bus that echoes with is_rx False, a SYNC from another process on the same host
    (also is_rx False) arrives right after the controller's own at SYNC 25: the own one is
    matched, the second one has nothing left to match and is foreign."""
    local = _frame(0x080, b"", rx=False)
    outcome, _, loop, _ = run_loop({25: [local]}, echo=False)
    assert outcome.reason is StopReason.FOREIGN_PRODUCER, outcome.message
    assert "the first at t = 0.024 s" in outcome.message
    assert loop.bus.guard.first_foreign == (0x080, b"", False)


def test_produced_cob_ids_of_the_default_configuration() -> None:
    ids = produced_cob_ids(SeekerConfig())
    assert ids[0x080] == (Produced.SYNC, -1) and ids[0x000] == (Produced.NMT, -1)
    assert ids[0x201] == (Produced.TORQUE_RPDO, 0) and ids[0x202] == (Produced.TORQUE_RPDO, 1)
    assert all(cob not in ids for cob in TPDO_IDS)


# --------------------------------------------------------------------------- the detector


def _udp_multicast_pair() -> tuple[can.BusABC, can.BusABC]:
    """Two python-can udp_multicast buses on a group and port of their own (loopback)."""
    import random

    group = f"239.74.{random.randint(20, 250)}.{random.randint(20, 250)}"
    port = random.randint(40000, 60000)
    try:
        return tuple(  # type: ignore[return-value]
            can.Bus(interface="udp_multicast", channel=group, port=port) for _ in range(2)
        )
    except (OSError, can.CanError) as exc:
        pytest.skip(f"no IPv4 multicast on this machine ({exc})")


def _bus_pair(kind: str) -> tuple[can.BusABC, can.BusABC]:
    if kind == "udp_multicast":
        return _udp_multicast_pair()
    if kind == "socketcan vcan0":
        try:
            return (
                can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=True),
                can.Bus(interface="socketcan", channel="vcan0"),
            )
        except (OSError, can.CanError) as exc:
            pytest.skip(f"no SocketCAN vcan0 on this machine ({exc})")
    channel = f"guard-{kind}-{time.monotonic_ns()}"
    own = kind == "virtual receive_own_messages"
    return (
        can.Bus(interface="virtual", channel=channel, receive_own_messages=own),
        can.Bus(interface="virtual", channel=channel),
    )


@pytest.mark.parametrize(
    "kind", ["virtual", "virtual receive_own_messages", "udp_multicast", "socketcan vcan0"]
)
def test_guard_on_real_python_can_buses(kind: str) -> None:
    """The master's guarded bus on python-can's own interfaces (virtual without echo, virtual
    with echo is_rx False, udp_multicast with echo is_rx True, SocketCAN where vcan0 exists):
    the guard learns from the first SDO exchange whether the bus echoes; its own frames never
    come out of recv; another client's SYNC and torque RPDO with the master's very data are
    foreign; TPDOs and SDO answers are data."""
    raw, other = _bus_pair(kind)
    cfg = SeekerConfig()
    master = guard_bus(raw, cfg)
    sdo = b"\x40\x00\x10\x00\x00\x00\x00\x00"
    try:
        master.send(_frame(0x601, sdo))
        got = [master.recv(1.0)]  # a real bus: the echo (if any) is in before the answer
        other.send(_frame(0x581, b"\x43\x00\x10\x00\x92\x01\x02\x00"))
        got.append(master.recv(1.0))
        master.send(_frame(0x080, b""))
        master.send(_frame(0x201, b"\x10\x00"))
        for cob, data in ((0x181, bytes(8)), (0x080, b""), (0x201, b"\x10\x00")):
            other.send(_frame(cob, data))
        while (rx := master.recv(0.3)) is not None:
            got.append(rx)
        ids = [m.arbitration_id for m in got if m is not None]
        assert ids == [0x581, 0x181, 0x080, 0x201]
        guard = master.guard
        assert guard.echo is (kind != "virtual")
        assert guard.own == (0 if kind == "virtual" else 3)
        assert guard.foreign_counts() == {0x080: 1, 0x201: 1}
        assert guard.first_foreign is not None and guard.first_foreign[:2] == (0x080, b"")
    finally:
        raw.shutdown()
        other.shutdown()


def test_own_frames_fifo_matching_and_learning() -> None:
    """Matching is by COB-ID and data, oldest first (older ones whose echo was lost are
    dropped); a frame whose data was never sent, or one more than was sent, is foreign; the
    flag is_rx plays no part. An SDO answer before the request's echo says the bus does not
    echo: nothing is remembered from then on and a frame identical to one sent is foreign.
    A FIFO of ``depth`` frames never seen back says the same. Errors, remote and extended
    frames are never own nor foreign."""
    g = OwnFrames({0x201, 0x080, 0x601}, replies={0x581: 0x601}, depth=4)
    g.sent(_frame(0x201, b"\x01\x00"))
    g.sent(_frame(0x201, b"\x02\x00"))
    assert g.classify(_frame(0x201, b"\x02\x00", rx=True)) is FrameKind.OWN
    assert g.echo is True  # learned from the first match
    assert g.classify(_frame(0x201, b"\x01\x00", rx=False)) is FrameKind.FOREIGN  # dropped
    g.sent(_frame(0x080, b""))
    assert g.classify(_frame(0x080, b"")) is FrameKind.OWN
    assert g.classify(_frame(0x080, b"")) is FrameKind.FOREIGN  # one more than was sent
    assert g.classify(_frame(0x201, b"\x09\x00")) is FrameKind.FOREIGN  # never sent
    assert g.foreign_counts() == {0x080: 1, 0x201: 2}
    assert g.classify(can.Message(arbitration_id=0x201, is_extended_id=True)) is FrameKind.DATA
    assert g.classify(error_frame(0x201 & 0x3FF)) is FrameKind.ERROR
    assert g.classify(remote_frame(0x201)) is FrameKind.REMOTE
    for _ in range(10):  # bounded: a full FIFO drops its oldest once the bus is known to echo
        g.sent(_frame(0x080, b""))
    assert sum(g.classify(_frame(0x080, b"")) is FrameKind.OWN for _ in range(10)) == 4

    quiet = OwnFrames({0x080, 0x601}, replies={0x581: 0x601}, depth=4)
    quiet.sent(_frame(0x601, b"\x40\x00\x10\x00\x00\x00\x00\x00"))
    assert quiet.classify(_frame(0x581, bytes(8))) is FrameKind.DATA
    assert quiet.echo is False
    quiet.sent(_frame(0x080, b""))
    assert quiet.classify(_frame(0x080, b"")) is FrameKind.FOREIGN  # nothing remembered
    assert quiet.own == 0

    full = OwnFrames({0x080}, depth=4)
    for _ in range(5):  # the 5th finds 4 never seen back: no echo on this bus
        full.sent(_frame(0x080, b""))
    assert full.echo is False
    assert full.classify(_frame(0x080, b"")) is FrameKind.FOREIGN
    assert all(not q for q in full._pending.values())


def test_a_guarded_bus_drops_echoes_within_the_timeout_and_refuses_when_armed() -> None:
    """GuardedBus.recv never returns an own frame (it reads on for the rest of the timeout);
    armed, it refuses to send once a foreign frame was seen, naming it, and sends nothing."""
    from drivers.foreign import ForeignMasterError

    channel = f"armed-{time.monotonic_ns()}"
    raw = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    other = can.Bus(interface="virtual", channel=channel)
    bus = guard_bus(raw, SeekerConfig())
    assert guard_bus(bus, SeekerConfig()) is bus
    try:
        bus.arm("the test")
        bus.send(_frame(0x080, b""))
        assert bus.recv(0.05) is None  # only our echo came
        other.send(_frame(0x000, b"\x81\x00"))
        assert bus.recv(0.5).arbitration_id == 0x000  # type: ignore[union-attr]
        with pytest.raises(ForeignMasterError, match=r"NMT commands \(0x000\) 1 frame"):
            bus.send(_frame(0x080, b""))
        assert other.recv(0.05).arbitration_id == 0x080  # type: ignore[union-attr]
        assert other.recv(0.05) is None  # the refused SYNC never went out
        bus.arm(None)
        bus.send(_frame(0x080, b""))  # disarmed: the loop brakes under its own control
        assert other.recv(0.5) is not None
    finally:
        raw.shutdown()
        other.shutdown()


# --------------------------------------------------------------------------- decoding


def test_error_frames_decode_the_linux_classes() -> None:
    e = decode_error_frame(0x181, ERR_DATA)
    assert e.classes == ErrorClass.RESTARTED | ErrorClass.BUSERROR | ErrorClass.TX_TIMEOUT
    assert e.fatal and e.text().startswith("TX timeout, bus error, controller restarted")
    e = decode_error_frame(0x04 | 0x08 | 0x200, bytes((0, 0x30, 0x04 | 0x80, 0x0A, 0, 0, 200, 5)))
    assert not e.fatal and e.error_passive
    assert e.protocol == ProtocolError.STUFF | ProtocolError.TX
    assert e.text() == (
        "controller problem, protocol violation, error counters (RX error passive; "
        "TX error passive; stuff error; tx error; in the data; TEC 200, REC 5)"
    )
    assert decode_error_frame(0x040, b"\x00").text() == "bus-off"  # socketcand: no details
    assert decode_error_frame(0x002, bytes((17, 0, 0, 0, 0, 0, 0, 0))).text() == (
        "lost arbitration (at bit 17)"
    )


def test_flagged_ids_round_trip() -> None:
    assert flagged_id(error_frame(0x181)) == 0x2000_0181
    assert split_flags(0x2000_0181) == (0x181, True, False, False)
    assert flagged_id(remote_frame(0x282)) == 0x4000_0282
    assert split_flags(0x4000_0282) == (0x282, False, True, False)
    ext = can.Message(arbitration_id=0x1ABCDEF, data=b"\x01", is_extended_id=True)
    assert split_flags(flagged_id(ext)) == (0x1ABCDEF, False, False, True)
    assert split_flags(0x1ABCDEF) == (0x1ABCDEF, False, False, True)  # unflagged, > 0x7FF
    assert split_flags(0x181) == (0x181, False, False, False)


def test_the_mcap_records_error_and_remote_frames_with_their_flag(tmp_path: Path) -> None:
    cfg = SeekerConfig()
    meta: dict[str, Any] = {
        "policy": "optimal",
        "coin_s_m": 0.2,
        "coin_xy_m": [-0.3, 0.45],
        "path_points_m": [[-0.5, 0.45], [0.5, 0.45]],
        "sensing_radius_m": 0.015,
    }
    path = tmp_path / "flags.mcap"
    with open_recorder(str(path), cfg, meta) as rec:
        rec.can_frame(1000, flagged_id(error_frame(0x181)), ERR_DATA, True)
        rec.can_frame(2000, flagged_id(remote_frame(0x182)), b"", True)
        rec.can_frame(3000, 0x181, bytes(8), True)
    frames = [m.data for m in read_mcap(path).topic("/can/raw")]
    assert [
        (f["id"], f.get("error_frame"), f.get("remote_frame"), f["extended"]) for f in frames
    ] == [
        (0x181, True, False, False),
        (0x182, False, True, False),
        (0x181, None, None, False),
    ]
    assert frames[0]["data"] == ERR_DATA.hex()


# --------------------------------------------------------------------------- elsewhere


def test_the_simulated_nodes_never_act_on_error_or_remote_frames() -> None:
    """An error frame with id 0x080 is not a SYNC, one with id 0x000 not an NMT command, a
    remote frame on 0x201 not a torque; the real frames are."""
    sim = Simulator(SeekerConfig())
    sim.handle(error_frame(0x080))
    sim.handle(remote_frame(0x080, 0))
    assert sim.sync_count == 0
    state = [n.nmt_state for n in sim.nodes]
    sim.handle(error_frame(0x000, bytes((0x01, 0, 0, 0, 0, 0, 0, 0))))  # 'start all' as data
    assert [n.nmt_state for n in sim.nodes] == state
    sim.handle(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    assert sim.sync_count == 1
    sim.handle(can.Message(arbitration_id=0x000, data=b"\x01\x00", is_extended_id=False))
    assert [n.nmt_state for n in sim.nodes] != state


@pytest.mark.parametrize("kind", ["virtual receive_own_messages", "udp_multicast"])
def test_the_simulator_never_acts_on_its_own_frames_coming_back(kind: str) -> None:
    """Attached to a bus that hands it its own frames back (virtual with receive_own_messages,
    udp_multicast), the simulator drops them before its nodes see them: a foreign SYNC it
    injects itself (sim-control 0x2005) steps the physics once, not again when its echo
    comes, and its boot-ups and heartbeats are recognised as its own."""
    raw, other = _bus_pair(kind)
    sim = Simulator(SeekerConfig())
    try:
        sim.attach(raw)
        guard = sim.network.bus.guard
        sim.send_foreign(0x080, b"")
        assert other.recv(2.0) is not None  # the bus carried it
        deadline = time.monotonic() + 5.0
        while guard.own < 5 and time.monotonic() < deadline:  # 4 boot-ups and the SYNC
            other.recv(0.05)
        assert guard.echo is True and guard.own >= 5
        assert sim.sync_count == 1
        other.send(_frame(0x080, b""))  # another node's SYNC is acted on
        deadline = time.monotonic() + 5.0
        while sim.sync_count < 2 and time.monotonic() < deadline:
            other.recv(0.05)
        assert sim.sync_count == 2
    finally:
        sim.stop()
        raw.shutdown()
        other.shutdown()


def test_canopen_listeners_of_the_probe_never_see_error_or_remote_frames() -> None:
    """The probe listens through canopen.Network subscriptions (heartbeats 0x700 + id, SDO
    answers): an error frame with id 0x702 or a remote frame on it is no heartbeat."""
    net = canopen.Network()
    heard: list[bytes] = []
    net.subscribe(0x702, lambda cob, data, ts: heard.append(bytes(data)))
    listener = canopen.network.MessageListener(net)
    listener.on_message_received(error_frame(0x702, bytes((5, 0, 0, 0, 0, 0, 0, 0))))
    listener.on_message_received(remote_frame(0x702, 1))
    assert heard == []
    listener.on_message_received(
        can.Message(arbitration_id=0x702, data=b"\x05", is_extended_id=False)
    )
    assert heard == [b"\x05"]


def test_bus_watch_never_decodes_with_a_null_sink() -> None:
    """The watch alone (no loop): its verdicts, and the stop reasons it latches."""
    from control.safety import SafetyLimits, SafetyMonitor

    cfg = SeekerConfig()
    safety = SafetyMonitor(SafetyLimits.from_config(cfg, (-0.5, 0.4, 0.5, 0.5)))
    safety.reset(0, 0)
    bus = can.Bus(interface="virtual", channel=f"watch-{time.monotonic_ns()}")
    try:
        watch = BusWatch(cfg, guard_bus(bus, cfg), NullSink(), safety)
    finally:
        bus.shutdown()
    assert (
        watch.screen(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False), 0, 0)
        is False
    )
    assert watch.screen(error_frame(0x004, bytes(8)), 0, 0) is True
    assert safety.reason is None and safety.error_frames == 1
    assert watch.screen(
        can.Message(arbitration_id=0x000, data=b"\x81\x00", is_extended_id=False), 3, 0
    )
    assert safety.reason is StopReason.FOREIGN_PRODUCER
    assert safety.describe(1_000_000).startswith(
        "another node sends NMT commands (0x000) on this bus"
    )


# --------------------------------------------------------------------------- a whole trial

#: without mlockall: in this test process the realtime setup after bring-up (gc.collect and
#: mlockall, 0.35-0.45 s measured) plus the machine's load can exceed the drives' 0.5 s
#: communication timeout before the first SYNC, and they trip EMCY 0x8130 (a defect of the
#: loop's ordering, reported with issue 19; it is not what these tests are about)
TRIAL_CFG = replace(SeekerConfig(), control=replace(SeekerConfig().control, lock_memory=False))


@pytest.mark.parametrize("echo", [False, True], ids=["no echo", "receive_own_messages"])
def test_a_whole_trial_on_a_virtual_bus_with_and_without_echo(echo: bool) -> None:
    """``seeker trial``'s runner (bring-up, loop, shutdown) against the simulator attached to a
    python-can virtual bus: with receive_own_messages every frame the controller sends comes
    back to it, and none of them is taken for a foreign producer."""
    from drivers.bus import BusSpec
    from tools.trial.runner import TrialRequest, run_trial

    channel = f"trial-{echo}-{time.monotonic_ns()}"
    sim = Simulator(SeekerConfig())
    sim_bus = can.Bus(interface="virtual", channel=channel)
    sim.attach(sim_bus)
    try:
        spec = BusSpec("virtual", channel, {"receive_own_messages": echo})
        r = run_trial(TrialRequest("bang-bang", CoinOnPath(0.3), config=TRIAL_CFG, bus=spec))
    finally:
        sim.stop()
        sim_bus.shutdown()
    assert r.stop_reason is StopReason.COMPLETED_FOUND, r.stop_message
    assert r.final_error_m is not None and r.final_error_m < 0.005


def test_a_foreign_sync_on_a_virtual_bus_stops_the_trial() -> None:
    """The same, with an echoing controller bus, and a third client sending SYNC every 2 ms
    from 0.3 s of bus time on: the trial stops on it, the drives end disabled."""
    from drivers.bus import BusSpec
    from tools.trial.runner import TrialRequest, run_trial

    channel = f"foreign-{time.monotonic_ns()}"
    sim = Simulator(SeekerConfig())
    sim_bus = can.Bus(interface="virtual", channel=channel)
    sim.attach(sim_bus)
    rogue = can.Bus(interface="virtual", channel=channel)
    task: list[Any] = []

    class StartRogue(NullSink):
        def cycle(self, rec: CycleRecord) -> None:
            if rec.ts_ns >= 300_000_000 and not task:
                sync = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False)
                task.append(rogue.send_periodic(sync, 0.002))

    try:
        spec = BusSpec("virtual", channel, {"receive_own_messages": True})
        r = run_trial(
            TrialRequest("bang-bang", CoinOnPath(0.3), config=TRIAL_CFG, bus=spec),
            sink=StartRogue(),
        )
    finally:
        for t in task:
            t.stop()
        rogue.shutdown()
        sim.stop()
        sim_bus.shutdown()
    assert r.stop_reason is StopReason.FOREIGN_PRODUCER, r.stop_message
    assert r.exit_code == 1
    assert r.stop_message.startswith("another node sends SYNC (0x080) on this bus: ")
    assert 0.3 <= float(r.stop_message.rsplit("t = ", 1)[1].split()[0]) < 0.35
    assert all(d.state is not DriveState.OPERATION_ENABLED for d in sim.drives)


def test_seeker_dump_decodes_error_frames_and_never_remote_frames(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """``seeker dump`` on a virtual bus: an error frame is shown decoded, a remote frame on
    the shoulder's motion TPDO as a request (not a 'wrong length' motion TPDO)."""
    import threading

    from can.interfaces.virtual import channels

    from tools.cli import main

    channel = f"dump-{time.monotonic_ns()}"
    rc: list[int] = []
    argv = ["dump", "-i", "virtual", "-c", channel, "--count", "3", "--timeout", "10"]
    t = threading.Thread(target=lambda: rc.append(main(argv)))
    t.start()
    end = time.monotonic() + 10
    while len(channels.get(channel, ())) < 1 and time.monotonic() < end:
        time.sleep(0.01)
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        bus.send(
            error_frame(
                ErrorClass.CRTL, bytes((0, ControllerStatus.RX_PASSIVE, 0, 0, 0, 0, 0, 140))
            )
        )
        bus.send(remote_frame(0x181))
        bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        t.join(20)
    finally:
        bus.shutdown()
    assert rc == [0]
    out = capsys.readouterr().out.splitlines()
    assert out[0].endswith("error frame: controller problem (RX error passive; TEC 0, REC 140)")
    assert out[1].endswith("181 [8] remote request")
    assert out[2].endswith("SYNC")
