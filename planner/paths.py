"""Search paths in the task-space plane, parameterised by arc length s [m].

A path maps s in [0, length_m] to a position p(s) = (x, y) [m], the unit tangent
t(s) = dp/ds and the curvature vector k(s) = dt/ds = κ(s)·n(s) [1/m] (n the unit normal,
κ >= 0 its magnitude; the signed curvature is positive when the path turns left).

``Path.eval`` is the 1 kHz entry point: it writes into three preallocated length-2 arrays,
allocates nothing and never raises (s is clamped to [0, length_m]). The reference
acceleration along a path with speed v and tangential acceleration a is
a·t(s) + v²·k(s).
"""

from __future__ import annotations

import itertools
import math
from abc import ABC, abstractmethod
from bisect import bisect_right
from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from planner.density import Density
from planner.errors import PlanningError

FloatArray = npt.NDArray[np.float64]
Point = tuple[float, float]


class Path(ABC):
    """Arc-length parameterised planar curve. Subclasses set ``length_m`` [m]."""

    length_m: float

    @abstractmethod
    def eval(self, s_m: float, out_p: FloatArray, out_t: FloatArray, out_k: FloatArray) -> None:
        """Write position [m], unit tangent and curvature vector [1/m] at s_m (clamped)."""

    @abstractmethod
    def curvature_1pm(self, s_m: npt.ArrayLike) -> FloatArray:
        """Signed curvature [1/m] at the arc lengths s_m (vectorised; left turns positive)."""

    def points_m(self, n: int = 200) -> FloatArray:
        """(n, 2) positions [m] at n arc lengths evenly spread over the path (for plots, logs)."""
        return np.array(
            [self.position_m(s) for s in np.linspace(0.0, self.length_m, n).tolist()]
        ).reshape(n, 2)

    def position_m(self, s_m: float) -> Point:
        p, t, k = np.empty(2), np.empty(2), np.empty(2)
        self.eval(s_m, p, t, k)
        return float(p[0]), float(p[1])


def _point(value: Sequence[float], name: str) -> Point:
    try:
        x, y = (float(c) for c in value)
    except (TypeError, ValueError):
        raise PlanningError(
            f"{name} {value!r} is not a point (x, y) in m; pass two numbers"
        ) from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise PlanningError(f"{name} {value!r} must be finite coordinates in m")
    return x, y


class LinePath(Path):
    """The straight segment from start_m to end_m (x, y) [m]."""

    __slots__ = ("_tx", "_ty", "_x0", "_y0", "end_m", "length_m", "start_m")

    def __init__(self, start_m: Sequence[float], end_m: Sequence[float]) -> None:
        self.start_m = _point(start_m, "line start")
        self.end_m = _point(end_m, "line end")
        length = math.dist(self.start_m, self.end_m)
        if length <= 0.0:
            raise PlanningError(
                f"line from {self.start_m} to {self.end_m} m has zero length; give two "
                "distinct points"
            )
        self.length_m = length
        self._x0, self._y0 = self.start_m
        self._tx = (self.end_m[0] - self._x0) / length
        self._ty = (self.end_m[1] - self._y0) / length

    def eval(self, s_m: float, out_p: FloatArray, out_t: FloatArray, out_k: FloatArray) -> None:
        s = 0.0 if s_m < 0.0 else (self.length_m if s_m > self.length_m else s_m)
        out_p[0] = self._x0 + self._tx * s
        out_p[1] = self._y0 + self._ty * s
        out_t[0] = self._tx
        out_t[1] = self._ty
        out_k[0] = 0.0
        out_k[1] = 0.0

    def position_m(self, s_m: float) -> Point:
        s = 0.0 if s_m < 0.0 else (self.length_m if s_m > self.length_m else s_m)
        return self._x0 + self._tx * s, self._y0 + self._ty * s

    def curvature_1pm(self, s_m: npt.ArrayLike) -> FloatArray:
        return np.zeros(np.shape(s_m))

    def __repr__(self) -> str:
        return f"LinePath(start_m={self.start_m}, end_m={self.end_m})"


# --------------------------------------------------------------------------- composite paths


class _Piece(ABC):
    """A line or a circular arc, evaluated at a local arc length u in [0, length_m]."""

    length_m: float

    @abstractmethod
    def eval(self, u_m: float, out_p: FloatArray, out_t: FloatArray, out_k: FloatArray) -> None: ...

    @abstractmethod
    def position(self, u_m: float) -> Point:
        """The position [m] at u_m, the same arithmetic as :meth:`eval` (bit for bit)."""

    @property
    @abstractmethod
    def curvature_1pm(self) -> float: ...


