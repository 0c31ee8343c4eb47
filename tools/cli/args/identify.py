"""``seeker identify``: its arguments (light: argparse only; tools.cli.identify runs it)."""

from __future__ import annotations

import argparse

import tools.cli.argtypes as at
from tools.cli.args.bus_options import add_bus_arguments

HELP = "identify the arm's dynamic model (excitation, least-squares fit, config overlay)"


def add_sim_model_arguments(parser: argparse.ArgumentParser) -> None:
    """--sim-mass-scale/--sim-friction-scale: the embedded simulator's (wire or --twin)
    known model error, as ``seeker sim --mass-scale/--friction-scale``."""
    parser.add_argument(
        "--sim-mass-scale",
        type=at.positive_float(example="1.5"),
        default=1.0,
        metavar="X",
        help="the embedded simulator's link masses and inertias times X (seeker sim "
        "--mass-scale; not with bus options)",
    )
    parser.add_argument(
        "--sim-friction-scale",
        type=at.non_negative_float(example="3"),
        default=1.0,
        metavar="X",
        help="the embedded simulator's friction times X (seeker sim --friction-scale)",
    )


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", default=None, metavar="FILE.mcap", help="record the run to MCAP")
    parser.add_argument(
        "--model-out",
        default=None,
        metavar="FILE.toml",
        help="write the configuration with the identified [model] here (default: "
        "<config>.identified.toml beside --config, else identified.toml)",
    )
    parser.add_argument(
        "--plot", default=None, metavar="FILE.png", help="measured against predicted torque"
    )
    parser.add_argument(
        "--pace",
        choices=("lockstep", "realtime"),
        default=None,
        help="SYNC pacing (default: control.pace of the configuration)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument(
        "--seed", type=at.int_in(0, example="0"), default=0, help="seed of the embedded simulator"
    )
    parser.add_argument(
        "--twin",
        action="store_true",
        help="run the simulator inside this process (as seeker trial --twin)",
    )
    add_sim_model_arguments(parser)
    add_bus_arguments(parser)
