"""``seeker report DIR``: figures and the results table of a campaign directory;
``seeker report TRIAL.mcap``: the speed plot and summary of one recorded trial."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tools.report.campaign import make_report
from tools.report.trial import make_trial_report


def run(args: argparse.Namespace) -> int:
    if Path(args.dir).is_file() or args.dir.endswith(".mcap"):
        outcome = make_trial_report(args.dir)
    else:
        outcome = make_report(args.dir, target_index=args.target, compare=args.compare)
    if outcome.incomplete:
        print(f"seeker report: {outcome.incomplete}", file=sys.stderr)
    print(outcome.table_md)
    for f in outcome.figures:
        print(f"wrote {f}")
    print(f"wrote {outcome.results_md}")
    return 0
