"""Returns on a curved path: back along the path, or straight across the plane, whichever is faster.

On a straight line the two coincide and the along-path return (1-DOF Ruckig) is used. On a
raster, a return that overshoots into a switch-back can be shorter straight across the
plane. :class:`StraightReturn` is a two-axis Ruckig move from the task-space state at
detection (position p(s), velocity v·t(s), acceleration a·t(s) + v²·k(s)) to rest at the
target point. Ruckig bounds each axis separately, so each axis gets the limit divided by
√2: the Euclidean speed, acceleration and jerk then stay within the limits whatever the
direction (conservative for moves along an axis).

:class:`PathReturn` implements the :class:`~planner.returns.ReturnModel` protocol in path
coordinates (positions are arc lengths), as the minimum of both, so the cost evaluator
predicts the time of the return the controller will choose (:meth:`PathReturn.choose`).
The optimizer keeps using the along-path model (translation-invariant along the path, as
its return table needs): its profile is optimal for that model and evaluated with this one.
"""

from __future__ import annotations

import math
from enum import StrEnum

import numpy as np
import numpy.typing as npt
from ruckig import InputParameter, Ruckig, Trajectory

from planner.errors import PlanningError
from planner.paths import Path
from planner.returns import PLANNED, OnlineMove, RuckigReturn, calculate_move, make_input

FloatArray = npt.NDArray[np.float64]


class ReturnKind(StrEnum):
    ALONG_PATH = "along-path"
    STRAIGHT = "straight"


class StraightReturn:
    """Two-axis jerk-limited move in the plane to rest at a point (limits are Euclidean norms)."""

    def __init__(self, speed_mps: float, accel_mps2: float, jerk_mps3: float) -> None:
        along = RuckigReturn(speed_mps, accel_mps2, jerk_mps3)  # validates the limits
        self.speed_mps, self.accel_mps2, self.jerk_mps3 = (
            along.speed_mps,
            along.accel_mps2,
            along.jerk_mps3,
        )
        self._otg = Ruckig(2)
        self._traj = Trajectory(2)
        self._inp = self.axis_input()

    def axis_input(self) -> InputParameter:
        """A two-axis Ruckig input with each axis's limits: the Euclidean ones divided by √2."""
        k = 1.0 / math.sqrt(2.0)
        return make_input(self.speed_mps * k, self.accel_mps2 * k, self.jerk_mps3 * k, 2)

    def __reduce__(self) -> tuple[type[StraightReturn], tuple[float, float, float]]:
        return (StraightReturn, (self.speed_mps, self.accel_mps2, self.jerk_mps3))

    def trajectory(
        self,
        p_m: tuple[float, float],
        v_mps: tuple[float, float],
        a_mps2: tuple[float, float],
        target_m: tuple[float, float],
        target_v_mps: tuple[float, float] | None = None,
    ) -> Trajectory:
        """The Ruckig trajectory from the task-space state to rest at target_m (or through it
        at target_v_mps [m/s]) (shared object: copy what you keep)."""
        result = calculate_move(
            self._otg,
            self._inp,
            self._traj,
            list(p_m),
            list(v_mps),
            list(a_mps2),
            list(target_m),
            list(target_v_mps) if target_v_mps is not None else None,
        )
        if result not in PLANNED:
            raise PlanningError(
                f"Ruckig cannot plan the straight move from {p_m} m at {v_mps} m/s to "
                f"{target_m} m ({result}); check the state is finite"
            )
        return self._traj

    def time_s(
        self,
        p_m: tuple[float, float],
        v_mps: tuple[float, float],
        a_mps2: tuple[float, float],
        target_m: tuple[float, float],
    ) -> float:
        return float(self.trajectory(p_m, v_mps, a_mps2, target_m).duration)


