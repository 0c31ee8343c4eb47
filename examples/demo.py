"""`make demo`: the paper's experiment on the embedded simulator, end to end.

1. a small campaign: the three policies (optimal, bang-bang, certainty equivalence) at
   coins on a grid over the search interval, each trial on its own simulator subprocess,
   two in parallel, one MCAP file per trial;
2. the report: Fig. 1, Fig. 3a, Fig. 3b as PNG and the results table;
3. the results table, printed.

Everything goes to build/demo/ (``--out`` to change). Re-running resumes: finished trials
are kept (delete the directory for a fresh run). Takes about a minute on two cores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drivers.config import SeekerConfig  # noqa: E402
from tools.campaign import DEFAULT_POLICIES, plan_campaign, run_campaign  # noqa: E402
from tools.report import make_report  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description="seeker demo: a small campaign and its report")
    ap.add_argument("--out", default=str(ROOT / "build" / "demo"), help="output directory")
    ap.add_argument("--targets", type=int, default=6, help="coins on a grid (default 6)")
    ap.add_argument("--workers", type=int, default=2, help="parallel trials (default 2)")
    args = ap.parse_args()

    cfg = SeekerConfig()
    plan = plan_campaign(DEFAULT_POLICIES, args.targets, 1, 0, True, cfg)
    print(
        f"campaign: {len(plan.policies)} policies x {args.targets} coins on the embedded "
        f"simulator -> {args.out}",
        flush=True,
    )
    outcome = run_campaign(plan, args.out, cfg=cfg, workers=args.workers)
    print(
        f"{outcome.planned} trials: {outcome.ran} run, {outcome.skipped} already done, "
        f"{len(outcome.failed)} failed"
    )
    for trial_id, error in outcome.failed:
        print(f"  failed {trial_id}: {error}")
    report = make_report(args.out)
    print(f"\nMCAP files: {args.out}/<policy>/*.mcap (open them in Foxglove)")
    for f in report.figures:
        print(f"figure: {f}")
    print(f"table: {report.results_md}\n")
    print(report.table_md)
    return 1 if outcome.failed else 0


if __name__ == "__main__":
    sys.exit(main())
