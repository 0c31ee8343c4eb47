"""``seeker report DIR``: figures and the results table of a campaign directory;
``seeker report TRIAL.mcap``: the speed plot and summary of one recorded trial."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drivers.errors import ConfigError
from tools.cli.outputs import local_path
from tools.report.campaign import make_report
from tools.report.trial import make_trial_report


def run(args: argparse.Namespace) -> int:
    where = local_path(args.dir)  # a path or a file:// URL, as `seeker campaign --out` takes
    if where is None:
        raise ConfigError(
            "DIR",
            args.dir,
            "a local directory or file:// URL (copy a remote campaign here first, e.g. "
            "with fsspec's own tools)",
        )
    if where.is_file() or where.suffix == ".mcap":
        for option, value in (("--target", args.target), ("--compare", args.compare)):
            if value is not None:
                raise ConfigError(
                    option, value, "only for a campaign directory; drop it for a trial's file"
                )
        outcome = make_trial_report(where)
    else:
        outcome = make_report(where, target_index=args.target, compare=_compare_dir(args))
    if outcome.incomplete:
        print(f"seeker report: {outcome.incomplete}", file=sys.stderr)
    print(outcome.table_md)
    for f in outcome.figures:
        print(f"wrote {f}")
    print(f"wrote {outcome.results_md}")
    return 0


def _compare_dir(args: argparse.Namespace) -> Path | None:
    """--compare DIR2 as a local path (a path or a file:// URL, as DIR); None without it."""
    if args.compare is None:
        return None
    where = local_path(args.compare)
    if where is None:
        raise ConfigError(
            "--compare", args.compare, "a local directory or file:// URL, as DIR"
        )
    return where
