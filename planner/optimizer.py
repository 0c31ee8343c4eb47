"""Numerical search-profile optimizer: dynamic programming over (s, v²).

It minimises the additive cost of ERRATA.md, generalised to a sensing radius r [m]:

    J = ∫₀^(L−r) [ (1 − G(s + r)) / v(s) + g(s + r)·R(v(s), a(s); r) ] ds  (+ a constant)

where s is the position of the sensor along the path, G and g the target distribution and
density, and R the return time from the state (v, a) at detection to rest at the target r
ahead (the constant is the return cost of targets within r of the start). The searched
range [0, L − r] is cut into about ``steps`` steps of length h (equal, except that a speed
limit with ``breakpoints_m``, such as a path's curvature limit, gets a node on every
breakpoint); on each step the acceleration is constant, so w = v² is linear in s and
``|Δw| <= 2·A·h`` is the acceleration bound. w lives on one grid: multiples of
δ = 2·A·h / ``accel_levels`` for the dominant step length h (so full acceleration and full
braking are exact moves there), plus every distinct speed-limit level v_max² (so the
profile can run at a limit rather than one level below it). The step cost is integrated
in time with two Gauss nodes, exact for the uniform density and the ideal return (the
integrand is then quadratic in t), so on the paper's problem the only error left is the
grid's, which the benchmark measures (1.2e-6 relative at the default grid).

The return R enters through the closed form (ideal return) or a table over (a, v) built
once per solve (any other model, e.g. Ruckig: its time depends on the acceleration at
detection too). After the searched range the profile stops at −A (its runout). On the
paper's singular arc (u = −A/(2a) ≈ −0.207·A) the optimal moves alternate between
neighbouring grid moves: the acceleration chatters between −0.1·A and −0.3·A (one or two
A/accel_levels from −A/(2a)) while the speed follows the closed form to within 2 %.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.density import Density, uniform
from planner.errors import InfeasibleError, PlanningError
from planner.policies import check_bounds
from planner.profiles import Profile, Segment, chain_segments
from planner.returns import IdealReturn, ReturnModel

FloatArray = npt.NDArray[np.float64]
#: a speed limit along the path: a constant [m/s] or a vectorised function of s [m]
SpeedLimit = float | Callable[[FloatArray], FloatArray]

_GAUSS_X = np.array([0.5 - 0.5 / math.sqrt(3.0), 0.5 + 0.5 / math.sqrt(3.0)])


@dataclass(frozen=True)
class Grid:
    """Resolution of the dynamic program.

    steps: position steps over the searched range; accel_levels: v² grid points per
    full-acceleration change 2·A·h; min_speed_levels: at least this many v² levels (a low
    speed limit refines δ instead of leaving a handful of levels); return_table_speeds:
    speeds at which a non-ideal return model is tabulated; limit_samples: speed-limit
    samples per step (a limit narrower than h / limit_samples can be missed).
    """

    steps: int = 200
    accel_levels: int = 10
    min_speed_levels: int = 64
    return_table_speeds: int = 257
    limit_samples: int = 8

    def __post_init__(self) -> None:
        for name in (
            "steps",
            "accel_levels",
            "min_speed_levels",
            "return_table_speeds",
            "limit_samples",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 2):
                raise PlanningError(f"optimizer grid {name}={value!r} must be an integer >= 2")


def _speed_cap(vmax: SpeedLimit | None, s_m: FloatArray) -> FloatArray:
    if vmax is None:
        return np.full(s_m.shape, np.inf)
    if callable(vmax):
        cap = np.asarray(vmax(s_m), dtype=float)
        cap = np.broadcast_to(cap, s_m.shape).astype(float)
    else:
        cap = np.full(s_m.shape, float(vmax))
    if np.any(np.isnan(cap)) or np.any(cap < 0):
        bad = cap[np.isnan(cap) | (cap < 0)][0]
        raise PlanningError(f"speed limit {bad!r} m/s is not a speed; give vmax >= 0 in m/s")
    return cap


def optimize(
    length_m: float,
    accel_mps2: float,
    density: Density | None = None,
    vmax: SpeedLimit | None = None,
    return_model: ReturnModel | None = None,
    sensor_radius_m: float = 0.0,
    grid: Grid | None = None,
) -> Profile:
    """Optimal search profile (policy "numeric") over [0, length_m] for any density and limits.

    length_m [m], accel_mps2 [m/s²]: interval and acceleration bound; density: target density
    (uniform by default); vmax: speed limit [m/s] along the path (constant or function of s);
    return_model: default ``IdealReturn(accel_mps2)``; sensor_radius_m: detection fires
    this far before the target. Raises InfeasibleError when vmax leaves no way through.
    """
    check_bounds(length_m, accel_mps2)
    L, A = float(length_m), float(accel_mps2)
    g = density if density is not None else uniform(L)
    if abs(g.length_m - L) > 1e-9 * max(1.0, L):
        raise PlanningError(
            f"density covers 0..{g.length_m:g} m but the interval is {L:g} m; "
            "give a density over the same length"
        )
    if not (math.isfinite(sensor_radius_m) and 0.0 <= sensor_radius_m < L):
        raise PlanningError(
            f"sensor radius {sensor_radius_m!r} m must be in [0, {L:g}); pass e.g. "
            "--sensor-radius 0.015"
        )
    r = float(sensor_radius_m)
    ret = return_model if return_model is not None else IdealReturn(A)
    gr = grid if grid is not None else Grid()
    D = L - r
    s_nodes = _nodes(D, gr.steps, _breakpoints(vmax, D))
    h_steps = np.diff(s_nodes)
    N = h_steps.size

    # v² caps at the nodes: within a step the speed is monotone, so both ends of a step must
    # stay under the lowest limit inside it (sampled limit_samples times, just inside the ends
    # so that a step ending where a slower piece begins is not capped by that piece)
    sub = np.linspace(0.0, 1.0, gr.limit_samples + 1)
    sub[0], sub[-1] = 1e-9, 1.0 - 1e-9
    inside = s_nodes[:-1, None] + h_steps[:, None] * sub[None, :]
    step_min = _speed_cap(vmax, inside.reshape(-1)).reshape(N, -1).min(axis=1) ** 2
    wcap = np.full(N + 1, np.inf)
    wcap[:-1] = np.minimum(wcap[:-1], step_min)
    wcap[1:] = np.minimum(wcap[1:], step_min)
    wcap = np.minimum(wcap, 2.0 * A * s_nodes)  # reachable from rest
    w_top = float(np.max(wcap))

    # one v² grid for all steps: multiples of δ (full acceleration is an exact move on the
    # dominant step length) plus every distinct speed-limit level (so the search can run at
    # the limit, not one grid level below it)
    delta = 2.0 * A * _dominant_step(h_steps) / gr.accel_levels
    if w_top / delta + 1 < gr.min_speed_levels:
        delta = w_top / (gr.min_speed_levels - 1)
    uniform_levels = delta * np.arange(math.floor(w_top / delta + 1e-9) + 1)
    limit_levels = step_min[np.isfinite(step_min) & (step_min > 0) & (step_min <= w_top)]
    w_levels = np.unique(np.concatenate((uniform_levels, limit_levels)))
    jcap = np.searchsorted(w_levels, wcap * (1 + 1e-12), side="right") - 1  # top level per node
    blocked = np.nonzero(jcap[1:] < 1)[0]
    if blocked.size:
        k = int(blocked[0]) + 1
        raise InfeasibleError(
            f"the speed limit is {math.sqrt(max(float(wcap[k]), 0.0)):.3g} m/s at "
            f"s = {float(s_nodes[k]):.4g} m: the search cannot pass there; raise --vmax (or "
            "the path's limit) to a positive speed everywhere on the interval"
        )
    ret_table = _ReturnTable(ret, r, A, math.sqrt(w_top), gr)

    # cumulative and density at the (shifted) step ends, linearised within a step
    G_nodes = g.cdf(s_nodes + r)
    g_nodes = g.pdf(s_nodes + r)

    value = np.zeros(int(jcap[N]) + 1)  # cost-to-go at node N (every target found)
    choice: list[npt.NDArray[np.int64]] = [np.empty(0, dtype=np.int64)] * N
    wq = 0.5  # both Gauss weights on [0, 1]
    for i in range(N - 1, -1, -1):
        h = float(h_steps[i])
        span = 2.0 * A * h * (1.0 + 1e-12)
        rows = int(jcap[i]) + 1
        w0 = w_levels[:rows]
        lo = np.searchsorted(w_levels, w0 - span, side="left")
        hi = np.minimum(np.searchsorted(w_levels, w0 + span, side="right") - 1, value.size - 1)
        width = int(np.max(hi - lo)) + 1 if rows else 0
        j1 = lo[:, None] + np.arange(max(width, 1))[None, :]
        ok = j1 <= hi[:, None]
        j1c = np.minimum(j1, value.size - 1)
        w0c = w0[:, None]
        w1 = w_levels[j1c]
        v0 = np.sqrt(w0c)
        v1 = np.sqrt(w1)
        vsum = v0 + v1
        ok &= vsum > 0.0
        dt = 2.0 * h / np.where(vsum > 0.0, vsum, 1.0)
        a = (w1 - w0c) / (2.0 * h)
        G0, dG = G_nodes[i], (G_nodes[i + 1] - G_nodes[i]) / h
        g0, dg = g_nodes[i], (g_nodes[i + 1] - g_nodes[i]) / h
        f = np.zeros_like(dt)
        for xq in _GAUSS_X:
            tau = dt * xq
            vq = v0 + a * tau
            uq = (v0 + 0.5 * a * tau) * tau
            Rq = ret_table.lookup(vq, a)
            f += wq * ((1.0 - (G0 + dG * uq)) + (g0 + dg * uq) * Rq * vq)
        total = np.where(ok, dt * f + value[j1c], np.inf)
        best = np.argmin(total, axis=1)
        rows_idx = np.arange(rows)
        choice[i] = j1c[rows_idx, best]
        value = total[rows_idx, best]
    if not math.isfinite(float(value[0])):
        raise InfeasibleError(
            "no profile satisfies the speed limit over the interval; raise --vmax"
        )

    # forward pass: levels along the optimum
    j = np.zeros(N + 1, dtype=np.int64)
    for i in range(N):
        j[i + 1] = choice[i][j[i]]
    return _profile_from_levels(np.asarray(w_levels[j], dtype=float), h_steps, A, L, D)


def _dominant_step(h_steps: FloatArray) -> float:
    """The step length [m] that covers most of the path (its moves get the exact bound A)."""
    keys = np.round(h_steps / h_steps.max(), 9)
    _, inverse = np.unique(keys, return_inverse=True)
    covered = np.bincount(inverse, weights=h_steps)
    return float(h_steps[np.argmax(inverse == int(np.argmax(covered)))])


def _breakpoints(vmax: SpeedLimit | None, D: float) -> list[float]:
    """Positions (0, D) where the speed limit may jump (``vmax.breakpoints_m`` if it has one)."""
    points = getattr(vmax, "breakpoints_m", ())
    return sorted(float(b) for b in points if 0.0 < float(b) < D)


def _nodes(D: float, steps: int, breakpoints: list[float]) -> FloatArray:
    """Grid nodes over [0, D]: about ``steps`` equal steps, with a node on every breakpoint."""
    edges = [0.0, *breakpoints, D]
    h = D / steps
    parts: list[FloatArray] = []
    for a, b in itertools.pairwise(edges):
        if b - a <= 1e-9 * h:
            continue
        n = max(1, round((b - a) / h))
        parts.append(np.linspace(a, b, n + 1)[:-1])
    parts.append(np.array([D]))
    return np.concatenate(parts)


def _profile_from_levels(
    w: FloatArray, h_steps: FloatArray, A: float, L: float, D: float
) -> Profile:
    """Segments from v² at the nodes (equal accelerations merged), then the stop at −A."""
    v = np.sqrt(w)
    durations: list[float] = []
    accels: list[float] = []
    acc = np.diff(w) / (2.0 * h_steps)
    n = acc.size
    i = 0
    while i < n:
        k = i
        while k + 1 < n and abs(acc[k + 1] - acc[i]) <= 1e-9 * A:
            k += 1
        ds = float(np.sum(h_steps[i : k + 1]))
        durations.append(2.0 * ds / (v[i] + v[k + 1]))
        accels.append((w[k + 1] - w[i]) / (2.0 * ds))
        i = k + 1
    if v[-1] > 0.0:
        durations.append(float(v[-1]) / A)
        accels.append(-A)
    segs = chain_segments(durations, accels)
    last = segs[-1]
    if abs(last.v_end_mps) < 1e-9 * max(1.0, float(v.max())):
        segs = (*segs[:-1], Segment(*last[:4], last.accel_mps2 - last.v_end_mps / last.duration_s))
    return Profile(segs, "numeric", L, A, search_end_m=D)


class _ReturnTable:
    """Return time R(v, a) [s] to a target r ahead, for arrays of speeds and accelerations.

    The ideal return is evaluated in closed form; any other model is tabulated once per solve
    on 2·accel_levels + 1 accelerations in [−A, A] (the exact moves of a full-length step)
    times return_table_speeds speeds, and interpolated bilinearly.
    """

    def __init__(self, ret: ReturnModel, r_m: float, A: float, v_top_mps: float, gr: Grid):
        self.r_m = r_m
        self.A = A
        self.ideal = ret if isinstance(ret, IdealReturn) else None
        n = gr.return_table_speeds
        self.v_top = v_top_mps * (1.0 + 1e-9) + 1e-12
        self.accels = np.linspace(-A, A, 2 * gr.accel_levels + 1)
        self.table = np.empty((self.accels.size, n))
        if self.ideal is None:
            speeds = np.linspace(0.0, self.v_top, n)
            zeros = np.zeros(n)
            for k, acc in enumerate(self.accels):
                self.table[k] = ret.times_s(zeros, speeds, np.full(n, acc), np.full(n, r_m))

    def lookup(self, v_mps: FloatArray, a_mps2: FloatArray) -> FloatArray:
        if self.ideal is not None:
            zeros = np.zeros_like(v_mps)
            return self.ideal.times_s(zeros, v_mps, zeros, np.full_like(v_mps, self.r_m))
        na, nv = self.table.shape
        fa = np.clip((a_mps2 + self.A) / (2.0 * self.A) * (na - 1), 0.0, na - 1)
        fv = np.clip(v_mps / self.v_top * (nv - 1), 0.0, nv - 1)
        ia = np.minimum(fa.astype(np.int64), na - 2)
        iv = np.minimum(fv.astype(np.int64), nv - 2)
        ua = fa - ia
        uv = fv - iv
        t = self.table
        low = t[ia, iv] * (1.0 - uv) + t[ia, iv + 1] * uv
        high = t[ia + 1, iv] * (1.0 - uv) + t[ia + 1, iv + 1] * uv
        return np.asarray(low * (1.0 - ua) + high * ua, dtype=float)
