"""A configuration's planner inputs: its path, its Ruckig return limits and the search profile
of a line policy (the paper's closed form, or the optimizer's for :data:`RADIUS_OPTIMAL`).

:mod:`control.plans` builds the line and area plans on them; ``seeker plan`` calls
:func:`profile_for` with its own values.
"""

from __future__ import annotations

from drivers.config import PathConfig, SeekerConfig
from drivers.errors import ConfigError
from planner.chord_locate import locate_extensions_m
from planner.errors import PlanningError
from planner.names import RADIUS_OPTIMAL
from planner.paths import LinePath, Path, fillet_polyline, raster
from planner.policies import Policy, parse_policy, plan
from planner.profiles import Profile
from planner.returns import ReturnModel, RuckigReturn
from planner.solve import Solver, solve

__all__ = [
    "RADIUS_OPTIMAL",
    "Box",
    "path_box_m",
    "path_from_config",
    "profile_for",
    "return_limits",
    "search_kind",
    "search_profile",
]

Box = tuple[float, float, float, float]
#: the search paths a trial runs (polyline: planned by ``seeker plan --path polyline`` only)
TRIAL_PATHS = ("line", "raster")


def path_from_config(
    cfg: SeekerConfig | PathConfig,
    sensing_radius_m: float | None = None,
    hysteresis_m: float | None = None,
) -> Path:
    """The planner path of the configuration.

    kind "line": path.start_m → path.end_m; "raster": passes over path.raster_origin_m +
    raster_size_m, extended path.raster_lead_in_m below it, spacing path.raster_spacing_m
    (0: from the sensing radius, sensor.sensing_radius_m of ``cfg``), and with
    path.raster_locate = "chord" its first pass started and its last pass ended beyond the
    rectangle (planner.chord_locate.locate_extensions_m: sensor.hysteresis_m too);
    "polyline": path.polyline_m with path.fillet_radius_m. A bare PathConfig of a raster
    needs ``sensing_radius_m`` (and for the chord ``hysteresis_m``).
    """
    p = cfg.path if isinstance(cfg, SeekerConfig) else cfg
    if isinstance(cfg, SeekerConfig):
        if sensing_radius_m is None:
            sensing_radius_m = cfg.sensor.sensing_radius_m
        if hysteresis_m is None:
            hysteresis_m = cfg.sensor.hysteresis_m
    try:
        if p.kind == "line":
            return LinePath(p.start_m, p.end_m)
        if p.kind == "raster":
            if sensing_radius_m is None:
                raise ConfigError("sensor.sensing_radius_m", None, "needed to plan a raster")
            head = tail = 0.0
            if p.raster_locate == "chord":
                if hysteresis_m is None:
                    raise ConfigError("sensor.hysteresis_m", None, "needed to plan the chord")
                head, tail = locate_extensions_m(sensing_radius_m, hysteresis_m)
            (x0, y0), (w, h) = p.raster_origin_m, p.raster_size_m
            lead = p.raster_lead_in_m
            return raster(
                (x0, y0 - lead),
                (w, h + lead),
                sensing_radius_m,
                p.raster_spacing_m,
                head_m=head,
                tail_m=tail,
            )
        if p.kind == "polyline":
            return fillet_polyline(p.polyline_m, p.fillet_radius_m)
    except PlanningError as exc:
        key = _PATH_KEYS.get(p.kind, "path.kind")
        if p.kind == "polyline" and "fillet" in str(exc):
            key = "path.fillet_radius_m"
        raise ConfigError(key, getattr(p, key.removeprefix("path.")), str(exc)) from None
    raise ConfigError("path.kind", p.kind, "line, raster or polyline")


#: the key a path the planner refuses is named by
_PATH_KEYS = {"line": "path.end_m", "raster": "path.raster_size_m", "polyline": "path.polyline_m"}


def return_limits(cfg: SeekerConfig) -> RuckigReturn:
    """The Ruckig return limits of the configuration (used by controller and prediction)."""
    r = cfg.ret
    return RuckigReturn(r.speed_mps, r.accel_mps2, r.jerk_mps3)


def search_profile(cfg: SeekerConfig, policy: str) -> Profile:
    """The search profile a line trial of ``policy`` runs: the paper's closed form, or for
    :data:`RADIUS_OPTIMAL` the optimizer's profile for the Ruckig return limits and the sensing
    offset (cfg.control.detect_offset_m). PlanningError for an unknown policy."""
    return profile_for(
        policy,
        cfg.path.search_length_m,
        cfg.path.accel_mps2,
        return_limits(cfg),
        cfg.control.detect_offset_m,
    )


def profile_for(
    policy: str, length_m: float, accel_mps2: float, returns: ReturnModel, offset_m: float
) -> Profile:
    """The profile of ``policy`` for these values (what :func:`search_profile` runs for a
    configuration; ``seeker plan`` calls it with its options)."""
    if policy == RADIUS_OPTIMAL:
        return solve(
            Policy.OPTIMAL,
            length_m,
            accel_mps2,
            return_model=returns,
            sensor_radius_m=offset_m,
            solver=Solver.NUMERIC,
        )[0]
    return plan(parse_policy(policy), length_m, accel_mps2)


def path_box_m(path: Path) -> Box:
    """Bounding box (x_min, y_min, x_max, y_max) [m] of the path."""
    pts = path.points_m(201)
    return (
        float(pts[:, 0].min()),
        float(pts[:, 1].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].max()),
    )


def search_kind(cfg: SeekerConfig, requested: str | None, option: str = "--path") -> str:
    """The path kind a trial or campaign runs: ``requested`` (--path) or path.kind.

    --path line on a configuration of another kind is refused (its line would not be the
    one the file describes); --path raster takes the file's raster rectangle."""
    kind = requested or cfg.path.kind
    if kind not in TRIAL_PATHS:
        raise ConfigError(
            option if requested else "path.kind",
            kind,
            "line or raster for a trial or campaign (a polyline is planned by "
            "`seeker plan --path polyline` only)",
        )
    if requested == "line" and cfg.path.kind != "line":
        raise ConfigError(
            option, "line", f"the configuration's path.kind is {cfg.path.kind!r}; drop {option}"
        )
    return kind
