"""One trial on the controller's side: validate and plan it, then run it over a bus.

:func:`prepare_trial` does everything that can refuse a trial before any torque is commanded
(:class:`~drivers.errors.TrialError` with the numbers and the fix): a coin outside the search
interval, a policy needing more runout than the path has, a path the arm cannot reach, a
path the torque limits cannot follow at the planned speed and acceleration. It also predicts
the trial's total time with the planner's cost model, using the same Ruckig return limits and
sensing offset as the controller.

:func:`run_controller` brings the drives up (:mod:`control.bringup`), runs the cycle
(:mod:`control.loop`) and always shuts the drives down again, whatever happens.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import can
import canopen
import numpy as np

from control.actuator import Actuator, TorqueActuator
from control.bringup import BringUp
from control.computed_torque import ComputedTorque, EnvelopeReport, torque_envelope
from control.loop import ControlLoop, LoopOutcome, Pacing
from control.plans import (
    RADIUS_OPTIMAL,
    RUNOUT_SAMPLES,
    LinePlan,
    line_plan,
    path_from_config,
    return_limits,
    search_profile,
)
from control.reference import ReferenceStreamer
from control.safety import SafetyLimits, SafetyMonitor
from control.telemetry import LogLevel, NullSink, TelemetrySink
from drivers.config import SeekerConfig
from drivers.errors import TrialError
from drivers.robot import Robot
from planner.chord_locate import ChordLocator
from planner.cost import total_time_s
from planner.errors import PlanningError
from planner.localize import CoinLocator
from planner.path_returns import PathReturn, StraightReturn, StraightStreamer
from planner.paths import Path
from planner.profiles import Profile
from planner.returns import ReturnStreamer, RuckigReturn

if TYPE_CHECKING:
    from control.area_trial import AreaPlan

__all__ = [
    "RADIUS_OPTIMAL",
    "RUNOUT_SAMPLES",
    "TrialPlan",
    "build_loop",
    "path_box_m",
    "path_from_config",
    "prepare_trial",
    "return_limits",
    "run_controller",
    "search_profile",
    "torque_limits_nm",
]


def torque_limits_nm(cfg: SeekerConfig) -> tuple[float, float]:
    """Per-joint torque limits [N·m]: drive maximum × control.torque_scale."""
    s = cfg.control.torque_scale
    d0, d1 = cfg.drives
    return d0.max_torque_nm * s, d1.max_torque_nm * s


@dataclass(frozen=True)
class TrialPlan:
    """A validated trial: profile, path, prediction and start configuration."""

    policy: str
    coin_s_m: float
    coin_xy_m: tuple[float, float]
    profile: Profile
    path: Path
    returns: RuckigReturn
    predicted_total_time_s: float
    predicted_detect_time_s: float
    runout_m: float
    envelope: EnvelopeReport
    start_q_rad: tuple[float, float]
    #: area search (control.area_trial): the 2-D coin estimator and the straight return
    locator: CoinLocator | None = None
    straight: StraightReturn | None = None
    #: curved path, coin on the path: along-path or straight return, whichever is faster
    chooser: PathReturn | None = None
    #: what was planned: a LinePlan (coin at a path coordinate) or an AreaPlan (coin in a
    #: rectangle); None only for plans built by hand
    search: LinePlan | AreaPlan | None = None
    #: box (x_min, y_min, x_max, y_max) [m] of everything planned: the path and, for an
    #: area plan, every possible return; the workspace limit is this plus the margin
    motion_box_m: tuple[float, float, float, float] | None = None
    #: an area search that locates the coin by the chord (control.loop LOCATE, CROSS)
    chord: ChordLocator | None = None

    @property
    def is_area(self) -> bool:
        """True for a trial with the coin anywhere in an area (an AreaPlan)."""
        from control.area_trial import AreaPlan

        return isinstance(self.search, AreaPlan)

    def workspace_box_m(self) -> tuple[float, float, float, float]:
        """The box the workspace limit is drawn around (the margin is added by safety)."""
        return self.motion_box_m if self.motion_box_m is not None else path_box_m(self.path)


def under_sensor_at_start(
    cfg: SeekerConfig, profile: Profile, ret: RuckigReturn, coin_s_m: float
) -> tuple[float, float] | None:
    """(total, detect) time [s] predicted for a coin under the sensor at the start (within
    the sensing radius of s = 0), which the controller locates by the falling edge (coin +
    radius + hysteresis) and then returns to; None for a coin the rising edge finds."""
    radius = cfg.control.detect_offset_m
    if coin_s_m >= radius:
        return None
    s_off = coin_s_m + radius + cfg.sensor.hysteresis_m
    t_off = profile.time_at_position(s_off)
    if not math.isfinite(t_off):
        return None
    s, v, a = profile.state_at(t_off)
    return t_off + ret.time_s(s, v, a, coin_s_m), t_off


def _predictions(
    cfg: SeekerConfig, profile: Profile, ret: RuckigReturn, coin_s_m: float, total_s: float
) -> tuple[float, float]:
    """(total, detect) time [s] of the trial: the cost model's total and the rising edge's
    time, or for a coin under the sensor at the start the falling edge's."""
    under = under_sensor_at_start(cfg, profile, ret, coin_s_m)
    if under is not None:
        return under
    detect_at = coin_s_m - cfg.control.detect_offset_m
    return total_s, profile.time_at_position(detect_at) if detect_at > 0 else 0.0


