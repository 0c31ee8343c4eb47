"""Frames that are not what their COB-ID says (issue 19): error frames, remote frames, foreign
producers, and the echo of one's own frames.

The control loop runs against a scripted bus (two drives and the sensor answering every SYNC,
no simulator), which also delivers, at given SYNCs, what a real SocketCAN bus can deliver:
error frames whose id is the error classes (0x081 = BUSERROR | TX_TIMEOUT reads as the
shoulder's EMCY, 0x181 = RESTARTED | BUSERROR | TX_TIMEOUT as its motion TPDO, 0x183 as the
sensor's edge), remote frames on the TPDO ids, a foreign SYNC producer, and the echo of every
frame the controller sent (``receive_own_messages``, ``is_rx=False``). The motion TPDO carries
the SYNC's number as its velocity, so the loop's own feedback shows whether it ever read
anything else. The detector itself is also run on python-can's ``virtual`` bus with and
without ``receive_own_messages``.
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
from control.loop import LoopOutcome, Pacing
from control.safety import StopReason
from control.telemetry import CycleRecord, LogLevel, NullSink
from control.trial import build_loop, prepare_trial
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
    ForeignFrameDetector,
    FrameKind,
    Produced,
    bus_echoes_own,
    produced_cob_ids,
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


class ScriptedBus(can.BusABC):
    """Both drives answer every SYNC (motion TPDO: home position, velocity = the SYNC's number;
    status TPDO: enabled), the sensor reports 'off'; ``extra[k]`` frames are delivered right
    after SYNC k, before its answers. ``echo``: every sent frame comes back (is_rx False)."""

    def __init__(
        self,
        cfg: SeekerConfig,
        home_counts: tuple[int, int],
        extra: dict[int, list[can.Message]] | None = None,
        echo: bool = False,
    ) -> None:
        super().__init__(channel="scripted")
        self._is_shutdown = True
        self.cfg = cfg
        self.receive_own_messages = echo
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
        if self.receive_own_messages:
            echo = can.Message(
                arbitration_id=msg.arbitration_id,
                data=bytes(msg.data),
                is_extended_id=msg.is_extended_id,
                is_rx=False,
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
    echo: bool = False,
    pacing: Pacing = Pacing.LOCKSTEP,
    max_trial_s: float = 0.3,
    dry_run: bool = True,
) -> tuple[LoopOutcome, Telemetry, Any, ScriptedBus]:
    base = SeekerConfig()
    cfg = replace(base, control=replace(base.control, max_trial_s=max_trial_s, rt_priority=0))
    robot = load_robot(cfg)
    tp = prepare_trial(cfg, robot, "optimal", 0.5)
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
        "foreign frame #1 on 0x080 (off the wire, data none): another node sends SYNC (0x080) "
        "on this bus"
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


def test_own_echo_is_not_foreign_but_a_local_foreign_frame_is(baseline: LoopOutcome) -> None:
    """A bus that echoes (receive_own_messages): every SYNC and RPDO comes back with is_rx
    False and is recognised as the controller's own; a SYNC from another process on the same
    host (also is_rx False, but never sent by the controller) is foreign."""
    outcome, _, loop, _ = run_loop(echo=True)
    assert loop.bus_watch.detector.echoes_own
    assert outcome.reason is baseline.reason, outcome.message
    # SYNC and 2 torque RPDOs per cycle; the last cycle's RPDOs come back after the loop ended
    assert loop.bus_watch.own_echoes == 3 * outcome.cycles - 2
    local = can.Message(arbitration_id=0x080, data=b"", is_extended_id=False, is_rx=False)
    outcome, _, loop, _ = run_loop({25: [local]}, echo=True)
    assert outcome.reason is StopReason.FOREIGN_PRODUCER, outcome.message
    assert "the first at t = 0.024 s" in outcome.message
    assert loop.bus_watch.detector.first_foreign == (0x080, b"", False)


def test_produced_cob_ids_of_the_default_configuration() -> None:
    ids = produced_cob_ids(SeekerConfig())
    assert ids[0x080] == (Produced.SYNC, -1) and ids[0x000] == (Produced.NMT, -1)
    assert ids[0x201] == (Produced.TORQUE_RPDO, 0) and ids[0x202] == (Produced.TORQUE_RPDO, 1)
    assert all(cob not in ids for cob in TPDO_IDS)


# --------------------------------------------------------------------------- the detector


@pytest.mark.parametrize("own", [False, True])
def test_detector_on_a_python_can_virtual_bus(own: bool) -> None:
    """python-can's virtual bus, with and without receive_own_messages: the master's own
    frames (when they come back at all) are OWN, another client's SYNC and RPDO are FOREIGN,
    its TPDOs are DATA."""
    channel = f"guard-{own}-{time.monotonic_ns()}"
    master = can.Bus(interface="virtual", channel=channel, receive_own_messages=own)
    other = can.Bus(interface="virtual", channel=channel)
    try:
        assert bus_echoes_own(master) is own
        det = ForeignFrameDetector(
            produced_cob_ids(SeekerConfig()), echoes_own=bus_echoes_own(master)
        )
        for msg in (
            can.Message(arbitration_id=0x080, data=b"", is_extended_id=False),
            can.Message(arbitration_id=0x201, data=b"\x10\x00", is_extended_id=False),
        ):
            master.send(msg)
            det.sent(msg)
        other.send(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
        other.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
        other.send(can.Message(arbitration_id=0x201, data=b"\x10\x00", is_extended_id=False))
        kinds = []
        while (rx := master.recv(0.05)) is not None:
            kinds.append((rx.arbitration_id, det.classify(rx)))
        own_part = [(0x080, FrameKind.OWN), (0x201, FrameKind.OWN)] if own else []
        assert kinds == [
            *own_part,
            (0x181, FrameKind.DATA),
            (0x080, FrameKind.FOREIGN),
            (0x201, FrameKind.FOREIGN),
        ]
        assert det.foreign == 2 and det.foreign_by_cob[0x080] == det.foreign_by_cob[0x201] == 1
        assert det.first_foreign == (0x080, b"", True)
    finally:
        master.shutdown()
        other.shutdown()


def test_detector_echo_matching() -> None:
    """Echo matching is by COB-ID and data, oldest first; an echo whose data the master never
    sent is foreign; without echo every frame on a produced COB-ID is foreign (socketcand,
    SocketCAN without receive_own_messages: one's own frames never come back)."""

    def m(cob: int, data: bytes, rx: bool = False) -> can.Message:
        return can.Message(arbitration_id=cob, data=data, is_extended_id=False, is_rx=rx)

    det = ForeignFrameDetector({0x201}, echoes_own=True)
    det.sent(m(0x201, b"\x01\x00"))
    det.sent(m(0x201, b"\x02\x00"))
    assert det.classify(m(0x201, b"\x02\x00")) is FrameKind.OWN  # the first echo was lost
    assert det.classify(m(0x201, b"\x01\x00")) is FrameKind.FOREIGN  # consumed already
    det.sent(m(0x201, b"\x03\x00"))
    assert det.classify(m(0x201, b"\x03\x00", rx=True)) is FrameKind.FOREIGN  # off the wire
    assert det.classify(m(0x201, b"\x03\x00")) is FrameKind.OWN
    assert det.classify(can.Message(arbitration_id=0x201, is_extended_id=True)) is FrameKind.DATA
    assert det.classify(error_frame(0x201 & 0x3FF)) is FrameKind.ERROR
    assert det.classify(remote_frame(0x201)) is FrameKind.REMOTE
    plain = ForeignFrameDetector({0x080}, echoes_own=False)
    plain.sent(m(0x080, b""))
    assert plain.classify(m(0x080, b"")) is FrameKind.FOREIGN  # is_rx False: a local process
    assert plain.classify(m(0x080, b"", rx=True)) is FrameKind.FOREIGN


def test_socketcan_echo_setting_is_read_from_the_socket() -> None:
    try:
        buses = [
            can.Bus(interface="socketcan", channel="vcan0", receive_own_messages=o)
            for o in (False, True)
        ]
    except (OSError, can.CanError) as exc:
        pytest.skip(f"no SocketCAN vcan0 on this machine ({exc})")
    try:
        assert [bus_echoes_own(b) for b in buses] == [False, True]
    finally:
        for b in buses:
            b.shutdown()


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
        watch = BusWatch(cfg, bus, NullSink(), safety)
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
        r = run_trial(TrialRequest("bang-bang", 0.3, config=TRIAL_CFG, bus=spec))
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
        r = run_trial(TrialRequest("bang-bang", 0.3, config=TRIAL_CFG, bus=spec), sink=StartRogue())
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
