"""The paper-reproduction report of a campaign directory: figures and a results table.

``make_report(DIR)`` writes into ``DIR/report/``:

* ``fig1_velocity_profiles.png``: the three policies' planned speed against position
  (planner.policies.plan), as the paper's Fig. 1;
* ``fig3a_velocity_one_target.png``: measured (and reference) speed along the path against
  time for one coin, optimal against bang-bang, read from the trials' MCAP files (Fig. 3a);
* ``fig3b_total_time_vs_target.png``: measured total time against coin position, every
  policy, with the model's curves (the trials' own prediction,
  control.plans.LinePlan.predicted_total_times_s) (Fig. 3b);
* ``results.md``: measured mean ± standard error against the model, and the ratios to optimal
  next to the paper's +15 % and +41 %.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from control.path_setup import search_profile
from control.plans import line_plan
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.validation import load_config
from planner.cost import expected_time_s, total_times_s
from planner.policies import plan
from tools.campaign.spec import CampaignError, CampaignPlan, load_plan, load_results
from tools.campaign.stats import mean_sem
from tools.campaign.summary import summarise
from tools.recording.mcap_read import McapContents, read_mcap
from tools.report.raster import (
    area_results_md,
    compare_profiles,
    fig4_raster,
    with_other_campaign,
)

COLORS = {
    "optimal": "tab:red",
    "bang-bang": "tab:blue",
    "certainty-equivalence": "tab:green",
    "radius-optimal": "tab:purple",
}
ALL_POLICIES = ("optimal", "bang-bang", "certainty-equivalence")


@dataclass
class ReportOutcome:
    figures: list[Path] = field(default_factory=list)
    results_md: Path | None = None
    table_md: str = ""
    fig3a_target_index: int | None = None
    #: why the report covers only part of its campaign ("" when it covers all of it)
    incomplete: str = ""


def _incomplete(out: Path, plan: CampaignPlan, finished: int) -> str:
    """The note of a campaign with unfinished trials (interrupted, failed), else ""."""
    planned = len(plan.specs(out))
    if finished >= planned:
        return ""
    return (
        f"incomplete campaign: {finished} of {planned} trials finished; the figures and the "
        f"table show those {finished} (run the same `seeker campaign ... --out {out}` to finish)"
    )


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fig1_profiles(cfg: SeekerConfig, path: Path) -> Path:
    """Planned speed against position of the three policies (paper Fig. 1)."""
    plt = _plt()
    L, A = cfg.path.search_length_m, cfg.path.accel_mps2
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for p in ALL_POLICIES:
        prof = plan(p, L, A)
        t = np.linspace(0.0, prof.end_time_s, 800)
        s, v, _ = prof.states_at(t)
        j = expected_time_s(prof)
        ax.plot(s, v, color=COLORS[p], lw=2, label=f"{p}  (J = {j:.3f} s, ideal return)")
    ax.axvline(L, color="0.4", ls=":", lw=1)
    ax.text(L, ax.get_ylim()[1] * 0.02, "  end of search interval", color="0.4", fontsize=8)
    ax.set_xlabel("position along the path s [m]")
    ax.set_ylabel("planned speed v [m/s]")
    ax.set_title(f"Fig. 1: velocity profiles (L = {L:g} m, A = {A:g} m/s²)")
    ax.set_xlim(left=0.0)
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _series(mcap: str | McapContents) -> tuple[list[float], list[float], list[float], float | None]:
    """(t [s], measured speed [m/s], reference speed [m/s], detection time [s] or None) of an
    MCAP file's path, or of its contents already read."""
    c = mcap if isinstance(mcap, McapContents) else read_mcap(mcap)
    task = c.topic("/task")
    t = [m.log_time_ns * 1e-9 for m in task]
    v_act = [float(m.data["speed_act_mps"]) for m in task]
    v_ref = [float(m.data["speed_ref_mps"]) for m in task]
    edges = [m for m in c.topic("/sensor/edges") if m.data.get("active")]
    return t, v_act, v_ref, (edges[0].log_time_ns * 1e-9 if edges else None)


