"""A configuration checked against what it describes: the devices' dictionaries and the arm.

:mod:`drivers.config` is the description alone (the schema and the relations among its
keys). The checks here need what the description points at: every PDO mapping against the
object dictionary of its device (:mod:`drivers.eds`) and the path and joint limits against
the arm of the URDF (:mod:`drivers.robot`). :func:`load_config` and :func:`validate` run
both after the description's own checks, so that every command refuses a bad file with one
line naming the key (exit code 2) before it opens a bus.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from drivers import eds
from drivers.config import ArmConfig, SeekerConfig, check_relations, config_from_toml, read_config
from drivers.config.relations import path_start_m
from drivers.errors import ConfigError, TrialError
from drivers.robot import load_robot


def check_dictionaries(cfg: SeekerConfig) -> None:
    """Every PDO maps objects (with their sizes) its device's dictionary has."""
    for device in (*(d.name for d in cfg.drives), "sensor"):
        eds.entries(cfg, device)  # ConfigError naming <device>.<pdo>.mapping otherwise


Piece = tuple[str, tuple[tuple[float, float], tuple[float, float]]]


def _pieces(cfg: SeekerConfig) -> list[Piece]:
    """Points and straight pieces bounding the path geometry, each with the key it comes
    from (a raster: its rectangle's sides)."""
    p = cfg.path
    if p.kind == "line":  # one piece, named by its end farther from the base
        far_end = math.hypot(*p.end_m) > math.hypot(*p.start_m)
        return [("path.end_m" if far_end else "path.start_m", (p.start_m, p.end_m))]
    if p.kind == "raster":
        (x0, y0), (w, h) = p.raster_origin_m, p.raster_size_m
        y0 -= p.raster_lead_in_m
        h += p.raster_lead_in_m
        c = [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]
        return [("path.raster_origin_m", (c[i], c[(i + 1) % 4])) for i in range(4)]
    pts = p.polyline_m
    out: list[Piece] = [(f"path.polyline_m[{i}]", (q, q)) for i, q in enumerate(pts)]
    out += [(f"path.polyline_m[{i}]", (a, b)) for i, (a, b) in enumerate(itertools.pairwise(pts))]
    return out


def _dist_to_segment(a: tuple[float, float], b: tuple[float, float]) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 == 0 else max(0.0, min(1.0, -(ax * dx + ay * dy) / n2))
    return math.hypot(ax + t * dx, ay + t * dy)


@functools.lru_cache(maxsize=16)
def _link_lengths(urdf: str, mtime_ns: int, tool_frame: str) -> tuple[float, float]:
    """Link lengths [m] of the URDF (cached per file version and tool frame)."""
    del mtime_ns  # a cache key only: the file's version
    arm = ArmConfig(urdf=urdf, tool_frame=tool_frame)
    with _quiet_stderr():  # the URDF parser prints its own lines; the error says it all
        return load_robot(SeekerConfig(arm=arm)).link_lengths_m


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """File descriptor 2 to /dev/null (C++ libraries write there directly)."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def check_kinematics(cfg: SeekerConfig) -> None:
    """Joint limits ordered and containing the start pose; the path within the arm's reach."""
    for i, (lo, hi) in enumerate(cfg.arm.joint_limits_rad):
        if not lo < hi:
            raise ConfigError(
                f"arm.joint_limits_rad[{i}]",
                [lo, hi],
                "an ordered pair [lower, upper], lower < upper",
            )
    path = cfg.urdf_path()
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        mtime = -1
    l1, l2 = _link_lengths(str(path.resolve()), mtime, cfg.arm.tool_frame)
    inner, outer = abs(l1 - l2), l1 + l2
    for where, (a, b) in _pieces(cfg):
        near = _dist_to_segment(a, b)
        far = max(math.hypot(*a), math.hypot(*b))
        if near < inner or far > outer:
            value = list(a) if a == b else [list(a), list(b)]
            raise ConfigError(
                where,
                value,
                f"a path inside the arm's reach, {inner:.3f} .. {outer:.3f} m from the base "
                f"(this spans {near:.3f} .. {far:.3f} m)",
            )
    x, y = path_start_m(cfg)
    q = _ik(l1, l2, x, y, cfg.arm.elbow_sign)
    for i, qi in enumerate(q):
        lo, hi = cfg.arm.joint_limits_rad[i]
        if not lo <= qi <= hi:
            raise ConfigError(
                f"arm.joint_limits_rad[{i}]",
                [lo, hi],
                f"limits containing the start pose: the path starts at ({x:g}, {y:g}) m, "
                f"joint {i + 1} at {qi:.4f} rad (arm.elbow_sign {cfg.arm.elbow_sign})",
            )


def _ik(l1: float, l2: float, x: float, y: float, elbow: int) -> tuple[float, float]:
    """Two-link inverse kinematics (the convention of drivers.robot.Robot.ik)."""
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    q2 = elbow * math.acos(max(-1.0, min(1.0, c2)))
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return math.atan2(math.sin(q1), math.cos(q1)), q2


def validate(cfg: SeekerConfig, *, kinematics: bool = True) -> SeekerConfig:
    """Every relation of an already built configuration (fields are checked when it is
    built); raises ConfigError naming the first key that breaks one. Returns cfg.

    kinematics=False skips the checks that load the URDF."""
    check_relations(cfg)
    check_dictionaries(cfg)
    if kinematics:
        try:
            check_kinematics(cfg)
        except TrialError as exc:  # an unusable URDF
            raise ConfigError("arm.urdf", cfg.arm.urdf, str(exc)) from None
    return cfg


def config_from_dict(data: dict[str, Any], base_dir: str = ".") -> SeekerConfig:
    """Build and validate a SeekerConfig from a parsed TOML document."""
    return validate(config_from_toml(data, base_dir))


def load_config(path: str | Path | None = None) -> SeekerConfig:
    """Load and validate a TOML configuration; None gives the simulator's defaults."""
    return validate(read_config(path))
