"""A joint-space reference for the task-space computed-torque controller.

The controller (:mod:`control.computed_torque`) tracks the tool in task space. A joint
trajectory q(t) (the identification's excitation) is handed to it as the tool motion it
produces, computed once with Pinocchio before the loop starts, at every control period::

    x_ref = p(q),   v_ref = J(q) q̇,   a_ref = J(q) q̈ + J̇(q, q̇) q̇

Away from singularities the task-space law then asks for exactly q̈_ref + the PD terms
mapped through J⁻¹: the existing controller, gains, saturation, prediction and safety
apply unchanged. :class:`JointReference` is a :class:`~control.reference.LoopReference`:
``step`` interpolates the precomputed table (no allocation, never raises), ``detect``
ignores the sensor, ``brake`` stops with the planner's jerk-limited two-axis move from the
current task-space state (:class:`planner.path_returns.StraightStreamer`).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from control.reference import Phase
from planner.path_returns import StraightReturn, StraightStreamer

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def task_space_table(
    model: pin.Model, frame_id: int, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tool position [m], velocity [m/s] and acceleration [m/s²] (each N x 2) of the joint
    trajectory (N x 2 arrays): Pinocchio forward kinematics to second order."""
    data = model.createData()
    n = q.shape[0]
    x, v, a = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
    for k in range(n):
        pin.forwardKinematics(model, data, q[k], dq[k], ddq[k])
        pin.updateFramePlacements(model, data)
        x[k] = data.oMf[frame_id].translation[:2]
        v[k] = pin.getFrameVelocity(model, data, frame_id, _LWA).linear[:2]
        a[k] = pin.getFrameClassicalAcceleration(model, data, frame_id, _LWA).linear[:2]
    return x, v, a


class JointReference:
    """Streams a precomputed joint trajectory (as tool motion) one period at a time.

    Args:
        label: what it runs (the log's "policy").
        x_m, v_mps, a_mps2: the task-space table (N x 2) at t = k·period_s.
        period_s: the table's (and the loop's) period [s].
        brake_limits: the jerk-limited stop's limits (speed, acceleration, jerk).
    """

    detect_offset_m = 0.0
    #: no return along a path: nothing for a falling edge to refine
    straight_active = False

    def __init__(
        self,
        label: str,
        x_m: np.ndarray,
        v_mps: np.ndarray,
        a_mps2: np.ndarray,
        period_s: float,
        brake_limits: StraightReturn,
    ) -> None:
        self._label = label
        self._x = np.ascontiguousarray(x_m, dtype=float)
        self._v = np.ascontiguousarray(v_mps, dtype=float)
        self._a = np.ascontiguousarray(a_mps2, dtype=float)
        self._last = self._x.shape[0] - 1
        self.period_s = float(period_s)
        self.duration_s = self._last * self.period_s
        self._brake = StraightStreamer(brake_limits, period_s)
        self._braking = False
        self.phase = Phase.SEARCH
        #: the path coordinate stands for the time along the trajectory [s]
        self.sva = np.zeros(3)
        self.x_m = self._x[0].copy()
        self.v_mps = np.zeros(2)
        self.a_mps2 = np.zeros(2)
        self.coin_estimate_m = math.nan
        self.handover_sva = (0.0, 0.0, 0.0)
        self.returned = False
        self.search_finished = False

    @property
    def label(self) -> str:
        return self._label

    def segment_dicts(self) -> list[dict[str, float]]:
        return []

    def start_state(self) -> tuple[float, float]:
        """Tool position (x, y) [m] at the start of the trajectory."""
        return float(self._x[0, 0]), float(self._x[0, 1])

    def step(self, t_s: float) -> Phase:
        """The reference at t_s [s] (linear interpolation of the table); HOLD at its end."""
        if self._braking:
            if self.phase is not Phase.HOLD and self._brake.step(self.x_m, self.v_mps, self.a_mps2):
                self.phase = Phase.HOLD
            if self.phase is Phase.HOLD:
                self.v_mps[0] = self.v_mps[1] = 0.0
                self.a_mps2[0] = self.a_mps2[1] = 0.0
            return self.phase
        u = t_s / self.period_s
        if not u < self._last:  # also NaN
            k, f = self._last, 0.0
            self.search_finished = True
            self.phase = Phase.HOLD
        elif u <= 0.0:
            k, f = 0, 0.0
        else:
            k = int(u)
            f = u - k
        k1 = min(k + 1, self._last)
        g = 1.0 - f
        x, v, a = self._x, self._v, self._a
        for i in (0, 1):
            self.x_m[i] = g * x[k, i] + f * x[k1, i]
            self.v_mps[i] = g * v[k, i] + f * v[k1, i]
            self.a_mps2[i] = g * a[k, i] + f * a[k1, i]
        self.sva[0] = min(max(t_s, 0.0), self.duration_s)
        return self.phase

    def detect(self, s_detect_m: float) -> bool:
        """The sensor plays no part in a joint trajectory."""
        return False

    def retarget(self, target_m: float) -> bool:
        """No coin estimate to refine (it never detects)."""
        return False

    def brake(self, accel_mps2: float, jerk_mps3: float) -> None:
        """Controlled stop: from the current task-space state to rest a braking distance
        ahead, jerk-limited (called once when a stop is requested)."""
        vx, vy = float(self.v_mps[0]), float(self.v_mps[1])
        lead = math.hypot(vx, vy) / (2.0 * accel_mps2) + accel_mps2 / jerk_mps3
        self._brake.start(
            (float(self.x_m[0]), float(self.x_m[1])),
            (vx, vy),
            (float(self.a_mps2[0]), float(self.a_mps2[1])),
            (float(self.x_m[0]) + vx * lead, float(self.x_m[1]) + vy * lead),
        )
        self._braking = True
        self.search_finished = False
        self.phase = Phase.BRAKE

    def path_coordinate(self, x_m: float, y_m: float) -> float:
        return float(self.sva[0])

    def points_m(self, n: int) -> np.ndarray:
        """About n tool positions (x, y) [m] along the trajectory (for a scene's polyline)."""
        step = max(1, self._x.shape[0] // max(n, 1))
        result: np.ndarray = self._x[::step].copy()
        return result

    def box_m(self) -> tuple[float, float, float, float]:
        """Bounding box (x_min, y_min, x_max, y_max) [m] of the tool's motion."""
        lo, hi = self._x.min(axis=0), self._x.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
