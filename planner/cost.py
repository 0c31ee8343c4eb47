"""Expected and per-target cost of a search profile: time to detect the target plus return time.

With a sensing radius r [m] the detection of a target at z fires when the profile reaches
max(z − r, 0) (a target within r of the start is detected at once, at rest); the return
then goes from the reference state (s, v, a) at that instant to rest at z, as the return
model sees it (forward by up to r, or back when the profile has overshot z).

The expectation over a target density g on [0, L] is

    J = ∫₀ʳ g(z)·R(0, 0, 0 → z) dz + ∫ g(s(t) + r)·[t + R(s(t), v(t), a(t) → s(t) + r)]·v(t) dt

the second integral over the search time (until s = L − r), computed per segment with
Gauss–Legendre nodes in time (exact for the closed forms with the uniform density and the
ideal return: the integrand is then polynomial in t).
"""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import numpy.typing as npt

from planner.density import Density, uniform
from planner.errors import PlanningError
from planner.profiles import Profile
from planner.returns import IdealReturn, ReturnModel

FloatArray = npt.NDArray[np.float64]

#: Gauss–Legendre nodes per profile segment (and for the within-radius part)
DEFAULT_NODES = 16
#: panels over the search time when the integrand has kinks
DEFAULT_PANELS = 128


@cache
def _gauss(n: int) -> tuple[FloatArray, FloatArray]:
    """Nodes and weights on [0, 1]."""
    x, w = np.polynomial.legendre.leggauss(n)
    return 0.5 * (x + 1.0), 0.5 * w


def check_radius(sensor_radius_m: float, length_m: float) -> float:
    if not (math.isfinite(sensor_radius_m) and 0.0 <= sensor_radius_m < length_m):
        raise PlanningError(
            f"sensor radius {sensor_radius_m!r} m must be in [0, {length_m:g}) (less "
            "than the interval "
            "length); pass e.g. --sensor-radius 0.015"
        )
    return float(sensor_radius_m)


def _density_for(profile: Profile, density: Density | None) -> Density:
    if density is None:
        return uniform(profile.length_m)
    if abs(density.length_m - profile.length_m) > 1e-9 * max(1.0, profile.length_m):
        raise PlanningError(
            f"density covers 0..{density.length_m:g} m but the profile's interval is "
            f"{profile.length_m:g} m; "
            "give a density over the same length"
        )
    return density


def expected_time_s(
    profile: Profile,
    density: Density | None = None,
    return_model: ReturnModel | None = None,
    sensor_radius_m: float = 0.0,
    nodes: int = DEFAULT_NODES,
    panels: int = DEFAULT_PANELS,
) -> float:
    """Expected total time [s] (detection + return) over the target density (uniform by default).

    return_model defaults to ``IdealReturn(profile.accel_mps2)``. Unless the integrand is
    smooth, the search time is cut into about ``panels`` panels of ``nodes`` Gauss nodes.
    """
    g = _density_for(profile, density)
    ret = return_model if return_model is not None else IdealReturn(profile.accel_mps2)
    L = profile.length_m
    r = check_radius(sensor_radius_m, L)
    x, w = _gauss(nodes)
    total = 0.0
    if r > 0.0:
        xr, wr = _gauss(4 * nodes)
        z = r * xr
        zero = np.zeros_like(z)
        total += r * float(np.sum(wr * g.pdf(z) * ret.times_s(zero, zero, zero, z)))
    search_end_m = L - r
    t_end = profile.time_at_position(search_end_m)
    if not math.isfinite(t_end):
        raise PlanningError(
            f"profile {profile.policy!r} never reaches {search_end_m:g} m; it cannot "
            "find every target"
        )
    # A smooth integrand (closed form, uniform density, ideal return, r = 0) is integrated
    # exactly by one panel per segment; kinks (density knots, the return switching between
    # brake-first and accelerate-first, Ruckig's profile changes) need panels.
    smooth = r == 0.0 and isinstance(ret, IdealReturn) and g.s_m.size == 2
    panels_total = 1 if smooth else panels
    for seg in profile.segments:
        t0 = seg.t_start_s
        t1 = min(seg.t_end_s, t_end)
        if t1 <= t0:
            break
        k = max(1, math.ceil(panels_total * (t1 - t0) / t_end))
        edges = np.linspace(0.0, t1 - t0, k + 1)
        width = np.diff(edges)
        tau = (edges[:-1, None] + width[:, None] * x[None, :]).reshape(-1)
        wt = (width[:, None] * w[None, :]).reshape(-1)
        v = seg.v_start_mps + seg.accel_mps2 * tau
        s = seg.s_start_m + (seg.v_start_mps + 0.5 * seg.accel_mps2 * tau) * tau
        a = np.full_like(tau, seg.accel_mps2)
        ret_s = ret.times_s(s, v, a, s + r)
        total += float(np.sum(wt * g.pdf(s + r) * (t0 + tau + ret_s) * v))
    return total


def total_times_s(
    profile: Profile,
    targets_m: npt.ArrayLike,
    return_model: ReturnModel | None = None,
    sensor_radius_m: float = 0.0,
) -> FloatArray:
    """Per-target total time [s]: detection time plus return time, for an array of targets [m]."""
    ret = return_model if return_model is not None else IdealReturn(profile.accel_mps2)
    r = check_radius(sensor_radius_m, profile.length_m)
    z = np.asarray(targets_m, dtype=float)
    tol = 1e-9 * max(1.0, profile.length_m)
    if np.any(~np.isfinite(z)) or np.any(z < -tol) or np.any(z > profile.length_m + tol):
        bad = z[(~np.isfinite(z)) | (z < -tol) | (z > profile.length_m + tol)].reshape(-1)[0]
        raise PlanningError(
            f"target {float(bad)!r} m is outside the search interval [0, {profile.length_m:g}] m; "
            "place targets inside the interval"
        )
    p = np.maximum(z - r, 0.0)
    t = np.where(p > 0.0, profile.times_at_positions(p), 0.0)
    s, v, a = profile.states_at(t)
    s = np.where(p > 0.0, s, 0.0)
    a = np.where(p > 0.0, a, 0.0)
    return np.asarray(t + ret.times_s(s, v, a, z), dtype=float)


def total_time_s(
    profile: Profile,
    target_m: float,
    return_model: ReturnModel | None = None,
    sensor_radius_m: float = 0.0,
) -> float:
    """Total time [s] to find the target at target_m [m] and come to rest over it."""
    return float(total_times_s(profile, np.array([target_m]), return_model, sensor_radius_m)[0])
