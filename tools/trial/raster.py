"""A raster trial end to end: coin at a point of the rectangle, simulator, controller, MCAP.

:func:`run_area_trial` is :func:`tools.trial.runner.run_trial` for a coin at (x, y) [m]
(``TrialRequest.coin_xy_m``, planned by :func:`control.area_trial.prepare_area_trial`); the
same code stages the simulator, records (the raster densely, to show every pass and
switch-back in Foxglove's 3D panel), runs the controller and builds the result. This module
adds the ``seeker trial`` options of the area search.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from control.area_trial import random_coins_m
from control.telemetry import TelemetrySink
from drivers.errors import ConfigError
from tools.cli.argtypes import int_in, point
from tools.recording.recorder import Publisher
from tools.trial.runner import Prompt, TrialRequest, TrialResult, run_trial


def run_area_trial(
    req: TrialRequest,
    coin_xy_m: tuple[float, float],
    *,
    config_path: str | None = None,
    prompt: Prompt | None = None,
    sink: TelemetrySink | None = None,
    live: Publisher | None = None,
) -> TrialResult:
    """Run one raster trial with the coin at coin_xy_m [m] (req.coin_s_m is ignored; the
    result's coin_s_m is the predicted detection arc length). Errors as run_trial."""
    return run_trial(
        replace(req, coin_xy_m=coin_xy_m),
        config_path=config_path,
        prompt=prompt,
        sink=sink,
        live=live,
    )


# --------------------------------------------------------------------------- CLI (seeker trial)


def add_area_arguments(parser: Any) -> None:
    """``seeker trial`` options of the area search."""
    g = parser.add_argument_group("raster (area) search")
    g.add_argument(
        "--path",
        choices=("line", "raster"),
        default=None,
        help="search path (default: path.kind of the configuration; raster: the rectangle of "
        "path.raster_origin_m/raster_size_m)",
    )
    g.add_argument(
        "--coin-xy",
        type=point("a point X,Y in m", "0.01,0.41"),
        default=None,
        metavar="X,Y",
        help="raster: coin [m]",
    )
    g.add_argument(
        "--coin-seed",
        type=int_in(0, example="3"),
        default=None,
        metavar="N",
        help="raster: coin uniform over the rectangle from this seed (default without --coin-xy)",
    )


def dispatch(args: Any, live: Publisher | None = None) -> int | None:
    """Run the area trial of ``seeker trial`` (with the live view ``live``) when the path is a
    raster; None for the line (after checking that --coin was given)."""
    import json
    import sys

    from control.loop import Pacing
    from control.plans import search_kind
    from tools.cli.busopts import config_from_args, trial_bus

    cfg = config_from_args(args)
    kind = search_kind(cfg, args.path)
    if kind == "line":
        for option, value in (("--coin-xy", args.coin_xy), ("--coin-seed", args.coin_seed)):
            if value is not None:
                raise ConfigError(option, value, "a raster option; on the line use --coin S")
        if args.coin is None:  # the simulator's default coin: the middle of the interval
            args.coin = cfg.path.search_length_m / 2
        return None
    if args.coin is not None:
        raise ConfigError("--coin", args.coin, "a line-path option; on a raster use --coin-xy X,Y")
    if args.coin_xy is not None and args.coin_seed is not None:
        raise ConfigError("--coin-seed", args.coin_seed, "not with --coin-xy (it draws the coin)")
    if args.policy != "optimal":
        raise ConfigError(
            "--policy", args.policy, "optimal (the raster runs the optimizer's profile)"
        )
    cfg = replace(cfg, path=replace(cfg.path, kind=kind))
    pc = cfg.path
    coin = args.coin_xy
    if coin is None:
        seed = args.coin_seed if args.coin_seed is not None else args.seed
        coin = random_coins_m(pc.raster_origin_m, pc.raster_size_m, 1, seed)[0]
    pace = Pacing(args.pace or cfg.control.pace)
    bus = trial_bus(args, cfg)
    if args.out and not args.out.endswith(".mcap"):
        raise ConfigError("--out", args.out, "a file name ending in .mcap")

    def prompt(text: str) -> None:
        print(text, file=sys.stderr)
        input()

    req = TrialRequest(
        policy="optimal",
        coin_s_m=0.0,
        pace=pace,
        config=cfg,
        bus=bus,
        out_path=args.out,
        dry_run=args.dry_run,
        seed=args.seed,
        twin=getattr(args, "twin", False),
    )
    result = run_area_trial(req, coin, config_path=args.config, prompt=prompt, live=live)
    d = result.to_json_dict()
    d["coin_xy_m"] = list(coin)
    d["path"] = kind
    from control.area_trial import plan_area

    ap = plan_area(cfg)  # cached: the plan the trial ran
    d["locate_error_bound_m"] = ap.locate_error_bound_m
    d["raster_locate"] = cfg.path.raster_locate
    d["raster_passes"] = ap.path.passes
    d["raster_spacing_m"] = ap.path.spacing_m
    if args.json:
        print(json.dumps(d))
    else:
        print(_area_text(d, coin, ap))
    if not result.stop_reason.completed:
        print(f"seeker trial: {result.stop_message}", file=sys.stderr)
    if result.recording_error:
        print(f"seeker trial: recording failed: {result.recording_error}", file=sys.stderr)
    return result.exit_code


#: how an area trial locates the coin (path.raster_locate), in words
_HOW = {
    "chord": "the chord (and a cross move when the side is unknown)",
    "first-edge": "one edge",
}


def _area_text(d: dict[str, Any], coin: tuple[float, float], ap: Any) -> str:
    """The text result of an area trial."""
    err = d["final_error_m"]
    return (
        f"trial    raster coin at ({coin[0]:.4f}, {coin[1]:.4f}) m ({d['pace']})\n"
        f"result   {d['stop_reason']}: {d['stop_message']}\n"
        f"found    {d['found']}  total {d['total_time_s']:.4f} s  predicted "
        f"{d['predicted_total_time_s']:.4f} s\n"
        f"error    final {'-' if err is None else f'{err * 1000:.2f} mm'}  max tracking "
        f"{d['max_tracking_error_m'] * 1000:.2f} mm\n"
        f"raster   {ap.path.passes} passes {ap.path.spacing_m * 1000:.2f} mm apart; "
        f"{_HOW[d['raster_locate']]} locates the coin to {ap.locate_error_bound_m * 1000:.2f} mm "
        "(worst case); the "
        f"returns reach {ap.runout_m * 1000:.1f} mm past the path"
    )
