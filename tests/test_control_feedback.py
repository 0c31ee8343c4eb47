"""The cycle's parts without a bus server: the phase table against the docs, the controller's
feedback decoding against the simulated drive's frames (one unit module for both), and EMCY /
heartbeat frames through the drivers' codecs."""

from __future__ import annotations

import math
import re
import struct
from dataclasses import replace
from pathlib import Path

import can
import numpy as np
import pytest
from sim_harness import CaptureBus, Master

from control.feedback import Feedback, torque_codecs
from control.phases import TRANSITIONS, Event, LoopPhase, next_phase
from control.safety import SafetyLimits, SafetyMonitor, StopReason
from control.telemetry import NullSink
from drivers.config import SeekerConfig
from drivers.emcy import encode_emcy
from drivers.units import DriveUnits

ROOT = Path(__file__).resolve().parents[1]


def _flipped() -> SeekerConfig:
    """The default setup with a reversed, geared, offset shoulder: signs and gears matter."""
    base = SeekerConfig()
    d0 = replace(base.drives[0], direction=-1, gear_ratio=3.0, offset_rad=0.25)
    return replace(base, drives=(d0, base.drives[1]))


def _feedback(cfg: SeekerConfig) -> tuple[Feedback, SafetyMonitor]:
    safety = SafetyMonitor(SafetyLimits.from_config(cfg, (-1.0, -1.0, 1.0, 1.0)))
    safety.reset(0, 0)
    bus = CaptureBus()
    fb = Feedback(cfg, bus, safety, NullSink(), np.zeros(3), True, expect_enabled=True)
    return fb, safety


def _msg(cob_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=cob_id, data=data, is_extended_id=False)


# --------------------------------------------------------------------------- the phase table


def _documented_transitions() -> dict[tuple[LoopPhase, Event], LoopPhase]:
    """The phase table of docs/ARCHITECTURE.md: | PHASE | does | event → PHASE; ... |."""
    text = (ROOT / "docs" / "ARCHITECTURE.md").read_text(encoding="utf-8")
    out: dict[tuple[LoopPhase, Event], LoopPhase] = {}
    for name, cell in re.findall(r"^\s*\| ([A-Z]+) \| [^|]+ \| ([^|]+) \|$", text, re.M):
        phase = LoopPhase[name]
        for part in cell.split(";"):
            if "→" not in part:
                continue
            events, target = part.split("→")
            to = LoopPhase[re.sub(r"\(.*?\)", "", target).strip()]
            for ev in re.sub(r"\(.*?\)", "", events).split(" or "):
                out[(phase, Event(ev.strip()))] = to
    return out


def test_the_documented_phase_table_is_the_code_s() -> None:
    documented = _documented_transitions()
    assert documented, "no phase table found in docs/ARCHITECTURE.md"
    for key, to in documented.items():
        assert TRANSITIONS.get(key) is to, (key, to)
    # everything the code does but the table does not list is the documented hard fault
    rest = {k: v for k, v in TRANSITIONS.items() if k not in documented}
    assert all(ev is Event.HARD_FAULT and to is LoopPhase.STOP for (_, ev), to in rest.items())


def test_every_phase_reaches_stop_and_a_hard_fault_stops_at_once() -> None:
    for phase in LoopPhase:
        if phase is LoopPhase.STOP:
            continue
        assert next_phase(phase, Event.HARD_FAULT) is LoopPhase.STOP
    assert next_phase(LoopPhase.BRAKE, Event.FAULT) is LoopPhase.BRAKE  # already braking
    assert next_phase(LoopPhase.SEARCH, Event.SETTLED) is LoopPhase.SEARCH  # not listed
    assert next_phase(LoopPhase.STOP, Event.FEEDBACK) is LoopPhase.STOP  # terminal


# --------------------------------------------------------------------------- units, both sides


