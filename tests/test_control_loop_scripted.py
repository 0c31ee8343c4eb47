"""The control loop against a scripted bus (two drives answering SYNCs, no simulator).

Late feedback must not make the realtime loop lag for the rest of the trial. The scripted
bus answers every SYNC with both drives' TPDOs, the motion TPDO carrying the SYNC's number
as its velocity (counts/s), so the loop's own feedback tells which SYNC's sample it used.
Every tenth SYNC the shoulder's answer comes late, after the next SYNC. The loop counts the
late frame as the answer to the next SYNC, and before the fix it then read every later
frame one SYNC stale, one more SYNC per late frame (22 ms of stale feedback after a second
of trial on the loaded simulator, and the arm went unstable while holding). Now the
realtime cycle takes in what else has arrived and keeps the newest sample: the lag stays at
most one SYNC, and at zero whenever no frame is late.

A bus that fails mid-trial (the simulator process killed) ends the trial as a bus error,
whichever send notices it first.
"""

from __future__ import annotations

import collections
import time
from dataclasses import replace
from typing import Any

import can
import numpy as np
import pytest

from control.actuator import DryRunActuator
from control.coins import CoinOnPath
from control.loop import Pacing
from control.safety import StopReason
from control.telemetry import NullSink
from control.trial import build_loop, plan_trial
from drivers.cia402 import Obj
from drivers.config import SeekerConfig
from drivers.pdo import PdoCodec
from drivers.robot import load_robot

LATE_EVERY = 10
#: statusword of a drive in OPERATION ENABLED
SW_ENABLED = 0x0027


class BusGone(can.CanError):
    """What python-can raises when the other end of the bus is gone."""


class ScriptedDrives(can.BusABC):
    """Two drives answering SYNCs; the shoulder's answer to every LATE_EVERY-th SYNC is held
    back and delivered just after the next SYNC, ahead of that SYNC's answers."""

    def __init__(
        self, cfg: SeekerConfig, home_counts: tuple[int, int], fail_after_syncs: int = 0
    ) -> None:
        super().__init__(channel="scripted")
        self.fail_after_syncs = fail_after_syncs
        self._is_shutdown = True
        self.cfg = cfg
        d0, d1 = cfg.drives
        assert d0.tpdo_motion and d1.tpdo_motion and d0.tpdo_status and d1.tpdo_status
        self.motion = (PdoCodec.from_config(d0.tpdo_motion), PdoCodec.from_config(d1.tpdo_motion))
        self.status = (PdoCodec.from_config(d0.tpdo_status), PdoCodec.from_config(d1.tpdo_status))
        self.home = home_counts
        self.rx: collections.deque[can.Message] = collections.deque()
        self.held: list[can.Message] = []
        self.syncs = 0

    def _motion_frame(self, i: int, k: int) -> can.Message:
        codec = self.motion[i]
        values = [0] * len(codec.mapping)
        values[codec.index_of(Obj.POSITION_ACTUAL)] = self.home[i]
        values[codec.index_of(Obj.VELOCITY_ACTUAL)] = k
        return can.Message(
            arbitration_id=codec.cob_id, data=codec.pack(*values), is_extended_id=False
        )

    def _status_frame(self, i: int) -> can.Message:
        codec = self.status[i]
        values = [0] * len(codec.mapping)
        values[codec.index_of(Obj.STATUSWORD)] = SW_ENABLED
        return can.Message(
            arbitration_id=codec.cob_id, data=codec.pack(*values), is_extended_id=False
        )

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail_after_syncs and self.syncs >= self.fail_after_syncs:
            raise BusGone("connection reset by peer")
        if msg.arbitration_id != self.cfg.control.sync_cob_id:
            return  # torques: a dry run sends zeros, nothing to answer
        self.syncs += 1
        k = self.syncs
        self.rx.extend(self.held)  # last SYNC's late answer comes first
        self.held = []
        shoulder = self._motion_frame(0, k)
        if k % LATE_EVERY == 0:
            self.held.append(shoulder)
        else:
            self.rx.append(shoulder)
        self.rx.append(self._motion_frame(1, k))
        if k % 2 == 0:
            self.rx.extend((self._status_frame(0), self._status_frame(1)))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.rx:
            return self.rx.popleft(), False
        if timeout:
            # not an assertion: the scripted bus yields the CPU as a real recv would
            time.sleep(min(timeout, 0.0002))
        return None, False


class VelocityLog(NullSink):
    """Keeps the joint velocities of every cycle."""

    def __init__(self) -> None:
        self.dq: list[tuple[float, float]] = []

    def cycle(self, rec: Any) -> None:
        self.dq.append((rec.dq1_rad_s, rec.dq2_rad_s))


def _setup(fail_after_syncs: int = 0) -> tuple[SeekerConfig, Any, Any, ScriptedDrives]:
    base = SeekerConfig()
    cfg = replace(base, control=replace(base.control, max_trial_s=0.3, rt_priority=0))
    robot = load_robot(cfg)
    tp = plan_trial(cfg, robot, "optimal", CoinOnPath(0.5))
    q_home = robot.ik(*cfg.path.start_m, cfg.arm.elbow_sign)  # the tool at the path start
    drives = robot.drives
    home_counts = tuple(
        round((q_home[i] - drives[i].offset_rad) / drives[i].direction * drives[i].counts_per_rad)
        for i in range(2)
    )
    bus = ScriptedDrives(cfg, (home_counts[0], home_counts[1]), fail_after_syncs)
    return cfg, robot, tp, bus


def test_late_shoulder_frames_never_leave_the_realtime_loop_behind() -> None:
    cfg, robot, tp, bus = _setup()
    drives = robot.drives
    log = VelocityLog()
    loop = build_loop(cfg, robot, bus, tp, Pacing.REALTIME, log, DryRunActuator())
    outcome = loop.run()
    assert outcome.cycles > 5 * LATE_EVERY, outcome.message
    counts = np.array(
        [
            [round(dq[i] / drives[i].direction * drives[i].counts_per_rad) for i in range(2)]
            for dq in log.dq
        ]
    )
    sync = np.arange(1, len(counts) + 1)
    # the elbow is never late: its sample always answers the current SYNC
    assert (counts[:, 1] == sync).all()
    lag = sync - counts[:, 0]
    assert lag.min() >= 0
    assert lag.max() <= 1, f"shoulder feedback fell {lag.max()} SYNCs behind"
    # and the lag does not stay: after each late frame the loop is current again
    late_cycles = set(range(LATE_EVERY - 1, len(lag), LATE_EVERY))
    assert all(lag[c] == 0 for c in range(len(lag)) if c not in late_cycles)


@pytest.mark.parametrize("pacing", [Pacing.LOCKSTEP, Pacing.REALTIME])
def test_a_bus_that_fails_mid_trial_is_a_bus_error(pacing: Pacing) -> None:
    """Every send fails after the 50th SYNC: the torques of that cycle, then the next SYNC,
    where the loop breaks off (before the fix it then called the stop a timeout)."""
    cfg, robot, tp, bus = _setup(fail_after_syncs=50)
    loop = build_loop(cfg, robot, bus, tp, pacing, NullSink(), DryRunActuator())
    outcome = loop.run()
    assert outcome.reason is StopReason.BUS_ERROR, outcome.message
    assert outcome.message.startswith("bus error at t = "), outcome.message