class PathReturn:
    """Return model in path coordinates: min(along the path, straight in the plane)."""

    def __init__(self, path: Path, along: RuckigReturn, straight: StraightReturn) -> None:
        self.path = path
        self.along = along
        self.straight = straight
        self._p = np.empty(2)
        self._t = np.empty(2)
        self._k = np.empty(2)

    @property
    def name(self) -> str:
        return "path"

    def _task_state(
        self, s_m: float, v_mps: float, a_mps2: float
    ) -> tuple[tuple[float, float], tuple[float, float], tuple[float, float]]:
        self.path.eval(s_m, self._p, self._t, self._k)
        p = (float(self._p[0]), float(self._p[1]))
        vel = (v_mps * float(self._t[0]), v_mps * float(self._t[1]))
        acc = (
            a_mps2 * float(self._t[0]) + v_mps * v_mps * float(self._k[0]),
            a_mps2 * float(self._t[1]) + v_mps * v_mps * float(self._k[1]),
        )
        return p, vel, acc

    def straight_time_s(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        p, vel, acc = self._task_state(s_m, v_mps, a_mps2)
        goal = self.path.position_m(target_m)
        return self.straight.time_s(p, vel, acc, goal)

    def choose(
        self, s_m: float, v_mps: float, a_mps2: float, target_m: float
    ) -> tuple[ReturnKind, float]:
        """The faster return and its time [s]; along the path on ties."""
        t_along = self.along.time_s(s_m, v_mps, a_mps2, target_m)
        t_straight = self.straight_time_s(s_m, v_mps, a_mps2, target_m)
        if t_straight < t_along * (1.0 - 1e-9):
            return ReturnKind.STRAIGHT, t_straight
        return ReturnKind.ALONG_PATH, t_along

    def time_s(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        return self.choose(s_m, v_mps, a_mps2, target_m)[1]

    def times_s(
        self, s_m: FloatArray, v_mps: FloatArray, a_mps2: FloatArray, target_m: FloatArray
    ) -> FloatArray:
        arrays = np.broadcast_arrays(
            *(np.asarray(x, dtype=float) for x in (s_m, v_mps, a_mps2, target_m))
        )
        out = np.empty(arrays[0].shape)
        flat = out.reshape(-1)
        for k, (sk, vk, ak, zk) in enumerate(zip(*(a.flat for a in arrays), strict=True)):
            flat[k] = self.time_s(float(sk), float(vk), float(ak), float(zk))
        return out

    def max_position_m(self, s_m: float, v_mps: float, a_mps2: float, target_m: float) -> float:
        """Furthest arc length of the along-path return (a straight return leaves the path)."""
        return self.along.max_position_m(s_m, v_mps, a_mps2, target_m)


class StraightStreamer(OnlineMove):
    """Online form of :class:`StraightReturn` for a cyclic loop with period period_s [s].

    Like :class:`~planner.returns.ReturnStreamer`, in two axes: everything allocated here,
    ``start`` once per detection, ``step`` never raises (errors end the move and show in
    :attr:`status`), ``duration_s`` equals :meth:`StraightReturn.time_s` for the same state.
    """

    __slots__ = ("limits",)

    def __init__(self, limits: StraightReturn, period_s: float) -> None:
        self.limits = limits
        super().__init__(limits.axis_input(), 2, period_s)

    def start(
        self,
        p_m: tuple[float, float],
        v_mps: tuple[float, float],
        a_mps2: tuple[float, float],
        target_m: tuple[float, float],
        target_v_mps: tuple[float, float] | None = None,
    ) -> None:
        """Plan the move from the task-space state (x, y pairs) to rest at target_m [m] (or
        through it at target_v_mps [m/s])."""
        self._plan(
            list(p_m),
            list(v_mps),
            list(a_mps2),
            list(target_m),
            list(target_v_mps) if target_v_mps is not None else None,
        )

    def step(self, out_p: FloatArray, out_v: FloatArray, out_a: FloatArray) -> bool:
        """Write position, velocity, acceleration (x, y) one period later; True at the end."""
        done = self._advance()
        inp = self._inp
        p, v, a = inp.current_position, inp.current_velocity, inp.current_acceleration
        out_p[0], out_p[1] = p[0], p[1]
        out_v[0], out_v[1] = v[0], v[1]
        out_a[0], out_a[1] = a[0], a[1]
        return done
