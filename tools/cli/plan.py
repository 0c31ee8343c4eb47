"""``seeker plan``: the search profile, its expected time and the runout it needs.

The closed-form policies apply to the paper's problem (uniform density, ideal return, no
speed limit, zero sensing radius); ``--solver auto`` uses them there and the numerical
optimizer otherwise. A closed-form baseline (``--policy bang-bang``, or ``--solver
closed-form``) is evaluated under whatever density, return model and radius are given.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from typing import Any

import numpy as np

from control.area_expect import EXPECTED_COINS, area_path_plan
from control.path_limits import arm_speed_limit
from control.path_setup import RADIUS_OPTIMAL, TRIAL_PATHS, path_from_config, profile_for
from control.trial import plan_trial
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.robot import load_robot
from drivers.validation import load_config
from planner.cost import expected_time_s
from planner.density import Density, load_csv
from planner.errors import PlanningError
from planner.path_plan import path_plan_of, plan_path
from planner.paths import LinePath, RasterPath
from planner.policies import Policy, plan
from planner.runout import runout_m
from planner.solve import solve
from tools.cli.plan_settings import check_options, describe_sources, plot_file, resolve
from tools.cli.progress import working


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config) if args.config else None
    if cfg is not None and args.path is None and cfg.path.kind != "line":
        args.path = cfg.path.kind  # the file's own path, as `seeker trial` and campaign run it
    check_options(args, cfg)
    if args.plot:
        args.plot = plot_file(args.plot)
    density: Density | None = load_csv(args.density) if args.density else None
    st = resolve(args, cfg, density)
    if args.path is not None:
        return _run_path(args, cfg or SeekerConfig(), density, st)
    return _run_line(args, cfg, density, st)


def _run_line(args: argparse.Namespace, cfg: Any, density: Any, st: Any) -> int:
    """The search interval 0..L: closed-form policies or the optimizer."""
    length_m, accel, radius, ret = st.length_m, st.accel_mps2, st.radius_m, st.returns
    if density is not None and abs(density.length_m - length_m) > 1e-9 * max(1.0, length_m):
        raise PlanningError(
            f"density file {args.density!r} covers 0..{density.length_m:g} m but --length is "
            f"{length_m:g} m; pass --length {density.length_m:g} or rescale the file"
        )

    def evaluate(profile: Any) -> float:
        return expected_time_s(profile, density, ret, radius)

    search = _trial_search(args, cfg)
    as_trial = cfg is not None and density is None and args.vmax is None and not args.solver
    if as_trial:  # what `seeker trial --config` runs (with --length/--accel: for those values)
        profile = (
            search.profile
            if search is not None
            else profile_for(args.policy, length_m, accel, ret, radius)
        )
        solver = "numeric" if args.policy == RADIUS_OPTIMAL else "closed-form"
    else:
        policy = Policy.OPTIMAL if args.policy == RADIUS_OPTIMAL else Policy(args.policy)
        forced = "numeric" if args.policy == RADIUS_OPTIMAL else (args.solver or "auto")
        profile, used = solve(policy, length_m, accel, density, args.vmax, ret, radius, forced)
        solver = used.value
    expected = evaluate(profile)
    baselines = {p.value: evaluate(plan(p, length_m, accel)) for p in Policy}
    first = profile.segments[0]
    result: dict[str, Any] = {
        "policy": args.policy,
        "solver": solver,
        "length_m": length_m,
        "accel_mps2": accel,
        "return_model": st.return_name,
        "jerk_mps3": st.jerk_mps3 if st.return_name == "ruckig" else None,
        "sensor_radius_m": radius,
        "vmax_mps": args.vmax,
        "density": args.density or "uniform",
        "sources": st.sources,
        "config": args.config,
        "expected_time_s": expected,
        "arrival_time_s": profile.arrival_time_s,
        "switch_position_m": first.s_end_m,
        "switch_time_s": first.t_end_s,
        "peak_speed_mps": profile.peak_speed_mps,
        "end_time_s": profile.end_time_s,
        "end_position_m": profile.end_position_m,
        "runout_m": runout_m(profile, ret, radius),
        "closed_form_expected_time_s": baselines,
        "ratio_to_optimal": expected / baselines[Policy.OPTIMAL.value],
        "segments": [s.to_dict() for s in profile.segments],
    }
    if cfg is not None and cfg.path.kind == "line":
        result["available_runout_m"] = st.available_runout_m
    if args.plot:
        _plot(
            args.plot,
            length_m,
            accel,
            baselines,
            profile if solver == "numeric" else None,
            expected,
            args.policy,
        )
        result["plot"] = args.plot
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_table(result)
    return 0


def _run_path(args: argparse.Namespace, cfg: Any, density: Any, st: Any) -> int:
    """``--path``: the optimizer along the configuration's path geometry."""
    accel, ret, radius = st.accel_mps2, st.returns, st.radius_m
    if args.policy != "optimal":
        raise PlanningError(
            f"--path plans the optimum; --policy {args.policy} applies to the straight interval "
            "only; drop --policy or --path"
        )
    normal = args.normal_accel if args.normal_accel is not None else cfg.path.normal_accel_mps2
    if args.path == "raster":
        cfg, accel = _area_config(args, cfg, density, normal)
        ret_name, radius = f"{cfg.ret.model} (the trial's)", cfg.sensor.sensing_radius_m
    else:
        ret_name = st.return_name
    path, info = _path_for(args, cfg)
    if density is not None and abs(density.length_m - path.length_m) > 1e-6:
        raise PlanningError(
            f"density file {args.density!r} covers 0..{density.length_m:g} m but the "
            f"{args.path} path is {path.length_m:.6g} m long; give a density over the whole path"
        )
    area = args.path == "raster"
    search = None if area else _trial_search(args, cfg if args.config else None)
    if area:  # the one area plan: what seeker trial, campaign and report run and say
        pp = area_path_plan(cfg)
        info["raster_locate"] = cfg.path.raster_locate
    elif search is not None:  # exactly what `seeker trial --config` runs
        pp = path_plan_of(
            path, search.profile, search.density, search.speed_limit, accel, search.returns, radius
        )
    else:
        extra = _arm_limit(args, cfg, path, accel, info) if args.arm_limits else args.vmax
        pp = plan_path(path, accel, normal, density, extra, ret, radius)
    info["min_speed_limit_mps"] = pp.speed_limit.min_mps()
    prof = pp.profile
    result: dict[str, Any] = {
        "policy": "optimal",
        "solver": "numeric",
        "path": info,
        "length_m": path.length_m,
        "accel_mps2": accel,
        "normal_accel_mps2": normal,
        "return_model": "ruckig" if search is not None else ret_name,
        "sensor_radius_m": radius,
        "vmax_mps": args.vmax,
        "density": _density_name(args, search is not None or area),
        "as_trial": search is not None or area,
        "sources": st.sources,
        "config": args.config,
        "expected_time_s": pp.expected_time_s,
        "naive_expected_time_s": pp.naive_expected_time_s,
        "saving": pp.saving,
        "arrival_time_s": prof.arrival_time_s,
        "peak_speed_mps": prof.peak_speed_mps,
        "end_time_s": prof.end_time_s,
        "runout_m": pp.runout_m,
        "segments": [s.to_dict() for s in prof.segments],
    }
    if args.plot:
        _plot_path(args.plot, pp)
        result["plot"] = args.plot
    if args.json:
        json.dump(result, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        _print_path(args, st, result, pp, cfg.sensor.sensing_radius_m)
    return 0


#: the options that change what is planned from what `seeker trial --config` runs
_MODEL_OPTIONS = (
    "density",
    "vmax",
    "solver",
    "length",
    "accel",
    "sensor_radius",
    "return_model",
    "jerk",
    "raster_size",
    "spacing",
    "normal_accel",
)


def _trial_search(args: argparse.Namespace, cfg: Any) -> Any:
    """The search `seeker trial` and `seeker campaign` run with this --config
    (control.trial.plan_trial, the one plan path), or None when there is no --config, its
    path is not a trial's or an option changes what is planned."""
    if cfg is None or cfg.path.kind not in TRIAL_PATHS or args.path not in (None, cfg.path.kind):
        return None
    if args.arm_limits or any(getattr(args, k) is not None for k in _MODEL_OPTIONS):
        return None
    return plan_trial(cfg, load_robot(cfg), args.policy, None).search


def _density_name(args: argparse.Namespace, as_trial: bool) -> str:
    """What the density of a --path plan is (the trial's: where a coin is first detected)."""
    if as_trial:
        return "first detection of a coin uniform over the rectangle (the trial's)"
    return str(args.density or ("area-uniform" if args.path == "raster" else "uniform"))


def _area_config(
    args: argparse.Namespace, cfg: Any, density: Any, normal: float
) -> tuple[Any, float]:
    """--path raster plans the trial's area plan: the configuration (--config, else the
    built-in one) with --raster-size/--spacing/--accel/--normal-accel applied; (that
    configuration, its A). Options the area plan takes from elsewhere are refused."""
    for option, value in (
        ("--density", density),
        ("--vmax", args.vmax),
        ("--arm-limits", args.arm_limits or None),
        ("--return", args.return_model),
        ("--jerk", args.jerk),
        ("--sensor-radius", getattr(args, "sensor_radius", None)),
    ):
        if value is not None:
            raise ConfigError(
                option,
                value,
                "not with --path raster: the area search plans what seeker trial runs "
                "(uniform coin over the rectangle, the trial's return and sensor); set it in "
                "the --config file",
            )
    pc = cfg.path
    size = args.raster_size if args.raster_size is not None else pc.raster_size_m
    spacing = args.spacing if args.spacing is not None else pc.raster_spacing_m
    accel = args.accel if args.accel is not None else pc.accel_mps2
    rc = replace(
        pc,
        kind="raster",
        raster_size_m=size,
        raster_spacing_m=spacing,
        accel_mps2=accel,
        normal_accel_mps2=normal,
    )
    return replace(cfg, path=rc), accel


def _path_for(args: argparse.Namespace, cfg: Any) -> tuple[Any, dict[str, Any]]:
    """The path --path plans along (control.plans.path_from_config of the configuration with
    --raster-size/--spacing applied; a line of --length along path.start_m -> end_m)."""
    pc = cfg.path
    info: dict[str, Any] = {"kind": args.path}
    if args.path == "line":
        length = args.length if args.length is not None else math.dist(pc.start_m, pc.end_m)
        if not (math.isfinite(length) and length > 0):
            raise ConfigError("--length", length, "a positive length in m, e.g. 1.0")
        x0, y0 = pc.start_m
        ux, uy = (pc.end_m[0] - x0), (pc.end_m[1] - y0)
        n = math.hypot(ux, uy)
        path: Any = LinePath((x0, y0), (x0 + ux / n * length, y0 + uy / n * length))
    elif args.path == "raster":
        size = args.raster_size if args.raster_size is not None else pc.raster_size_m
        spacing = args.spacing if args.spacing is not None else pc.raster_spacing_m
        rc = replace(pc, kind="raster", raster_size_m=size, raster_spacing_m=spacing)
        try:
            path = path_from_config(replace(cfg, path=rc))
        except ConfigError as exc:  # caused by an option: name the option the user typed
            typed = {"--spacing": args.spacing, "--raster-size": args.raster_size}
            typed = {o: v for o, v in typed.items() if v is not None}
            if not typed:
                raise
            option = "--spacing" if "spacing" in exc.allowed and "--spacing" in typed else ""
            option = option or next(iter(typed))
            raise ConfigError(option, typed[option], exc.allowed) from None
        # the path is sound: what follows (its returns, the optimizer) takes seconds
        working("plan", "planning the raster search (the optimizer along every pass; seconds)")
        assert isinstance(path, RasterPath)
        sensing = cfg.sensor.sensing_radius_m
        info.update(
            origin_m=list(path.origin_m),
            size_m=list(path.size_m),
            passes=path.passes,
            spacing_m=path.spacing_m,
            max_gap_m=path.max_gap_m,
            sensing_radius_m=sensing,
            covered=path.covers(sensing),
        )
        info["trial_return_runout_m"] = _area_runout_m(cfg)
    else:
        path = path_from_config(replace(cfg, path=replace(pc, kind="polyline")))
        info.update(points_m=[list(p) for p in pc.polyline_m], fillet_radius_m=pc.fillet_radius_m)
    info["length_m"] = path.length_m
    return path, info


def _arm_limit(
    args: argparse.Namespace, cfg: Any, path: Any, accel: float, info: dict[str, Any]
) -> Any:
    """--arm-limits: the arm's joint speed and torque limit along the path (and --vmax)."""
    arm = arm_speed_limit(
        load_robot(cfg),
        path,
        accel,
        cfg.arm.max_joint_speed_rad_s,
        (cfg.drives[0].max_torque_nm, cfg.drives[1].max_torque_nm),
        cfg.arm.elbow_sign,
    )
    info["arm_min_speed_limit_mps"] = arm.min_mps()
    vmax_const = args.vmax
    return arm if vmax_const is None else (lambda s: np.minimum(arm(s), vmax_const))


def _print_path(
    args: argparse.Namespace, st: Any, r: dict[str, Any], pp: Any, sensing: float
) -> None:
    info, prof = r["path"], pp.profile
    out = sys.stdout
    out.write(
        f"optimal search along the {args.path} path ({r['length_m']:.4f} m), "
        f"A = {r['accel_mps2']:g} m/s², normal bound {r['normal_accel_mps2']:g} m/s², return "
        f"{r['return_model']}, sensor radius {r['sensor_radius_m']:g} m\n"
    )
    if args.path == "raster":
        where = args.config or "the built-in configuration (configs/sim.toml)"
        out.write(
            f"  the trial's area plan of {where}: a coin uniform over the rectangle; the "
            "expected times are the mean of the trial's prediction (search, localisation, "
            f"return) over {EXPECTED_COINS} seeded coins\n"
        )
    else:
        out.write(f"  {describe_sources(st.sources, args.config, path=True)}\n")
    if args.path == "raster":
        verdict = "every point is covered" if info["covered"] else "POINTS ARE MISSED"
        out.write(
            f"  raster: {info['passes']} passes, spacing {info['spacing_m']:.4f} m "
            f"(sensing radius {sensing:g} m: every point within {info['max_gap_m']:.4f} m "
            f"of a pass; {verdict}); located by the {info['raster_locate']}\n"
        )
    if r.get("as_trial") and args.path != "raster":
        out.write(
            "  the plan `seeker trial` and `seeker campaign` run with this configuration "
            "(density: where a coin is first detected)\n"
        )
    out.write(f"  lowest speed limit  {info['min_speed_limit_mps']:.4f} m/s\n")
    out.write(f"  expected time       {pp.expected_time_s:.4f} s\n")
    out.write(
        f"  naive profile       {pp.naive_expected_time_s:.4f} s (slowed to the lowest "
        f"limit everywhere); the optimum saves {100 * pp.saving:.1f} %\n"
    )
    out.write(
        f"  arrival at the end  {prof.arrival_time_s:.4f} s, peak speed "
        f"{prof.peak_speed_mps:.4f} m/s, runout along the path {pp.runout_m:.4f} m, "
        f"{len(prof.segments)} segments\n"
    )
    if "trial_return_runout_m" in info:
        out.write(
            f"  the trial's returns (its area plan) reach {info['trial_return_runout_m']:.4f} m "
            "past the path's box; the workspace limit is drawn around them\n"
        )
    if "plot" in r:
        out.write(f"  plot written to {r['plot']}\n")


def _area_runout_m(cfg: Any) -> float:
    """How far the trial's returns go past the raster's box (its area plan)."""
    raster_cfg = replace(cfg, path=replace(cfg.path, kind="raster"))
    return float(plan_trial(raster_cfg, load_robot(raster_cfg), "optimal", None).search.runout_m)


def _plot_path(path_png: str, pp: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [1, 1.6]})
    pts = pp.path.points_m(2000)
    ax0.plot(pts[:, 0], pts[:, 1], "k-", lw=1)
    ax0.set_aspect("equal")
    ax0.set_xlabel("x [m]")
    ax0.set_ylabel("y [m]")
    ax0.set_title("search path")
    s = np.linspace(0.0, pp.path.length_m, 3000)
    v = np.array([pp.profile.speed_at_position(float(x)) for x in s])
    vn = np.array([pp.naive_profile.speed_at_position(float(x)) for x in s])
    lim = np.minimum(pp.speed_limit(s), 1.2 * max(float(v.max()), 1e-3))
    ax1.plot(s, lim, color="0.7", lw=1, label="speed limit")
    ax1.plot(s, v, "tab:red", label=f"optimal: E[T] = {pp.expected_time_s:.3f} s")
    ax1.plot(s, vn, "tab:blue", ls="--", label=f"naive: E[T] = {pp.naive_expected_time_s:.3f} s")
    ax1.set_xlabel("arc length s [m]")
    ax1.set_ylabel("speed [m/s]")
    ax1.set_title("optimal velocity profile")
    ax1.grid(True, alpha=0.3)
    ax1.legend(loc="upper right")
    fig.tight_layout()
    try:
        fig.savefig(path_png, dpi=120)
    except OSError as exc:
        raise PlanningError(
            f"cannot write plot {path_png!r}: {exc.strerror}; give a writable path"
        ) from None
    finally:
        plt.close(fig)