class _LinePiece(_Piece):
    __slots__ = ("length_m", "p0", "t")

    def __init__(self, p0: Point, p1: Point) -> None:
        self.p0 = p0
        self.length_m = math.dist(p0, p1)
        self.t = ((p1[0] - p0[0]) / self.length_m, (p1[1] - p0[1]) / self.length_m)

    def eval(self, u_m: float, out_p: FloatArray, out_t: FloatArray, out_k: FloatArray) -> None:
        out_p[0] = self.p0[0] + self.t[0] * u_m
        out_p[1] = self.p0[1] + self.t[1] * u_m
        out_t[0] = self.t[0]
        out_t[1] = self.t[1]
        out_k[0] = 0.0
        out_k[1] = 0.0

    def position(self, u_m: float) -> Point:
        return self.p0[0] + self.t[0] * u_m, self.p0[1] + self.t[1] * u_m

    @property
    def curvature_1pm(self) -> float:
        return 0.0


class _ArcPiece(_Piece):
    """Arc of radius r around center c, starting at angle phi0 [rad], turning by sweep [rad]."""

    __slots__ = ("c", "length_m", "phi0", "r", "sign")

    def __init__(self, center: Point, radius_m: float, phi0_rad: float, sweep_rad: float) -> None:
        self.c = center
        self.r = radius_m
        self.phi0 = phi0_rad
        self.sign = 1.0 if sweep_rad > 0 else -1.0  # +1 counter-clockwise (left turn)
        self.length_m = radius_m * abs(sweep_rad)

    def eval(self, u_m: float, out_p: FloatArray, out_t: FloatArray, out_k: FloatArray) -> None:
        phi = self.phi0 + self.sign * u_m / self.r
        c = math.cos(phi)
        s = math.sin(phi)
        out_p[0] = self.c[0] + self.r * c
        out_p[1] = self.c[1] + self.r * s
        out_t[0] = -self.sign * s
        out_t[1] = self.sign * c
        out_k[0] = -c / self.r
        out_k[1] = -s / self.r

    def position(self, u_m: float) -> Point:
        phi = self.phi0 + self.sign * u_m / self.r
        return self.c[0] + self.r * math.cos(phi), self.c[1] + self.r * math.sin(phi)

    @property
    def curvature_1pm(self) -> float:
        return self.sign / self.r


class PiecewisePath(Path):
    """A tangent-continuous chain of line and arc pieces (built by the constructors below)."""

    def __init__(self, pieces: Sequence[_Piece]) -> None:
        self._pieces = tuple(p for p in pieces if p.length_m > 1e-12)
        if not self._pieces:
            raise PlanningError("a path needs at least one piece of positive length")
        lengths = np.array([p.length_m for p in self._pieces])
        self._starts = [0.0, *np.cumsum(lengths)[:-1].tolist()]
        self.length_m = float(lengths.sum())
        self._kappa = np.array([p.curvature_1pm for p in self._pieces])
        self._starts_arr = np.array(self._starts)

    @property
    def piece_starts_m(self) -> tuple[float, ...]:
        """Arc length [m] at which each piece starts."""
        return tuple(self._starts)

    def eval(self, s_m: float, out_p: FloatArray, out_t: FloatArray, out_k: FloatArray) -> None:
        s = 0.0 if s_m < 0.0 else (self.length_m if s_m > self.length_m else s_m)
        i = bisect_right(self._starts, s) - 1
        piece = self._pieces[i]
        u = s - self._starts[i]
        piece.eval(u if u < piece.length_m else piece.length_m, out_p, out_t, out_k)

    def position_m(self, s_m: float) -> Point:
        """:meth:`eval`'s position without the arrays (bit for bit the same, several times
        faster: the planners' bisections call it hundreds of thousands of times)."""
        s = 0.0 if s_m < 0.0 else (self.length_m if s_m > self.length_m else s_m)
        i = bisect_right(self._starts, s) - 1
        piece = self._pieces[i]
        u = s - self._starts[i]
        return piece.position(u if u < piece.length_m else piece.length_m)

    def curvature_1pm(self, s_m: npt.ArrayLike) -> FloatArray:
        s = np.clip(np.asarray(s_m, dtype=float), 0.0, self.length_m)
        i = np.searchsorted(self._starts_arr, s, side="right") - 1
        return np.asarray(self._kappa[np.clip(i, 0, len(self._pieces) - 1)], dtype=float)


# --------------------------------------------------------------------------- constructors


def _unit(dx: float, dy: float) -> Point:
    n = math.hypot(dx, dy)
    return dx / n, dy / n


