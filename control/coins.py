"""The coin a trial takes and where a plan places it: :class:`CoinOnPath` (a line trial's
coin at a path coordinate), :class:`CoinInPlane` (an area trial's coin at a point),
:class:`Placement` (where and when the search finds it), and :func:`check_in_rectangle`
(a raster's coin inside its rectangle); :func:`random_coins_m` and
:func:`rectangle_test_coins_m` draw coins over a rectangle. :mod:`control.plans` plans on
them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from drivers.errors import TrialError


class PathKind(StrEnum):
    """What a plan searches: a line (coin at a path coordinate) or an area (coin at a point)."""

    LINE = "line"
    RASTER = "raster"


@dataclass(frozen=True)
class CoinOnPath:
    """A coin at path coordinate ``s_m`` [m] of the search interval (a line trial)."""

    s_m: float

    @property
    def text(self) -> str:
        return f"at s = {self.s_m:.4f} m"


@dataclass(frozen=True)
class CoinInPlane:
    """A coin at the point (``x_m``, ``y_m``) [m] of the plane (an area trial)."""

    x_m: float
    y_m: float

    @property
    def text(self) -> str:
        return f"at ({self.x_m:.4f}, {self.y_m:.4f}) m"


#: where a trial's coin is; None: not given (the coin-independent plan)
Coin = CoinOnPath | CoinInPlane | None


@dataclass(frozen=True)
class Placement:
    """A coin on a plan: where the search finds it and when (times in s, distances in m)."""

    coin_s_m: float  #: path coordinate (an area plan: the predicted first detection)
    coin_xy_m: tuple[float, float]
    predicted_total_time_s: float
    predicted_detect_time_s: float


def check_in_rectangle(
    origin_m: tuple[float, float], size_m: tuple[float, float], coin: CoinInPlane
) -> tuple[float, float]:
    """The coin's (x, y) [m]; TrialError unless it lies in the raster's rectangle (cheap:
    checked before the area is planned, so a refusal is one line)."""
    x, y = float(coin.x_m), float(coin.y_m)
    (x0, y0), (w, h) = origin_m, size_m
    if not (math.isfinite(x) and math.isfinite(y) and x0 <= x <= x0 + w and y0 <= y <= y0 + h):
        raise TrialError(
            f"coin at ({x!r}, {y!r}) m is outside the raster rectangle x {x0:g}..{x0 + w:g}, "
            f"y {y0:g}..{y0 + h:g} m (path.raster_origin_m/raster_size_m): pass a point inside"
        )
    return x, y


def random_coins_m(
    origin_m: tuple[float, float], size_m: tuple[float, float], n: int, seed: int
) -> list[tuple[float, float]]:
    """n coin positions [m] uniform over the rectangle (seeded, reproducible)."""
    rng = np.random.default_rng(seed)
    x = origin_m[0] + rng.uniform(0.0, size_m[0], n)
    y = origin_m[1] + rng.uniform(0.0, size_m[1], n)
    return [(float(a), float(b)) for a, b in zip(x, y, strict=True)]


def rectangle_test_coins_m(
    origin_m: tuple[float, float], size_m: tuple[float, float]
) -> list[tuple[float, float]]:
    """The rectangle's corners and edge midpoints [m]: coins an envelope always tries."""
    (x0, y0), (w, h) = origin_m, size_m
    return [(x0 + fx * w, y0 + fy * h) for fx in (0.0, 0.5, 1.0) for fy in (0.0, 0.5, 1.0)]
