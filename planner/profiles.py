"""Search profiles: a stream of constant-acceleration segments along the path.

A :class:`Profile` is what the planner hands to the controller: a tuple of
:class:`Segment` (start time [s], duration [s], start position [m], start speed [m/s],
acceleration [m/s²]) that starts at rest at ``s = 0`` and ends at rest. Positions are arc
length along the path, measured from the start of the search interval.

``Profile.sample`` is the 1 kHz entry point: it writes (s, v, a) into a preallocated array,
allocates no array and never raises (before the start it holds the initial state, after the
end the final one). Everything else (lookups by position, conversion to JSON) is for
configuration time and analysis.
"""

from __future__ import annotations

import itertools
import math
from bisect import bisect_right
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import numpy.typing as npt

from planner.errors import PlanningError

#: relative tolerance for continuity checks between consecutive segments
_CONTINUITY_TOL = 1e-9


class Segment(NamedTuple):
    """One constant-acceleration piece of a profile (SI units, times from the profile start)."""

    t_start_s: float
    duration_s: float
    s_start_m: float
    v_start_mps: float
    accel_mps2: float

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    @property
    def s_end_m(self) -> float:
        d = self.duration_s
        return self.s_start_m + self.v_start_mps * d + 0.5 * self.accel_mps2 * d * d

    @property
    def v_end_mps(self) -> float:
        return self.v_start_mps + self.accel_mps2 * self.duration_s

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in self._asdict().items()}


def chain_segments(
    durations_s: Sequence[float],
    accels_mps2: Sequence[float],
    s0_m: float = 0.0,
    v0_mps: float = 0.0,
) -> tuple[Segment, ...]:
    """Segments from durations [s] and accelerations [m/s²], integrated from (s0_m, v0_mps), t = 0.

    Zero-duration pieces are dropped; a final speed within rounding of zero is snapped to 0.
    """
    segs: list[Segment] = []
    t, s, v = 0.0, s0_m, v0_mps
    for d, a in zip(durations_s, accels_mps2, strict=True):
        if d <= 0.0:
            continue
        seg = Segment(t, float(d), s, v, float(a))
        segs.append(seg)
        t, s, v = seg.t_end_s, seg.s_end_m, seg.v_end_mps
        if abs(v) <= 1e-12 * max(1.0, abs(v0_mps) + abs(a) * d):
            v = 0.0
    return tuple(segs)


