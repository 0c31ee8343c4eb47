"""``seeker trial``: one search trial on the simulator (default) or a real arm, on the line or
a raster: the configuration's search (control.trial.plan_trial) decides which coin it takes.

Exit codes: 0 the trial completed (found, not found, or a dry run's course), 1 it stopped on
a fault or came to rest off the coin (completed_off_target), 2 bad input (refused before
anything moved), 3 it completed but writing the MCAP file failed (e.g. a full disk; the arm
is not stopped for it), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
from dataclasses import replace

from control.coins import Coin, CoinInPlane, CoinOnPath, check_in_rectangle
from control.loop import Pacing
from control.path_setup import search_kind
from control.plans import SearchPlan
from control.trial import TrialPlan, plan_trial
from drivers.errors import ConfigError, TrialError
from drivers.robot import load_robot
from drivers.validation import validate
from tools.cli.busopts import config_from_args, trial_bus
from tools.cli.outputs import check_output_file
from tools.cli.progress import working
from tools.cli.stop_signal import interrupt_once
from tools.foxglove.live import LiveServer, serving
from tools.recording.recorder import Publisher
from tools.trial.runner import TrialRequest, run_trial


def _text(d: dict[str, object], tp: TrialPlan) -> str:
    """The one text result of a trial (line or area: the plan adds its own line)."""

    def f(key: str, unit: str = "", scale: float = 1.0, digits: int = 4) -> str:
        v = d.get(key)
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v * scale:.{digits}f}{unit}"
        return f"{v}{unit}"

    coin = tp.coin.text if tp.coin is not None else "not placed"
    trial = f"trial    {d['policy']} on the {tp.search.kind.value}, coin {coin} ({d['pace']})"
    result = f"result   {d['stop_reason']}: {d['stop_message']}"
    cycles = (
        f"cycles   {d['cycles']}  deadline misses {d['deadline_misses']}  compute median "
        f"{f('compute_median_us', ' µs', 1, 1)} p99 {f('compute_p99_us', ' µs', 1, 1)}"
    )
    plan_line = tp.search.summary_text()
    plan = [f"{tp.search.kind.value:<8} {plan_line}"] if plan_line else []
    if d.get("dry_run"):
        return "\n".join(
            [
                "DRY RUN  drives kept disabled, zero torque sent; the commanded torques in the "
                "log (--out) are what would have been sent",
                trial,
                result,
                f"arm      did not move: no search, no tracking (the reference ran up to "
                f"{f('max_tracking_error_m', ' mm', 1000, 2)} from it)",
                cycles,
                *plan,
            ]
        )
    lines = [
        trial,
        result,
        f"found    {d['found']}  detect {f('detect_time_s', ' s')}  total {f('total_time_s', ' s')}"
        f"  predicted {f('predicted_total_time_s', ' s')}",
        f"error    final {f('final_error_m', ' mm', 1000, 2)}  max tracking "
        f"{f('max_tracking_error_m', ' mm', 1000, 2)}",
        cycles,
        *plan,
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.out is not None:
        check_output_file("--out", args.out, (".mcap",))
    # SIGTERM stops a trial as Ctrl-C does, from its first line (issue 23); within the
    # control loop both only request a controlled stop (control.loop.interruptible)
    with interrupt_once():
        return _run_live(args)


def _run_live(args: argparse.Namespace) -> int:
    if args.live is None:
        if args.live_wait is not None:
            raise ConfigError("--live-wait", args.live_wait, "only with --live")
        return _run(args)
    config_from_args(args)  # a bad file is refused before anyone is asked to connect
    with serving(args.live) as live:
        print(
            f"seeker trial: live view on ws://{live.address} (Foxglove: Open connection, "
            "Foxglove WebSocket; layout docs/foxglove-layout.json)",
            file=sys.stderr,
            flush=True,
        )
        if args.live_wait is not None:
            _wait_for_viewer(live, args.live_wait)
        return _run(args, live)


def _wait_for_viewer(live: LiveServer, timeout_s: float) -> None:
    """--live-wait: hold the trial until a viewer subscribes, at most timeout_s [s]."""
    print(
        f"seeker trial: waiting up to {timeout_s:g} s for a viewer to connect",
        file=sys.stderr,
        flush=True,
    )
    if live.wait_for_viewer(timeout_s):
        print("seeker trial: viewer connected; starting", file=sys.stderr, flush=True)
    else:
        print(
            f"seeker trial: no viewer within {timeout_s:g} s; starting without one",
            file=sys.stderr,
            flush=True,
        )


def _run(args: argparse.Namespace, live: Publisher | None = None) -> int:
    cfg = config_from_args(args)
    kind = search_kind(cfg, args.path)  # --path line on a raster file: refused
    if args.sim_config is not None and kind != "line":
        raise ConfigError("--sim-config", args.sim_config, "only for a trial on the line path")
    bus = trial_bus(args, cfg)
    if (args.twin or (args.sim_mass_scale, args.sim_friction_scale) != (1.0, 1.0)) and (
        bus is not None
    ):
        raise ConfigError(
            "--twin/--sim-*-scale",
            True,
            "the embedded simulator only: drop the bus options (-i/--port ...)",
        )
    if args.coin_xy is not None and args.coin_seed is not None:
        raise ConfigError("--coin-seed", args.coin_seed, "not with --coin-xy (it draws the coin)")
    cfg = replace(cfg, path=replace(cfg.path, kind=kind))
    if kind == "raster":
        if args.coin_xy is not None:  # a coin off the rectangle: one line, before the seconds
            check_in_rectangle(
                cfg.path.raster_origin_m, cfg.path.raster_size_m, CoinInPlane(*args.coin_xy)
            )
        working(
            "trial", "planning the area search over the raster (the optimizer and every return)"
        )
    # the search of this configuration (cached: the trial below runs this plan)
    search = plan_trial(validate(cfg), load_robot(cfg), args.policy, None).search
    req = TrialRequest(
        policy=args.policy,
        coin=_coin(args, search),
        pace=Pacing(args.pace or cfg.control.pace),
        config=cfg,
        bus=bus,
        out_path=args.out,
        dry_run=args.dry_run,
        seed=args.seed,
        sim_config_path=args.sim_config,
        twin=args.twin,
        sim_model=(args.sim_mass_scale, args.sim_friction_scale),
    )
    result = run_trial(req, config_path=args.config, prompt=operator_prompt, live=live)
    assert result.plan is not None
    d = {**result.to_json_dict(), **search.report_fields()}
    print(json.dumps(d) if args.json else _text(d, result.plan))
    if not result.stop_reason.completed:
        print(f"seeker trial: {result.stop_message}", file=sys.stderr)
    if result.recording_error:
        print(f"seeker trial: recording failed: {result.recording_error}", file=sys.stderr)
    return result.exit_code


#: the options that place each kind of coin (by its class in control.plans), what they are
#: called, and how to place that kind of coin
_COIN_OPTIONS = {
    "CoinOnPath": (("--coin",), "a line-path option", "on the line use --coin S"),
    "CoinInPlane": (
        ("--coin-xy", "--coin-seed"),
        "a raster option",
        "on a raster use --coin-xy X,Y",
    ),
}


def _coin(args: argparse.Namespace, search: SearchPlan) -> Coin:
    """The coin of the options, of the kind the search takes (ConfigError naming an option
    for the other kind); none given: the search's default (the line: the middle of the
    interval; a raster: drawn from --coin-seed, else --seed)."""
    takes = search.coin_type.__name__
    for name, (options, what, _) in _COIN_OPTIONS.items():
        for option in options if name != takes else ():
            value = getattr(args, option.removeprefix("--").replace("-", "_"))
            if value is not None:
                raise ConfigError(option, value, f"{what}; {_COIN_OPTIONS[takes][2]}")
    if args.coin is not None:
        if not math.isfinite(args.coin):
            raise ConfigError("--coin", args.coin, "a finite position in m along the path")
        return CoinOnPath(args.coin)
    if args.coin_xy is not None:
        return CoinInPlane(*args.coin_xy)
    return search.default_coin(args.coin_seed if args.coin_seed is not None else args.seed)


def operator_prompt(text: str) -> None:
    """The operator's confirmation (real hardware), for every trial: Enter on stdin. Ctrl-C
    aborts (the controller's controlled-stop handler is not in force yet); an empty stdin (not
    a terminal, nothing piped) is one line and exit 2, with nothing enabled."""
    # Ctrl-C raises from the moment the operator can see the question
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        print(text, file=sys.stderr, flush=True)
        input()
    except EOFError:
        raise TrialError(
            "no operator confirmation: stdin ended before Enter was pressed (run seeker "
            "trial from a terminal, or pipe a newline once the coin is placed); nothing "
            "was enabled"
        ) from None
    finally:
        signal.signal(signal.SIGINT, old)
