"""The identification's excitation: a finite Fourier series per joint (Swevers et al.) that
starts and ends at rest at the start pose, its limits, and its design.

:func:`design_excitation` optimises the coefficients for the condition number of the base
regressor (:mod:`control.identification`) and scales the excitation to the largest motion
that stays inside the joint, speed and torque limits with margin; :func:`check_excitation`
verifies that, densely, before anything moves. Configuration time only (allocates, may
raise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import null_space
from scipy.optimize import minimize

from control.identification import (
    JOINT_NAMES,
    N_JOINTS,
    BaseParameters,
    standard_parameters,
    standard_regressor,
)
from drivers.errors import TrialError


@dataclass(frozen=True)
class FourierExcitation:
    """q_i(t) = q0_i + Σ_l (a_il sin(ω_l t) − b_il cos(ω_l t)) / ω_l + Σ_l b_il / ω_l with
    ω_l = 2π·l·f₀: speeds q̇_i = Σ_l a_il cos(ω_l t) + b_il sin(ω_l t) [rad/s]. The
    coefficients satisfy Σ_l a_il = 0 and Σ_l ω_l b_il = 0: at t = 0 (and after every
    period) the arm is at q0 with zero speed and acceleration."""

    q0_rad: tuple[float, float]
    base_frequency_hz: float
    a_rad_s: np.ndarray  #: (2, L)
    b_rad_s: np.ndarray  #: (2, L)
    periods: int

    @property
    def duration_s(self) -> float:
        return self.periods / self.base_frequency_hz

    @property
    def omegas_rad_s(self) -> np.ndarray:
        harmonics = self.a_rad_s.shape[1]
        result: np.ndarray = 2.0 * math.pi * self.base_frequency_hz * np.arange(1, harmonics + 1)
        return result

    def sample(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇, q̈) at times t_s [s], each (N, 2) [rad, rad/s, rad/s²]."""
        t = np.asarray(t_s, dtype=float).reshape(-1, 1)
        w = self.omegas_rad_s.reshape(1, -1)
        s, c = np.sin(w * t), np.cos(w * t)
        q0 = np.asarray(self.q0_rad).reshape(1, -1)
        a, b = self.a_rad_s, self.b_rad_s
        q = q0 + (s / w) @ a.T - (c / w) @ b.T + (b / w).sum(axis=1).reshape(1, -1)
        dq = c @ a.T + s @ b.T
        ddq = -(s * w) @ a.T + (c * w) @ b.T
        return q, dq, ddq

    def scaled(self, factor: float) -> FourierExcitation:
        """The same shape with every excursion from q0 times ``factor``."""
        return FourierExcitation(
            self.q0_rad,
            self.base_frequency_hz,
            self.a_rad_s * factor,
            self.b_rad_s * factor,
            self.periods,
        )


@dataclass(frozen=True)
class ExcitationLimits:
    """What the excitation must stay inside, margins included.

    joint_limits_rad: configured [lower, upper] per joint; position_margin_rad inside them;
    elbow_min_rad: the elbow stays at least this far from straight (0) on its side
    (elbow_sign): away from the singularity; speed and torque: at most these fractions of
    the configured limits (torques predicted with the controller's model)."""

    joint_limits_rad: tuple[tuple[float, float], tuple[float, float]]
    max_speed_rad_s: tuple[float, float]
    max_torque_nm: tuple[float, float]
    position_margin_rad: float
    speed_fraction: float
    torque_fraction: float
    elbow_sign: int
    elbow_min_rad: float

    def position_bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """The allowed [lower, upper] per joint with the margins (and the elbow's side)."""
        m = self.position_margin_rad
        (l0, h0), (l1, h1) = self.joint_limits_rad
        l1, h1 = l1 + m, h1 - m
        if self.elbow_sign > 0:
            l1 = max(l1, self.elbow_min_rad)
        else:
            h1 = min(h1, -self.elbow_min_rad)
        return (l0 + m, h0 - m), (l1, h1)


def inverse_dynamics_nm(
    model: pin.Model,
    q: np.ndarray,
    dq: np.ndarray,
    ddq: np.ndarray,
    coulomb_smoothing_rad_s: float,
) -> np.ndarray:
    """Joint torques (N, 2) [N·m] of the model along (q, q̇, q̈): rigid body, rotors, friction."""
    w = standard_regressor(model, q, dq, ddq, coulomb_smoothing_rad_s)
    result: np.ndarray = (w @ standard_parameters(model)).reshape(-1, N_JOINTS)
    return result


