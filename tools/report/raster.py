"""The raster (area search) part of a campaign report: Fig. 4, optimum against naive, trials.

* :func:`compare_profiles`: the area plan's profile against the naive one (the straight-line
  optimum slowed everywhere to the switch-back limit, issue 7), each with the plan's one
  expected total time (:func:`control.area_expect.expected_time_s`: the trial's prediction,
  localisation included, over seeded coins uniform in the rectangle; what ``seeker plan
  --path raster`` says), and the same rectangle located the other way
  (:func:`counterpart_config`: coverage spacing with the chord against dense spacing with the
  first edge alone).
* :func:`fig4_raster`: the raster path over the rectangle with the campaign's coins, the
  optimal and naive velocity profiles with the speed limit along the path (paper Fig. 4),
  and the expected and measured total times of both ways to locate the coin.
* :func:`summarise_area`: per-trial statistics of a raster campaign (found, off target, final
  errors of every trial that came to rest, measured against predicted total time) plus the
  comparison.
* :func:`area_results_md`: the results.md rows.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from control.area_expect import EXPECTED_COINS, area_path_plan
from control.path_setup import path_from_config
from control.plans import AreaPlan
from control.trial import plan_trial
from drivers.config import SeekerConfig
from drivers.errors import TrialError
from drivers.robot import load_robot
from planner.profiles import Profile
from tools.campaign.stats import mean_sem

#: the counterpart on the campaign's rectangle is planned only up to this path length [m]
#: (a dense raster over a large rectangle is tens of metres: minutes to plan)
COUNTERPART_MAX_PATH_M = 12.0


@dataclass(frozen=True)
class ProfileComparison:
    """Optimum against naive on a raster, and the other way to locate the coin (s)."""

    optimal: Profile
    naive: Profile
    expected_optimal_s: float
    expected_naive_s: float
    coins: int
    #: the same rectangle located the other way (None: its path is too long to plan here)
    counterpart_locate: str
    counterpart_spacing_m: float
    counterpart_expected_s: float

    @property
    def saving(self) -> float:
        return 1.0 - self.expected_optimal_s / self.expected_naive_s


def plan_area(cfg: SeekerConfig) -> AreaPlan:
    """The area plan a raster campaign's trials ran (control.trial.plan_trial's, cached)."""
    search = plan_trial(cfg, load_robot(cfg), "optimal", None).search
    assert isinstance(search, AreaPlan), "a raster campaign's configuration plans an area"
    return search


def counterpart_config(cfg: SeekerConfig) -> SeekerConfig:
    """The campaign's rectangle located the other way: a chord configuration's counterpart
    is the dense raster located by its first edge alone (the spacing whose worst-case estimate
    is within control.found_tolerance_m, 2·tol²/r, at most 2 mm as configs/raster.toml, and a
    lead-in of r); a first-edge configuration's is coverage spacing located by the chord."""
    pc = cfg.path
    r = cfg.sensor.sensing_radius_m
    if pc.raster_locate == "chord":
        tol = cfg.control.found_tolerance_m
        dense = min(0.002, 2.0 * tol * tol / r)
        other = replace(pc, raster_locate="first-edge", raster_spacing_m=dense, raster_lead_in_m=r)
    else:
        other = replace(pc, raster_locate="chord", raster_spacing_m=0.0, raster_lead_in_m=0.0)
    return replace(cfg, path=other)


def _path_length_m(cfg: SeekerConfig) -> float:
    return path_from_config(cfg).length_m


def compare_profiles(cfg: SeekerConfig) -> ProfileComparison:
    """Optimum against naive, and the counterpart's expected time (module docstring)."""
    pp = area_path_plan(cfg, plan_area(cfg))
    other = counterpart_config(cfg)
    expected_other = math.nan
    if _path_length_m(other) <= COUNTERPART_MAX_PATH_M:
        try:
            expected_other = area_path_plan(other).expected_time_s
        except TrialError:
            expected_other = math.nan
    return ProfileComparison(
        optimal=pp.profile,
        naive=pp.naive_profile,
        expected_optimal_s=pp.expected_time_s,
        expected_naive_s=pp.naive_expected_time_s,
        coins=EXPECTED_COINS,
        counterpart_locate=other.path.raster_locate,
        counterpart_spacing_m=other.path.raster_spacing_m,
        counterpart_expected_s=expected_other,
    )


