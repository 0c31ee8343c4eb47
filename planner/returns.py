"""Return models: the time to come back to rest at the target once it is detected.

Both models move along the path (1-D) from the reference state at detection, position s [m],
speed v [m/s], acceleration a [m/s²], to rest at the target position [m]:

- :class:`IdealReturn`: the paper's double integrator with |u| <= A and no jerk limit.
  Passing the target at speed v it takes (1 + √2)·|v|/A; with a target ahead or behind
  (finite sensing radius) it is the time-optimal bang-bang move to (target, 0).
- :class:`RuckigReturn`: the jerk-limited move Ruckig computes with limits on speed,
  acceleration and jerk, which is what the controller executes.

:class:`ReturnStreamer` is the online form of :class:`RuckigReturn` for the 1 kHz loop:
preallocated Ruckig objects, no exception in ``step``, status codes instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
from ruckig import InputParameter, OutputParameter, Result, Ruckig, RuckigError, Trajectory

from planner.errors import PlanningError

FloatArray = npt.NDArray[np.float64]


@runtime_checkable
class ReturnModel(Protocol):
    """Time and reach of the move from the state at detection to rest at the target."""

    @property
    def name(self) -> str: ...

    def time_s(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        """Duration [s] of the return from (s, v, a) to rest at target_m."""
        ...

    def times_s(
        self, s_m: FloatArray, v_mps: FloatArray, a_mps2: FloatArray, target_m: FloatArray
    ) -> FloatArray:
        """Vectorised :meth:`time_s` (arrays broadcast together)."""
        ...

    def max_position_m(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        """Furthest position [m] along the path the return reaches."""
        ...


def _positive(name: str, value: float, unit: str, example: str) -> float:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise PlanningError(
            f"{name} {value!r} {unit} must be a positive finite number; pass e.g. {example}"
        )
    return float(value)


@dataclass(frozen=True)
class IdealReturn:
    """The paper's return: double integrator with |acceleration| <= accel_mps2, jerk unbounded."""

    accel_mps2: float

    def __post_init__(self) -> None:
        _positive("return acceleration", self.accel_mps2, "m/s²", "--accel 2.0")

    @property
    def name(self) -> str:
        return "ideal"

    def time_s(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        """Time-optimal double-integrator time to (target, 0); a_mps2 is ignored (infinite jerk)."""
        A = self.accel_mps2
        x = s_m - target_m  # position relative to the target
        sigma = x + v_mps * abs(v_mps) / (2.0 * A)  # > 0: brake first (u = -A then +A)
        if sigma > 0.0:
            return (v_mps + 2.0 * math.sqrt(0.5 * v_mps * v_mps + A * x)) / A
        if sigma < 0.0:
            return (-v_mps + 2.0 * math.sqrt(0.5 * v_mps * v_mps - A * x)) / A
        return abs(v_mps) / A

    def times_s(
        self, s_m: FloatArray, v_mps: FloatArray, a_mps2: FloatArray, target_m: FloatArray
    ) -> FloatArray:
        A = self.accel_mps2
        v = np.asarray(v_mps, dtype=float)
        x = np.asarray(s_m, dtype=float) - np.asarray(target_m, dtype=float)
        sigma = x + v * np.abs(v) / (2.0 * A)
        up = np.sign(sigma)  # +1: brake first; -1: accelerate first; 0: on the switching curve
        root = np.sqrt(np.maximum(0.5 * v * v + up * A * x, 0.0))
        t = (up * v + 2.0 * root) / A
        return np.asarray(np.where(up == 0.0, np.abs(v) / A, t), dtype=float)

    def max_position_m(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        """Braking from v > 0 at A reaches s + v²/(2A); else the target is the furthest point."""
        reach = s_m + max(v_mps, 0.0) ** 2 / (2.0 * self.accel_mps2)
        return max(reach, target_m, s_m)


class RuckigReturn:
    """Jerk-limited return along the path, computed offline with Ruckig (1 DOF).

    speed_mps, accel_mps2, jerk_mps3: the return's limits. A start state beyond them (the
    search may be faster than the return's speed limit) is brought within them by Ruckig's
    brake profile. Not thread-safe (one Ruckig calculator per instance); pickles as its limits.
    """

    __slots__ = ("_inp", "_otg", "_traj", "accel_mps2", "jerk_mps3", "speed_mps")

    def __init__(self, speed_mps: float, accel_mps2: float, jerk_mps3: float) -> None:
        self.speed_mps = _positive("return speed limit", speed_mps, "m/s", "--vmax 2.0")
        self.accel_mps2 = _positive("return acceleration", accel_mps2, "m/s²", "--accel 2.0")
        self.jerk_mps3 = _positive("return jerk", jerk_mps3, "m/s³", "--jerk 200")
        self._otg = Ruckig(1)
        self._inp = make_input(self.speed_mps, self.accel_mps2, self.jerk_mps3)
        self._traj = Trajectory(1)

    @property
    def name(self) -> str:
        return "ruckig"

    def __reduce__(self) -> tuple[Any, tuple[float, float, float]]:
        return (RuckigReturn, (self.speed_mps, self.accel_mps2, self.jerk_mps3))

    def __repr__(self) -> str:
        return (
            f"RuckigReturn(speed_mps={self.speed_mps:g}, accel_mps2={self.accel_mps2:g}, "
            f"jerk_mps3={self.jerk_mps3:g})"
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RuckigReturn) and (
            self.speed_mps,
            self.accel_mps2,
            self.jerk_mps3,
        ) == (
            other.speed_mps,
            other.accel_mps2,
            other.jerk_mps3,
        )

    def __hash__(self) -> int:
        return hash((self.speed_mps, self.accel_mps2, self.jerk_mps3))

    def trajectory(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> Trajectory:
        """The Ruckig trajectory of the return (shared object: copy what you keep)."""
        result = calculate_move(
            self._otg, self._inp, self._traj, [s_m], [v_mps], [a_mps2], [target_m]
        )
        if result not in PLANNED:
            raise PlanningError(
                f"Ruckig cannot plan the return from s={s_m} m, v={v_mps} m/s, a={a_mps2} m/s² to "
                f"{target_m} m ({result}); check the state is finite and the limits positive"
            )
        return self._traj

    def time_s(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        return float(self.trajectory(s_m, v_mps, a_mps2, target_m).duration)

    def times_s(
        self, s_m: FloatArray, v_mps: FloatArray, a_mps2: FloatArray, target_m: FloatArray
    ) -> FloatArray:
        s, v, a, z = np.broadcast_arrays(
            *(np.asarray(x, dtype=float) for x in (s_m, v_mps, a_mps2, target_m))
        )
        out = np.empty(s.shape)
        flat = out.reshape(-1)
        for k, (sk, vk, ak, zk) in enumerate(zip(s.flat, v.flat, a.flat, z.flat, strict=True)):
            flat[k] = self.time_s(float(sk), float(vk), float(ak), float(zk))
        return out

    def max_position_m(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        """Furthest position [m]: 65 samples, then golden-section refinement around the best.

        (Ruckig 0.19's ``Trajectory.position_extrema`` misses the overshoot of a move that
        starts moving away from its target, hence the search.)
        """
        traj = self.trajectory(s_m, v_mps, a_mps2, target_m)
        dur = float(traj.duration)

        def pos(t: float) -> float:
            return float(traj.at_time(t)[0][0])

        n = 64
        values = [pos(dur * k / n) for k in range(n + 1)]
        k = max(range(n + 1), key=values.__getitem__)
        lo, hi = dur * max(k - 1, 0) / n, dur * min(k + 1, n) / n
        ratio = (math.sqrt(5.0) - 1.0) / 2.0
        for _ in range(40):
            m1 = hi - ratio * (hi - lo)
            m2 = lo + ratio * (hi - lo)
            if pos(m1) < pos(m2):
                lo = m1
            else:
                hi = m2
        return max(values[k], pos(0.5 * (lo + hi)), s_m, target_m)


def make_input(
    speed_mps: float, accel_mps2: float, jerk_mps3: float, dofs: int = 1
) -> InputParameter:
    """A Ruckig input of dofs axes, each with the given limits [m/s, m/s², m/s³], at rest at 0
    with target velocity/acceleration 0."""
    inp = InputParameter(dofs)
    inp.max_velocity = [speed_mps] * dofs
    inp.max_acceleration = [accel_mps2] * dofs
    inp.max_jerk = [jerk_mps3] * dofs
    inp.target_velocity = [0.0] * dofs
    inp.target_acceleration = [0.0] * dofs
    inp.current_position = [0.0] * dofs
    inp.current_velocity = [0.0] * dofs
    inp.current_acceleration = [0.0] * dofs
    inp.target_position = [0.0] * dofs
    return inp


#: Ruckig results of a move it could plan
PLANNED = (Result.Working, Result.Finished)


def calculate_move(
    otg: Ruckig,
    inp: InputParameter,
    traj: Trajectory,
    p_m: list[float],
    v_mps: list[float],
    a_mps2: list[float],
    target_m: list[float],
    target_v_mps: list[float] | None = None,
) -> Result:
    """Plan traj from the state (one value per axis: position [m], velocity [m/s],
    acceleration [m/s²]) to rest at target_m [m] (or through it at target_v_mps [m/s], no
    acceleration) with inp's limits; an input Ruckig rejects by raising (RuckigError) is
    Result.ErrorInvalidInput, so this never raises."""
    inp.current_position = p_m
    inp.current_velocity = v_mps
    inp.current_acceleration = a_mps2
    inp.target_position = target_m
    inp.target_velocity = target_v_mps if target_v_mps is not None else [0.0] * len(target_m)
    try:
        return otg.calculate(inp, traj)
    except RuckigError:
        return Result.ErrorInvalidInput


class StreamStatus(IntEnum):
    """Status codes of :class:`ReturnStreamer`."""

    IDLE = 0
    WORKING = 1
    FINISHED = 2
    ERROR = 3


class OnlineMove:
    """Ruckig's online move at a fixed period, for a cyclic loop: what the one-axis
    :class:`ReturnStreamer` and the two-axis :class:`planner.path_returns.StraightStreamer`
    share. Everything is allocated here, at configuration time; :meth:`_plan` (once per
    detection) plans the move and :meth:`_advance` moves it one period on; neither raises,
    errors end the move and show in :attr:`status`. The current state is in the input
    parameter (``_inp.current_*``) after each advance; once finished or failed it holds."""

    __slots__ = ("_done", "_inp", "_otg", "_out", "_traj", "period_s", "status")

    def __init__(self, inp: InputParameter, dofs: int, period_s: float) -> None:
        self.period_s = _positive("control period", period_s, "s", "0.001")
        self._otg = Ruckig(dofs, self.period_s)
        self._inp = inp
        self._out = OutputParameter(dofs)
        self._traj = Trajectory(dofs)
        self._done = True
        self.status = StreamStatus.IDLE

    def _plan(
        self,
        p_m: list[float],
        v_mps: list[float],
        a_mps2: list[float],
        target_m: list[float],
        target_v_mps: list[float] | None = None,
    ) -> None:
        ok = all(math.isfinite(x) for x in (*p_m, *v_mps, *a_mps2, *target_m))
        if ok and target_v_mps is not None:
            ok = all(math.isfinite(x) for x in target_v_mps)
        if ok:
            self._otg.reset()
            result = calculate_move(
                self._otg, self._inp, self._traj, p_m, v_mps, a_mps2, target_m, target_v_mps
            )
            ok = result in PLANNED
        self.status = StreamStatus.WORKING if ok else StreamStatus.ERROR
        self._done = not ok

    @property
    def duration_s(self) -> float:
        """Duration [s] of the planned move (nan before the first start or after an error)."""
        if self.status in (StreamStatus.IDLE, StreamStatus.ERROR):
            return math.nan
        return float(self._traj.duration)

    def _advance(self) -> bool:
        """One period on (nothing once done); True once the move has ended (or failed)."""
        if not self._done:
            o = self._out
            result = self._otg.update(self._inp, o)
            if result == Result.Working or result == Result.Finished:
                o.pass_to_input(self._inp)
                if result == Result.Finished:
                    self._done = True
                    self.status = StreamStatus.FINISHED
            else:
                self._done = True
                self.status = StreamStatus.ERROR
        return self._done


class ReturnStreamer(OnlineMove):
    """Online jerk-limited return for a cyclic loop with period period_s [s].

    Everything is allocated here, at configuration time. ``start`` (once per detection)
    plans the move; ``step`` advances it by one period, never raises, and reports errors
    through :attr:`status`. ``duration_s`` is Ruckig's duration of the planned move (equal to
    :meth:`RuckigReturn.time_s` for the same state and limits); ``step`` returns True on
    the call whose output reaches the target, after ceil(duration_s / period_s) calls.
    """

    __slots__ = ("limits",)

    def __init__(self, limits: RuckigReturn, period_s: float) -> None:
        self.limits = limits
        super().__init__(
            make_input(limits.speed_mps, limits.accel_mps2, limits.jerk_mps3), 1, period_s
        )

    def start(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> None:
        """Plan the return from (s [m], v [m/s], a [m/s²]) to rest at target_m [m]."""
        self._plan([s_m], [v_mps], [a_mps2], [target_m])

    def step(self, out: FloatArray) -> bool:
        """Write (s, v, a) one period later into out[0:3]; True once the target is reached.

        After the end (or an error) it holds the last state and returns True.
        """
        done = self._advance()
        inp = self._inp
        out[0] = inp.current_position[0]
        out[1] = inp.current_velocity[0]
        out[2] = inp.current_acceleration[0]
        return done


def return_model(
    kind: str, accel_mps2: float, speed_mps: float = 2.0, jerk_mps3: float = 200.0
) -> ReturnModel:
    """Build the return model named ``kind`` ("ideal" or "ruckig")."""
    if kind == "ideal":
        return IdealReturn(accel_mps2)
    if kind == "ruckig":
        return RuckigReturn(speed_mps, accel_mps2, jerk_mps3)
    raise PlanningError(f"unknown return model {kind!r}; choose ideal or ruckig")
