"""``seeker trial``: its arguments (light: argparse only; tools.cli.trial runs it)."""

from __future__ import annotations

import argparse
from typing import Any

import tools.cli.argtypes as at
from tools.cli.args.bus_options import add_bus_arguments
from tools.cli.args.identify import add_sim_model_arguments

HELP = "run one search trial: bring-up, optimal search, Ruckig return, safety (1 kHz)"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policy",
        default="optimal",
        help="optimal (default), bang-bang, certainty-equivalence or radius-optimal",
    )
    parser.add_argument(
        "--coin",
        default=None,
        type=at.finite_float("m", "0.3"),
        metavar="S",
        help="coin position along the path [m], 0 .. path.search_length_m (line path; "
        "default: the middle of the search interval)",
    )
    parser.add_argument(
        "--pace",
        choices=("lockstep", "realtime"),
        default=None,
        help="SYNC pacing (default: control.pace of the configuration)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument("--out", default=None, metavar="FILE.mcap", help="record the trial to MCAP")
    at.add_live_argument(parser, "the trial's channels while it runs")
    at.add_live_wait_argument(parser)
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="run everything but keep the drives disabled and command zero torque",
    )
    parser.add_argument(
        "--seed", type=at.int_in(0, example="0"), default=0, help="seed of the embedded simulator"
    )
    sim = parser.add_mutually_exclusive_group()
    sim.add_argument(
        "--twin",
        action="store_true",
        help="run the simulator inside this process (the in-process digital twin: the same "
        "frames and result, several times faster; not with bus options)",
    )
    sim.add_argument(
        "--wire",
        action="store_true",
        help="run the embedded simulator as a `seeker sim` subprocess over socketcand "
        "(the default)",
    )
    parser.add_argument(
        "--sim-config",
        default=None,
        metavar="FILE",
        help="the embedded simulator's own TOML configuration: it poses as that hardware "
        "(default: --config); not with bus options",
    )
    add_sim_model_arguments(parser)
    add_bus_arguments(parser)
    add_area_arguments(parser)


def add_area_arguments(parser: Any) -> None:
    """``seeker trial`` options of the area search."""
    g = parser.add_argument_group("raster (area) search")
    g.add_argument(
        "--path",
        choices=("line", "raster"),
        default=None,
        help="search path (default: path.kind of the configuration; raster: the rectangle of "
        "path.raster_origin_m/raster_size_m)",
    )
    g.add_argument(
        "--coin-xy",
        type=at.point("a point X,Y in m", "0.01,0.41"),
        default=None,
        metavar="X,Y",
        help="raster: coin [m]",
    )
    g.add_argument(
        "--coin-seed",
        type=at.int_in(0, example="3"),
        default=None,
        metavar="N",
        help="raster: coin uniform over the rectangle from this seed (default without --coin-xy)",
    )