def with_other_campaign(
    cmp: ProfileComparison, measured: dict[str, float], other: dict[str, Any]
) -> tuple[ProfileComparison, dict[str, float]]:
    """The comparison with another raster campaign's numbers (its summary.json) as the
    counterpart: its way to locate, spacing, expected and measured mean total time."""
    locate = str(other["setup"].get("raster_locate", "first-edge"))
    cmp = replace(
        cmp,
        counterpart_locate=locate,
        counterpart_spacing_m=float(other["setup"]["spacing_m"]),
        counterpart_expected_s=float(other["comparison"]["expected_optimal_s"]),
    )
    return cmp, {**measured, locate: float(other["raster"]["mean_total_time_s"])}


def fig4_raster(
    cfg: SeekerConfig,
    cmp: ProfileComparison,
    path: Path,
    coins_xy_m: tuple[tuple[float, float], ...] = (),
    measured: dict[str, float] | None = None,
) -> Path:
    """Raster path and coins (left), optimal and naive speed along the path (middle), and
    the expected and measured mean total time of coverage spacing with the chord against
    dense spacing with the first edge alone (right). ``measured``: locate ("chord",
    "first-edge") -> measured mean total time [s] (the campaign's own, and a compared one's)."""
    import matplotlib.pyplot as plt

    fig = fig4_figure(cfg, cmp, coins_xy_m, measured)
    fig.savefig(path, dpi=120, bbox_inches="tight")  # the legend below the axes included
    plt.close(fig)
    return path