def prepare_trial(cfg: SeekerConfig, robot: Robot, policy: str, coin_s_m: float) -> TrialPlan:
    """Validate and plan a trial of ``policy`` with the coin at path coordinate coin_s_m [m]:
    :func:`plan_line_search` (the coin-independent part) with :func:`place_coin`.

    Raises TrialError (or ConfigError for a bad configuration value) before anything moves.
    """
    check_coin(cfg, coin_s_m)
    return place_coin(cfg, plan_line_search(cfg, robot, policy), coin_s_m)


def check_coin(cfg: SeekerConfig, coin_s_m: float) -> None:
    """TrialError unless a line trial can have its coin at path coordinate coin_s_m [m]."""
    L = cfg.path.search_length_m
    if not (math.isfinite(coin_s_m) and 0.0 <= coin_s_m <= L):
        raise TrialError(
            f"coin at s = {coin_s_m!r} m is outside the search interval [0, {L:g}] m "
            "(path.search_length_m): pass --coin between 0 and the search length"
        )
    if cfg.path.kind != "line":
        raise TrialError(
            f"path.kind {cfg.path.kind!r}: a coin at a path coordinate needs the line; place the "
            "coin at a point instead (seeker trial --path raster --coin-xy X,Y)"
        )


def plan_line_search(cfg: SeekerConfig, robot: Robot, policy: str) -> TrialPlan:
    """The part of a line trial's plan that does not depend on the coin: profile, returns,
    runout, the torque envelope along the path and the start pose (the coin at s = 0 until
    :func:`place_coin` puts it where it is). A campaign worker plans it once per policy."""
    lp = line_plan(cfg, policy)
    path, profile = lp.path, lp.profile
    elbow = cfg.arm.elbow_sign

    def ik(x: float, y: float) -> tuple[float, float]:
        return robot.ik(x, y, elbow)

    pa, ta, ka = np.zeros(2), np.zeros(2), np.zeros(2)

    def sample(s: float) -> tuple[float, float, float, float, float, float]:
        path.eval(s, pa, ta, ka)
        return float(pa[0]), float(pa[1]), float(ta[0]), float(ta[1]), float(ka[0]), float(ka[1])

    envelope = torque_envelope(
        robot.model,
        robot.tool_frame_id,
        ik,
        sample,
        path.length_m,
        profile.peak_speed_mps,
        max(cfg.path.accel_mps2, cfg.ret.accel_mps2),
        torque_limits_nm(cfg),
        cfg.arm.max_joint_speed_rad_s,
        fraction=cfg.control.envelope_fraction,
    )
    x0, y0 = sample(0.0)[:2]
    return TrialPlan(
        policy=lp.policy,
        coin_s_m=0.0,
        coin_xy_m=(x0, y0),
        profile=profile,
        path=path,
        returns=lp.returns,
        predicted_total_time_s=math.nan,
        predicted_detect_time_s=math.nan,
        runout_m=lp.runout_m,
        envelope=envelope,
        start_q_rad=ik(x0, y0),
        search=lp,
        motion_box_m=path_box_m(path),
    )


