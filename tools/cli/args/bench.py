"""``seeker bench``: its arguments (light: argparse only; tools.cli.bench runs it)."""

from __future__ import annotations

import argparse
from pathlib import Path

#: the repository (benchmarks/ and BENCHMARKS.md live there)
ROOT = Path(__file__).resolve().parents[3]
#: the benchmarks ``seeker bench`` runs, in order (tools.cli.bench has one adapter each)
BENCHMARKS: tuple[str, ...] = ("planner", "bus", "simulator", "controller", "logging", "cli")

HELP = "run every benchmark (planner, bus, sim, control, logging, campaign) into BENCHMARKS.md"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quick", action="store_true", help="smaller counts (~2 minutes)")
    parser.add_argument(
        "--out",
        default=str(ROOT / "BENCHMARKS.md"),
        metavar="FILE.md",
        help="Markdown file whose 'All benchmarks' section is rewritten (default BENCHMARKS.md)",
    )
    parser.add_argument(
        "--only",
        default=None,
        metavar="NAMES",
        help=f"comma-separated subset of {', '.join(BENCHMARKS)} (default: all)",
    )
