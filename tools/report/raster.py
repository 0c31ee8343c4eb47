"""The raster (area search) part of a campaign report: Fig. 4, optimum against naive, trials.

* :func:`compare_profiles`: the optimizer's raster profile against the naive one (the
  straight-line optimum slowed everywhere to the switch-back limit, issue 7), on expected
  total time, twice: with the planner's cost model along the path, and as the mean of the
  controller's own prediction (first detection in the plane, straight return to the coin
  estimate) over coins uniform in the rectangle (Monte Carlo, seeded).
* :func:`fig4_raster`: the raster path over the rectangle with the campaign's coins, and the
  optimal and naive velocity profiles with the speed limit along the path (paper Fig. 4).
* :func:`summarise_area`: per-trial statistics of a raster campaign (found, final error,
  measured against predicted total time) plus the comparison.
* :func:`area_results_md`: the results.md rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from control.area_trial import AreaPlan, plan_area, predicted_times_s, random_coins_m
from drivers.config import SeekerConfig
from planner.cost import expected_time_s
from planner.optimizer import optimize
from planner.profiles import Profile
from tools.campaign.stats import mean_sem

#: coins of the Monte Carlo comparison
MC_COINS = 400


@dataclass(frozen=True)
class ProfileComparison:
    """Optimum against naive on a raster (times in s)."""

    optimal: Profile
    naive: Profile
    model_optimal_s: float
    model_naive_s: float
    mc_optimal_s: float
    mc_naive_s: float
    mc_coins: int

    @property
    def model_saving(self) -> float:
        return 1.0 - self.model_optimal_s / self.model_naive_s

    @property
    def mc_saving(self) -> float:
        return 1.0 - self.mc_optimal_s / self.mc_naive_s


def naive_profile(ap: AreaPlan, cfg: SeekerConfig) -> Profile:
    """The straight-line optimum slowed to the path's lowest speed limit everywhere."""
    return optimize(
        ap.path.length_m,
        cfg.path.accel_mps2,
        ap.density,
        ap.speed_limit.min_mps(),
        ap.returns,
        cfg.control.detect_offset_m,
    )


def _mc_mean_s(ap: AreaPlan, coins: list[tuple[float, float]]) -> float:
    totals = [predicted_times_s(ap, c)[2] for c in coins]
    return float(np.mean(totals))


def compare_profiles(cfg: SeekerConfig, coins: int = MC_COINS, seed: int = 0) -> ProfileComparison:
    """Optimum against naive (see the module docstring)."""
    from dataclasses import replace

    ap = plan_area(cfg)
    naive = naive_profile(ap, cfg)
    offset = cfg.control.detect_offset_m
    pc = cfg.path
    sample = random_coins_m(pc.raster_origin_m, pc.raster_size_m, coins, seed)
    return ProfileComparison(
        optimal=ap.profile,
        naive=naive,
        model_optimal_s=expected_time_s(ap.profile, ap.density, ap.returns, offset),
        model_naive_s=expected_time_s(naive, ap.density, ap.returns, offset),
        mc_optimal_s=_mc_mean_s(ap, sample),
        mc_naive_s=_mc_mean_s(replace(ap, profile=naive), sample),
        mc_coins=coins,
    )