class Profile:
    """A search profile that starts at rest at s = 0 and ends at rest.

    Attributes:
        segments: the constant-acceleration pieces, contiguous in time, position and speed.
        policy: name of the policy that produced it ("optimal", "bang-bang",
            "certainty-equivalence", "numeric").
        length_m: length L of the search interval [m] (the profile may run past it: runout).
        accel_mps2: the acceleration bound A [m/s²] the profile was planned with.
        search_end_m: position [m] by which every target of the interval has been detected
            (``length_m`` minus the sensing radius the profile was planned for).
        arrival_time_s: time [s] at which the profile reaches ``search_end_m``.
        t_starts_s, durations_s, s_starts_m, v_starts_mps, accels_mps2: read-only numpy
            arrays of the segment fields.
    """

    __slots__ = (
        "_a",
        "_end",
        "_s",
        "_s_end",
        "_t",
        "_v",
        "_v_end",
        "accel_mps2",
        "accels_mps2",
        "arrival_time_s",
        "durations_s",
        "length_m",
        "policy",
        "s_starts_m",
        "search_end_m",
        "segments",
        "t_starts_s",
        "v_starts_mps",
    )

    def __init__(
        self,
        segments: Sequence[Segment],
        policy: str,
        length_m: float,
        accel_mps2: float,
        search_end_m: float | None = None,
    ) -> None:
        segs = tuple(Segment(*map(float, s)) for s in segments if s.duration_s > 0.0)
        if not segs:
            raise PlanningError(
                f"profile {policy!r} has no segment of positive duration; plan a length > 0"
            )
        if not (length_m > 0 and math.isfinite(length_m)):
            raise PlanningError(
                f"profile length_m={length_m!r} must be a positive finite length in m"
            )
        _check_contiguous(segs, policy)
        self.segments = segs
        self.policy = str(policy)
        self.length_m = float(length_m)
        self.accel_mps2 = float(accel_mps2)
        self.search_end_m = float(length_m if search_end_m is None else search_end_m)
        self.t_starts_s = _ro(np.array([s.t_start_s for s in segs]))
        self.durations_s = _ro(np.array([s.duration_s for s in segs]))
        self.s_starts_m = _ro(np.array([s.s_start_m for s in segs]))
        self.v_starts_mps = _ro(np.array([s.v_start_mps for s in segs]))
        self.accels_mps2 = _ro(np.array([s.accel_mps2 for s in segs]))
        # plain lists: bisect and float arithmetic on them is the cheapest path in CPython
        self._t = [s.t_start_s for s in segs]
        self._s = [s.s_start_m for s in segs]
        self._v = [s.v_start_mps for s in segs]
        self._a = [s.accel_mps2 for s in segs]
        last = segs[-1]
        self._end = (last.t_end_s, last.s_end_m)
        self._s_end = [s.s_end_m for s in segs]
        self._v_end = [s.v_end_mps for s in segs]
        if self.search_end_m > last.s_end_m + self._s_tol():
            raise PlanningError(
                f"profile {policy!r} stops at {last.s_end_m:.6g} m, before the end of its search "
                f"{self.search_end_m:.6g} m; plan it over the whole interval"
            )
        self.arrival_time_s = self.time_at_position(self.search_end_m)

    # ------------------------------------------------------------------ 1 kHz path

    def sample(self, t_s: float, out: npt.NDArray[np.float64]) -> None:
        """Write (s [m], v [m/s], a [m/s²]) at time t_s [s] into ``out[0:3]``; allocation-free.

        Before t = 0 the initial state (at rest) is held; after the end, the final state.
        """
        i = bisect_right(self._t, t_s) - 1
        if i < 0:
            out[0] = self._s[0]
            out[1] = 0.0
            out[2] = 0.0
            return
        if t_s >= self._end[0]:
            out[0] = self._end[1]
            out[1] = 0.0
            out[2] = 0.0
            return
        tau = t_s - self._t[i]
        a = self._a[i]
        v0 = self._v[i]
        out[0] = self._s[i] + (v0 + 0.5 * a * tau) * tau
        out[1] = v0 + a * tau
        out[2] = a

    # ------------------------------------------------------------------ analysis

    @property
    def end_time_s(self) -> float:
        """Time [s] at which the profile comes to rest for good."""
        return self._end[0]

    @property
    def end_position_m(self) -> float:
        """Position [m] where the profile comes to rest (> length_m when it needs runout)."""
        return self._end[1]

    @property
    def peak_speed_mps(self) -> float:
        return max(max(self._v), max(s.v_end_mps for s in self.segments))

    def state_at(self, t_s: float) -> tuple[float, float, float]:
        """(s [m], v [m/s], a [m/s²]) at time t_s [s] (held before the start and after the end)."""
        out = np.empty(3)
        self.sample(t_s, out)
        return float(out[0]), float(out[1]), float(out[2])

    def states_at(self, t_s: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], ...]:
        """Vectorised :meth:`state_at`: arrays (s [m], v [m/s], a [m/s²]) at the times t_s [s]."""
        t = np.asarray(t_s, dtype=float)
        i = np.clip(
            np.searchsorted(self.t_starts_s, t, side="right") - 1, 0, len(self.segments) - 1
        )
        tau = np.clip(t - self.t_starts_s[i], 0.0, self.durations_s[i])
        a = self.accels_mps2[i]
        v0 = self.v_starts_mps[i]
        s = self.s_starts_m[i] + (v0 + 0.5 * a * tau) * tau
        v = v0 + a * tau
        before = t < 0.0
        after = t >= self._end[0]
        s = np.where(before, self._s[0], np.where(after, self._end[1], s))
        v = np.where(before | after, 0.0, v)
        a = np.where(before | after, 0.0, a)
        return s, v, a

    def time_at_position(self, s_m: float) -> float:
        """First time [s] the profile reaches s_m [m]; 0 at/before the start, inf past the end."""
        if s_m <= self._s[0]:
            return 0.0
        if s_m >= self._end[1] - self._snap_tol():
            return self._end[0] if s_m <= self._end[1] + self._s_tol() else math.inf
        i = bisect_right(self._s, s_m) - 1
        tau = _tau_to(
            np.float64(s_m - self._s[i]),
            np.float64(self._s_end[i] - s_m),
            self._v[i],
            self._v_end[i],
            self.segments[i].duration_s,
        )
        return self._t[i] + float(tau)

    def times_at_positions(self, s_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Vectorised :meth:`time_at_position` for an array of positions [m]."""
        s = np.asarray(s_m, dtype=float)
        i = np.clip(
            np.searchsorted(self.s_starts_m, s, side="right") - 1, 0, len(self.segments) - 1
        )
        s_end = np.asarray(self._s_end)[i]
        v_end = np.asarray(self._v_end)[i]
        tau = _tau_to(
            s - self.s_starts_m[i], s_end - s, self.v_starts_mps[i], v_end, self.durations_s[i]
        )
        t = self.t_starts_s[i] + tau
        t = np.where(s <= self._s[0], 0.0, t)
        t = np.where(s >= self._end[1] - self._snap_tol(), self._end[0], t)
        return np.where(s > self._end[1] + self._s_tol(), np.inf, t)

    def _s_tol(self) -> float:
        """Positions this close past the end [m] count as reached (planning tolerance)."""
        return 1e-9 * max(1.0, abs(self._end[1]))

    def _snap_tol(self) -> float:
        """Positions this close to the final rest point [m] are reached at the end time.

        Rounding puts the final position a few ulp off; near a stop the time is √-sensitive
        to position, so the end time is the right answer there.
        """
        return 1e-12 * max(1.0, abs(self._end[1]))

    def speed_at_position(self, s_m: float) -> float:
        """Speed [m/s] when the profile first reaches s_m [m] (0 outside the profile)."""
        if s_m <= self._s[0] or s_m >= self._end[1]:
            return 0.0
        i = bisect_right(self._s, s_m) - 1
        v0 = self._v[i]
        return math.sqrt(max(v0 * v0 + 2.0 * self._a[i] * (s_m - self._s[i]), 0.0))

    def to_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy,
            "length_m": self.length_m,
            "accel_mps2": self.accel_mps2,
            "search_end_m": self.search_end_m,
            "arrival_time_s": self.arrival_time_s,
            "end_time_s": self.end_time_s,
            "end_position_m": self.end_position_m,
            "segments": [s.to_dict() for s in self.segments],
        }

    def __repr__(self) -> str:
        return (
            f"Profile(policy={self.policy!r}, length_m={self.length_m:g}, "
            f"accel_mps2={self.accel_mps2:g}, "
            f"segments={len(self.segments)}, arrival_time_s={self.arrival_time_s:.6g})"
        )


def _ro(a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    a.setflags(write=False)
    return a


def _tau_to(
    ds_m: npt.ArrayLike,
    de_m: npt.ArrayLike,
    v0_mps: npt.ArrayLike,
    v1_mps: npt.ArrayLike,
    duration_s: npt.ArrayLike,
) -> npt.NDArray[np.float64]:
    """Time [s] into a constant-acceleration segment at distance ds_m from its start.

    de_m is the distance to the segment's end, v0/v1 its start/end speeds. The speed at the
    point comes from the nearer end (no cancellation near a stop), then
    τ = 2·ds/(v0 + v) or duration − 2·de/(v + v1).
    """
    ds = np.maximum(np.asarray(ds_m, dtype=float), 0.0)
    de = np.maximum(np.asarray(de_m, dtype=float), 0.0)
    v0 = np.asarray(v0_mps, dtype=float)
    v1 = np.asarray(v1_mps, dtype=float)
    dur = np.asarray(duration_s, dtype=float)
    total = ds + de
    with np.errstate(divide="ignore", invalid="ignore"):
        a2 = np.where(total > 0, (v1 * v1 - v0 * v0) / np.where(total > 0, total, 1.0), 0.0)
        near_start = ds <= de
        v = np.sqrt(np.maximum(np.where(near_start, v0 * v0 + a2 * ds, v1 * v1 - a2 * de), 0.0))
        d_start = v0 + v
        d_end = v + v1
        tau_s = np.where(d_start > 0, 2.0 * ds / np.where(d_start > 0, d_start, 1.0), 0.0)
        tau_e = dur - np.where(d_end > 0, 2.0 * de / np.where(d_end > 0, d_end, 1.0), 0.0)
    return np.asarray(np.clip(np.where(near_start, tau_s, tau_e), 0.0, dur), dtype=float)


def _check_contiguous(segs: tuple[Segment, ...], policy: str) -> None:
    first = segs[0]
    if first.t_start_s != 0.0 or first.v_start_mps != 0.0:
        raise PlanningError(
            f"profile {policy!r} starts at t={first.t_start_s} s, v={first.v_start_mps} m/s; "
            "a search profile starts at rest at t = 0"
        )
    scale_v = max(1.0, max(abs(s.v_start_mps) for s in segs))
    scale_s = max(1.0, max(abs(s.s_start_m) for s in segs))
    scale_t = max(1.0, segs[-1].t_end_s)
    for k, (a, b) in enumerate(itertools.pairwise(segs), start=1):
        if (
            abs(a.t_end_s - b.t_start_s) > _CONTINUITY_TOL * scale_t
            or abs(a.s_end_m - b.s_start_m) > _CONTINUITY_TOL * scale_s
            or abs(a.v_end_mps - b.v_start_mps) > _CONTINUITY_TOL * scale_v
        ):
            raise PlanningError(
                f"profile {policy!r}: segment {k} does not continue segment {k - 1} "
                f"(t {a.t_end_s}->{b.t_start_s} s, s {a.s_end_m}->{b.s_start_m} m, "
                f"v {a.v_end_mps}->{b.v_start_mps} m/s); build segments with chain_segments()"
            )
    for k, s in enumerate(segs):
        if min(s.v_start_mps, s.v_end_mps) < -_CONTINUITY_TOL * scale_v:
            raise PlanningError(
                f"profile {policy!r}: segment {k} moves backwards (speed "
                f"{min(s.v_start_mps, s.v_end_mps)} m/s); "
                "search profiles keep v >= 0"
            )
    if abs(segs[-1].v_end_mps) > _CONTINUITY_TOL * scale_v:
        raise PlanningError(
            f"profile {policy!r} ends at {segs[-1].v_end_mps} m/s; a profile must end at rest "
            "(append the runout stop)"
        )
