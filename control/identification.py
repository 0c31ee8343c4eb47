"""Dynamic identification of the arm: excitation design, regressor, base parameters, fit.

The rigid-body dynamics are linear in the standard parameters of each link (Pinocchio's
``Inertia.toDynamicParameters``: m, m·c_x, m·c_y, m·c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz
about the joint frame)::

    τ = Y(q, q̇, q̈) θ + I_a q̈ + b q̇ + F_c tanh(q̇ / ε)

with ``Y`` from ``pin.computeJointTorqueRegressor``, the rotor inertia (armature) ``I_a``,
the viscous friction ``b`` and the smoothed Coulomb friction ``F_c`` per joint (ε is
``ArmConfig.coulomb_smoothing_rad_s``, the model the controller feeds forward). Together:
:func:`standard_regressor` (2 rows per sample, :data:`N_STANDARD` columns).

Not every standard parameter shows in the torques of a planar arm in a horizontal plane (no
gravity): only combinations of them do. :func:`base_parameters` finds them by QR with column
pivoting of the regressor stacked over random states (Gautier's method): ``r`` independent
columns and the matrix ``K`` with β = K θ, so that ``W θ = W[:, independent] β``.

The excitation (:class:`FourierExcitation`) is a finite Fourier series per joint (Swevers
et al.) that starts and ends at rest at the start pose; :func:`design_excitation`
optimises its coefficients for the condition number of the base regressor and scales it to
the largest motion that stays inside the joint, speed and torque limits with margin;
:func:`check_excitation` verifies that, densely, before anything moves.

:func:`fit` is the least-squares estimate of β with standard errors, the condition number
and the residual torque; :func:`differentiate` gives joint speeds and accelerations from
encoder positions with a zero-phase (``scipy.signal.filtfilt``) Butterworth filter.

Everything here is pure numerics on a Pinocchio model (configuration and analysis time: it
allocates and may raise; never in the 1 kHz cycle).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from scipy.linalg import qr
from scipy.signal import butter, filtfilt

from drivers.errors import TrialError

#: Pinocchio's order of a link's standard dynamic parameters (Inertia.toDynamicParameters)
LINK_PARAMETERS = ("m", "mx", "my", "mz", "ixx", "ixy", "iyy", "ixz", "iyz", "izz")
JOINT_NAMES = ("shoulder", "elbow")
N_JOINTS = 2
#: standard parameters: 10 per link, then armature, viscous and Coulomb friction per joint
N_STANDARD = 10 * N_JOINTS + 3 * N_JOINTS


def standard_names() -> tuple[str, ...]:
    """Names of the standard parameters, in the regressor's column order."""
    names = [f"link{j + 1}.{p}" for j in range(N_JOINTS) for p in LINK_PARAMETERS]
    for kind in ("armature", "viscous", "coulomb"):
        names += [f"{kind}.{JOINT_NAMES[j]}" for j in range(N_JOINTS)]
    return tuple(names)


def standard_parameters(model: pin.Model) -> np.ndarray:
    """The standard parameter vector θ of a model (links, armature, friction)."""
    links = [np.asarray(model.inertias[j].toDynamicParameters()) for j in (1, 2)]
    return np.concatenate(
        [
            *links,
            np.asarray(model.armature, dtype=float),
            np.asarray(model.damping, dtype=float),
            np.asarray(model.friction, dtype=float),
        ]
    )


def standard_regressor(
    model: pin.Model,
    q_rad: np.ndarray,
    dq_rad_s: np.ndarray,
    ddq_rad_s2: np.ndarray,
    coulomb_smoothing_rad_s: float,
) -> np.ndarray:
    """The regressor W (2N x N_STANDARD) of N samples (arrays N x 2): rows 2k, 2k+1 are the
    shoulder and elbow torque of sample k, W θ the joint torques [N·m]."""
    q = np.asarray(q_rad, dtype=float).reshape(-1, N_JOINTS)
    dq = np.asarray(dq_rad_s, dtype=float).reshape(-1, N_JOINTS)
    ddq = np.asarray(ddq_rad_s2, dtype=float).reshape(-1, N_JOINTS)
    n = q.shape[0]
    data = model.createData()
    w = np.zeros((N_JOINTS * n, N_STANDARD))
    links = 10 * N_JOINTS
    for k in range(n):
        rows = slice(N_JOINTS * k, N_JOINTS * k + N_JOINTS)
        w[rows, :links] = pin.computeJointTorqueRegressor(model, data, q[k], dq[k], ddq[k])
    for j in range(N_JOINTS):
        w[j::N_JOINTS, links + j] = ddq[:, j]
        w[j::N_JOINTS, links + N_JOINTS + j] = dq[:, j]
        w[j::N_JOINTS, links + 2 * N_JOINTS + j] = np.tanh(dq[:, j] / coulomb_smoothing_rad_s)
    return w