def _print_table(r: dict[str, Any]) -> None:
    out = sys.stdout
    out.write(
        f"policy {r['policy']} ({r['solver']}), L = {r['length_m']:g} m, "
        f"A = {r['accel_mps2']:g} m/s², return {r['return_model']}, "
        f"sensor radius {r['sensor_radius_m']:g} m, density {r['density']}\n"
    )

    out.write(f"  {describe_sources(r['sources'], r['config'])}\n")
    out.write(
        f"  expected time    {r['expected_time_s']:.6f} s "
        f"({r['ratio_to_optimal']:.6f} x closed-form optimal)\n"
    )
    out.write(f"  arrival at end   {r['arrival_time_s']:.6f} s\n")
    out.write(f"  first switch     {r['switch_position_m']:.6f} m at {r['switch_time_s']:.6f} s\n")
    out.write(f"  peak speed       {r['peak_speed_mps']:.6f} m/s\n")
    out.write(f"  runout needed    {r['runout_m']:.6f} m")
    if "available_runout_m" in r:
        have = r["available_runout_m"]
        verdict = "" if r["runout_m"] <= have + 1e-9 else "; seeker trial refuses this policy"
        out.write(f" (the configured line has {have:.6f} m{verdict})")
    out.write("\n")
    out.write("  closed-form baselines (same return model and density):\n")
    for name, value in r["closed_form_expected_time_s"].items():
        out.write(f"    {name:<22} {value:.6f} s\n")
    segs = r["segments"]
    out.write(f"  {len(segs)} segments:\n")
    out.write(
        f"    {'t_start_s':>10} {'duration_s':>10} {'s_start_m':>10} "
        f"{'v_start_mps':>11} {'accel_mps2':>10}\n"
    )
    shown = segs if len(segs) <= 12 else [*segs[:6], None, *segs[-5:]]
    for s in shown:
        if s is None:
            out.write(f"    {'...':>10}\n")
            continue
        out.write(
            f"    {s['t_start_s']:>10.5f} {s['duration_s']:>10.5f} {s['s_start_m']:>10.5f} "
            f"{s['v_start_mps']:>11.5f} {s['accel_mps2']:>10.5f}\n"
        )
    if "plot" in r:
        out.write(f"  plot written to {r['plot']}\n")


