"""Where is the coin, given the sensor's first rising edge at arc length s? (2-D estimate)

A sensor of switching radius r [m] switches on when the target comes within r of its axis.
On a straight line the target lies on the path, so the first edge at s puts it at p(s + r).
Over an area (a raster scan of a rectangle) it lies somewhere on the circle of radius r
around p(s) that (a) is inside the area the target can be in (the prior's support) and (b)
is farther than r from every earlier point of the path (else it would have been seen
earlier). That feasible set is an arc; its minimax estimate is the midpoint of the chord
between the arc's ends, and half that chord bounds the error [m].

On a raster with pass spacing d, a pass that has an earlier pass d below it leaves an arc of
lateral extent d, so the bound is about √(r·d/2): a 5 mm return needs d <= 2·(5 mm)²/r, and
passes below the area (a lead-in of about r) so that the first pass inside has a predecessor.

:class:`CoinLocator` tabulates the estimate over s at construction (vectorised, seconds at
most); :meth:`CoinLocator.estimate` is the 1 kHz-safe lookup (no allocation, never raises).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from planner.density import Density
from planner.errors import PlanningError
from planner.paths import Path

FloatArray = npt.NDArray[np.float64]
#: support(x, y) -> bool array: True where the target can be (vectorised over arrays of m)
Support = Callable[[FloatArray, FloatArray], npt.NDArray[np.bool_]]


def rectangle_support(origin_m: tuple[float, float], size_m: tuple[float, float]) -> Support:
    """The support of a target anywhere in origin_m + [0, W] x [0, H] [m]."""
    x0, y0 = origin_m
    w, h = size_m

    def inside(x: FloatArray, y: FloatArray) -> npt.NDArray[np.bool_]:
        return np.asarray((x >= x0) & (x <= x0 + w) & (y >= y0) & (y <= y0 + h))

    return inside


class CoinLocator:
    """Tabulated 2-D coin estimate after the first rising edge (see the module docstring).

    Args:
        path: the search path.
        sensing_radius_m: the sensor's switching radius r [m].
        support: where the target can be (e.g. :func:`rectangle_support`).
        step_m: spacing [m] of the table in s (and of the path samples of the swept region).
        angles: samples of the detection circle.

    Attributes: ``s_m`` (table positions [m]), ``estimate_m`` ((n, 2) [m]), ``bound_m``
    (half chord [m]: the largest error for a target detected there), ``worst_error_m``
    (max bound over the positions where a target can be detected).
    """

    def __init__(
        self,
        path: Path,
        sensing_radius_m: float,
        support: Support,
        step_m: float = 0.001,
        angles: int = 361,
    ) -> None:
        r = float(sensing_radius_m)
        if not (math.isfinite(r) and r > 0):
            raise PlanningError(
                f"sensing radius {sensing_radius_m!r} m must be positive, e.g. 0.015"
            )
        if not (math.isfinite(step_m) and 0 < step_m <= r / 4):
            raise PlanningError(
                f"locator step {step_m!r} m must be positive and at most r/4 = {r / 4:g} m"
            )
        self.path = path
        self.sensing_radius_m = r
        n = max(2, math.ceil(path.length_m / step_m) + 1)
        s = np.linspace(0.0, path.length_m, n)
        pts = np.empty((n, 2))
        tan = np.empty((n, 2))
        k = np.empty(2)
        for i, si in enumerate(s):
            path.eval(float(si), pts[i], tan[i], k)
        theta = np.linspace(-math.pi, math.pi, angles, endpoint=False)
        est = np.empty((n, 2))
        bound = np.zeros(n)
        seen = np.zeros(n, dtype=bool)
        tol = 1e-3 * r  # a circle point this much inside an earlier disc counts as swept
        h = float(s[1] - s[0])
        for i in range(n):
            p = pts[i]
            heading = math.atan2(float(tan[i, 1]), float(tan[i, 0]))
            ang = heading + theta  # theta relative to the tangent: 0 straight ahead
            cx = p[0] + r * np.cos(ang)
            cy = p[1] + r * np.sin(ang)
            ok = support(cx, cy)
            # earlier path samples that can reach the circle: within 2r, and not the last
            # few (their discs cover only the rear half, which the neighbours already do)
            d_all = np.hypot(pts[:i, 0] - p[0], pts[:i, 1] - p[1])
            near = np.nonzero(d_all < 2.0 * r)[0]
            if near.size and ok.any():
                qx = pts[near, 0][:, None]
                qy = pts[near, 1][:, None]
                dmin = np.sqrt(np.min((cx[None, :] - qx) ** 2 + (cy[None, :] - qy) ** 2, axis=0))
                ok &= dmin > r - tol - h * h / (8.0 * r)
            idx = np.nonzero(ok)[0]
            if idx.size == 0:
                est[i] = p + r * tan[i]
                continue
            seen[i] = True
            a = theta[idx]
            lo, hi = float(a.min()), float(a.max())
            e0 = np.array([p[0] + r * math.cos(heading + lo), p[1] + r * math.sin(heading + lo)])
            e1 = np.array([p[0] + r * math.cos(heading + hi), p[1] + r * math.sin(heading + hi)])
            est[i] = 0.5 * (e0 + e1)
            # the chord's midpoint is the minimax centre for an arc of at most a half circle;
            # the bound is the farthest feasible point from the estimate either way
            fx = cx[idx] - est[i, 0]
            fy = cy[idx] - est[i, 1]
            bound[i] = float(np.sqrt(np.max(fx * fx + fy * fy)))
        self.s_m = s
        self.estimate_m = est
        self.bound_m = bound
        self.detectable = seen
        self._s = s.tolist()
        self._ex = est[:, 0].tolist()
        self._ey = est[:, 1].tolist()
        self.worst_error_m = float(bound[seen].max()) if seen.any() else 0.0

    def estimate(self, s_m: float, out_m: FloatArray) -> None:
        """Write the coin estimate (x, y) [m] for a first edge at s_m [m] (clamped) into out_m."""
        s = self._s
        if not s_m > s[0]:  # also NaN
            out_m[0], out_m[1] = self._ex[0], self._ey[0]
            return
        if s_m >= s[-1]:
            out_m[0], out_m[1] = self._ex[-1], self._ey[-1]
            return
        i = bisect_right(s, s_m) - 1
        f = (s_m - s[i]) / (s[i + 1] - s[i])
        out_m[0] = self._ex[i] + f * (self._ex[i + 1] - self._ex[i])
        out_m[1] = self._ey[i] + f * (self._ey[i + 1] - self._ey[i])


#: path samples per block of DetectionGeometry's search (see first_detections_m)
_BLOCK = 32


class DetectionGeometry:
    """Where along the path a target at a point is first detected (sampled every step_m [m]).

    :meth:`first_detection_m` (one target) and :meth:`first_detections_m` (an (n, 2) array,
    vectorised) give the arc length [m] at which the tool first comes within the sensing
    radius [m] of the target, NaN when it never does; :meth:`density` turns the first
    detections of targets drawn from the prior into the planner's density along the path.
    """

    def __init__(self, path: Path, sensing_radius_m: float, step_m: float = 0.0005) -> None:
        if not (math.isfinite(sensing_radius_m) and sensing_radius_m > 0):
            raise PlanningError(f"sensing radius {sensing_radius_m!r} m must be positive")
        self.path = path
        self.sensing_radius_m = float(sensing_radius_m)
        n = max(2, math.ceil(path.length_m / step_m) + 1)
        self.s_m = np.linspace(0.0, path.length_m, n)
        self.p_m = path.points_m(n)
        # the samples in blocks of _BLOCK (the last one padded with samples at infinity, never
        # within reach) and each block's bounding box: a target can be first seen only in a
        # block whose box, grown by the radius, holds it
        nb = -(-n // _BLOCK)
        pad = np.full((nb * _BLOCK, 2), np.inf)
        pad[:n] = self.p_m
        self._bx = pad[:, 0].reshape(nb, _BLOCK)
        self._by = pad[:, 1].reshape(nb, _BLOCK)
        grow = self.sensing_radius_m * (1.0 + 1e-9) + 1e-12
        finite_x = np.where(np.isfinite(self._bx), self._bx, np.nan)
        finite_y = np.where(np.isfinite(self._by), self._by, np.nan)
        self._box_lo = (np.nanmin(finite_x, axis=1) - grow, np.nanmin(finite_y, axis=1) - grow)
        self._box_hi = (np.nanmax(finite_x, axis=1) + grow, np.nanmax(finite_y, axis=1) + grow)

    def first_detections_m(self, targets_m: npt.ArrayLike, chunk: int = 1024) -> FloatArray:
        """First-detection arc lengths [m] of an (n, 2) array of targets (NaN: never): the
        first path sample within the radius (searched only in the blocks of samples whose
        box is within the radius of the target), refined by bisection along its step."""
        tg = np.asarray(targets_m, dtype=float).reshape(-1, 2)
        out = np.full(len(tg), np.nan)
        r = self.sensing_radius_m
        (lx, ly), (hx, hy) = self._box_lo, self._box_hi
        for a in range(0, len(tg), chunk):
            bx = tg[a : a + chunk, 0:1]
            by = tg[a : a + chunk, 1:2]
            near = (bx >= lx) & (bx <= hx) & (by >= ly) & (by <= hy)
            ti, bi = np.nonzero(near)  # by target, then by block along the path
            if ti.size == 0:
                continue
            d = np.hypot(self._bx[bi] - bx[ti], self._by[bi] - by[ti])
            hit = d <= r
            rows = np.nonzero(hit.any(axis=1))[0]
            if rows.size == 0:
                continue
            targets, first = np.unique(ti[rows], return_index=True)
            pairs = rows[first]  # each target's first block with a sample within reach
            j = bi[pairs] * _BLOCK + np.argmax(hit[pairs], axis=1)
            for m, jm in zip(targets.tolist(), j.tolist(), strict=True):
                out[a + m] = self._refine(jm, (float(bx[m, 0]), float(by[m, 0])))
        return out

    def first_detection_m(self, target_m: tuple[float, float]) -> float:
        return float(self.first_detections_m(np.array([target_m]))[0])

    def _refine(self, j: int, target: tuple[float, float]) -> float:
        if j == 0:
            return 0.0
        lo, hi = float(self.s_m[j - 1]), float(self.s_m[j])
        position, r = self.path.position_m, self.sensing_radius_m
        tx, ty = target
        for _ in range(30):  # bisection on the distance along the last step
            mid = 0.5 * (lo + hi)
            x, y = position(mid)
            if math.hypot(x - tx, y - ty) <= r:
                hi = mid
            else:
                lo = mid
        return hi

    def density(self, targets_m: npt.ArrayLike, bin_m: float = 0.005) -> Density:
        """The density along the path of first detection + the sensing radius (the planner's
        target coordinate: its cost model detects a target at z when the tool reaches z - r),
        from targets drawn from the prior (histogram with bins of bin_m [m])."""
        s = self.first_detections_m(targets_m)
        s = s[np.isfinite(s)]
        if s.size == 0:
            raise PlanningError("no target of the sample is ever detected; check the path")
        L = self.path.length_m
        z = np.minimum(s + self.sensing_radius_m, L)
        n = max(2, math.ceil(L / bin_m))
        counts, edges = np.histogram(z, bins=n, range=(0.0, L))
        centres = 0.5 * (edges[:-1] + edges[1:])
        knots = np.concatenate(([0.0], centres, [L]))
        values = np.concatenate(([counts[0]], counts, [counts[-1]])).astype(float)
        return Density(knots, values)