# --------------------------------------------------------------------------- base parameters


@dataclass(frozen=True)
class BaseParameters:
    """The identifiable combinations β = K θ of the standard parameters θ.

    ``independent``: the regressor columns that span it (W_b = W[:, independent]);
    ``combination``: K (r x N_STANDARD); ``names``: each β as its combination of θ.
    """

    independent: tuple[int, ...]
    combination: np.ndarray
    names: tuple[str, ...]

    @property
    def count(self) -> int:
        return len(self.independent)

    def of(self, theta: np.ndarray) -> np.ndarray:
        """β of a standard parameter vector θ."""
        result: np.ndarray = self.combination @ np.asarray(theta, dtype=float)
        return result

    def regressor(self, w_standard: np.ndarray) -> np.ndarray:
        """The base regressor W_b of a standard regressor W."""
        result: np.ndarray = w_standard[:, list(self.independent)]
        return result


def _combination_name(row: np.ndarray, names: Sequence[str]) -> str:
    terms = []
    for i in np.argsort(-np.abs(row)):
        c = float(row[i])
        if abs(c) < 1e-9:
            break
        coef = "" if abs(c - 1.0) < 1e-9 else f"{c:.4g}·"
        terms.append(f"{coef}{names[i]}")
    return " + ".join(terms).replace("+ -", "- ")


def base_parameters(
    model: pin.Model,
    coulomb_smoothing_rad_s: float,
    samples: int = 400,
    seed: int = 0,
    rtol: float = 1e-8,
) -> BaseParameters:
    """Base parameters of ``model``'s structure: QR with column pivoting of the standard
    regressor stacked over ``samples`` random states (joint angles over a full turn, speeds
    and accelerations standard normal). A column whose |R_jj| is below rtol·|R_00| depends
    on the previous ones: β = θ_b + R₁⁻¹R₂ θ_d."""
    rng = np.random.default_rng(seed)
    q = rng.uniform(-math.pi, math.pi, (samples, N_JOINTS))
    dq = rng.standard_normal((samples, N_JOINTS))
    ddq = rng.standard_normal((samples, N_JOINTS))
    w = standard_regressor(model, q, dq, ddq, coulomb_smoothing_rad_s)
    _, r_mat, piv = qr(w, mode="economic", pivoting=True)
    diag = np.abs(np.diag(r_mat))
    rank = int(np.sum(diag > rtol * diag[0]))
    r1, r2 = r_mat[:rank, :rank], r_mat[:rank, rank:]
    k_perm = np.hstack([np.eye(rank), np.linalg.solve(r1, r2)])
    k_perm[np.abs(k_perm) < 1e-10] = 0.0
    combination = np.zeros((rank, w.shape[1]))
    combination[:, piv] = k_perm
    names = standard_names()
    order = np.argsort(piv[:rank])  # report in the standard order of the leading column
    independent = tuple(int(piv[i]) for i in order)
    combination = combination[order]
    return BaseParameters(
        independent, combination, tuple(_combination_name(row, names) for row in combination)
    )


# --------------------------------------------------------------------------- the fit


