"""``seeker dump``: its arguments (light: argparse only; tools.cli.dump runs it)."""

from __future__ import annotations

import argparse

import tools.cli.argtypes as at
from tools.cli.args.bus_options import add_bus_arguments

HELP = "show the frames on a CAN bus, decoded (NMT/SYNC/PDO/SDO/EMCY/heartbeat, CiA 402 units)"


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument(
        "--count",
        type=at.int_in(example="100"),
        default=0,
        help="stop after N frames (0 = run until Ctrl-C)",
    )
    parser.add_argument(
        "--timeout",
        type=at.finite_float("s", "2.0"),
        default=0.0,
        help="stop after S seconds without a frame (0 = never)",
    )
    parser.add_argument(
        "--filter",
        action="append",
        default=[],
        metavar="ID[:MASK]",
        help="show only ids matching (hex, e.g. 181 or 180:780); repeat for several",
    )
    parser.add_argument("--budget", action="store_true", help="print the bus-load budget and exit")