@dataclass(frozen=True)
class ExcitationCheck:
    """How far an excitation goes: worst ratios to the allowed values (≤ 1 fits)."""

    position_ratio: tuple[float, float]  #: max excursion / room to the bound, per joint
    speed_ratio: tuple[float, float]
    torque_ratio: tuple[float, float]
    peak_torque_nm: tuple[float, float]
    q_range_rad: tuple[tuple[float, float], tuple[float, float]]

    def worst(self) -> tuple[float, str, int]:
        """(ratio, limit kind, joint) of the binding limit."""
        cands = [
            (r, kind, j)
            for kind, rs in (
                ("position", self.position_ratio),
                ("speed", self.speed_ratio),
                ("torque", self.torque_ratio),
            )
            for j, r in enumerate(rs)
        ]
        return max(cands)


def measure_excitation(
    model: pin.Model,
    exc: FourierExcitation,
    limits: ExcitationLimits,
    coulomb_smoothing_rad_s: float,
    t_s: np.ndarray,
) -> ExcitationCheck:
    """The excitation's worst ratios to the limits at the sample times t_s [s]."""
    q, dq, ddq = exc.sample(t_s)
    tau = inverse_dynamics_nm(model, q, dq, ddq, coulomb_smoothing_rad_s)
    bounds = limits.position_bounds()
    pos, spd, trq, peak, rng = [], [], [], [], []
    for j in range(N_JOINTS):
        lo, hi = bounds[j]
        q0 = exc.q0_rad[j]
        up = float(q[:, j].max()) - q0
        down = q0 - float(q[:, j].min())
        ratio_up = up / (hi - q0) if hi > q0 else math.inf
        ratio_down = down / (q0 - lo) if q0 > lo else math.inf
        pos.append(max(ratio_up, ratio_down))
        spd.append(
            float(np.abs(dq[:, j]).max()) / (limits.speed_fraction * limits.max_speed_rad_s[j])
        )
        peak.append(float(np.abs(tau[:, j]).max()))
        trq.append(peak[-1] / (limits.torque_fraction * limits.max_torque_nm[j]))
        rng.append((float(q[:, j].min()), float(q[:, j].max())))
    return ExcitationCheck(
        (pos[0], pos[1]),
        (spd[0], spd[1]),
        (trq[0], trq[1]),
        (peak[0], peak[1]),
        (rng[0], rng[1]),
    )


def _fit_scale(
    model: pin.Model,
    shape: FourierExcitation,
    limits: ExcitationLimits,
    smoothing: float,
    t_s: np.ndarray,
) -> tuple[float, ExcitationCheck]:
    """The largest factor (≤ 1 of the limits) the excitation shape can be scaled by: linear
    for positions and speeds, bisection for the torque (quadratic in the scale)."""
    unit = measure_excitation(model, shape, limits, smoothing, t_s)
    s = 1.0 / max(max(unit.position_ratio), max(unit.speed_ratio), 1e-12)
    check = measure_excitation(model, shape.scaled(s), limits, smoothing, t_s)
    if max(check.torque_ratio) <= 1.0:
        return s, check
    lo, hi = 0.0, s
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if (
            max(measure_excitation(model, shape.scaled(mid), limits, smoothing, t_s).torque_ratio)
            <= 1.0
        ):
            lo = mid
        else:
            hi = mid
    return lo, measure_excitation(model, shape.scaled(lo), limits, smoothing, t_s)