def fillet_polyline(points_m: Sequence[Sequence[float]], radius_m: float) -> PiecewisePath:
    """The polyline through points_m (x, y) [m] with every corner rounded by an arc of radius_m.

    The arcs are tangent to both legs, so the path is tangent-continuous and its curvature
    is 0 on the legs and ±1/radius_m on the fillets. PlanningError when a fillet does not
    fit on its legs (the fix: a smaller radius or longer legs) or the polyline reverses.
    """
    pts = [_point(p, f"polyline point {k}") for k, p in enumerate(points_m)]
    if len(pts) < 2:
        raise PlanningError(f"a polyline needs at least two points; got {len(pts)}")
    for k, (a, b) in enumerate(itertools.pairwise(pts)):
        if math.dist(a, b) <= 0.0:
            raise PlanningError(f"polyline points {k} and {k + 1} coincide at {a}; remove one")
    if not (math.isfinite(radius_m) and radius_m > 0):
        raise PlanningError(f"fillet radius {radius_m!r} m must be positive; pass e.g. 0.03")
    # tangent length at each interior corner
    turns: list[tuple[float, float]] = []  # (signed turn angle [rad], tangent length [m])
    for k in range(1, len(pts) - 1):
        d1 = _unit(pts[k][0] - pts[k - 1][0], pts[k][1] - pts[k - 1][1])
        d2 = _unit(pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1])
        cross = d1[0] * d2[1] - d1[1] * d2[0]
        dot = d1[0] * d2[0] + d1[1] * d2[1]
        theta = math.atan2(cross, dot)
        if abs(theta) > math.pi - 1e-6:
            raise PlanningError(
                f"polyline reverses at point {k} {pts[k]}; a fillet cannot turn by 180°"
            )
        turns.append((theta, radius_m * math.tan(abs(theta) / 2.0)))
    tl = [0.0, *(t for _, t in turns), 0.0]
    for k, (a, b) in enumerate(itertools.pairwise(pts)):
        if tl[k] + tl[k + 1] > math.dist(a, b) * (1 + 1e-12):
            raise PlanningError(
                f"fillet radius {radius_m:g} m does not fit on the leg {k} "
                f"({math.dist(a, b):.4g} m "
                f"between {a} and {b}); use a radius of at most "
                f"{radius_m * math.dist(a, b) / (tl[k] + tl[k + 1]):.4g} m or longer legs"
            )
    pieces: list[_Piece] = []
    start = pts[0]
    for k in range(1, len(pts) - 1):
        theta, t_len = turns[k - 1]
        d1 = _unit(pts[k][0] - pts[k - 1][0], pts[k][1] - pts[k - 1][1])
        d2 = _unit(pts[k + 1][0] - pts[k][0], pts[k + 1][1] - pts[k][1])
        a_pt = (pts[k][0] - d1[0] * t_len, pts[k][1] - d1[1] * t_len)
        b_pt = (pts[k][0] + d2[0] * t_len, pts[k][1] + d2[1] * t_len)
        if math.dist(start, a_pt) > 1e-12:
            pieces.append(_LinePiece(start, a_pt))
        if abs(theta) > 1e-12:
            side = 1.0 if theta > 0 else -1.0  # left normal for a left turn
            center = (a_pt[0] - side * d1[1] * radius_m, a_pt[1] + side * d1[0] * radius_m)
            phi0 = math.atan2(a_pt[1] - center[1], a_pt[0] - center[0])
            pieces.append(_ArcPiece(center, radius_m, phi0, theta))
        start = b_pt
    if math.dist(start, pts[-1]) > 1e-12:
        pieces.append(_LinePiece(start, pts[-1]))
    return PiecewisePath(pieces)