def butter_filter(
    period_s: float, cutoff_hz: float, order: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Butterworth low-pass coefficients (b, a) for samples every period_s [s]."""
    b, a = butter(order, cutoff_hz, btype="low", fs=1.0 / period_s)
    return np.asarray(b), np.asarray(a)


def zero_phase(x: np.ndarray, filt: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """x (N, ...) filtered forwards and backwards along axis 0 (no phase lag)."""
    result: np.ndarray = filtfilt(filt[0], filt[1], x, axis=0)
    return result


def differentiate(
    q_rad: np.ndarray, period_s: float, filt: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(q, q̇, q̈) from encoder positions (N, 2) sampled every period_s [s]: zero-phase
    low-pass, then central differences."""
    qf = zero_phase(np.asarray(q_rad, dtype=float), filt)
    dq = np.gradient(qf, period_s, axis=0)
    ddq = np.gradient(dq, period_s, axis=0)
    return qf, dq, ddq


@dataclass(frozen=True)
class FitResult:
    """The least-squares estimate of the base parameters."""

    beta: np.ndarray  #: estimated base parameters
    stderr: np.ndarray  #: their standard errors (σ² (W_bᵀ W_b)⁻¹)
    condition: float  #: condition number of the base regressor of the data
    residual_rms_nm: tuple[float, float]  #: per joint
    tau_measured_nm: np.ndarray  #: (N, 2)
    tau_predicted_nm: np.ndarray  #: (N, 2)
    samples: int
    rows_fitted: int  #: joint torque samples in the fit (of 2 · samples)


def fit(
    base: BaseParameters,
    w_standard: np.ndarray,
    tau_nm: np.ndarray,
    rows: np.ndarray | None = None,
    correlated_samples: float = 1.0,
) -> FitResult:
    """Ordinary least squares of the stacked torques (N, 2) on the base regressor, on the
    stacked rows ``rows`` selects (a boolean mask of 2N; None: all). The residuals of
    low-pass-filtered data are correlated over about ``correlated_samples`` samples: the
    covariance of the estimate is scaled by it (an effective-sample-size correction), so that
    the standard errors are not those of 2N independent samples. Rows left out read NaN in
    ``tau_measured_nm``/``tau_predicted_nm``."""
    wb_all = base.regressor(w_standard)
    y_all = np.asarray(tau_nm, dtype=float).reshape(-1)
    sel = np.ones(len(y_all), dtype=bool) if rows is None else np.asarray(rows, dtype=bool)
    wb, y = wb_all[sel], y_all[sel]
    if len(y) <= wb.shape[1]:
        raise TrialError(f"{len(y)} torque samples cannot identify {wb.shape[1]} parameters")
    beta, _, rank, sv = np.linalg.lstsq(wb, y, rcond=None)
    if rank < wb.shape[1]:
        raise TrialError(
            f"the recorded motion does not identify the model: the base regressor has rank "
            f"{rank} of {wb.shape[1]}"
        )
    resid = y - wb @ beta
    dof = max(len(y) - wb.shape[1], 1)
    sigma2 = float(resid @ resid) / dof
    cov = max(correlated_samples, 1.0) * sigma2 * np.linalg.inv(wb.T @ wb)
    measured = np.where(sel, y_all, np.nan).reshape(-1, N_JOINTS)
    predicted = np.where(sel, wb_all @ beta, np.nan).reshape(-1, N_JOINTS)
    r = measured - predicted
    rms = np.sqrt(np.nanmean(r * r, axis=0))
    return FitResult(
        beta,
        np.sqrt(np.diag(cov)),
        float(sv[0] / sv[-1]),
        (float(rms[0]), float(rms[1])),
        measured,
        predicted,
        y_all.size // N_JOINTS,
        len(y),
    )


def delayed(x: np.ndarray, delay_samples: float) -> np.ndarray:
    """x (N, ...) delayed by a (fractional) number of samples, linear interpolation; the
    first samples repeat x[0]."""
    n = x.shape[0]
    t = np.arange(n) - float(delay_samples)
    i0 = np.clip(np.floor(t).astype(int), 0, n - 1)
    i1 = np.clip(i0 + 1, 0, n - 1)
    f = np.clip(t - np.floor(t), 0.0, 1.0).reshape(-1, *([1] * (x.ndim - 1)))
    f = np.where((t < 0).reshape(f.shape), 0.0, f)
    result: np.ndarray = (1.0 - f) * x[i0] + f * x[i1]
    return result


#: a position sample whose second difference exceeds this many times the 99th percentile
#: of all of them is not a measurement (see :func:`despike`)
SPIKE_FACTOR = 10.0


def despike(q_rad: np.ndarray) -> tuple[np.ndarray, int]:
    """Positions (N, 2) with the samples that are not measurements replaced by linear
    interpolation: when a drive's TPDO comes late the loop records its previous sample again
    (``control.feedback``), and differentiated twice that would be an acceleration spike.
    Flagged: a sample equal to its predecessor while the joint moves (more than one encoder
    step per period on either side), and samples (with their neighbours) whose second
    difference exceeds SPIKE_FACTOR times the 99th percentile of the second differences.
    Returns (positions, samples replaced)."""
    q = np.array(q_rad, dtype=float)
    n = q.shape[0]
    idx = np.arange(n)
    replaced = 0
    for j in range(q.shape[1]):
        x = q[:, j]
        d2 = np.zeros(n)
        d2[1:-1] = np.abs(x[:-2] - 2.0 * x[1:-1] + x[2:])
        big = d2 > SPIKE_FACTOR * max(float(np.percentile(d2[1:-1], 99.0)), 1e-12)
        bad = big.copy()
        bad[1:] |= big[:-1]
        bad[:-1] |= big[1:]
        steps = np.abs(np.diff(x))
        count = float(steps[steps > 0].min()) if np.any(steps > 0) else 0.0
        stale = np.zeros(n, dtype=bool)
        stale[1:-1] = (x[1:-1] == x[:-2]) & (np.abs(x[2:] - x[:-2]) > 2.0 * count)
        bad |= stale
        if bad.any() and not bad.all():
            q[bad, j] = np.interp(idx[bad], idx[~bad], x[~bad])
            replaced += int(bad.sum())
    return q, replaced


#: commanded torque to the torque acting at a feedback sample, in periods: a CST drive
#: applies the command of cycle k from SYNC k+1 to SYNC k+2 (one-cycle delay), so the torque
#: acting around sample k is the mean of the commands of cycles k-2 and k-1
CST_DELAY_PERIODS = 1.5


def fit_samples(
    model: pin.Model,
    base: BaseParameters,
    q_rad: np.ndarray,
    tau_cmd_nm: np.ndarray,
    period_s: float,
    coulomb_smoothing_rad_s: float,
    *,
    cutoff_hz: float,
    trim_s: float,
    min_speed_rad_s: float = 0.0,
    delay_periods: tuple[float, float] = (CST_DELAY_PERIODS, CST_DELAY_PERIODS),
) -> FitResult:
    """The fit of encoder positions and commanded torques (N x 2, one row per control
    period): the positions despiked (:func:`despike`), the torques shifted by the actuation
    delay of each joint [periods] (the CST delay, plus the drive's current-loop time
    constant), both filtered with the same
    zero-phase low-pass, speeds and accelerations by central differences, the edges trimmed
    and each joint's torque left out where that joint moves slower than min_speed_rad_s
    (there Coulomb friction switches, faster than the low-pass passes), least squares on the
    base regressor with standard errors for the filter's correlation."""
    q = np.asarray(q_rad, dtype=float)
    if q.shape[0] < 10:
        raise TrialError(f"{q.shape[0]} samples are too few to identify the model")
    filt = butter_filter(period_s, cutoff_hz)
    qf, dq, ddq = differentiate(despike(q)[0], period_s, filt)
    cmd = np.asarray(tau_cmd_nm, dtype=float)
    shifted = np.column_stack([delayed(cmd[:, j], delay_periods[j]) for j in range(N_JOINTS)])
    tau = zero_phase(shifted, filt)
    k = round(trim_s / period_s)
    sl = slice(k, q.shape[0] - k)
    # a joint's torque row is fitted while that joint moves: its Coulomb friction switches
    # at rest, faster than the low-pass passes
    rows = (np.abs(dq[sl]) >= min_speed_rad_s).reshape(-1)
    if int(rows.sum()) < 10:
        raise TrialError(
            f"{int(rows.sum())} samples are left to fit after identify.trim_s and "
            "identify.min_speed_rad_s: lower them or lengthen the excitation"
        )
    w = standard_regressor(model, qf[sl], dq[sl], ddq[sl], coulomb_smoothing_rad_s)
    correlated = 1.0 / (2.0 * cutoff_hz * period_s)  # samples per independent one
    return fit(base, w, tau[sl], rows, correlated)


# --------------------------------------------------------------------------- back to a model


@dataclass(frozen=True)
class PhysicalModel:
    """A physically consistent full parameter set: per moving body mass [kg], centre of mass
    [m] in the joint frame and inertia about it [kg·m²] (ixx, iyy, izz, ixy, ixz, iyz); per
    joint rotor inertia [kg·m²], viscous [N·m·s/rad] and Coulomb [N·m] friction."""

    mass_kg: tuple[float, float]
    com_m: tuple[tuple[float, float, float], tuple[float, float, float]]
    inertia_kgm2: tuple[tuple[float, ...], tuple[float, ...]]
    armature_kgm2: tuple[float, float]
    viscous_nms_per_rad: tuple[float, float]
    coulomb_nm: tuple[float, float]


def _consistent_inertia(tensor: np.ndarray, nominal: np.ndarray) -> np.ndarray:
    """The inertia about the COM with its in-plane moment izz as given and the out-of-plane
    moments (which a planar arm's torques never show) the nominal ones, raised where the
    triangle inequality needs it."""
    out = nominal.copy()
    izz = float(tensor[2, 2])
    out[2, 2] = izz
    out[0, 2] = out[2, 0] = float(tensor[0, 2])
    out[1, 2] = out[2, 1] = float(tensor[1, 2])
    # ixx + iyy >= izz, izz + ixx >= iyy, izz + iyy >= ixx: raise ixx, iyy evenly if needed
    need = izz - (out[0, 0] + out[1, 1])
    if need > 0:
        out[0, 0] += 0.5 * need * 1.01
        out[1, 1] += 0.5 * need * 1.01
    for a, b in ((0, 1), (1, 0)):
        if out[a, a] > out[b, b] + izz:
            out[a, a] = out[b, b] + izz
    return out


def _project(theta: np.ndarray, kmat: np.ndarray, beta: np.ndarray, free: np.ndarray) -> np.ndarray:
    """θ moved by the least-norm change of its ``free`` entries that makes K θ = β."""
    out = theta.copy()
    out[free] += np.linalg.pinv(kmat[:, free]) @ (beta - kmat @ theta)
    return out


def physical_model(model: pin.Model, base: BaseParameters, beta: np.ndarray) -> PhysicalModel:
    """A full parameter set that reproduces the base parameters β exactly, close to the
    nominal model θ₀: (1) the least-norm change θ = θ₀ + K⁺(β − K θ₀); (2) each link's mass,
    which the torques show only lumped with other parameters, scaled with its identified
    first moment (the centre of mass stays where the URDF puts it: a heavier link, not a
    longer one); (3) the least-norm change of the other parameters (masses and first moments
    held) that restores K θ = β; (4) the moments a planar arm's torques cannot show kept
    from the nominal model as far as physical consistency allows. TrialError when the result
    is not physical (a mass or an in-plane inertia not positive, a negative rotor inertia or
    friction)."""
    theta0 = standard_parameters(model)
    kmat = base.combination
    beta = np.asarray(beta, dtype=float)
    everything = np.arange(N_STANDARD)
    theta = _project(theta0, kmat, beta, everything)
    held = []
    for j in range(N_JOINTS):
        i = 10 * j
        mc0 = float(np.hypot(theta0[i + 1], theta0[i + 2]))
        if mc0 > 0:
            theta[i] = theta0[i] * float(np.hypot(theta[i + 1], theta[i + 2])) / mc0
        held += [i, i + 1, i + 2, i + 3]
    theta = _project(theta, kmat, beta, np.setdiff1d(everything, held))
    masses, coms, inertias = [], [], []
    for j in range(N_JOINTS):
        p = theta[10 * j : 10 * j + 10]
        link = pin.Inertia.FromDynamicParameters(p)
        nominal = model.inertias[j + 1]
        if not link.mass > 0:
            raise TrialError(
                f"the identified mass of link {j + 1} is {link.mass:.4g} kg: not physical"
            )
        tensor = _consistent_inertia(np.array(link.inertia), np.array(nominal.inertia))
        eig = np.linalg.eigvalsh(tensor)
        if eig[0] <= 0:
            raise TrialError(
                f"the identified inertia of link {j + 1} about its centre of mass is not "
                f"positive definite (izz = {tensor[2, 2]:.4g} kg·m²): not physical"
            )
        masses.append(float(link.mass))
        c = np.array(link.lever)
        coms.append((float(c[0]), float(c[1]), float(c[2])))
        inertias.append(
            tuple(
                float(v)
                for v in (
                    tensor[0, 0],
                    tensor[1, 1],
                    tensor[2, 2],
                    tensor[0, 1],
                    tensor[0, 2],
                    tensor[1, 2],
                )
            )
        )
    rest = theta[10 * N_JOINTS :]
    for name, values in (
        ("rotor inertia", rest[0:2]),
        ("viscous friction", rest[2:4]),
        ("Coulomb friction", rest[4:6]),
    ):
        if float(values.min()) < 0:
            raise TrialError(f"the identified {name} {values.tolist()} is negative: not physical")
    return PhysicalModel(
        (masses[0], masses[1]),
        (coms[0], coms[1]),
        (inertias[0], inertias[1]),
        (float(rest[0]), float(rest[1])),
        (float(rest[2]), float(rest[3])),
        (float(rest[4]), float(rest[5])),
    )
