"""Rigid-body physics of the simulated arm: Pinocchio forward dynamics, fixed-step RK4.

State: joint angles ``q`` [rad], speeds ``dq`` [rad/s] and the torque the motors actually
produce ``tau_applied`` [N·m]. Per period the drives hand in a commanded joint torque; the
motors follow it with a first-order current-loop lag of time constant ``current_lag_s``
(solved exactly: ``tau(t) = tau_cmd + (tau_0 - tau_cmd) * exp(-t / T)``), and the rigid body
obeys

    M(q) ddq + h(q, dq) = tau(t) - b * dq - Fc * tanh(dq / eps)

computed with ``pin.aba`` (which includes the rotor inertia ``model.armature``). Friction is
the URDF's viscous ``damping`` b [N·m·s/rad] and Coulomb ``friction`` Fc [N·m], the latter
smoothed with ``eps = ArmConfig.coulomb_smoothing_rad_s``: a smooth model (no stick-slip
switching, so the dynamics stay Lipschitz and RK4 stays accurate); its price is a slow creep
of ``eps * atanh(tau / Fc)`` under a static torque below Fc, negligible against a
controller.

Integration: classical RK4 with ``substeps`` fixed steps per period. With zero torque and
zero friction the kinetic energy is conserved to ~1e-9 relative over a simulated minute at
the default 4 substeps per millisecond (tests/test_sim_physics.py). Nothing here reads the
clock; the same inputs give bit-identical states.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin

from drivers.errors import ConfigError
from drivers.robot import Robot

#: Called after every substep with (seconds since the start of the period, q [rad]).
SubstepObserver = Callable[[float, np.ndarray], None]


class ArmSim:
    """The true arm. Not thread-safe: one owner (the simulator's dispatch) steps it."""

    def __init__(
        self,
        robot: Robot,
        *,
        substeps: int = 4,
        current_lag_s: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        if substeps < 1:
            raise ConfigError("physics_substeps", substeps, "at least 1 substep per period")
        if any(t < 0 or not math.isfinite(t) for t in current_lag_s):
            raise ConfigError(
                "current_loop_tau_s", current_lag_s, "non-negative time constants in s"
            )
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self.substeps = substeps
        self._lag_s = np.array(current_lag_s, dtype=float)
        self._b = np.array(robot.viscous_nms_per_rad, dtype=float)
        self._fc = np.array(robot.coulomb_nm, dtype=float)
        self._eps = float(robot.coulomb_smoothing_rad_s)
        self._q = np.zeros(2)
        self._dq = np.zeros(2)
        self._tau = np.zeros(2)
        self._qb = np.zeros(2)
        self._vb = np.zeros(2)
        self._tb = np.zeros(2)
        self._qobs = np.zeros(2)
        self._decay_cache: dict[float, tuple[tuple[float, ...], tuple[float, ...]]] = {}
        self._acc = self._accel_fn()
        self.time_s = 0.0

    # ---- state

    @property
    def q_rad(self) -> np.ndarray:
        """Joint angles [rad] (a copy)."""
        return self._q.copy()

    @property
    def dq_rad_s(self) -> np.ndarray:
        """Joint speeds [rad/s] (a copy)."""
        return self._dq.copy()

    @property
    def tau_applied_nm(self) -> np.ndarray:
        """Joint torques the motors produce at this instant [N·m] (a copy)."""
        return self._tau.copy()

    def q_list(self) -> list[float]:
        """Joint angles [rad] as floats."""
        q: list[float] = self._q.tolist()
        return q

    def dq_list(self) -> list[float]:
        """Joint speeds [rad/s] as floats."""
        dq: list[float] = self._dq.tolist()
        return dq

    def tau_list(self) -> list[float]:
        """Motor torques at this instant [N·m] as floats."""
        tau: list[float] = self._tau.tolist()
        return tau

    def reset(
        self,
        q_rad: tuple[float, float] | np.ndarray,
        dq_rad_s: tuple[float, float] | np.ndarray = (0.0, 0.0),
    ) -> None:
        """Put the arm at q [rad] with speeds dq [rad/s]; motor torques to zero."""
        q = np.array(q_rad, dtype=float).reshape(2)
        dq = np.array(dq_rad_s, dtype=float).reshape(2)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
            raise ConfigError("arm reset", (tuple(q), tuple(dq)), "finite joint angles and speeds")
        self._q = q
        self._dq = dq
        self._tau = np.zeros(2)

    def set_robot(self, robot: Robot) -> None:
        """Swap the model (a perturbed one) keeping the state q, dq and the motor torques."""
        self.robot = robot
        self.model = robot.model
        self.data = robot.model.createData()
        self._b = np.array(robot.viscous_nms_per_rad, dtype=float)
        self._fc = np.array(robot.coulomb_nm, dtype=float)
        self._eps = float(robot.coulomb_smoothing_rad_s)
        self._acc = self._accel_fn()

    def kinetic_energy_j(self) -> float:
        """Kinetic energy of links and rotors [J]."""
        return self.robot.kinetic_energy(self._q, self._dq)

    # ---- dynamics

    def friction_nm(self, dq: np.ndarray) -> np.ndarray:
        """Friction torque acting on the joints at speeds dq [rad/s] [N·m] (opposes motion)."""
        result: np.ndarray = -self._b * dq - self._fc * np.tanh(dq / self._eps)
        return result

    def acceleration(self, q: np.ndarray, dq: np.ndarray, tau_nm: np.ndarray) -> np.ndarray:
        """ddq [rad/s²] under motor torque tau [N·m], friction included."""
        ddq: np.ndarray = pin.aba(self.model, self.data, q, dq, tau_nm + self.friction_nm(dq))
        return ddq

    def _accel_fn(self) -> Callable[[float, float, float, float, float, float], list[float]]:
        """The scalar form of :meth:`acceleration` on preallocated buffers, as a closure
        over plain floats (the hot path: no attribute lookups, numpy scalar arithmetic or
        per-element conversions per call; the same IEEE operations in the same order, so
        bit-identical results)."""
        qb, vb, tb = self._qb, self._vb, self._tb
        b1, b2 = (float(x) for x in self._b)
        fc1, fc2 = (float(x) for x in self._fc)
        eps = self._eps
        model, data = self.model, self.data
        aba, tanh = pin.aba, math.tanh

        def acc(q1: float, q2: float, w1: float, w2: float, t1: float, t2: float) -> list[float]:
            qb[0] = q1
            qb[1] = q2
            vb[0] = w1
            vb[1] = w2
            tb[0] = t1 - b1 * w1 - fc1 * tanh(w1 / eps)
            tb[1] = t2 - b2 * w2 - fc2 * tanh(w2 / eps)
            a: list[float] = aba(model, data, qb, vb, tb).tolist()
            return a

        return acc

    def _decay(self, period_s: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Per joint, exp(-t / lag) at the half-substep times t = j * h / 2, j = 0..2n
        (0 when the joint has no lag: the motor torque jumps to the command)."""
        table = self._decay_cache.get(period_s)
        if table is None:
            half = 0.5 * period_s / self.substeps
            rows = []
            for lag in self._lag_s:
                if lag > 0.0:
                    rows.append(
                        tuple(math.exp(-j * half / lag) for j in range(2 * self.substeps + 1))
                    )
                else:
                    rows.append((0.0,) * (2 * self.substeps + 1))
            table = (rows[0], rows[1])
            self._decay_cache[period_s] = table
        return table

    def step(
        self,
        tau_cmd_nm: tuple[float, float] | np.ndarray,
        period_s: float,
        observer: SubstepObserver | None = None,
    ) -> None:
        """Advance one period [s] with the commanded joint torques [N·m] held constant.

        The motors approach tau_cmd with the current-loop lag; observer (if any) is called
        after each of the ``substeps`` RK4 steps with a q array it must not keep.
        """
        c1 = float(tau_cmd_nm[0])
        c2 = float(tau_cmd_nm[1])
        e1 = float(self._tau[0]) - c1  # motor torque = command + e * decay(t)
        e2 = float(self._tau[1]) - c2
        f1, f2 = self._decay(period_s)
        h = period_s / self.substeps
        hh = 0.5 * h
        h6 = h / 6.0
        q1, q2 = float(self._q[0]), float(self._q[1])
        w1, w2 = float(self._dq[0]), float(self._dq[1])
        acc = self._acc
        qobs = self._qobs
        for k in range(self.substeps):
            j = 2 * k
            ta1, ta2 = c1 + e1 * f1[j], c2 + e2 * f2[j]
            tb1, tb2 = c1 + e1 * f1[j + 1], c2 + e2 * f2[j + 1]
            tc1, tc2 = c1 + e1 * f1[j + 2], c2 + e2 * f2[j + 2]
            a11, a12 = acc(q1, q2, w1, w2, ta1, ta2)
            v21, v22 = w1 + hh * a11, w2 + hh * a12
            a21, a22 = acc(q1 + hh * w1, q2 + hh * w2, v21, v22, tb1, tb2)
            v31, v32 = w1 + hh * a21, w2 + hh * a22
            a31, a32 = acc(q1 + hh * v21, q2 + hh * v22, v31, v32, tb1, tb2)
            v41, v42 = w1 + h * a31, w2 + h * a32
            a41, a42 = acc(q1 + h * v31, q2 + h * v32, v41, v42, tc1, tc2)
            q1 += h6 * (w1 + 2.0 * v21 + 2.0 * v31 + v41)
            q2 += h6 * (w2 + 2.0 * v22 + 2.0 * v32 + v42)
            w1 += h6 * (a11 + 2.0 * a21 + 2.0 * a31 + a41)
            w2 += h6 * (a12 + 2.0 * a22 + 2.0 * a32 + a42)
            if observer is not None:
                qobs[0] = q1
                qobs[1] = q2
                observer((k + 1) * h, qobs)
        self._q[0], self._q[1] = q1, q2
        self._dq[0], self._dq[1] = w1, w2
        self._tau[0] = c1 + e1 * f1[-1]
        self._tau[1] = c2 + e2 * f2[-1]
        self.time_s += period_s
