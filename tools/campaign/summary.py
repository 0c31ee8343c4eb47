"""A campaign's summaries: ``summary.csv`` (one row per finished trial) and ``summary.json``
(per policy: mean ± standard error of the total time, the model's expected time, ratios to
optimal; see :func:`summarise`).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from control.path_setup import return_limits
from control.plans import line_plan
from drivers.config import SeekerConfig
from planner.cost import expected_time_s
from tools.campaign import store
from tools.campaign.spec import CampaignPlan, TrialSpec, load_results
from tools.campaign.stats import mean_sem
from tools.report.raster import summarise_area

#: the paper's ratios to optimal with the ideal return (ERRATA: 1.146447 and √2)
PAPER_RATIOS: dict[str, float] = {
    "optimal": 1.0,
    "bang-bang": 1.146447,
    "certainty-equivalence": 1.414214,
}


#: leading columns of summary.csv (further scalar result fields follow, sorted)
CSV_COLUMNS: tuple[str, ...] = (
    "trial_id",
    "policy",
    "target_index",
    "repeat",
    "coin_s_m",
    "seed",
    "found",
    "detect_time_s",
    "total_time_s",
    "predicted_total_time_s",
    "final_error_m",
    "max_tracking_error_m",
    "stop_reason",
    "mcap",
)


def model_for(cfg: SeekerConfig) -> tuple[Any, float]:
    """(return model, detection offset [m]) of the controller's own prediction
    (control.path_setup: the Ruckig return limits of cfg.ret, cfg.control.detect_offset_m)."""
    return return_limits(cfg), cfg.control.detect_offset_m


def _ratio_sem(pairs: list[tuple[float, float]], ratio: float) -> float:
    """Standard error of mean(p)/mean(o) from paired samples (delta method)."""
    n = len(pairs)
    if n < 2:
        return math.nan
    mo = sum(o for _, o in pairs) / n
    d = [p - ratio * o for p, o in pairs]
    md = sum(d) / n
    var = sum((x - md) ** 2 for x in d) / (n - 1)
    return math.sqrt(var / n) / mo


def _finite(x: object) -> float | None:
    if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
        return float(x)
    return None


def summarise(
    rows: list[tuple[TrialSpec, dict[str, Any]]], plan: CampaignPlan, cfg: SeekerConfig
) -> dict[str, Any]:
    """Per policy statistics of the found trials and the model's numbers (see module doc).

    For each policy: n_trials, n_found, mean_total_time_s and sem_total_time_s (over found
    trials), model_expected_time_s (the expectation over a uniform coin of the trial's own
    prediction, control.plans.LinePlan.predicted_expected_time_s), model_mean_at_targets_s
    (the trial's own prediction, LinePlan.predicted_total_times_s, averaged over the coins),
    ratio_to_optimal (mean / optimal's mean) with ratio_sem (paired by coin and repeat),
    model_ratio_to_optimal, ideal_ratio_to_optimal (ideal return, no radius: the
    paper's numbers) and paper_ratio_to_optimal.
    """
    if plan.coins_xy_m:
        return summarise_area(rows, plan, cfg)
    _, radius = model_for(cfg)
    found, counts = _found_by_policy(rows, plan)
    plans = {p: line_plan(cfg, p) for p in plan.policies}  # the trials' own plans and model
    profiles = {p: lp.profile for p, lp in plans.items()}
    model_expected: dict[str, float] = {}
    ideal_expected: dict[str, float] = {}
    for p, prof in profiles.items():
        model_expected[p] = plans[p].predicted_expected_time_s()
        # the paper's J (ideal return, r = 0); none for a profile planned for a radius
        planned_r = prof.length_m - prof.search_end_m
        ideal_expected[p] = expected_time_s(prof) if planned_r <= 0.0 else math.nan
    opt = "optimal" if "optimal" in plan.policies else None
    policies: dict[str, Any] = {}
    for p in plan.policies:
        times = [t for t, _ in found[p].values()]
        coins = [z for _, z in found[p].values()]
        mean, sem = mean_sem(times)
        at_targets = (
            float(sum(plans[p].predicted_total_times_s(coins))) / len(coins)
            if coins
            else math.nan
        )
        entry: dict[str, Any] = {
            "n_trials": counts[p],
            "n_found": len(times),
            "mean_total_time_s": mean,
            "sem_total_time_s": sem,
            "model_expected_time_s": model_expected[p],
            "model_mean_at_targets_s": at_targets,
            "ideal_expected_time_s": ideal_expected[p],
            "paper_ratio_to_optimal": PAPER_RATIOS.get(p),
        }
        if opt is not None:
            entry.update(_paired_ratio(found[p], found[opt], p == opt))
            entry["model_ratio_to_optimal"] = model_expected[p] / model_expected[opt]
            entry["ideal_ratio_to_optimal"] = ideal_expected[p] / ideal_expected[opt]
        policies[p] = entry
    return {"setup": _setup(cfg, radius), "campaign": plan.to_json(), "policies": policies}


#: a policy's found trials: (target index, repeat) -> (total time [s], coin [m])
_Found = dict[tuple[int, int], tuple[float, float]]


def _found_by_policy(
    rows: list[tuple[TrialSpec, dict[str, Any]]], plan: CampaignPlan
) -> tuple[dict[str, _Found], dict[str, int]]:
    """The found trials of each policy, and how many trials each policy has."""
    found: dict[str, _Found] = {p: {} for p in plan.policies}
    counts: dict[str, int] = {p: 0 for p in plan.policies}
    for spec, res in rows:
        counts[spec.policy] += 1
        t = _finite(res.get("total_time_s"))
        if res.get("found") and t is not None:
            found[spec.policy][(spec.target_index, spec.repeat)] = (t, spec.coin_s_m)
    return found, counts


def _paired_ratio(mine: _Found, optimal: _Found, is_optimal: bool) -> dict[str, Any]:
    """Mean time over optimal's at the same coins and repeats, with its standard error."""
    pairs = [(mine[k][0], optimal[k][0]) for k in mine if k in optimal]
    mo = sum(o for _, o in pairs) / len(pairs) if pairs else math.nan
    mp = sum(x for x, _ in pairs) / len(pairs) if pairs else math.nan
    ratio = mp / mo if pairs else math.nan
    return {
        "ratio_to_optimal": ratio,
        "ratio_sem": _ratio_sem(pairs, ratio) if not is_optimal else 0.0,
        "n_paired": len(pairs),
    }


def _setup(cfg: SeekerConfig, radius_m: float) -> dict[str, Any]:
    """The setup a campaign's numbers hold for (path, return model, sensing radius)."""
    return {
        "search_length_m": cfg.path.search_length_m,
        "accel_mps2": cfg.path.accel_mps2,
        "return_model": {
            "kind": cfg.ret.model,
            "accel_mps2": cfg.ret.accel_mps2,
            "speed_mps": cfg.ret.speed_mps,
            "jerk_mps3": cfg.ret.jerk_mps3,
        },
        "sensing_radius_m": radius_m,
    }


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return repr(v)
    return v


def write_summaries(out_dir: str | Path, plan: CampaignPlan, cfg: SeekerConfig) -> dict[str, Any]:
    """Rewrite DIR/summary.csv and DIR/summary.json from the finished trials; return the latter."""
    rows = load_results(out_dir, plan)
    extra = sorted(
        {
            k
            for _, r in rows
            for k, v in r.items()
            if k not in CSV_COLUMNS and isinstance(v, int | float | str | bool)
        }
    )
    f = io.StringIO(newline="")
    w = csv.writer(f)
    w.writerow([*CSV_COLUMNS, *extra])
    for spec, res in rows:
        base = {
            "trial_id": spec.trial_id,
            "policy": spec.policy,
            "target_index": spec.target_index,
            "repeat": spec.repeat,
            "coin_s_m": spec.coin_s_m,
            "seed": spec.seed,
            "mcap": spec.mcap_name,
        }
        w.writerow(
            [_csv_value(base.get(c, res.get(c, ""))) for c in CSV_COLUMNS]
            + [_csv_value(res.get(c, "")) for c in extra]
        )
    store.write_text(store.join(str(out_dir), "summary.csv"), f.getvalue())
    summary = summarise(rows, plan, cfg)
    store.write_json(store.join(str(out_dir), "summary.json"), summary)
    return summary
