"""What ``seeker plan`` plans with, and where each value comes from.

Every value is taken from the command line, else from ``--config`` (the values
``seeker trial --config`` uses), else the paper's problem (L = 1 m, A = 1 m/s², ideal return,
radius 0); :class:`PlanSettings` keeps the source of each for the output. Options that do
not apply to what is planned are refused with one line (``--raster-size`` without
``--path raster``, ``--jerk`` without the Ruckig return, ...), and so is a plot file whose
format matplotlib cannot write.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from planner.density import Density
from planner.errors import PlanningError
from planner.names import RADIUS_OPTIMAL
from planner.policies import check_bounds
from planner.returns import ReturnModel, return_model
from tools.cli.outputs import check_output_file

#: the paper's problem: what ``seeker plan`` plans without --config
PAPER = {"length_m": 1.0, "accel_mps2": 1.0, "radius_m": 0.0, "return": "ideal"}


@dataclass(frozen=True)
class PlanSettings:
    """The values a plan uses (m, m/s², m/s³) and the source of each."""

    length_m: float
    accel_mps2: float
    radius_m: float
    return_name: str
    jerk_mps3: float
    returns: ReturnModel
    #: value name -> where it came from ("--accel", "path.accel_mps2 of FILE", "paper")
    sources: dict[str, str]
    #: path length past the search interval on the configured line [m] (nan: no line)
    available_runout_m: float


def check_options(args: argparse.Namespace, cfg: SeekerConfig | None) -> None:
    """ConfigError for an option that does not apply to what is planned."""
    if args.path != "raster":
        for name, value in (("--raster-size", args.raster_size), ("--spacing", args.spacing)):
            if value is not None:
                raise ConfigError(name, value, "only with --path raster (it sizes the raster)")
    if args.path is None:
        if args.normal_accel is not None:
            raise ConfigError(
                "--normal-accel", args.normal_accel, "only with --path (it bounds the curves)"
            )
        if args.arm_limits:
            raise ConfigError("--arm-limits", True, "only with --path (limits along a path)")
    elif args.path != "line" and args.length is not None:
        raise ConfigError(
            "--length", args.length, f"only on a line; the {args.path} path has its own length"
        )
    if args.solver == "closed-form" and args.policy == RADIUS_OPTIMAL:
        raise ConfigError(
            "--solver",
            args.solver,
            "numeric or auto with --policy radius-optimal (the optimizer's profile for the "
            "sensing radius: it has no closed form)",
        )
    ret = args.return_model or (cfg.ret.model if cfg is not None else PAPER["return"])
    if args.jerk is not None and ret != "ruckig":
        raise ConfigError("--jerk", args.jerk, "only with the Ruckig return (--return ruckig)")


def plot_file(name: str) -> str:
    """The file --plot writes: a suffix matplotlib can write, or .png added."""
    from matplotlib.figure import Figure

    check_output_file("--plot", name)
    suffix = Path(name).suffix.lower().lstrip(".")
    formats = Figure().canvas.get_supported_filetypes()
    if not suffix:
        return name + ".png"
    if suffix not in formats:
        raise ConfigError(
            "--plot", name, f"a file name ending in one of .{', .'.join(sorted(formats))}"
        )
    return name


def _pick(cli: Any, key: str, cfg: SeekerConfig | None, attr: str, value: Any) -> tuple[Any, str]:
    if cli is not None:
        return cli, key
    if cfg is not None:
        return value, f"{attr} of the configuration"
    return PAPER[attr_to_paper(attr)], "the paper's problem"


def attr_to_paper(attr: str) -> str:
    return {
        "path.search_length_m": "length_m",
        "path.accel_mps2": "accel_mps2",
        "control.detect_offset_m": "radius_m",
        "return.model": "return",
    }[attr]


def resolve(
    args: argparse.Namespace, cfg: SeekerConfig | None, density: Density | None
) -> PlanSettings:
    """The values of the plan; PlanningError/ConfigError for a value out of range."""
    sources: dict[str, str] = {}
    if args.length is None and density is not None:
        length, sources["length_m"] = density.length_m, "the density file"
    else:
        length, sources["length_m"] = _pick(
            args.length,
            "--length",
            cfg,
            "path.search_length_m",
            cfg.path.search_length_m if cfg else None,
        )
    accel, sources["accel_mps2"] = _pick(
        args.accel, "--accel", cfg, "path.accel_mps2", cfg.path.accel_mps2 if cfg else None
    )
    radius, sources["sensor_radius_m"] = _pick(
        args.sensor_radius,
        "--sensor-radius",
        cfg,
        "control.detect_offset_m",
        cfg.control.detect_offset_m if cfg else None,
    )
    name, sources["return_model"] = _pick(
        args.return_model, "--return", cfg, "return.model", cfg.ret.model if cfg else None
    )
    base = cfg if cfg is not None else SeekerConfig()
    jerk = args.jerk if args.jerk is not None else base.ret.jerk_mps3
    if name == "ruckig":
        sources["jerk_mps3"] = "--jerk" if args.jerk is not None else "return.jerk_mps3"
    if args.path is None:
        check_bounds(length, accel)
    elif not (math.isfinite(accel) and accel > 0):
        raise PlanningError(
            f"acceleration bound {accel!r} m/s² must be positive; pass e.g. --accel 2.0"
        )
    _check_values(args, length if args.path is None else math.inf, radius, jerk)
    # the trial's return limits with --config; without it the paper's return at A
    ret_accel = cfg.ret.accel_mps2 if cfg is not None else accel
    ret = return_model(name, ret_accel, base.ret.speed_mps, jerk)
    available = math.nan
    if cfg is not None and cfg.path.kind == "line":
        available = math.dist(cfg.path.start_m, cfg.path.end_m) - length
    return PlanSettings(length, accel, radius, name, jerk, ret, sources, available)


def _check_values(args: argparse.Namespace, length_m: float, radius: float, jerk: float) -> None:
    if args.vmax is not None and not args.vmax > 0:
        raise PlanningError(
            f"--vmax {args.vmax!r} m/s makes the interval impossible; give a positive speed limit"
        )
    if not 0.0 <= radius < length_m:
        raise PlanningError(
            f"--sensor-radius {radius!r} m must be in [0, {length_m:g}) m; pass e.g. 0.015"
        )
    if not jerk > 0:
        raise PlanningError(f"--jerk {jerk!r} m/s³ must be a positive jerk limit; pass e.g. 200")
    if args.normal_accel is not None and not args.normal_accel > 0:
        raise PlanningError(
            f"--normal-accel {args.normal_accel!r} m/s² must be positive; pass e.g. 2.0"
        )


def describe_sources(sources: dict[str, str], config_path: str | None, path: bool = False) -> str:
    """One line: which value came from where, grouped by source."""
    names = {
        "length_m": "L",
        "accel_mps2": "A",
        "sensor_radius_m": "radius",
        "return_model": "return",
        "jerk_mps3": "jerk",
    }
    groups: dict[str, list[str]] = {}
    for key, src in sources.items():
        if key not in names or (path and key == "length_m"):
            continue
        if src.endswith(" of the configuration"):
            group = f"from {config_path}" if config_path else "from the simulator's setup"
            item = f"{names[key]} ({src.removesuffix(' of the configuration')})"
        elif src == "the paper's problem":
            group, item = "the paper's problem (no --config)", names[key]
        elif src.startswith("return."):
            group = f"from {config_path}" if config_path else "from the simulator's setup"
            item = f"{names[key]} ({src})"
        else:
            group, item = "from the command line", f"{names[key]} ({src})"
        groups.setdefault(group, []).append(item)
    return "; ".join(f"{g}: {', '.join(items)}" for g, items in groups.items())