def test_controller_reads_the_simulated_drives_with_the_same_conventions() -> None:
    """The simulator's motion and status TPDOs, decoded by the controller's feedback, give the
    simulator's own joint state, also for a reversed, geared, offset drive."""
    cfg = _flipped()
    m = Master(cfg, friction_scale=0.0)
    m.enable(1, 2)
    fb, safety = _feedback(cfg)
    tq = torque_codecs(cfg)
    units = [DriveUnits(d) for d in cfg.drives]
    # command +0.5 N·m at the shoulder and -0.2 N·m at the elbow the controller's way
    for i, tau in enumerate((0.5, -0.2)):
        m.frame(tq[i].cob_id, tq[i].pack(units[i].target_permille(tau)))
    q_sim = [0.0, 0.0]
    for k in range(40):
        q_sim = [float(v) for v in m.sim.arm.q_rad]  # what the drives sample at this SYNC
        mark = m.mark()
        m.sync(1)
        for msg in m.bus.sent[mark:]:
            fb.handle(msg, k, 0, 0)
    for i in range(2):
        lsb = 1.0 / cfg.drives[i].counts_per_rad
        assert abs(fb.q_rad[i] - q_sim[i]) <= 0.5 * lsb + 1e-12, (i, fb.q_rad, q_sim)
    # the torque the drives report back (per mille, through the current loop) has the
    # commanded joint sign and size
    assert fb.tau_meas_nm[0] == pytest.approx(0.5, abs=0.02)
    assert fb.tau_meas_nm[1] == pytest.approx(-0.2, abs=0.01)
    # and the shoulder turned the way the torque pushes it
    assert fb.dq_rad_s[0] > 0.0 and safety.reason is None and fb.bad_frames == 0


def test_drive_units_round_trip_and_clamp() -> None:
    d = DriveUnits(_flipped().drives[0])
    for q in (-2.0, 0.0, 0.25, 1.3):
        assert d.q_rad(d.counts(q)) == pytest.approx(q, abs=1.0 / d.counts_per_rad)
    assert d.tau_nm(d.permille(1.5)) == pytest.approx(1.5)
    assert d.target_permille(1e9) == -d.max_torque_permille  # direction -1
    assert d.target_permille(math.nan) == 0


# --------------------------------------------------------------------------- EMCY, heartbeat


def test_emcy_and_heartbeat_frames_through_the_drivers_codecs() -> None:
    cfg = SeekerConfig()
    fb, safety = _feedback(cfg)
    node = cfg.drives[1].node_id
    fb.handle(_msg(0x080 + node, encode_emcy(0, 0)), 1, 0, 0)  # error reset: no fault
    assert safety.reason is None
    fb.handle(_msg(0x080 + node, b"\x10\x23"), 1, 0, 0)  # 2 bytes: not an EMCY
    fb.handle(_msg(0x700 + node, b"\x01"), 1, 0, 0)  # 0x01 is no NMT state
    fb.handle(_msg(0x700 + node, b"\x05\x00"), 1, 0, 0)  # wrong length
    assert fb.bad_frames == 3 and safety.reason is None
    fb.handle(_msg(0x700 + node, b"\x85"), 2, 0, 5)  # operational, toggle bit set: alive
    assert safety.reason is None
    fb.handle(_msg(0x080 + node, encode_emcy(0x2310, 0x02)), 3, 0, 0)
    assert safety.reason is StopReason.EMCY and safety.node == 1
    assert safety.detail == (float(0x2310), 2.0)
    fb2, safety2 = _feedback(cfg)
    fb2.handle(_msg(0x700 + cfg.sensor.node_id, b"\x00"), 4, 0, 0)  # boot-up mid-trial
    assert safety2.reason is StopReason.NODE_REBOOT and safety2.node == 2


def test_a_status_tpdo_out_of_operation_enabled_is_a_drive_fault() -> None:
    cfg = SeekerConfig()
    fb, safety = _feedback(cfg)
    d = cfg.drives[0]
    assert d.tpdo_status is not None
    fb.handle(_msg(d.tpdo_status.cob_id, struct.pack("<Hh", 0x0027, 10)), 1, 0, 0)
    assert safety.reason is None and fb.tau_meas_nm[0] == pytest.approx(0.06)
    fb.handle(_msg(d.tpdo_status.cob_id, struct.pack("<Hh", 0x0218, 0)), 2, 0, 0)
    assert safety.reason is StopReason.DRIVE_FAULT
