"""``seeker report``: its arguments (light: argparse only; tools.cli.report runs it)."""

from __future__ import annotations

import argparse

import tools.cli.argtypes as at

HELP = (
    "figures (paper Fig. 1, 3a, 3b) and results table of a campaign directory, or one trial's MCAP"
)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "dir",
        metavar="DIR|FILE.mcap",
        help="a directory written by `seeker campaign --out DIR`, or a trial's MCAP file "
        "(`seeker trial --out FILE.mcap`)",
    )
    parser.add_argument(
        "--target",
        type=at.int_in(0, example="3"),
        default=None,
        metavar="INDEX",
        help="coin index for Fig. 3a (default: the coin nearest 0.6·L)",
    )
    parser.add_argument(
        "--compare",
        default=None,
        metavar="DIR2",
        help="raster campaigns: another raster campaign located the other way (chord against "
        "first edge) whose expected and measured mean total times Fig. 4 shows too",
    )