def place_coin(cfg: SeekerConfig, base: TrialPlan, coin_s_m: float) -> TrialPlan:
    """``base`` (from :func:`plan_line_search`) with the coin at coin_s_m [m]: its position
    and the predicted total and detection times (TrialError when they cannot be planned)."""
    assert isinstance(base.search, LinePlan)
    profile, ret = base.profile, base.returns
    try:
        total = total_time_s(profile, coin_s_m, ret, base.search.offset_m)
    except PlanningError as exc:
        raise TrialError(f"cannot plan the trial: {exc}") from None
    p, t, k = np.zeros(2), np.zeros(2), np.zeros(2)
    base.path.eval(coin_s_m, p, t, k)
    predicted, detect_time = _predictions(cfg, profile, ret, coin_s_m, total)
    return replace(
        base,
        coin_s_m=float(coin_s_m),
        coin_xy_m=(float(p[0]), float(p[1])),
        predicted_total_time_s=predicted,
        predicted_detect_time_s=detect_time,
    )


def path_box_m(path: Path) -> tuple[float, float, float, float]:
    """Bounding box (x_min, y_min, x_max, y_max) [m] of the path."""
    pts = path.points_m(201)
    return (
        float(pts[:, 0].min()),
        float(pts[:, 1].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].max()),
    )


def build_loop(
    cfg: SeekerConfig,
    robot: Robot,
    bus: can.BusABC,
    tp: TrialPlan,
    pacing: Pacing,
    sink: TelemetrySink,
    actuator: Actuator,
) -> ControlLoop:
    """The configured control loop of a planned trial (nothing sent yet). ``actuator``: what
    the torques do (control.actuator)."""
    period_s = cfg.control.period_ns / 1e9
    reference = ReferenceStreamer(
        tp.profile,
        tp.path,
        ReturnStreamer(tp.returns, period_s),
        period_s,
        cfg.control.detect_offset_m,
        straight=StraightStreamer(tp.straight, period_s) if tp.straight is not None else None,
        locator=tp.locator if tp.chord is None else None,
        chooser=tp.chooser,
    )
    ct = ComputedTorque(
        robot.model,
        robot.tool_frame_id,
        cfg.control.kp_per_s2,
        cfg.control.kd_per_s,
        torque_limits_nm(cfg),
        robot.coulomb_smoothing_rad_s,
    )
    safety = SafetyMonitor(SafetyLimits.from_config(cfg, tp.workspace_box_m()))
    return ControlLoop(cfg, robot, bus, reference, ct, safety, sink, pacing, actuator, tp.chord)


def run_controller(
    cfg: SeekerConfig,
    robot: Robot,
    bus: can.BusABC,
    tp: TrialPlan,
    pacing: Pacing = Pacing.LOCKSTEP,
    sink: TelemetrySink | None = None,
    actuator: Actuator | None = None,
    network: canopen.Network | None = None,
    before_enable: Callable[[], None] | None = None,
) -> LoopOutcome:
    """Bring up, run the loop, shut down (on every exit path). Ctrl-C/SIGTERM during the loop
    stop it in a controlled way (reason INTERRUPTED).

    Raises DeviceError/IdentityMismatchError/BringUpError when bring-up fails (the drives are
    shut down first). ``network``: a canopen Network on ``bus`` to share (else one is made).
    ``before_enable``: run by bring-up after its checks, before enabling (the operator's
    prompt on real hardware; what it raises aborts with nothing enabled).
    """
    out_sink: TelemetrySink = sink if sink is not None else NullSink()
    act = actuator if actuator is not None else TorqueActuator()  # None: the real drives
    loop = build_loop(cfg, robot, bus, tp, pacing, out_sink, act)
    bring = BringUp(cfg, bus, out_sink, network)
    # interruptible also over bring-up and shutdown: a signal never cuts them short; the
    # realtime set-up (GC, memory locking) before the drives are enabled
    with loop.interruptible(), loop.realtime():
        try:
            bring.start(enable=act.enables_drives, before_enable=before_enable)
            loop.sensor_on = bring.sensor_on_at_start
            if loop.stop_requested:
                raise KeyboardInterrupt
            outcome = loop.run()
        finally:
            bring.shutdown(quick_stop=True)
    end_ns = outcome.cycles * cfg.control.period_ns
    out_sink.event(end_ns, LogLevel.INFO, "drives disabled, NMT pre-operational")
    return outcome
