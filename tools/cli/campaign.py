"""``seeker campaign``: reproduce the paper's experiment over many coin positions.

Each trial runs on the in-process digital twin (tools.trial.twin) by default, ``--wire`` on a
``seeker sim`` subprocess over socketcand. Exit codes: 0 every trial ran, 1 some failed, 2 bad
input, 130 interrupted by Ctrl-C or SIGTERM (both handled alike: the running trials are
abandoned, the finished ones kept and summarised, no process left behind; run the same
command to resume).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
from collections.abc import Callable
from dataclasses import replace
from typing import Any

from control.path_setup import search_kind
from control.plans import plan_search
from drivers.errors import ConfigError
from drivers.validation import load_config
from tools.campaign.run import parse_executor, run_campaign, run_live_trial
from tools.campaign.spec import parse_policies, plan_campaign
from tools.cli.outputs import check_output_dir
from tools.cli.stop_signal import interrupt_once
from tools.foxglove.live import parse_address


def run(args: argparse.Namespace) -> int:
    # The first SIGINT/SIGTERM interrupts the campaign (KeyboardInterrupt / Terminated);
    # a further one cannot cut the stopping of the workers or the summaries short
    with interrupt_once():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    check_output_dir("--out", args.out)
    parse_executor(args.executor)
    run_fn = _live_run_fn(args)
    cfg = load_config(args.config)
    kind = search_kind(cfg, args.path)  # --path line on a raster file: refused
    path_kind = args.path if args.path and args.path != cfg.path.kind else ""
    searched = replace(cfg, path=replace(cfg.path, kind=kind))
    first = plan_search(searched, "optimal")  # what the file's search is
    policies = parse_policies(args.policies or ",".join(first.compared_policies))
    plan = plan_campaign(
        policies, args.targets, args.repeats, args.seed, args.grid, cfg, args.config, path_kind
    )
    for policy in policies[1:] if policies[0] == "optimal" else policies:
        plan_search(searched, policy)  # every policy's plan, refused here, not in every trial
    outcome = run_campaign(
        plan,
        args.out,
        cfg=cfg,
        workers=args.workers,
        executor=args.executor,
        progress=not args.no_progress,
        wire=args.wire,
        **({"run_fn": run_fn} if run_fn is not None else {}),
    )
    if outcome.stopped:
        done = outcome.ran + outcome.skipped
        print(
            f"seeker campaign: interrupted: {done} of {outcome.planned} trials finished; run "
            "the same command to resume",
            file=sys.stderr,
        )
        return 130
    print(
        f"{outcome.planned} trials: {outcome.ran} run, {outcome.skipped} already finished, "
        f"{len(outcome.failed)} failed"
        + (f", {len(outcome.retried)} retried after a worker died" if outcome.retried else "")
    )
    for trial_id, error in outcome.failed:
        print(f"  failed {trial_id}: {error}")
    print(format_table(outcome.summary))
    print(f"wrote {args.out}/summary.csv and {args.out}/summary.json")
    return 1 if outcome.failed else 0


def _live_run_fn(args: argparse.Namespace) -> Callable[..., Any] | None:
    """With --live: trials that serve the live view from their worker (one at a time)."""
    if args.live is None:
        return None

    parse_address(args.live)
    if args.workers is None:  # the live view shows one trial at a time
        args.workers = 1
    if args.workers != 1 or args.executor != "local":
        raise ConfigError("--live", args.live, "one local worker (--workers 1)")
    print(f"seeker campaign: live view on ws://{args.live} while each trial runs", flush=True)
    return functools.partial(run_live_trial, args.live)


def _fmt(x: object, digits: int = 4) -> str:
    if isinstance(x, int | float) and math.isfinite(x):
        return f"{x:.{digits}f}"
    return "–"


def format_table(summary: dict[str, object]) -> str:
    """The per-policy numbers of summary.json as a plain-text table (raster: its numbers)."""
    area = summary.get("raster")
    if isinstance(area, dict):
        cmp = summary.get("comparison", {})
        assert isinstance(cmp, dict)
        return (
            f"raster: {area['n_found']}/{area['n_trials']} found, "
            f"{area.get('n_off_target', 0)} off target, mean total "
            f"{_fmt(area['mean_total_time_s'])} s (predicted "
            f"{_fmt(area['mean_predicted_total_time_s'])} s), max |measured/predicted - 1| "
            f"{_fmt(area['max_time_deviation'])}, final error median / p95 / max "
            f"{_fmt(area.get('median_final_error_m', math.nan) * 1000, 2)} / "
            f"{_fmt(area.get('p95_final_error_m', math.nan) * 1000, 2)} / "
            f"{_fmt(area['max_final_error_m'] * 1000, 2)} mm\n"
            f"expected time: optimizer {_fmt(cmp['expected_optimal_s'])} s, naive "
            f"{_fmt(cmp['expected_naive_s'])} s (saving {_fmt(cmp['saving'] * 100, 1)} %)"
        )
    policies = summary.get("policies", {})
    assert isinstance(policies, dict)
    lines = [
        f"{'policy':<23} {'n':>3} {'mean [s]':>9} {'± SE':>7} {'model [s]':>9} "
        f"{'ratio':>7} {'± SE':>7} {'model':>7} {'paper':>7}"
    ]
    for name, e in policies.items():
        lines.append(
            f"{name:<23} {e.get('n_found', 0):>3} {_fmt(e.get('mean_total_time_s')):>9} "
            f"{_fmt(e.get('sem_total_time_s')):>7} {_fmt(e.get('model_expected_time_s')):>9} "
            f"{_fmt(e.get('ratio_to_optimal')):>7} {_fmt(e.get('ratio_sem')):>7} "
            f"{_fmt(e.get('model_ratio_to_optimal')):>7} {_fmt(e.get('paper_ratio_to_optimal')):>7}"
        )
    return "\n".join(lines)