class RasterPath(PiecewisePath):
    """A raster scan of the rectangle origin_m + [0, W] x [0, H] [m]: passes along x.

    n passes at y = y0 + d/2 + k·d (d = H/n) run over the full width, alternately in +x and
    −x, joined by semicircular switch-backs of radius d/2 outside the rectangle. Every point
    of the rectangle lies within d/2 of a pass, so a sensor of radius r misses none when
    d <= 2r: :func:`raster` chooses n from the sensing radius that way.

    head_m/tail_m [m] extend the first pass before the rectangle and the last pass beyond
    it (straight on): a search that localises the coin from both edges of its chord needs
    the first rising edge after the start (no coin under the sensor at s = 0) and the last
    falling edge before the end. ``pass_intervals_m`` are the passes' spans over the
    rectangle (without the extensions, which carry no target density).
    """

    def __init__(
        self,
        origin_m: Sequence[float],
        size_m: Sequence[float],
        passes: int,
        head_m: float = 0.0,
        tail_m: float = 0.0,
    ) -> None:
        self.origin_m = _point(origin_m, "raster origin")
        w, hgt = _point(size_m, "raster size")
        if not (w > 0 and hgt > 0):
            raise PlanningError(f"raster size {tuple(size_m)} m must be positive width and height")
        if not (isinstance(passes, int) and passes >= 1):
            raise PlanningError(f"raster passes {passes!r} must be an integer >= 1")
        for name, ext in (("head", head_m), ("tail", tail_m)):
            if not (math.isfinite(ext) and 0.0 <= ext <= 1.0):
                raise PlanningError(f"raster {name} extension {ext!r} m must be in [0, 1] m")
        self.size_m = (w, hgt)
        self.passes = passes
        self.spacing_m = hgt / passes
        self.head_m = float(head_m)
        self.tail_m = float(tail_m)
        x0, y0 = self.origin_m
        d = self.spacing_m
        pieces: list[_Piece] = []
        intervals: list[tuple[float, float]] = []
        s = 0.0
        for k in range(passes):
            y = y0 + d / 2.0 + k * d
            forward = k % 2 == 0
            a, b = ((x0, y), (x0 + w, y)) if forward else ((x0 + w, y), (x0, y))
            sign = 1.0 if forward else -1.0
            pre = self.head_m if k == 0 else 0.0
            post = self.tail_m if k + 1 == passes else 0.0
            a = (a[0] - sign * pre, y)
            b = (b[0] + sign * post, y)
            pieces.append(_LinePiece(a, b))
            intervals.append((s + pre, s + pre + w))
            s += pre + w + post
            if k + 1 < passes:
                center = (b[0], y + d / 2.0)
                # +x pass turns left (counter-clockwise) around the right end, and vice versa
                if forward:
                    pieces.append(_ArcPiece(center, d / 2.0, -math.pi / 2.0, math.pi))
                else:
                    pieces.append(_ArcPiece(center, d / 2.0, -math.pi / 2.0, -math.pi))
                s += math.pi * d / 2.0
        super().__init__(pieces)
        self.pass_intervals_m = tuple(intervals)

    @property
    def max_gap_m(self) -> float:
        """Largest distance [m] from a point of the rectangle to the nearest pass (d/2)."""
        return self.spacing_m / 2.0

    def covers(self, sensing_radius_m: float) -> bool:
        """True when a sensor of that radius [m] passes within range of every point."""
        return self.max_gap_m <= sensing_radius_m * (1 + 1e-12)

    def density(
        self,
        area_density: Callable[[FloatArray, FloatArray], FloatArray] | None = None,
        samples_per_pass: int = 201,
        across: int = 9,
    ) -> Density:
        """Target density along the path for a target distributed over the rectangle.

        area_density(x, y) [1/m²] (vectorised; default uniform) is integrated across each
        pass's strip of width d (``across`` midpoint samples), giving the density per metre
        of pass; switch-backs (outside the rectangle) get none. Steps between passes and
        turns are ramps of 1 µm, so the Density stays piecewise linear.
        """
        x0, y0 = self.origin_m
        w = self.size_m[0]
        d = self.spacing_m
        ramp = min(1e-6, d / 10.0)
        s_knots: list[float] = [0.0]
        values: list[float] = []
        u = np.linspace(0.0, w, samples_per_pass)
        offsets = (np.arange(across) + 0.5) / across * d - d / 2.0
        first = self.head_m <= 0.0
        if not first:
            values.append(0.0)  # the head carries no target
        for k, (a, b) in enumerate(self.pass_intervals_m):
            y_c = y0 + d / 2.0 + k * d
            x = x0 + u if k % 2 == 0 else x0 + w - u
            if area_density is None:
                line = np.full(u.shape, d)
            else:
                xx = np.repeat(x[:, None], across, axis=1)
                yy = np.repeat((y_c + offsets)[None, :], samples_per_pass, axis=0)
                vals = np.asarray(area_density(xx, yy), dtype=float)
                line = vals.mean(axis=1) * d
            s_pass = a + u
            if first:
                values.append(float(line[0]))
                s_knots.extend(s_pass[1:].tolist())
                values.extend(line[1:].tolist())
                first = False
            else:
                s_knots.extend([a - ramp, a])
                values.extend([0.0, float(line[0])])
                s_knots.extend(s_pass[1:].tolist())
                values.extend(line[1:].tolist())
            if b < self.length_m - 1e-12:
                s_knots.append(b + ramp)
                values.append(0.0)
        if s_knots[-1] < self.length_m:
            s_knots.append(self.length_m)
            values.append(0.0)
        return Density(s_knots, values)

    def __repr__(self) -> str:
        return (
            f"RasterPath(origin_m={self.origin_m}, size_m={self.size_m}, passes={self.passes}, "
            f"spacing_m={self.spacing_m:.4g}, head_m={self.head_m:.4g}, tail_m={self.tail_m:.4g})"
        )