def fig4_raster(
    cfg: SeekerConfig,
    cmp: ProfileComparison,
    path: Path,
    coins_xy_m: tuple[tuple[float, float], ...] = (),
) -> Path:
    """Raster path and coins (left), optimal and naive speed along the path (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    ap = plan_area(cfg)
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1, 1.6]})
    pts = ap.path.points_m(max(400, int(ap.path.length_m / 0.001)))
    ax0.plot(pts[:, 0], pts[:, 1], color="0.3", lw=0.7, label="raster path")
    (x0, y0), (w, h) = cfg.path.raster_origin_m, cfg.path.raster_size_m
    ax0.add_patch(Rectangle((x0, y0), w, h, fill=False, ec="tab:orange", lw=1.5, label="coin area"))
    if coins_xy_m:
        c = np.array(coins_xy_m)
        ax0.plot(c[:, 0], c[:, 1], "o", color="tab:red", ms=4, label="coins")
    ax0.set_aspect("equal")
    ax0.set_xlabel("x [m]")
    ax0.set_ylabel("y [m]")
    ax0.set_title(
        f"raster: {ap.path.passes} passes, {ap.path.spacing_m * 1000:.1f} mm apart, "
        f"{ap.path.length_m:.2f} m"
    )
    ax0.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=3)
    s = np.linspace(0.0, ap.path.length_m, 4000)
    ax1.plot(s, np.minimum(ap.speed_limit(s), 2.0), color="0.6", lw=0.8, label="speed limit")
    for prof, label, color, j in (
        (cmp.optimal, "optimal", "tab:red", cmp.mc_optimal_s),
        (cmp.naive, "naive (switch-back limit)", "tab:blue", cmp.mc_naive_s),
    ):
        t = np.linspace(0.0, prof.end_time_s, 6000)
        ss, v, _ = prof.states_at(t)
        ax1.plot(ss, v, color=color, lw=1.2, label=f"{label}: E[T] = {j:.2f} s")
    ax1.set_xlabel("arc length s [m]")
    ax1.set_ylabel("speed v [m/s]")
    ax1.set_ylim(0.0, 1.15 * max(cmp.optimal.peak_speed_mps, cmp.naive.peak_speed_mps))
    ax1.set_title("Fig. 4: optimal velocity profile along the raster")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _finite(x: Any) -> float | None:
    if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
        return float(x)
    return None


def summarise_area(
    rows: list[tuple[Any, dict[str, Any]]], plan: Any, cfg: SeekerConfig
) -> dict[str, Any]:
    """summary.json of a raster campaign: trial statistics and the profile comparison."""
    if plan.path_kind:
        from dataclasses import replace

        cfg = replace(cfg, path=replace(cfg.path, kind=plan.path_kind))
    found = [r for _, r in rows if r.get("found")]
    totals = [t for r in found if (t := _finite(r.get("total_time_s"))) is not None]
    preds = [t for r in found if (t := _finite(r.get("predicted_total_time_s"))) is not None]
    errs = [e for r in found if (e := _finite(r.get("final_error_m"))) is not None]
    dev = [
        abs(m / p - 1.0)
        for r in found
        if (m := _finite(r.get("total_time_s"))) is not None
        and (p := _finite(r.get("predicted_total_time_s")))
    ]
    mean, sem = mean_sem(totals)
    cmp = compare_profiles(cfg)
    ap = plan_area(cfg)
    return {
        "setup": {
            "path": "raster",
            "raster_origin_m": list(cfg.path.raster_origin_m),
            "raster_size_m": list(cfg.path.raster_size_m),
            "passes": ap.path.passes,
            "spacing_m": ap.path.spacing_m,
            "path_length_m": ap.path.length_m,
            "locate_error_bound_m": ap.locate_error_bound_m,
            "raster_locate": cfg.path.raster_locate,
            "sensing_radius_m": cfg.sensor.sensing_radius_m,
            "accel_mps2": cfg.path.accel_mps2,
            "normal_accel_mps2": cfg.path.normal_accel_mps2,
        },
        "campaign": plan.to_json(),
        "raster": {
            "n_trials": len(rows),
            "n_found": len(found),
            "mean_total_time_s": mean,
            "sem_total_time_s": sem,
            "mean_predicted_total_time_s": float(np.mean(preds)) if preds else math.nan,
            "max_time_deviation": max(dev) if dev else math.nan,
            "max_final_error_m": max(errs) if errs else math.nan,
            "mean_final_error_m": float(np.mean(errs)) if errs else math.nan,
        },
        "comparison": {
            "model_optimal_s": cmp.model_optimal_s,
            "model_naive_s": cmp.model_naive_s,
            "model_saving": cmp.model_saving,
            "mc_optimal_s": cmp.mc_optimal_s,
            "mc_naive_s": cmp.mc_naive_s,
            "mc_saving": cmp.mc_saving,
            "mc_coins": cmp.mc_coins,
        },
        "policies": {},
    }


def _f(x: Any, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if isinstance(x, int | float) and math.isfinite(x) else "–"


def area_results_md(summary: dict[str, Any]) -> str:
    """Markdown rows of a raster campaign (trials, then optimum against naive)."""
    st, ra, c = summary["setup"], summary["raster"], summary["comparison"]
    return "\n".join(
        [
            f"Raster: {st['passes']} passes {st['spacing_m'] * 1000:.1f} mm apart over "
            f"{st['raster_size_m'][0]:g} × {st['raster_size_m'][1]:g} m "
            f"(path {st['path_length_m']:.3f} m, sensing radius "
            f"{st['sensing_radius_m'] * 1000:g} mm, worst-case coin estimate error "
            f"{st['locate_error_bound_m'] * 1000:.2f} mm).",
            "",
            "| trials found | measured mean ± SE [s] | predicted mean [s] | max |measured/"
            "predicted − 1| | final error mean / max [mm] |",
            "|---|---|---|---|---|",
            f"| {ra['n_found']}/{ra['n_trials']} | {_f(ra['mean_total_time_s'])} ± "
            f"{_f(ra['sem_total_time_s'])} | {_f(ra['mean_predicted_total_time_s'])} | "
            f"{_f(ra['max_time_deviation'] * 100, 2)} % | "
            f"{_f(ra['mean_final_error_m'] * 1000, 2)} / {_f(ra['max_final_error_m'] * 1000, 2)} |",
            "",
            "| raster profile | expected time, cost model [s] | expected time, controller's "
            f"prediction over {c['mc_coins']} uniform coins [s] |",
            "|---|---|---|",
            f"| optimizer | {_f(c['model_optimal_s'])} | {_f(c['mc_optimal_s'])} |",
            f"| naive (straight-line optimum at the switch-back limit) | "
            f"{_f(c['model_naive_s'])} | {_f(c['mc_naive_s'])} |",
            f"| saving | {c['model_saving'] * 100:.1f} % | {c['mc_saving'] * 100:.1f} % |",
            "",
        ]
    )
