"""``seeker campaign``: its arguments (light: argparse only; tools.cli.campaign runs it)."""

from __future__ import annotations

import argparse
from collections.abc import Callable

import tools.cli.argtypes as at

HELP = "run many trials of several policies (each on its own simulator) and summarise them"


def _positive_int(name: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{name} {text!r} is not an integer; give e.g. 10"
            ) from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{name} {value} must be at least 1")
        return value

    return parse


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--policies",
        type=at.non_empty("a comma-separated list of policies", "optimal,bang-bang"),
        default=None,
        help="comma-separated policies (default: all three; radius-optimal is the planner's "
        "optimum for the sensing radius; a raster runs optimal only)",
    )
    parser.add_argument(
        "--path",
        choices=("line", "raster"),
        default=None,
        help="search path (default: path.kind of --config); raster: coins uniform over the "
        "rectangle path.raster_origin_m/raster_size_m",
    )
    parser.add_argument(
        "--targets",
        type=_positive_int("--targets"),
        default=10,
        metavar="N",
        help="number of coin positions over the search interval (default 10)",
    )
    parser.add_argument(
        "--repeats",
        type=_positive_int("--repeats"),
        default=1,
        metavar="K",
        help="trials per coin position and policy (default 1)",
    )
    parser.add_argument(
        "--seed",
        type=at.int_in(0, example="0"),
        default=0,
        help="seed of the coin positions (default 0)",
    )
    parser.add_argument(
        "--grid",
        action="store_true",
        help="coins on a midpoint grid instead of uniform random positions",
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="campaign directory, or an fsspec URL (file://, s3://, gcs://, memory://): "
        "each worker writes its MCAP there",
    )
    parser.add_argument(
        "--workers",
        type=_positive_int("--workers"),
        default=None,
        metavar="W",
        help="parallel trials with the local executor: worker processes that live as long "
        "as the campaign (default: the CPU count; 1 runs them in this process)",
    )
    parser.add_argument(
        "--wire",
        action="store_true",
        help="each trial over the wire (a `seeker sim` subprocess on socketcand) instead of "
        "the in-process twin (the same results, slower)",
    )
    parser.add_argument(
        "--executor",
        default="local",
        metavar="local|dask://HOST:PORT",
        help="local process pool (default) or an existing Dask scheduler",
    )
    parser.add_argument(
        "--config", default=None, metavar="FILE", help="setup TOML (default: the simulator)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    at.add_live_argument(parser, "each trial while it runs (with --live one worker by default)")
