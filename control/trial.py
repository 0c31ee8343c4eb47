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
from dataclasses import dataclass

import can
import canopen
import numpy as np

from control.bringup import BringUp
from control.computed_torque import ComputedTorque, EnvelopeReport, torque_envelope
from control.loop import ControlLoop, LoopOutcome, Pacing
from control.reference import ReferenceStreamer
from control.safety import SafetyLimits, SafetyMonitor
from control.telemetry import LogLevel, NullSink, TelemetrySink
from drivers.config import PathConfig, SeekerConfig
from drivers.errors import ConfigError, TrialError
from drivers.robot import Robot
from planner.cost import total_time_s
from planner.errors import PlanningError
from planner.paths import LinePath, Path
from planner.policies import parse_policy, plan
from planner.profiles import Profile
from planner.returns import ReturnStreamer, RuckigReturn
from planner.runout import runout_m

#: detection instants sampled by the runout check
RUNOUT_SAMPLES = 101


def path_from_config(p: PathConfig) -> Path:
    """The planner path of the configuration (kind "line": path.start_m → path.end_m)."""
    if p.kind != "line":
        raise ConfigError("path.kind", p.kind, "line (the trial runs on straight-line paths)")
    try:
        return LinePath(p.start_m, p.end_m)
    except PlanningError as exc:
        raise ConfigError("path.start_m/end_m", (p.start_m, p.end_m), str(exc)) from None


def return_limits(cfg: SeekerConfig) -> RuckigReturn:
    """The Ruckig return limits of the configuration (used by controller and prediction)."""
    r = cfg.ret
    return RuckigReturn(r.speed_mps, r.accel_mps2, r.jerk_mps3)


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


def prepare_trial(cfg: SeekerConfig, robot: Robot, policy: str, coin_s_m: float) -> TrialPlan:
    """Validate and plan a trial of ``policy`` with the coin at path coordinate coin_s_m [m].

    Raises TrialError (or ConfigError for a bad configuration value) before anything moves.
    """
    L = cfg.path.search_length_m
    A = cfg.path.accel_mps2
    try:
        pol = parse_policy(policy)
    except PlanningError as exc:
        raise TrialError(str(exc)) from None
    if not (math.isfinite(coin_s_m) and 0.0 <= coin_s_m <= L):
        raise TrialError(
            f"coin at s = {coin_s_m!r} m is outside the search interval [0, {L:g}] m "
            "(path.search_length_m): pass --coin between 0 and the search length"
        )
    path = path_from_config(cfg.path)
    try:
        profile = plan(pol, L, A)
        ret = return_limits(cfg)
        radius = cfg.control.detect_offset_m
        runout = runout_m(profile, ret, radius, samples=RUNOUT_SAMPLES)
        predicted = total_time_s(profile, coin_s_m, ret, radius)
    except PlanningError as exc:
        raise TrialError(f"cannot plan the trial: {exc}") from None
    available = path.length_m - L
    if runout > available + 1e-9:
        raise TrialError(
            f"policy {pol.value} needs {runout:.3f} m of runout past the search interval but the "
            f"path has {available:.3f} m ({path.length_m:.3f} m path, {L:g} m search): lengthen "
            "the path, shorten path.search_length_m or choose another policy"
        )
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
        max(A, cfg.ret.accel_mps2),
        torque_limits_nm(cfg),
        cfg.arm.max_joint_speed_rad_s,
        fraction=cfg.control.envelope_fraction,
    )
    x0, y0 = sample(0.0)[:2]
    start_q = ik(x0, y0)
    cx, cy = sample(coin_s_m)[:2]
    detect_at = max(coin_s_m - radius, 0.0)
    return TrialPlan(
        policy=pol.value,
        coin_s_m=float(coin_s_m),
        coin_xy_m=(cx, cy),
        profile=profile,
        path=path,
        returns=ret,
        predicted_total_time_s=predicted,
        predicted_detect_time_s=profile.time_at_position(detect_at) if detect_at > 0 else 0.0,
        runout_m=runout,
        envelope=envelope,
        start_q_rad=start_q,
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
    dry_run: bool,
) -> ControlLoop:
    """The configured control loop of a planned trial (nothing sent yet)."""
    period_s = cfg.control.period_ns / 1e9
    reference = ReferenceStreamer(
        tp.profile,
        tp.path,
        ReturnStreamer(tp.returns, period_s),
        period_s,
        cfg.control.detect_offset_m,
    )
    ct = ComputedTorque(
        robot.model,
        robot.tool_frame_id,
        cfg.control.kp_per_s2,
        cfg.control.kd_per_s,
        torque_limits_nm(cfg),
        robot.coulomb_smoothing_rad_s,
    )
    safety = SafetyMonitor(SafetyLimits.from_config(cfg, path_box_m(tp.path)))
    return ControlLoop(cfg, robot, bus, reference, ct, safety, sink, pacing, dry_run)


def run_controller(
    cfg: SeekerConfig,
    robot: Robot,
    bus: can.BusABC,
    tp: TrialPlan,
    pacing: Pacing = Pacing.LOCKSTEP,
    sink: TelemetrySink | None = None,
    dry_run: bool = False,
    network: canopen.Network | None = None,
) -> LoopOutcome:
    """Bring up, run the loop, shut down (on every exit path). Ctrl-C/SIGTERM during the loop
    stop it in a controlled way (reason INTERRUPTED).

    Raises DeviceError/IdentityMismatchError/BringUpError when bring-up fails (the drives are
    shut down first). ``network``: a canopen Network on ``bus`` to share (else one is made).
    """
    out_sink: TelemetrySink = sink if sink is not None else NullSink()
    loop = build_loop(cfg, robot, bus, tp, pacing, out_sink, dry_run)
    bring = BringUp(cfg, bus, out_sink, network)
    with loop.interruptible():  # also over bring-up and shutdown: a signal never cuts them short
        try:
            bring.start(enable=not dry_run)
            loop.sensor_on = bring.sensor_on_at_start
            if loop.stop_requested:
                raise KeyboardInterrupt
            outcome = loop.run()
        finally:
            bring.shutdown(quick_stop=True)
    out_sink.event(
        outcome.cycles * cfg.control.period_ns, LogLevel.INFO, "drives disabled, NMT stopped"
    )
    return outcome
