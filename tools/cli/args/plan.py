"""``seeker plan``: its arguments (light: argparse only; tools.cli.plan runs it)."""

from __future__ import annotations

import argparse

import tools.cli.argtypes as at
from planner.names import POLICY_NAMES, Policy

HELP = "plan a search profile: closed-form policies or the numerical optimizer"


SOLVERS = ("auto", "closed-form", "numeric")


PATHS = ("line", "raster", "polyline")


RETURNS = ("ideal", "ruckig")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        default=None,
        metavar="FILE",
        help="setup TOML: L, A, sensing radius, return and path from it (default: the "
        "paper's problem L = 1 m, A = 1 m/s², ideal return, radius 0; paths: the simulator's)",
    )
    parser.add_argument(
        "--policy",
        default=Policy.OPTIMAL.value,
        choices=POLICY_NAMES,
        help="search policy (default optimal)",
    )
    parser.add_argument(
        "--length",
        type=at.finite_float("m", "1.0"),
        default=None,
        metavar="M",
        help="length L of the search interval [m] (default: path.search_length_m of --config, "
        "the density file's length, or 1)",
    )
    parser.add_argument(
        "--accel",
        type=at.finite_float("m/s²", "2.0"),
        default=None,
        metavar="M_S2",
        help="acceleration bound A [m/s²] (default: path.accel_mps2 of --config, or 1)",
    )
    _model_options(parser)
    _path_options(parser)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument(
        "--plot",
        default=None,
        metavar="FILE.png",
        help="draw the velocity profiles (paper's Fig. 1); the suffix picks the format "
        "(png, pdf, svg, ...; none: .png is added)",
    )


def _model_options(parser: argparse.ArgumentParser) -> None:
    """What the expected cost is computed with: density, speed limit, radius, return, solver."""
    parser.add_argument(
        "--density",
        default=None,
        metavar="FILE.csv",
        help="target density, CSV with header s,density (default uniform)",
    )
    parser.add_argument(
        "--vmax",
        type=at.finite_float("m/s", "0.5"),
        default=None,
        metavar="M_S",
        help="speed limit along the path [m/s] (default none)",
    )
    parser.add_argument(
        "--sensor-radius",
        type=at.finite_float("m", "0.015"),
        default=None,
        metavar="M",
        help="detection fires this far before the target [m] (default: "
        "control.detect_offset_m of --config, or 0)",
    )
    parser.add_argument(
        "--return",
        dest="return_model",
        default=None,
        choices=RETURNS,
        help="return model: the paper's ideal return or Ruckig's jerk-limited one "
        "(default: return.model of --config, or ideal)",
    )
    parser.add_argument(
        "--jerk",
        type=at.finite_float("m/s³", "200"),
        default=None,
        metavar="M_S3",
        help="jerk limit of the Ruckig return [m/s³] (default: return.jerk_mps3)",
    )
    parser.add_argument(
        "--solver",
        default=None,
        choices=SOLVERS,
        help="closed form when it applies (auto, the default), or force one",
    )


def _path_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--path",
        default=None,
        choices=PATHS,
        help="plan along a task-space path (the configuration's geometry) instead of an "
        "interval of --length: the speed limit comes from its curvature",
    )
    parser.add_argument(
        "--raster-size",
        type=at.point("two numbers W,H in m", "0.5,0.2", positive=True),
        default=None,
        metavar="W,H",
        help="with --path raster: rectangle width,height [m] (default from the configuration)",
    )
    parser.add_argument(
        "--spacing",
        type=at.non_negative_float("m", "0.025"),
        default=None,
        metavar="M",
        help="with --path raster: pass spacing [m] (default: path.raster_spacing_m, 0 = 0.9 x 2r)",
    )
    parser.add_argument(
        "--normal-accel",
        type=at.finite_float("m/s²", "2.0"),
        default=None,
        metavar="M_S2",
        help="with --path: centripetal acceleration bound on curves [m/s²] (default from "
        "the configuration)",
    )
    parser.add_argument(
        "--arm-limits",
        action="store_true",
        help="with --path: also limit the speed by the arm's joint speeds and torques "
        "(inverse kinematics and dynamics of the configured arm)",
    )
