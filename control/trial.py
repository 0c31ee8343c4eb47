"""One trial on the controller's side: plan it, then run it over a bus.

:func:`plan_trial` is the one function that turns configuration + robot + policy + coin into
a trial's plan, for ``seeker trial``, ``seeker campaign`` and ``seeker plan``. It asks
:func:`control.plans.plan_search` for the search (where a line and an area are told apart,
once), checks it against the arm (one torque envelope along the path, the reach of every
return) and places the coin on it. Everything that can refuse a trial before any torque is
commanded raises :class:`~drivers.errors.TrialError` with the numbers and the fix: a coin
outside the search interval or the rectangle, a policy needing more runout than the path
has, a path the arm cannot reach, a path the torque limits cannot follow at the planned
speed and acceleration. The prediction of the trial's total time uses the same return model
and sensing offset as the controller. The coin-independent part is planned once per
configuration and policy in a thread (the one plan cache).

:func:`run_controller` brings the drives up (:mod:`control.bringup`), runs the cycle
(:mod:`control.loop`) and always shuts the drives down again, whatever happens.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, replace

import can
import canopen
import numpy as np

from control.actuator import Actuator, TorqueActuator
from control.bringup import REST_WAIT_S, BringUp
from control.coins import Coin
from control.computed_torque import ComputedTorque, EnvelopeReport, torque_envelope
from control.loop import ControlLoop, LoopOutcome, Pacing
from control.plans import SearchPlan, plan_search
from control.reference import LoopReference, ReferenceStreamer
from control.safety import SafetyLimits, SafetyMonitor, StopReason
from control.telemetry import LogLevel, NullSink, TelemetrySink
from drivers.config import SeekerConfig
from drivers.errors import TrialError
from drivers.foreign import ForeignMasterError, GuardedBus, guard_bus
from drivers.link import bus_failures
from drivers.robot import Robot
from planner.chord_locate import ChordLocator
from planner.localize import CoinLocator
from planner.path_returns import StraightReturn, StraightStreamer
from planner.paths import Path
from planner.profiles import Profile
from planner.returns import ReturnStreamer, RuckigReturn

__all__ = [
    "TrialPlan",
    "build_loop",
    "forget_plans",
    "loop_for",
    "plan_trial",
    "run_controller",
    "run_loop",
    "torque_limits_nm",
]

#: spacing of the points the torque envelope checks along a path [m] (at least 201 points)
ENVELOPE_SPACING_M = 0.002
ENVELOPE_MIN_SAMPLES = 201


def torque_limits_nm(cfg: SeekerConfig) -> tuple[float, float]:
    """Per-joint torque limits [N·m]: drive maximum × control.torque_scale."""
    s = cfg.control.torque_scale
    d0, d1 = cfg.drives
    return d0.max_torque_nm * s, d1.max_torque_nm * s


@dataclass(frozen=True)
class TrialPlan:
    """A validated trial: the search plan checked against the arm, the coin placed on it
    (coin None: the coin-independent plan, the coin at the path start, no prediction)."""

    #: what is searched: a LinePlan or an AreaPlan (control.plans.plan_search decided)
    search: SearchPlan
    coin: Coin
    #: path coordinate of the coin (an area plan: its predicted first detection) [m]
    coin_s_m: float
    coin_xy_m: tuple[float, float]
    predicted_total_time_s: float
    predicted_detect_time_s: float
    envelope: EnvelopeReport
    start_q_rad: tuple[float, float]

    @property
    def policy(self) -> str:
        return self.search.policy

    @property
    def profile(self) -> Profile:
        return self.search.profile

    @property
    def path(self) -> Path:
        return self.search.path

    @property
    def returns(self) -> RuckigReturn:
        return self.search.returns

    @property
    def runout_m(self) -> float:
        return self.search.runout_m

    @property
    def locator(self) -> CoinLocator | None:
        """The 2-D coin estimator of an area search (None: the estimate lies on the path)."""
        return self.search.locator

    @property
    def straight(self) -> StraightReturn | None:
        """The straight two-axis return of an area search (None: back along the path)."""
        return self.search.straight

    @property
    def chord(self) -> ChordLocator | None:
        """An area search that locates the coin by the chord (control.locate: LOCATE,
        CROSS); None: the first edge (or the line) gives the estimate."""
        return self.search.chord

    def workspace_box_m(self) -> tuple[float, float, float, float]:
        """The box the workspace limit is drawn around (the margin is added by safety): the
        path and, for an area plan, every possible return."""
        return self.search.motion_box_m

    def with_coin(self, coin: Coin) -> TrialPlan:
        """This plan with ``coin`` placed on it (TrialError when the plan cannot take it)."""
        if coin is None:
            return replace(self, coin=None)
        if not isinstance(coin, self.search.coin_type):
            raise TrialError(
                f"a coin {coin.text} does not fit a search on the {self.search.kind.value} "
                f"(it takes a {self.search.coin_type.__name__}): on the line pass --coin S, "
                "on a raster --coin-xy X,Y"
            )
        placed = self.search.place(coin)  # type: ignore[arg-type]  # checked just above
        return replace(
            self,
            coin=coin,
            coin_s_m=placed.coin_s_m,
            coin_xy_m=placed.coin_xy_m,
            predicted_total_time_s=placed.predicted_total_time_s,
            predicted_detect_time_s=placed.predicted_detect_time_s,
        )


def plan_trial(cfg: SeekerConfig, robot: Robot, policy: str, coin: Coin) -> TrialPlan:
    """The trial of ``policy`` with ``coin`` on the configuration's search: the one plan path.

    The coin-independent part (:func:`control.plans.plan_search`, the torque envelope, the
    reach of the returns, the start pose) is planned once per configuration and policy in
    this thread (``robot`` is the configuration's arm, ``load_robot(cfg)``) and the coin is
    placed on it for each trial. Raises TrialError (or ConfigError for a bad configuration
    value or option) before anything moves.
    """
    cache: dict[tuple[str, str], TrialPlan] = _PLANS.__dict__.setdefault("plans", {})
    key = (repr(cfg), policy)
    base = cache.get(key)
    if base is None:
        base = _plan_unplaced(cfg, robot, plan_search(cfg, policy))
        if len(cache) > 16:
            cache.clear()
        cache[key] = base
    return base.with_coin(coin)


#: coin-independent trial plans by (configuration, policy), per thread (a plan's path and
#: return model are used by one trial at a time): a worker process plans each policy once
_PLANS = threading.local()


def forget_plans() -> None:
    """Empty this thread's plan cache (the next :func:`plan_trial` plans afresh)."""
    _PLANS.__dict__.pop("plans", None)


def _plan_unplaced(cfg: SeekerConfig, robot: Robot, search: SearchPlan) -> TrialPlan:
    """``search`` checked against the arm, the coin not placed yet (at the path start)."""
    elbow = cfg.arm.elbow_sign
    envelope = path_envelope(cfg, robot, search)
    search.check_reach(robot, elbow)
    p, t, k = np.zeros(2), np.zeros(2), np.zeros(2)
    search.path.eval(0.0, p, t, k)
    x0, y0 = float(p[0]), float(p[1])
    return TrialPlan(
        search=search,
        coin=None,
        coin_s_m=0.0,
        coin_xy_m=(x0, y0),
        predicted_total_time_s=math.nan,
        predicted_detect_time_s=math.nan,
        envelope=envelope,
        start_q_rad=robot.ik(x0, y0, elbow),
    )


def path_envelope(cfg: SeekerConfig, robot: Robot, search: SearchPlan) -> EnvelopeReport:
    """The torque envelope of the search (:func:`control.computed_torque.torque_envelope`):
    every point of the path at the profile's peak speed (the centripetal term scaled by the
    plan to the speed it allows there) and the larger of the search and return
    accelerations, every ENVELOPE_SPACING_M; TrialError when the arm cannot follow it."""
    path = search.path
    elbow = cfg.arm.elbow_sign
    pa, ta, ka = np.zeros(2), np.zeros(2), np.zeros(2)

    def ik(x: float, y: float) -> tuple[float, float]:
        return robot.ik(x, y, elbow)

    def sample(s: float) -> tuple[float, float, float, float, float, float]:
        path.eval(s, pa, ta, ka)
        f = search.centripetal_scale(s)
        return (
            float(pa[0]),
            float(pa[1]),
            float(ta[0]),
            float(ta[1]),
            float(ka[0]) * f,
            float(ka[1]) * f,
        )

    return torque_envelope(
        robot.model,
        robot.tool_frame_id,
        ik,
        sample,
        path.length_m,
        max(search.profile.peak_speed_mps, 1e-9),
        max(cfg.path.accel_mps2, cfg.ret.accel_mps2),
        torque_limits_nm(cfg),
        cfg.arm.max_joint_speed_rad_s,
        fraction=cfg.control.envelope_fraction,
        samples=max(ENVELOPE_MIN_SAMPLES, math.ceil(path.length_m / ENVELOPE_SPACING_M)),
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
    )
    box = tp.workspace_box_m()
    return loop_for(cfg, robot, bus, reference, box, pacing, sink, actuator, tp.chord)


def loop_for(
    cfg: SeekerConfig,
    robot: Robot,
    bus: can.BusABC,
    reference: LoopReference,
    motion_box_m: tuple[float, float, float, float],
    pacing: Pacing,
    sink: TelemetrySink,
    actuator: Actuator,
    chord: ChordLocator | None = None,
) -> ControlLoop:
    """The control loop tracking ``reference`` with the configured computed torque and the
    safety monitor around ``motion_box_m`` (the workspace limit is it plus the margin), and
    an area search's ``chord`` (LOCATE/CROSS, :mod:`control.locate`) when it has one."""
    ct = ComputedTorque(
        robot.model,
        robot.tool_frame_id,
        cfg.control.kp_per_s2,
        cfg.control.kd_per_s,
        torque_limits_nm(cfg),
        robot.coulomb_smoothing_rad_s,
    )
    safety = SafetyMonitor(SafetyLimits.from_config(cfg, motion_box_m))
    return ControlLoop(cfg, robot, bus, reference, ct, safety, sink, pacing, actuator, chord)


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
    guarded = guard_bus(bus, cfg)  # one own-frame guard for bring-up and the loop
    loop = build_loop(cfg, robot, guarded, tp, pacing, out_sink, act)
    return run_loop(cfg, guarded, loop, pacing, network, before_enable)


def run_loop(
    cfg: SeekerConfig,
    guarded: GuardedBus,
    loop: ControlLoop,
    pacing: Pacing,
    network: canopen.Network | None = None,
    before_enable: Callable[[], None] | None = None,
) -> LoopOutcome:
    """Bring-up, ``loop`` (built on ``guarded``: a trial's or any other reference's),
    shutdown on every exit path; Ctrl-C/SIGTERM stop the loop in a controlled way (see
    :func:`run_controller`)."""
    out_sink = loop.sink
    act = loop.actuator
    rest_wait_s = REST_WAIT_S
    if pacing is Pacing.LOCKSTEP:
        rest_wait_s = max(rest_wait_s, cfg.control.lockstep_timeout_ms / 1000.0)
    bring = BringUp(cfg, guarded, out_sink, network, rest_wait_s)
    stand_down = False
    # interruptible also over bring-up and shutdown: a signal never cuts them short; the
    # realtime set-up (GC, memory locking) before the drives are enabled
    with loop.stop.interruptible(), loop.realtime():
        try:
            with bus_failures(guarded, "bring-up"):
                bring.start(enable=act.enables_drives, before_enable=before_enable)
            guarded.check()  # another master appeared during bring-up (armed bus)
            loop.sensor_on = bring.sensor_on_at_start
            if loop.stop.requested:
                raise KeyboardInterrupt
            outcome = loop.run()
        except ForeignMasterError:
            stand_down = True  # the bus is another master's: send nothing more
            raise
        finally:
            if not stand_down:
                bring.shutdown(quick_stop=True)
    failure = bring.shutdown_failure
    if failure is not None and failure not in outcome.message:  # said once, in the stop line
        outcome = replace(
            outcome,
            reason=StopReason.BUS_ERROR if outcome.reason.completed else outcome.reason,
            message=f"{outcome.message}; then the bus failed during shutdown (the drives may "
            f"still be enabled): {failure}",
        )
    end_ns = outcome.cycles * cfg.control.period_ns
    out_sink.event(end_ns, LogLevel.INFO, "drives disabled, NMT pre-operational")
    return outcome
