"""``seeker sim``: its arguments (light: argparse only; tools.cli.sim runs it)."""

from __future__ import annotations

import argparse

import tools.cli.argtypes as at
from tools.cli.args.bus_options import add_bus_arguments

HELP = "run the simulated arm (drives, sensor, sim control) on the embedded bus or a given bus"


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument(
        "--seed",
        type=at.int_in(0, example="0"),
        default=0,
        help="seed of the sensor noise and bus faults (default 0)",
    )
    parser.add_argument(
        "--mass-scale",
        type=at.positive_float(example="1.2"),
        default=1.0,
        metavar="X",
        help="multiply every link mass and inertia (model error; default 1)",
    )
    parser.add_argument(
        "--friction-scale",
        type=at.non_negative_float(example="1.0"),
        default=1.0,
        metavar="X",
        help="multiply viscous and Coulomb friction (model error; default 1)",
    )
    at.add_live_argument(parser, "the simulator's truth (arm, coin, sensor, drives, bus load)")