def _plot(
    path: str,
    length_m: float,
    accel: float,
    baselines: dict[str, float],
    numeric: Any,
    numeric_expected: float,
    chosen: str,
) -> None:
    """Fig. 1: the three closed-form profiles (and the numeric one), the planned policy
    ``chosen`` drawn thick and named in its label and the title, the others thin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {
        Policy.OPTIMAL: "tab:red",
        Policy.BANG_BANG: "tab:blue",
        Policy.CERTAINTY_EQUIVALENCE: "tab:green",
    }
    fig, ax = plt.subplots(figsize=(7, 4))
    numeric_chosen = numeric is not None

    def style(name: str, is_chosen: bool) -> dict[str, Any]:
        if is_chosen:
            return {"lw": 3.0, "alpha": 1.0, "label": f"{name} (planned)", "zorder": 3}
        return {"lw": 1.0, "alpha": 0.45, "label": name, "zorder": 2}

    for pol, color in colors.items():
        prof = plan(pol, length_m, accel)
        t = np.linspace(0.0, prof.arrival_time_s, 400)
        _, v, _ = prof.states_at(t)
        st = style(f"{pol.value}: E[T] = {baselines[pol.value]:.4f} s", pol.value == chosen)
        ax.plot(t, v, color=color, **({**st, "lw": 1.0} if numeric_chosen else st))
    if numeric is not None:
        t = np.linspace(0.0, numeric.arrival_time_s, 800)
        _, v, _ = numeric.states_at(t)
        ax.plot(t, v, "k--", **style(f"numeric: E[T] = {numeric_expected:.4f} s", True))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("speed [m/s]")
    ax.set_title(
        f"Search velocity profiles, L = {length_m:g} m, A = {accel:g} m/s²; planned: {chosen}"
    )
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=120)
    except OSError as exc:
        raise PlanningError(
            f"cannot write plot {path!r}: {exc.strerror}; give a writable path"
        ) from None
    finally:
        plt.close(fig)