def _pick_target(
    rows: list[tuple[Any, dict[str, Any]]], plan: CampaignPlan, L: float
) -> int | None:
    """The coin nearest 0.6·L for which optimal and bang-bang both found the coin."""
    found = {(s.policy, s.target_index) for s, r in rows if r.get("found") and s.repeat == 0}
    both = [
        i
        for i in range(len(plan.targets_m))
        if ("optimal", i) in found and ("bang-bang", i) in found
    ]
    if not both:
        return None
    return min(both, key=lambda i: abs(plan.targets_m[i] - 0.6 * L))


def fig3a_one_target(out_dir: Path, plan: CampaignPlan, index: int, path: Path) -> Path:
    """Measured speed against time for one coin: optimal against bang-bang (paper Fig. 3a)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    specs = plan.specs(out_dir)
    for p in ("optimal", "bang-bang"):
        spec = next(s for s in specs if s.policy == p and s.target_index == index and s.repeat == 0)
        t, v_act, v_ref, t_det = _series(spec.out_path)
        ax.plot(t, v_act, color=COLORS[p], lw=2, label=f"{p}: measured")
        ax.plot(t, v_ref, color=COLORS[p], lw=1, ls="--", alpha=0.7, label=f"{p}: reference")
        if t_det is not None:
            ax.axvline(t_det, color=COLORS[p], ls=":", lw=1)
            ax.annotate(
                "detected",
                (t_det, 0.0),
                color=COLORS[p],
                fontsize=8,
                rotation=90,
                xytext=(3, 5),
                textcoords="offset points",
            )
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed along the path [m/s]")
    ax.set_title(f"Fig. 3a: one coin at s = {plan.targets_m[index]:.3f} m")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def model_curve(cfg: SeekerConfig, policy: str, coins_m: Any = ()) -> tuple[Any, Any]:
    """(coin positions [m], total time [s]) of Fig. 3b's model curve of ``policy``: the
    trial's own prediction (control.plans.LinePlan.predicted_total_times_s) on a grid over
    the interval, with the campaign's coins and both sides of the falling-edge step at the
    sensing offset."""
    L = cfg.path.search_length_m
    r = cfg.control.detect_offset_m
    step = [x for x in (r * (1 - 1e-9), r) if 0.0 < x <= L]
    z = np.unique(np.concatenate([np.linspace(0.0, L, 201), step, np.asarray(coins_m, float)]))
    return z, line_plan(cfg, policy).predicted_total_times_s(z)


def fig3b_total_times(
    rows: list[tuple[Any, dict[str, Any]]], plan: CampaignPlan, cfg: SeekerConfig, path: Path
) -> Path:
    """Total time against coin position with the model's curves (paper Fig. 3b)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for p in plan.policies:
        prof = search_profile(cfg, p)
        color = COLORS.get(p, "k")
        z, model = model_curve(cfg, p, plan.targets_m)
        ax.plot(z, model, color=color, lw=1.5, label=f"{p}: model")
        ax.plot(
            z,
            total_times_s(prof, z),
            color=color,
            lw=0.8,
            ls="--",
            alpha=0.6,
            label=f"{p}: ideal return, r = 0",
        )
        per_target: dict[int, list[float]] = {}
        for s, r in rows:
            if s.policy == p and r.get("found") and isinstance(r.get("total_time_s"), int | float):
                per_target.setdefault(s.target_index, []).append(float(r["total_time_s"]))
        if not per_target:
            continue
        xs = [plan.targets_m[i] for i in sorted(per_target)]
        stats = [mean_sem(v) for _, v in sorted(per_target.items())]
        means = [m for m, _ in stats]
        errs = [e for _, e in stats]  # NaN for a single repeat: no error bar drawn
        ax.errorbar(
            xs,
            means,
            yerr=errs,
            fmt="o",
            ms=4,
            color=COLORS.get(p, "k"),
            capsize=2,
            label=f"{p}: measured (mean of {plan.repeats})",
        )
    ax.set_xlabel("coin position along the search interval [m]")
    ax.set_ylabel("total time: detect + return to rest [s]")
    ax.set_title("Fig. 3b: total time against target position")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _f(x: Any, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if isinstance(x, int | float) and math.isfinite(x) else "–"


def _pct(x: Any) -> str:
    return f"{(x - 1) * 100:+.1f} %" if isinstance(x, int | float) and math.isfinite(x) else "–"


def results_table(summary: dict[str, Any]) -> str:
    """Markdown: measured against theory, ratios next to the paper's."""
    setup = summary["setup"]
    pol = summary["policies"]
    lines = [
        "| policy | trials found | measured mean ± SE [s] | model, same coins [s] | "
        "model expected [s] | ideal-return theory [s] | ratio to optimal ± SE | model ratio | "
        "ideal ratio | paper |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, e in pol.items():
        ratio = e.get("ratio_to_optimal")
        paper = e.get("paper_ratio_to_optimal")
        lines.append(
            f"| {name} | {e['n_found']}/{e['n_trials']} | {_f(e['mean_total_time_s'])} ± "
            f"{_f(e['sem_total_time_s'])} | {_f(e['model_mean_at_targets_s'])} | "
            f"{_f(e['model_expected_time_s'])} | {_f(e['ideal_expected_time_s'])} | "
            f"{_f(ratio)} ± {_f(e.get('ratio_sem'))} ({_pct(ratio)}) | "
            f"{_f(e.get('model_ratio_to_optimal'))} ({_pct(e.get('model_ratio_to_optimal'))}) | "
            f"{_f(e.get('ideal_ratio_to_optimal'))} | "
            f"{_f(paper)} ({_pct(paper) if paper is not None else '–'}) |"
        )
    rm = setup["return_model"]
    notes = [
        "",
        f"Setup: search interval L = {setup['search_length_m']:g} m, "
        f"A = {setup['accel_mps2']:g} m/s², detection offset "
        f"{setup['sensing_radius_m'] * 1000:g} mm; the model uses the controller's "
        f"return (Ruckig, v ≤ {rm['speed_mps']:g} m/s, a ≤ {rm['accel_mps2']:g} m/s², "
        f"j ≤ {rm['jerk_mps3']:g} m/s³).",
        "\"model, same coins\" averages the model's total time over the campaign's coin positions; "
        '"model expected" is its expectation over a uniform coin; "ideal-return theory" is the '
        "paper's J (infinite jerk, no sensing radius), whose ratios are the paper's "
        "+14.6 % and +41.4 %.",
        "The ratio's standard error is paired by coin (every policy searched the same coins).",
    ]
    if "radius-optimal" in pol and "optimal" in pol:
        e = pol["radius-optimal"]
        notes.append(
            "Finite sensing radius: the planner's optimum for the "
            f"{setup['sensing_radius_m'] * 1000:g} mm radius and the Ruckig return "
            f"(radius-optimal) against the paper's profile (optimal): measured "
            f"{_pct(e.get('ratio_to_optimal'))} ± {_f(e.get('ratio_sem'), 4)}, model "
            f"{_pct(e.get('model_ratio_to_optimal'))} on the expected total time."
        )
    return "\n".join(lines + notes) + "\n"


def make_report(
    out_dir: str | Path, *, target_index: int | None = None, compare: str | Path | None = None
) -> ReportOutcome:
    """Write DIR/report/ (see the module docstring) and return what was written. ``compare``:
    a raster campaign's other raster campaign (its summary.json) for Fig. 4."""
    out = Path(out_dir)
    plan = load_plan(out)
    cfg = load_config(plan.config_path)
    rows = load_results(out, plan)
    if not rows:
        raise CampaignError(
            f"{out} has no finished trials yet; run `seeker campaign --out {out}` first"
        )
    if compare is not None and not plan.coins_xy_m:
        raise CampaignError("--compare: only for a raster campaign (Fig. 4)")
    if plan.coins_xy_m:
        if target_index is not None:
            raise ConfigError(
                "--target",
                target_index,
                "only for a line campaign (Fig. 3a); drop it for a raster campaign",
            )
        area = _area_report(out, plan, cfg, rows, _other_summary(compare))
        area.incomplete = _incomplete(out, plan, len(rows))
        if area.incomplete and area.results_md is not None:
            text = area.results_md.read_text()
            area.results_md.write_text(text.replace("\n\n", f"\n\n**{area.incomplete}**\n\n", 1))
        return area
    if target_index is not None and not 0 <= target_index < len(plan.targets_m):
        raise ConfigError("--target", target_index, f"a coin index 0..{len(plan.targets_m) - 1}")
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    result = ReportOutcome(incomplete=_incomplete(out, plan, len(rows)))
    result.figures.append(fig1_profiles(cfg, rep / "fig1_velocity_profiles.png"))
    index = (
        target_index
        if target_index is not None
        else _pick_target(rows, plan, cfg.path.search_length_m)
    )
    if index is not None and {"optimal", "bang-bang"} <= set(plan.policies):
        result.figures.append(
            fig3a_one_target(out, plan, index, rep / "fig3a_velocity_one_target.png")
        )
        result.fig3a_target_index = index
    result.figures.append(
        fig3b_total_times(rows, plan, cfg, rep / "fig3b_total_time_vs_target.png")
    )
    summary = summarise(rows, plan, cfg)
    result.table_md = results_table(summary)
    md = [
        "# Paper reproduction: optimal linear search with dynamics",
        "",
        f"Campaign: {len(plan.policies)} policies × {len(plan.targets_m)} coins × {plan.repeats} "
        f"repeats ({'grid' if plan.grid else f'uniform random, seed {plan.seed}'}).",
        "",
        *([f"**{result.incomplete}**", ""] if result.incomplete else []),
        result.table_md,
        "",
        *[f"![{f.stem}]({f.name})" for f in result.figures],
        "",
    ]
    result.results_md = rep / "results.md"
    result.results_md.write_text("\n".join(md))
    return result


def _other_summary(compare: str | Path | None) -> dict[str, Any] | None:
    """The summary.json of the raster campaign to compare with (CampaignError if none)."""
    if compare is None:
        return None
    path = Path(compare) / "summary.json"
    try:
        other: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CampaignError(f"--compare {compare}: cannot read {path}: {exc}") from None
    if "raster" not in other:
        raise CampaignError(f"--compare {compare}: not a raster campaign ({path})")
    return other


def _area_report(
    out: Path,
    plan: CampaignPlan,
    cfg: SeekerConfig,
    rows: list[tuple[Any, dict[str, Any]]],
    other: dict[str, Any] | None = None,
) -> ReportOutcome:
    """The report of a raster campaign: Fig. 4 and the raster rows of results.md."""
    if plan.path_kind:
        cfg = replace(cfg, path=replace(cfg.path, kind=plan.path_kind))
    rep = out / "report"
    rep.mkdir(exist_ok=True)
    result = ReportOutcome()
    summary = summarise(rows, plan, cfg)
    cmp = compare_profiles(cfg)
    measured = {cfg.path.raster_locate: float(summary["raster"]["mean_total_time_s"])}
    if other is not None:
        cmp, measured = with_other_campaign(cmp, measured, other)
        summary["compared"] = {
            "raster_locate": other["setup"]["raster_locate"],
            "spacing_m": other["setup"]["spacing_m"],
            "raster_size_m": other["setup"]["raster_size_m"],
            "expected_s": other["comparison"]["expected_optimal_s"],
            "mean_total_time_s": other["raster"]["mean_total_time_s"],
            "n_found": other["raster"]["n_found"],
            "n_trials": other["raster"]["n_trials"],
        }
    result.figures.append(
        fig4_raster(cfg, cmp, rep / "fig4_raster_profile.png", plan.coins_xy_m, measured)
    )
    result.table_md = area_results_md(summary)
    md = [
        "# Beyond the paper: optimal search over a raster",
        "",
        f"Campaign: {len(plan.coins_xy_m)} coins uniform over the rectangle × {plan.repeats} "
        f"repeats (seed {plan.seed}).",
        "",
        result.table_md,
        *[f"![{f.stem}]({f.name})" for f in result.figures],
        "",
    ]
    result.results_md = rep / "results.md"
    result.results_md.write_text("\n".join(md))
    return result