def raster(
    origin_m: Sequence[float],
    size_m: Sequence[float],
    sensing_radius_m: float,
    spacing_m: float = 0.0,
    coverage: float = 0.9,
    head_m: float = 0.0,
    tail_m: float = 0.0,
) -> RasterPath:
    """Raster over the rectangle with pass spacing d <= 2·coverage·sensing_radius_m.

    spacing_m > 0 asks for that spacing instead (it must still satisfy d <= 2r, else a
    PlanningError says the scan would miss points). The pass count is the smallest that
    meets the spacing; the actual spacing is H / passes. head_m/tail_m: see RasterPath.
    """
    if not (math.isfinite(sensing_radius_m) and sensing_radius_m > 0):
        raise PlanningError(f"sensing radius {sensing_radius_m!r} m must be positive, e.g. 0.015")
    if not (0 < coverage <= 1):
        raise PlanningError(f"raster coverage factor {coverage!r} must be in (0, 1]")
    wanted = spacing_m if spacing_m > 0 else 2.0 * coverage * sensing_radius_m
    if wanted > 2.0 * sensing_radius_m * (1 + 1e-12):
        raise PlanningError(
            f"raster spacing {wanted:g} m exceeds twice the sensing radius "
            f"({2 * sensing_radius_m:g} m): the scan would miss points between passes; "
            f"use a spacing <= {2 * sensing_radius_m:g} m"
        )
    _, hgt = _point(size_m, "raster size")
    passes = max(1, math.ceil(hgt / wanted - 1e-9))
    return RasterPath(origin_m, size_m, passes, head_m, tail_m)


# --------------------------------------------------------------------------- speed limits


class CurvatureSpeedLimit:
    """Speed limit [m/s] along a path: √(a_n / |κ(s)|) from a normal-acceleration bound.

    normal_accel_mps2: the centripetal bound [m/s²]; extra: another limit (a constant [m/s]
    or a vectorised function of s, e.g. from the joint speed and torque limits of the arm,
    computed outside the planner) combined by the minimum. Callable on arrays of s [m], as
    :func:`planner.optimizer.optimize` expects.
    """

    def __init__(
        self,
        path: Path,
        normal_accel_mps2: float,
        extra: float | Callable[[FloatArray], FloatArray] | None = None,
    ) -> None:
        if not (math.isfinite(normal_accel_mps2) and normal_accel_mps2 > 0):
            raise PlanningError(
                f"normal acceleration bound {normal_accel_mps2!r} m/s² must be positive, e.g. 2.0"
            )
        self.path = path
        self.normal_accel_mps2 = float(normal_accel_mps2)
        self.extra = extra

    def __call__(self, s_m: FloatArray) -> FloatArray:
        kappa = np.abs(self.path.curvature_1pm(s_m))
        with np.errstate(divide="ignore"):
            v = np.where(
                kappa > 0, np.sqrt(self.normal_accel_mps2 / np.where(kappa > 0, kappa, 1.0)), np.inf
            )
        if self.extra is None:
            return np.asarray(v, dtype=float)
        other = (
            self.extra(s_m) if callable(self.extra) else np.full(np.shape(s_m), float(self.extra))
        )
        return np.asarray(np.minimum(v, other), dtype=float)

    @property
    def breakpoints_m(self) -> tuple[float, ...]:
        """Arc lengths [m] where the curvature (so the limit) may jump: the optimizer puts
        grid nodes there."""
        starts = getattr(self.path, "piece_starts_m", ())
        return tuple(float(s) for s in starts[1:])

    def min_mps(self, samples: int = 2001) -> float:
        """Lowest limit [m/s] along the path (sampled)."""
        return float(np.min(self(np.linspace(0.0, self.path.length_m, samples))))


def speed_limit_mps(
    path: Path,
    normal_accel_mps2: float,
    extra: float | Callable[[FloatArray], FloatArray] | None = None,
) -> CurvatureSpeedLimit:
    """The speed limit along ``path`` from curvature (and ``extra``); see CurvatureSpeedLimit."""
    return CurvatureSpeedLimit(path, normal_accel_mps2, extra)
