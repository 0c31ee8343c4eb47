"""`make demo`: the paper's experiment on the simulator, end to end.

1. a small campaign: the three policies (optimal, bang-bang, certainty equivalence) at
   coins on a grid over the search interval, each trial on its own in-process digital twin
   (tools/trial/twin.py: the simulator stepped inside the trial's process, the same frames and
   results as over the wire), in long-lived worker processes (one per CPU by default), one
   MCAP file per trial; ``--wire`` runs every trial on a ``seeker sim`` subprocess over
   socketcand instead;
2. the report: Fig. 1, Fig. 3a, Fig. 3b as PNG and the results table;
3. the results table, printed.

Everything goes to build/demo/ (``--out`` to change). Re-running resumes: finished trials
are kept (delete the directory for a fresh run). Takes well under a minute on two cores.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from drivers.config import SeekerConfig  # noqa: E402
from tools.campaign.run import default_workers, run_campaign  # noqa: E402
from tools.campaign.spec import DEFAULT_POLICIES, plan_campaign  # noqa: E402
from tools.report.campaign import make_report  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description="seeker demo: a small campaign and its report")
    ap.add_argument("--out", default=str(ROOT / "build" / "demo"), help="output directory")
    ap.add_argument("--targets", type=int, default=6, help="coins on a grid (default 6)")
    ap.add_argument(
        "--workers",
        type=int,
        default=default_workers(),
        help="parallel trials (default: the CPU count)",
    )
    ap.add_argument(
        "--wire", action="store_true", help="each trial on a `seeker sim` subprocess (slower)"
    )
    args = ap.parse_args()

    cfg = SeekerConfig()
    plan = plan_campaign(DEFAULT_POLICIES, args.targets, 1, 0, True, cfg)
    print(
        f"campaign: {len(plan.policies)} policies x {args.targets} coins on the "
        f"{'wire (seeker sim subprocesses)' if args.wire else 'in-process twin'}, "
        f"{args.workers} workers -> {args.out}",
        flush=True,
    )
    try:
        outcome = run_campaign(plan, args.out, cfg=cfg, workers=args.workers, wire=args.wire)
    except KeyboardInterrupt:
        print("demo: interrupted; run it again to resume", file=sys.stderr)
        return 130
    if outcome.stopped:
        print("demo: interrupted; run it again to resume", file=sys.stderr)
        return 130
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
