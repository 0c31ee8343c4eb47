"""``seeker trial``: one search trial on the simulator (default) or a real arm.

Exit codes: 0 the trial completed (found, not found, or a dry run's course), 1 it stopped on
a fault or came to rest off the coin (completed_off_target), 2 bad input (refused before
anything moved), 3 it completed but writing the MCAP file failed (e.g. a full disk; the arm
is not stopped for it), 130 interrupted.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import TYPE_CHECKING

from tools.cli import argtypes as at

if TYPE_CHECKING:
    from tools.recording.recorder import Publisher

HELP = "run one search trial: bring-up, optimal search, Ruckig return, safety (1 kHz)"


def configure(parser: argparse.ArgumentParser) -> None:
    from tools.cli.busopts import add_bus_arguments

    parser.add_argument(
        "--policy",
        default="optimal",
        help="optimal (default), bang-bang, certainty-equivalence or radius-optimal",
    )
    parser.add_argument(
        "--coin",
        default=None,
        type=at.finite_float("m", "0.3"),
        metavar="S",
        help="coin position along the path [m], 0 .. path.search_length_m (line path; "
        "default: the middle of the search interval)",
    )
    parser.add_argument(
        "--pace",
        choices=("lockstep", "realtime"),
        default=None,
        help="SYNC pacing (default: control.pace of the configuration)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument("--out", default=None, metavar="FILE.mcap", help="record the trial to MCAP")
    at.add_live_argument(parser, "the trial's channels while it runs")
    parser.add_argument(
        "--dry-run",
        action="store_true",
        help="run everything but keep the drives disabled and command zero torque",
    )
    parser.add_argument(
        "--seed", type=at.int_in(0, example="0"), default=0, help="seed of the embedded simulator"
    )
    sim = parser.add_mutually_exclusive_group()
    sim.add_argument(
        "--twin",
        action="store_true",
        help="run the simulator inside this process (the in-process digital twin: the same "
        "frames and result, several times faster; not with bus options)",
    )
    sim.add_argument(
        "--wire",
        action="store_true",
        help="run the embedded simulator as a `seeker sim` subprocess over socketcand "
        "(the default)",
    )
    parser.add_argument(
        "--sim-config",
        default=None,
        metavar="FILE",
        help="the embedded simulator's own TOML configuration: it poses as that hardware "
        "(default: --config); not with bus options",
    )
    add_bus_arguments(parser)
    from tools.trial.raster import add_area_arguments  # --path raster, --coin-xy (issue 7)

    add_area_arguments(parser)


def _text(d: dict[str, object]) -> str:
    def f(key: str, unit: str = "", scale: float = 1.0, digits: int = 4) -> str:
        v = d.get(key)
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v * scale:.{digits}f}{unit}"
        return f"{v}{unit}"

    trial = f"trial    {d['policy']} coin at {f('coin_s_m', ' m')} ({d['pace']})"
    result = f"result   {d['stop_reason']}: {d['stop_message']}"
    cycles = (
        f"cycles   {d['cycles']}  deadline misses {d['deadline_misses']}  compute median "
        f"{f('compute_median_us', ' µs', 1, 1)} p99 {f('compute_p99_us', ' µs', 1, 1)}"
    )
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
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.live is None:
        return _run(args)
    import sys

    from tools.foxglove.live import serving

    with serving(args.live) as live:
        print(
            f"seeker trial: live view on ws://{live.address} (Foxglove: Open connection, "
            "Foxglove WebSocket; layout docs/foxglove-layout.json)",
            file=sys.stderr,
            flush=True,
        )
        return _run(args, live)


def _run(args: argparse.Namespace, live: Publisher | None = None) -> int:
    import sys

    from control.loop import Pacing
    from drivers.errors import ConfigError
    from tools.cli.busopts import config_from_args, trial_bus
    from tools.trial.raster import dispatch
    from tools.trial.runner import TrialRequest, run_trial

    if args.sim_config is not None and (args.path or config_from_args(args).path.kind) != "line":
        raise ConfigError("--sim-config", args.sim_config, "only for a trial on the line path")
    if args.twin and trial_bus(args, config_from_args(args)) is not None:
        raise ConfigError(
            "--twin", True, "the embedded simulator only: drop the bus options (-i/--port ...)"
        )
    area_code = dispatch(args, live)  # a raster trial runs there; None: the line trial below
    if area_code is not None:
        return area_code
    if not math.isfinite(args.coin):
        raise ConfigError("--coin", args.coin, "a finite position in m along the path")
    cfg = config_from_args(args)
    pace = Pacing(args.pace or cfg.control.pace)
    bus = trial_bus(args, cfg)

    def prompt(text: str) -> None:
        """The operator's confirmation (real hardware): Enter on stdin. Ctrl-C aborts (the
        controller's controlled-stop handler is not in force yet); an empty stdin (not a
        terminal, nothing piped) is one line and exit 2, with nothing enabled."""
        import signal

        from drivers.errors import TrialError

        print(text, file=sys.stderr, flush=True)
        old = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            input()
        except EOFError:
            raise TrialError(
                "no operator confirmation: stdin ended before Enter was pressed (run seeker "
                "trial from a terminal, or pipe a newline once the coin is placed); nothing "
                "was enabled"
            ) from None
        finally:
            signal.signal(signal.SIGINT, old)

    if args.out and not args.out.endswith(".mcap"):
        raise ConfigError("--out", args.out, "a file name ending in .mcap")
    req = TrialRequest(
        policy=args.policy,
        coin_s_m=args.coin,
        pace=pace,
        config=cfg,
        bus=bus,
        out_path=args.out,
        dry_run=args.dry_run,
        seed=args.seed,
        sim_config_path=args.sim_config,
        twin=args.twin,
    )
    result = run_trial(req, config_path=args.config, prompt=prompt, live=live)
    d = result.to_json_dict()
    print(json.dumps(d) if args.json else _text(d))
    if not result.stop_reason.completed:
        print(f"seeker trial: {result.stop_message}", file=sys.stderr)
    if result.recording_error:
        print(f"seeker trial: recording failed: {result.recording_error}", file=sys.stderr)
    return result.exit_code