def fig4_figure(
    cfg: SeekerConfig,
    cmp: ProfileComparison,
    coins_xy_m: tuple[tuple[float, float], ...] = (),
    measured: dict[str, float] | None = None,
) -> Any:
    """Fig. 4 (:func:`fig4_raster`) as a matplotlib Figure (drawn; the left legend sits
    below the x label)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    ap = plan_area(cfg)
    fig, (ax0, ax1, ax2) = plt.subplots(
        1, 3, figsize=(15, 4.4), gridspec_kw={"width_ratios": [1, 1.6, 0.8]}
    )
    pts = ap.path.points_m(max(400, int(ap.path.length_m / 0.001)))
    ax0.plot(pts[:, 0], pts[:, 1], color="0.3", lw=0.7, label="raster path")
    (x0, y0), (w, h) = cfg.path.raster_origin_m, cfg.path.raster_size_m
    ax0.add_patch(Rectangle((x0, y0), w, h, fill=False, ec="tab:orange", lw=1.5, label="coin area"))
    if coins_xy_m:
        c = np.array(coins_xy_m)
        ax0.plot(c[:, 0], c[:, 1], "o", color="tab:red", ms=3, label="coins")
    ax0.set_aspect("equal")
    ax0.set_xlabel("x [m]")
    ax0.set_ylabel("y [m]")
    ax0.set_title(
        f"raster: {ap.path.passes} passes, {ap.path.spacing_m * 1000:.1f} mm apart, "
        f"{ap.path.length_m:.2f} m"
    )
    legend = ax0.legend(fontsize=7, loc="upper center", ncol=3)
    s = np.linspace(0.0, ap.path.length_m, 4000)
    ax1.plot(s, np.minimum(ap.speed_limit(s), 2.0), color="0.6", lw=0.8, label="speed limit")
    for prof, label, color, j in (
        (cmp.optimal, "optimal", "tab:red", cmp.expected_optimal_s),
        (cmp.naive, "naive (switch-back limit)", "tab:blue", cmp.expected_naive_s),
    ):
        t = np.linspace(0.0, prof.end_time_s, 6000)
        ss, v, _ = prof.states_at(t)
        ax1.plot(ss, v, color=color, lw=1.2, label=f"{label}: E[T] = {j:.2f} s")
    ax1.set_xlabel("arc length s [m]")
    ax1.set_ylabel("speed v [m/s]")
    ax1.set_ylim(0.0, 1.15 * max(cmp.optimal.peak_speed_mps, cmp.naive.peak_speed_mps))
    ax1.set_title(f"Fig. 4: optimal velocity profile along the raster ({cfg.path.raster_locate})")
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7, loc="upper right")
    own = cfg.path.raster_locate
    spacing = {own: ap.path.spacing_m, cmp.counterpart_locate: cmp.counterpart_spacing_m}
    expected = {own: cmp.expected_optimal_s, cmp.counterpart_locate: cmp.counterpart_expected_s}
    meas = measured or {}
    names = ["chord", "first-edge"]
    x = np.arange(len(names))
    ax2.bar(x - 0.2, [expected[n] for n in names], 0.4, color="0.7", label="expected")
    ax2.bar(x + 0.2, [meas.get(n, math.nan) for n in names], 0.4, color="tab:red", label="measured")
    ax2.set_xticks(
        x,
        [f"{n}\n{spacing[n] * 1000:.1f} mm" if spacing[n] > 0 else f"{n}\ncoverage" for n in names],
    )
    ax2.set_ylabel("mean total time [s]")
    ax2.set_title("localisation: chord vs dense first edge", fontsize=9)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    _below_xlabel(fig, ax0, legend)
    return fig


def _below_xlabel(fig: Any, ax: Any, legend: Any) -> None:
    """Put ``legend`` just under the x label of ``ax`` (it clipped the label when placed at
    a fixed offset below the axes)."""
    fig.canvas.draw()
    label = ax.xaxis.label.get_window_extent()
    bottom = ax.transAxes.inverted().transform((0.0, label.y0))[1]
    legend.set_bbox_to_anchor((0.5, bottom - 0.02), transform=ax.transAxes)
    fig.canvas.draw()


def _finite(x: Any) -> float | None:
    if isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x):
        return float(x)
    return None


#: the stop reasons of a trial that came to rest where it believed the coin was
AT_REST = ("completed_found", "completed_off_target")


def summarise_area(
    rows: list[tuple[Any, dict[str, Any]]], plan: Any, cfg: SeekerConfig
) -> dict[str, Any]:
    """summary.json of a raster campaign: trial statistics and the profile comparison. The
    final errors and times are over every trial that came to rest (found or off target)."""
    if plan.path_kind:
        cfg = replace(cfg, path=replace(cfg.path, kind=plan.path_kind))
    found = [r for _, r in rows if r.get("found")]
    rest = [r for _, r in rows if r.get("stop_reason") in AT_REST]
    totals = [t for r in rest if (t := _finite(r.get("total_time_s"))) is not None]
    preds = [t for r in rest if (t := _finite(r.get("predicted_total_time_s"))) is not None]
    errs = [e for r in rest if (e := _finite(r.get("final_error_m"))) is not None]
    dev = [
        abs(m / p - 1.0)
        for r in rest
        if (m := _finite(r.get("total_time_s"))) is not None
        and (p := _finite(r.get("predicted_total_time_s")))
    ]
    mean, sem = mean_sem(totals)
    cmp = compare_profiles(cfg)
    ap = plan_area(cfg)
    nan = math.nan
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
            "n_off_target": sum(1 for r in rest if r.get("stop_reason") == AT_REST[1]),
            "mean_total_time_s": mean,
            "sem_total_time_s": sem,
            "mean_predicted_total_time_s": float(np.mean(preds)) if preds else nan,
            "max_time_deviation": max(dev) if dev else nan,
            "max_final_error_m": max(errs) if errs else nan,
            "mean_final_error_m": float(np.mean(errs)) if errs else nan,
            "median_final_error_m": float(np.median(errs)) if errs else nan,
            "p95_final_error_m": float(np.percentile(errs, 95)) if errs else nan,
        },
        "comparison": {
            "expected_optimal_s": cmp.expected_optimal_s,
            "expected_naive_s": cmp.expected_naive_s,
            "saving": cmp.saving,
            "coins": cmp.coins,
            "counterpart_locate": cmp.counterpart_locate,
            "counterpart_spacing_m": cmp.counterpart_spacing_m,
            "counterpart_expected_s": cmp.counterpart_expected_s,
        },
        "policies": {},
    }


def _f(x: Any, digits: int = 3) -> str:
    return f"{x:.{digits}f}" if isinstance(x, int | float) and math.isfinite(x) else "–"


def _mm(x: Any) -> str:
    return _f(x * 1000 if isinstance(x, int | float) else x, 2)


def area_results_md(summary: dict[str, Any]) -> str:
    """Markdown rows of a raster campaign (trials, then optimum against naive)."""
    st, ra, c = summary["setup"], summary["raster"], summary["comparison"]
    other = c["counterpart_spacing_m"]
    other_txt = f"{other * 1000:.1f} mm passes" if other > 0 else "coverage spacing"
    return "\n".join(
        [
            f"Raster: {st['passes']} passes {st['spacing_m'] * 1000:.1f} mm apart over "
            f"{st['raster_size_m'][0]:g} × {st['raster_size_m'][1]:g} m "
            f"(path {st['path_length_m']:.3f} m, sensing radius "
            f"{st['sensing_radius_m'] * 1000:g} mm), coin located by the "
            f"{st['raster_locate']} (worst-case estimate error "
            f"{st['locate_error_bound_m'] * 1000:.2f} mm).",
            "",
            "| trials found | off target | measured mean ± SE [s] | predicted mean [s] | "
            "expected E[T] [s] | max |measured/predicted − 1| | final error median / p95 / "
            "max [mm] |",
            "|---|---|---|---|---|---|---|",
            f"| {ra['n_found']}/{ra['n_trials']} | {ra.get('n_off_target', 0)} | "
            f"{_f(ra['mean_total_time_s'])} ± {_f(ra['sem_total_time_s'])} | "
            f"{_f(ra['mean_predicted_total_time_s'])} | {_f(c['expected_optimal_s'])} | "
            f"{_f(ra['max_time_deviation'] * 100, 2)} % | "
            f"{_mm(ra['median_final_error_m'])} / {_mm(ra['p95_final_error_m'])} / "
            f"{_mm(ra['max_final_error_m'])} |",
            "",
            f"| raster profile | expected total time (the trial's prediction over {c['coins']} "
            "seeded uniform coins, localisation included) [s] |",
            "|---|---|",
            f"| optimizer | {_f(c['expected_optimal_s'])} |",
            f"| naive (straight-line optimum at the switch-back limit) | "
            f"{_f(c['expected_naive_s'])} |",
            f"| saving | {c['saving'] * 100:.1f} % |",
            f"| the same rectangle, {other_txt}, located by the {c['counterpart_locate']} | "
            f"{_f(c['counterpart_expected_s'])} |",
            "",
            *_compared_md(summary.get("compared")),
        ]
    )


def _compared_md(other: dict[str, Any] | None) -> list[str]:
    """The rows of the campaign compared with (seeker report --compare)."""
    if not other:
        return []
    w, h = other["raster_size_m"]
    return [
        "| compared campaign | located by | passes | found | expected E[T] [s] | "
        "measured mean [s] |",
        "|---|---|---|---|---|---|",
        f"| {w:g} × {h:g} m | {other['raster_locate']} | {other['spacing_m'] * 1000:.1f} mm | "
        f"{other['n_found']}/{other['n_trials']} | {_f(other['expected_s'])} | "
        f"{_f(other['mean_total_time_s'])} |",
        "",
    ]