def _constraint_basis(omegas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases of the a and b coefficients meeting Σ a_l = 0 and Σ ω_l b_l = 0."""
    return null_space(np.ones((1, len(omegas)))), null_space(omegas.reshape(1, -1))


def _shape(
    z: np.ndarray, q0: tuple[float, float], f0: float, omegas: np.ndarray, periods: int
) -> FourierExcitation:
    na, nb = _constraint_basis(omegas)
    k = na.shape[1]
    zz = z.reshape(N_JOINTS, 2 * k)
    a = zz[:, :k] @ na.T
    b = zz[:, k:] @ nb.T
    return FourierExcitation(q0, f0, a, b, periods)


#: the designed excitation is scaled to this fraction of the largest one the design grid
#: allows (between its samples a limit may be touched a little earlier)
DESIGN_BACKOFF = 0.95


@dataclass(frozen=True)
class ExcitationDesign:
    """The designed excitation, its condition number and how close it comes to the limits."""

    excitation: FourierExcitation
    condition: float
    check: ExcitationCheck
    evaluations: int


def excitation_condition(
    model: pin.Model,
    base: BaseParameters,
    exc: FourierExcitation,
    smoothing: float,
    t_s: np.ndarray,
) -> float:
    """Condition number of the base regressor along the excitation at times t_s [s]."""
    q, dq, ddq = exc.sample(t_s)
    wb = base.regressor(standard_regressor(model, q, dq, ddq, smoothing))
    return float(np.linalg.cond(wb))


def design_excitation(
    model: pin.Model,
    base: BaseParameters,
    q0_rad: tuple[float, float],
    limits: ExcitationLimits,
    coulomb_smoothing_rad_s: float,
    *,
    base_frequency_hz: float,
    harmonics: int,
    periods: int,
    seed: int,
    evaluations: int,
    design_samples: int = 120,
) -> ExcitationDesign:
    """A Fourier excitation at q0 optimised for the condition number of the base regressor
    (Nelder–Mead over the coefficients that keep the start and end at rest, each candidate
    scaled to the largest motion inside the limits), from a seeded random start."""
    omegas = 2.0 * math.pi * base_frequency_hz * np.arange(1, harmonics + 1)
    t = np.linspace(0.0, 1.0 / base_frequency_hz, design_samples, endpoint=False)
    dim = N_JOINTS * 2 * (harmonics - 1)
    rng = np.random.default_rng(seed)
    z0 = rng.standard_normal(dim)

    def scaled(z: np.ndarray) -> tuple[FourierExcitation, ExcitationCheck]:
        shape = _shape(z, q0_rad, base_frequency_hz, omegas, periods)
        s, check = _fit_scale(model, shape, limits, coulomb_smoothing_rad_s, t)
        return shape.scaled(s), check

    def cost(z: np.ndarray) -> float:
        if not np.all(np.isfinite(z)) or float(np.linalg.norm(z)) < 1e-9:
            return 1e6
        exc, _ = scaled(z)
        c = excitation_condition(model, base, exc, coulomb_smoothing_rad_s, t)
        return math.log10(c) if math.isfinite(c) else 1e6

    res = minimize(
        cost,
        z0,
        method="Nelder-Mead",
        options={"maxfev": evaluations, "xatol": 1e-4, "fatol": 1e-4},
    )
    exc, _ = scaled(np.asarray(res.x))
    exc = exc.scaled(DESIGN_BACKOFF)  # the design grid is coarse: stay clear of the limits
    check = measure_excitation(model, exc, limits, coulomb_smoothing_rad_s, t)
    cond = excitation_condition(model, base, exc, coulomb_smoothing_rad_s, t)
    return ExcitationDesign(exc, cond, check, int(res.nfev))


def check_excitation(
    model: pin.Model,
    exc: FourierExcitation,
    limits: ExcitationLimits,
    coulomb_smoothing_rad_s: float,
    period_s: float,
) -> ExcitationCheck:
    """Verify the excitation at every control period: TrialError in one line naming the
    joint, the limit and the numbers when it leaves a limit (margins included)."""
    t = np.arange(0.0, 1.0 / exc.base_frequency_hz, period_s)
    check = measure_excitation(model, exc, limits, coulomb_smoothing_rad_s, t)
    ratio, kind, j = check.worst()
    if ratio <= 1.0 + 1e-9:
        return check
    name = JOINT_NAMES[j]
    if kind == "position":
        lo, hi = limits.position_bounds()[j]
        qlo, qhi = check.q_range_rad[j]
        raise TrialError(
            f"the excitation would leave the {name} joint limits: it needs "
            f"[{qlo:.3f}, {qhi:.3f}] rad, arm.joint_limits_rad[{j}] with its "
            f"{limits.position_margin_rad:g} rad margin allows [{lo:.3f}, {hi:.3f}] rad; "
            "widen the limits or move the start pose"
        )
    if kind == "speed":
        raise TrialError(
            f"the excitation would move the {name} at {ratio * limits.speed_fraction:.0%} of "
            f"arm.max_joint_speed_rad_s[{j}] = {limits.max_speed_rad_s[j]:g} rad/s, over the "
            f"{limits.speed_fraction:.0%} allowed"
        )
    raise TrialError(
        f"the excitation would need {check.peak_torque_nm[j]:.2f} N·m at the {name}, over "
        f"{limits.torque_fraction:.0%} of its torque limit {limits.max_torque_nm[j]:.2f} N·m"
    )


