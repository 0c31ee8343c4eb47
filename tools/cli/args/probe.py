"""``seeker probe``: its arguments (light: argparse only; tools.cli.probe runs it)."""

from __future__ import annotations

import argparse

import tools.cli.argtypes as at
from tools.cli.args.bus_options import add_bus_arguments

HELP = "scan the CAN bus and check the drives against the configuration (read-only unless --write)"


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument(
        "--write",
        action="store_true",
        help="configure the drives from the configuration over SDO (NMT pre-operational for "
        "stopped or silent nodes, then 0x6060 = 10, 0x6072, 0x1017, PDO parameters), then "
        "read everything back",
    )
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.add_argument(
        "--sdo-timeout",
        type=at.finite_float("s", "0.3"),
        default=0.3,
        metavar="S",
        help="SDO answer timeout per transfer in seconds (default 0.3)",
    )
    parser.add_argument(
        "--listen",
        type=at.finite_float("s", "0.5"),
        default=None,
        metavar="S",
        help="how long to listen for heartbeats in seconds (default: 2.5 heartbeat periods)",
    )
