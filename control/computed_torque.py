"""Task-space computed torque (inverse dynamics) for the planar two-link arm.

The law (Spong, Hutchinson & Vidyasagar, ch. 8)::

    τ = M(q) J(q)⁻¹ (ẍ_ref + K_d (ẋ_ref − ẋ) + K_p (x_ref − x) − J̇q̇) + h(q, q̇)

with M (upper triangle) and h = C(q, q̇)q̇ + g(q) from one ``pin.computeAllTerms`` pass, J the
rows x, y of the tool frame's Jacobian in LOCAL_WORLD_ALIGNED and J̇q̇ the tool frame's
classical acceleration at zero joint acceleration. The demand is clamped to the drive limits.

:class:`ComputedTorque` is the 1 kHz part: constructed (and validated) once, then
:meth:`ComputedTorque.update` writes into preallocated arrays and returns a status bit set;
it never raises. :func:`torque_envelope` is the configuration-time check that a path can be
followed at the planned speed and acceleration within the torque limits.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntFlag

import numpy as np
import pinocchio as pin

from drivers.errors import ConfigError, TrialError

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
# the Pinocchio functions of the cycle, looked up once
_compute_all_terms = pin.computeAllTerms
_frame_jacobian = pin.getFrameJacobian
_frame_placement = pin.updateFramePlacement
_frame_classical_acceleration = pin.getFrameClassicalAcceleration

#: |det J| [m²] below which the arm is treated as singular (the 0.30/0.45 m arm has
#: |det J| = l1·l2·|sin q2| = 0.135·|sin q2|; this is q2 ≈ 0.4°).
SINGULAR_DET_M2 = 1e-3


class CtStatus(IntFlag):
    """Status bits of one computed-torque update (0 = nominal)."""

    OK = 0
    SATURATED = 1  #: at least one joint torque was clamped to its limit
    SINGULAR = 2  #: the Jacobian is (near) singular: only h(q, q̇) is commanded


_SATURATED = int(CtStatus.SATURATED)
_SINGULAR = int(CtStatus.SINGULAR)


class ComputedTorque:
    """Task-space inverse dynamics for a 2-DOF planar arm (joint angles in rad).

    Args:
        model: Pinocchio model with nq = nv = 2 (two revolute joints).
        frame_id: the tool (sensor) frame whose x, y position is controlled.
        kp_per_s2: position gain K_p [1/s²].
        kd_per_s: velocity gain K_d [1/s].
        tau_max_nm: per-joint torque limits [N·m] (already scaled by the torque scale).
        coulomb_smoothing_rad_s: speed scale [rad/s] of the compensated Coulomb friction
            tanh(q̇ / scale); the model's viscous and Coulomb friction are fed forward.

    After :meth:`update`: ``tau_nm`` holds the commanded torques [N·m], ``x_m`` / ``v_mps``
    the actual tool position [m] and velocity [m/s] in the base frame.
    """

    def __init__(
        self,
        model: pin.Model,
        frame_id: int,
        kp_per_s2: float,
        kd_per_s: float,
        tau_max_nm: Sequence[float],
        coulomb_smoothing_rad_s: float = 0.02,
    ) -> None:
        if model.nq != 2 or model.nv != 2:
            raise ConfigError(
                "arm.urdf",
                f"nq={model.nq}, nv={model.nv}",
                "a planar arm with two revolute joints (nq = nv = 2)",
            )
        if not 0 <= frame_id < model.nframes:
            raise ConfigError("arm.tool_frame", frame_id, f"a frame id 0..{model.nframes - 1}")
        if kp_per_s2 <= 0 or kd_per_s <= 0:
            raise ConfigError("control.kp_per_s2/kd_per_s", (kp_per_s2, kd_per_s), "positive gains")
        if len(tau_max_nm) != 2 or min(tau_max_nm) <= 0:
            raise ConfigError(
                "drives.max_torque", tuple(tau_max_nm), "two positive torque limits in N·m"
            )
        if coulomb_smoothing_rad_s <= 0:
            raise ConfigError(
                "arm.coulomb_smoothing_rad_s", coulomb_smoothing_rad_s, "a positive speed in rad/s"
            )
        self._smooth_rad_s = float(coulomb_smoothing_rad_s)
        self.model = model
        self.data = model.createData()
        #: views on the data's M and h (a Pinocchio attribute read makes a new view each time)
        self._mass = self.data.M
        self._nle = self.data.nle
        self.frame_id = int(frame_id)
        self.kp_per_s2 = float(kp_per_s2)
        self.kd_per_s = float(kd_per_s)
        self.tau_max_nm = (float(tau_max_nm[0]), float(tau_max_nm[1]))
        #: model friction the controller compensates: viscous [N·m·s/rad], Coulomb [N·m]
        self._viscous = (float(model.damping[0]), float(model.damping[1]))
        self._coulomb = (float(model.friction[0]), float(model.friction[1]))
        self._q = np.zeros(2)
        self._dq = np.zeros(2)
        # the outputs of the last update, as floats (the cycle reads these; the array
        # properties x_m, v_mps, tau_nm, ddq_rad_s2 give them as arrays)
        self.tool_x_m = self.tool_y_m = 0.0
        self.tool_vx_mps = self.tool_vy_mps = 0.0
        self.tau0_nm = self.tau1_nm = 0.0
        #: joint acceleration [rad/s²] the last update asked for (before saturation)
        self.ddq0_rad_s2 = self.ddq1_rad_s2 = 0.0
        self._jdqd_x = self._jdqd_y = 0.0

    @property
    def x_m(self) -> np.ndarray:
        """Tool position (x, y) [m] of the last update (a new array)."""
        return np.array((self.tool_x_m, self.tool_y_m))

    @property
    def v_mps(self) -> np.ndarray:
        """Tool velocity (vx, vy) [m/s] of the last update (a new array)."""
        return np.array((self.tool_vx_mps, self.tool_vy_mps))

    @property
    def tau_nm(self) -> np.ndarray:
        """Commanded joint torques [N·m] of the last update (a new array)."""
        return np.array((self.tau0_nm, self.tau1_nm))

    @property
    def ddq_rad_s2(self) -> np.ndarray:
        """Joint accelerations [rad/s²] the last update asked for (a new array)."""
        return np.array((self.ddq0_rad_s2, self.ddq1_rad_s2))

    def _friction_nm(self, k: int, dq_rad_s: float) -> float:
        """Model friction torque [N·m] of joint k (viscous + smoothed Coulomb)."""
        return self._viscous[k] * dq_rad_s + self._coulomb[k] * math.tanh(
            dq_rad_s / self._smooth_rad_s
        )

    def _dynamics(self, q0: float, q1: float, dq0: float, dq1: float) -> list[list[float]]:
        """One Pinocchio pass at (q, q̇): ``pin.computeAllTerms`` (kinematics with zero joint
        acceleration, joint Jacobians, M's upper triangle, h = C q̇ + g), then the tool frame's
        Jacobian, velocity and classical acceleration (J̇q̇). Sets the tool pose and velocity
        floats, keeps M and h in the data and J̇q̇ in ``_jdqd``; returns the 6x2 frame
        Jacobian as rows (row 0: x, row 1: y)."""
        m, d, f = self.model, self.data, self.frame_id
        qa, dqa = self._q, self._dq
        qa[0] = q0
        qa[1] = q1
        dqa[0] = dq0
        dqa[1] = dq1
        _compute_all_terms(m, d, qa, dqa)
        jac: list[list[float]] = _frame_jacobian(m, d, f, _LWA).tolist()
        px, py, _ = _frame_placement(m, d, f).translation.tolist()
        acc = _frame_classical_acceleration(m, d, f, _LWA).linear.tolist()
        j0, j1 = jac[0], jac[1]
        self.tool_x_m = px
        self.tool_y_m = py
        self.tool_vx_mps = j0[0] * dq0 + j0[1] * dq1  # v = J q̇ (the frame's linear velocity)
        self.tool_vy_mps = j1[0] * dq0 + j1[1] * dq1
        self._jdqd_x = acc[0]
        self._jdqd_y = acc[1]
        return jac

    def kinematics(
        self, q_rad: np.ndarray, dq_rad_s: np.ndarray
    ) -> tuple[float, float, float, float]:
        """Update the tool pose and velocity; return (jxx, jxy, jyx, jyy) of the 2x2 Jacobian.

        Also computes J̇q̇, M and h into the data (read by :meth:`update`).
        """
        jac = self._dynamics(
            float(q_rad[0]), float(q_rad[1]), float(dq_rad_s[0]), float(dq_rad_s[1])
        )
        return jac[0][0], jac[0][1], jac[1][0], jac[1][1]

    def update(
        self,
        q_rad: np.ndarray,
        dq_rad_s: np.ndarray,
        x_ref_m: np.ndarray,
        v_ref_mps: np.ndarray,
        a_ref_mps2: np.ndarray,
    ) -> int:
        """One control update; writes ``tau_nm``, ``x_m``, ``v_mps``. Returns CtStatus bits.

        Args are length-2 arrays: joint angles [rad], joint speeds [rad/s], and the task-space
        reference position [m], velocity [m/s] and acceleration [m/s²] of the tool.
        """
        q0, q1 = q_rad.tolist()
        dq0, dq1 = dq_rad_s.tolist()
        xr, yr = x_ref_m.tolist()
        vxr, vyr = v_ref_mps.tolist()
        axr, ayr = a_ref_mps2.tolist()
        return self.update_scalars(q0, q1, dq0, dq1, xr, yr, vxr, vyr, axr, ayr)

    def update_scalars(
        self,
        q0: float,
        q1: float,
        dq0: float,
        dq1: float,
        x_ref_m: float,
        y_ref_m: float,
        vx_ref_mps: float,
        vy_ref_mps: float,
        ax_ref_mps2: float,
        ay_ref_mps2: float,
    ) -> int:
        """:meth:`update` on plain floats (the cycle's form: no array element reads). Also
        sets ``tool_x_m``, ``tool_y_m``, ``tool_vx_mps``, ``tool_vy_mps``, ``tau0_nm``,
        ``tau1_nm``, ``ddq0_rad_s2``, ``ddq1_rad_s2`` as floats."""
        jac = self._dynamics(q0, q1, dq0, dq1)
        j00, j01 = jac[0]
        j10, j11 = jac[1]
        kp, kd = self.kp_per_s2, self.kd_per_s
        ax = (
            ax_ref_mps2
            + kd * (vx_ref_mps - self.tool_vx_mps)
            + kp * (x_ref_m - self.tool_x_m)
            - self._jdqd_x
        )
        ay = (
            ay_ref_mps2
            + kd * (vy_ref_mps - self.tool_vy_mps)
            + kp * (y_ref_m - self.tool_y_m)
            - self._jdqd_y
        )
        h0, h1 = self._nle.tolist()
        (c0, c1), (v0, v1), smooth = self._coulomb, self._viscous, self._smooth_rad_s
        f0 = v0 * dq0 + c0 * math.tanh(dq0 / smooth)  # friction fed forward (_friction_nm)
        f1 = v1 * dq1 + c1 * math.tanh(dq1 / smooth)
        status = 0  # CtStatus bits as a plain int (IntFlag arithmetic is slow in the cycle)
        det = j00 * j11 - j01 * j10
        if abs(det) < SINGULAR_DET_M2:
            t0 = h0 + f0
            t1 = h1 + f1
            ddq0 = ddq1 = 0.0
            status = _SINGULAR
        else:
            ddq0 = (j11 * ax - j01 * ay) / det
            ddq1 = (-j10 * ax + j00 * ay) / det
            (m00, m01), (_, m11) = self._mass.tolist()  # the upper triangle is filled
            t0 = m00 * ddq0 + m01 * ddq1 + h0 + f0
            t1 = m01 * ddq0 + m11 * ddq1 + h1 + f1
        self.ddq0_rad_s2 = ddq0
        self.ddq1_rad_s2 = ddq1
        lim0, lim1 = self.tau_max_nm
        if t0 > lim0 or t0 < -lim0:
            t0 = math.copysign(lim0, t0)
            status |= _SATURATED
        if t1 > lim1 or t1 < -lim1:
            t1 = math.copysign(lim1, t1)
            status |= _SATURATED
        if t0 != t0 or t1 != t1:  # NaN from a NaN input: command nothing
            t0 = t1 = 0.0
            status |= _SINGULAR
        self.tau0_nm = t0
        self.tau1_nm = t1
        return status


# --------------------------------------------------------------------------- envelope


@dataclass(frozen=True)
class EnvelopeReport:
    """Worst feedforward torque along a path as a fraction of each joint's limit."""

    worst_ratio: tuple[float, float]  #: max |τ_i| / τ_max_i over all samples
    worst_s_m: tuple[float, float]  #: path coordinate [m] of each joint's worst sample
    worst_joint_speed_ratio: tuple[float, float]  #: max |q̇_i| / q̇_max_i
    samples: int

    def to_json_dict(self) -> dict[str, object]:
        return {
            "worst_torque_ratio": list(self.worst_ratio),
            "worst_s_m": list(self.worst_s_m),
            "worst_joint_speed_ratio": list(self.worst_joint_speed_ratio),
            "samples": self.samples,
        }


#: path sample -> (x, y, tx, ty, kappa·nx, kappa·ny): position [m], unit tangent, and the
#: curvature vector [1/m] (the normal times the curvature) at arc length s [m].
PathSampler = Callable[[float], tuple[float, float, float, float, float, float]]
#: (x, y) [m] -> joint angles [rad]; raises TrialError when unreachable
InverseKinematics = Callable[[float, float], tuple[float, float]]


def torque_envelope(
    model: pin.Model,
    frame_id: int,
    ik: InverseKinematics,
    sample_path: PathSampler,
    length_m: float,
    speed_mps: float,
    accel_mps2: float,
    tau_max_nm: Sequence[float],
    joint_speed_max_rad_s: Sequence[float],
    fraction: float = 1.0,
    samples: int = 201,
) -> EnvelopeReport:
    """Check that the path can be followed within the torque and joint speed limits.

    At each of ``samples`` points of the path [0, length_m] the feedforward torque is
    evaluated at the worst-case speed ``speed_mps`` [m/s] along the tangent with tangential
    acceleration ±``accel_mps2`` [m/s²] (plus the centripetal κ·v²). Raises TrialError naming
    the joint, the place and the numbers when a torque exceeds ``fraction`` of its limit, a
    joint speed its limit, or a point is unreachable. Returns the report otherwise.
    """
    if samples < 2 or length_m <= 0:
        raise ConfigError("path", length_m, "a path of positive length sampled at >= 2 points")
    ct = ComputedTorque(model, frame_id, 1.0, 1.0, (1e30, 1e30))
    worst = [0.0, 0.0]
    worst_s = [0.0, 0.0]
    worst_qd = [0.0, 0.0]
    q = np.zeros(2)
    dq = np.zeros(2)
    xr = np.zeros(2)
    vr = np.zeros(2)
    ar = np.zeros(2)
    for i in range(samples):
        s = length_m * i / (samples - 1)
        x, y, tx, ty, kx, ky = sample_path(s)
        try:
            q[0], q[1] = ik(x, y)
        except TrialError as exc:
            raise TrialError(
                f"the path point s = {s:.3f} m at ({x:.3f}, {y:.3f}) m is outside the arm's "
                f"workspace ({exc}): move path.start_m/end_m inside the reachable area"
            ) from None
        dq[:] = 0.0
        j00, j01, j10, j11 = ct.kinematics(q, dq)
        det = j00 * j11 - j01 * j10
        if abs(det) < SINGULAR_DET_M2:
            raise TrialError(
                f"the path point s = {s:.3f} m at ({x:.3f}, {y:.3f}) m is at a singularity "
                f"(|det J| = {abs(det):.2e} m²): keep the path away from full stretch/fold"
            )
        vx, vy = tx * speed_mps, ty * speed_mps
        dq[0] = (j11 * vx - j01 * vy) / det
        dq[1] = (-j10 * vx + j00 * vy) / det
        for k in range(2):
            worst_qd[k] = max(worst_qd[k], abs(float(dq[k])) / joint_speed_max_rad_s[k])
        for sign in (1.0, -1.0):
            xr[0], xr[1] = x, y
            vr[0], vr[1] = vx, vy
            ar[0] = sign * accel_mps2 * tx + kx * speed_mps * speed_mps
            ar[1] = sign * accel_mps2 * ty + ky * speed_mps * speed_mps
            ct.update(q, dq, xr, vr, ar)  # x, v equal the reference: pure feedforward
            for k in range(2):
                r = abs((ct.tau0_nm, ct.tau1_nm)[k]) / tau_max_nm[k]
                if r > worst[k]:
                    worst[k] = r
                    worst_s[k] = s
    report = EnvelopeReport(
        (worst[0], worst[1]), (worst_s[0], worst_s[1]), (worst_qd[0], worst_qd[1]), samples
    )
    _refuse_beyond_limits(
        report, speed_mps, accel_mps2, tau_max_nm, joint_speed_max_rad_s, fraction
    )
    return report


def _refuse_beyond_limits(
    report: EnvelopeReport,
    speed_mps: float,
    accel_mps2: float,
    tau_max_nm: Sequence[float],
    joint_speed_max_rad_s: Sequence[float],
    fraction: float,
) -> None:
    """TrialError naming the joint and the numbers when the envelope exceeds a limit."""
    worst, worst_s, worst_qd = report.worst_ratio, report.worst_s_m, report.worst_joint_speed_ratio
    names = ("shoulder", "elbow")
    for k in range(2):
        if worst[k] > fraction:
            raise TrialError(
                f"the {names[k]} torque needed at s = {worst_s[k]:.3f} m is "
                f"{worst[k] * tau_max_nm[k]:.2f} N·m, over {fraction:.0%} of its limit "
                f"{tau_max_nm[k]:.2f} N·m (speed {speed_mps:.3f} m/s, acceleration "
                f"{accel_mps2:.2f} m/s²): lower path.accel_mps2 or raise the torque limit"
            )
        if worst_qd[k] > 1.0:
            raise TrialError(
                f"the {names[k]} joint speed needed is "
                f"{worst_qd[k] * joint_speed_max_rad_s[k]:.2f} "
                f"rad/s, over its limit {joint_speed_max_rad_s[k]:.2f} rad/s at "
                f"{speed_mps:.3f} m/s: lower path.accel_mps2 or shorten the search"
            )
