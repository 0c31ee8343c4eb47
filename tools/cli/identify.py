"""``seeker identify``: identify the arm's dynamic model for computed torque.

Bring-up exactly as a trial, then an excitation designed for identification (a Fourier
series per joint optimised for the condition number of the regressor, inside the configured
joint, speed and torque limits with the ``[identify]`` margins: checked before anything
moves, refused in one line with exit 2), tracked by the trial's controller and recorded to
MCAP (``--out``); then the least-squares fit of the base parameters and friction, reported
with standard errors, condition number and residual torque, and written as a configuration
overlay (``--model-out``) that ``seeker trial --config`` takes.

Exit codes: 0 identified, 1 the excitation stopped early (no fit), 2 bad input or refused,
3 identified but writing the MCAP file failed, 130 interrupted.
"""

from __future__ import annotations

import argparse
import json

from tools.cli import argtypes as at

HELP = "identify the arm's dynamic model (excitation, least-squares fit, config overlay)"


def add_sim_model_arguments(parser: argparse.ArgumentParser) -> None:
    """--sim-mass-scale/--sim-friction-scale: the embedded simulator's (wire or --twin)
    known model error, as ``seeker sim --mass-scale/--friction-scale``."""
    parser.add_argument(
        "--sim-mass-scale",
        type=at.positive_float(example="1.5"),
        default=1.0,
        metavar="X",
        help="the embedded simulator's link masses and inertias times X (seeker sim "
        "--mass-scale; not with bus options)",
    )
    parser.add_argument(
        "--sim-friction-scale",
        type=at.non_negative_float(example="3"),
        default=1.0,
        metavar="X",
        help="the embedded simulator's friction times X (seeker sim --friction-scale)",
    )


def configure(parser: argparse.ArgumentParser) -> None:
    from tools.cli.busopts import add_bus_arguments

    parser.add_argument("--out", default=None, metavar="FILE.mcap", help="record the run to MCAP")
    parser.add_argument(
        "--model-out",
        default=None,
        metavar="FILE.toml",
        help="write the configuration with the identified [model] here (default: "
        "<config>.identified.toml beside --config, else identified.toml)",
    )
    parser.add_argument(
        "--plot", default=None, metavar="FILE.png", help="measured against predicted torque"
    )
    parser.add_argument(
        "--pace",
        choices=("lockstep", "realtime"),
        default=None,
        help="SYNC pacing (default: control.pace of the configuration)",
    )
    parser.add_argument("--json", action="store_true", help="print the result as one JSON object")
    parser.add_argument(
        "--seed", type=at.int_in(0, example="0"), default=0, help="seed of the embedded simulator"
    )
    parser.add_argument(
        "--twin",
        action="store_true",
        help="run the simulator inside this process (as seeker trial --twin)",
    )
    add_sim_model_arguments(parser)
    add_bus_arguments(parser)


def default_model_out(config_path: str | None) -> str:
    """<config>.identified.toml beside the configuration, else identified.toml here."""
    from pathlib import Path

    if not config_path:
        return "identified.toml"
    p = Path(config_path)
    return str(p.with_name(p.stem + ".identified.toml"))


def run(args: argparse.Namespace) -> int:
    import sys

    from control.loop import Pacing
    from drivers.errors import ConfigError
    from tools.cli.busopts import config_from_args, trial_bus
    from tools.cli.trial import operator_prompt
    from tools.trial.identify import IdentifyRequest, run_identification, text_report

    cfg = config_from_args(args)
    bus = trial_bus(args, cfg)
    sim_model = (args.sim_mass_scale, args.sim_friction_scale)
    if bus is not None and (args.twin or sim_model != (1.0, 1.0)):
        raise ConfigError(
            "--twin/--sim-*-scale", True, "the embedded simulator only: drop the bus options"
        )
    if args.out and not args.out.endswith(".mcap"):
        raise ConfigError("--out", args.out, "a file name ending in .mcap")
    model_out = args.model_out or default_model_out(args.config)
    if not model_out.endswith(".toml"):
        raise ConfigError("--model-out", model_out, "a file name ending in .toml")
    req = IdentifyRequest(
        config=cfg,
        bus=bus,
        out_path=args.out,
        model_out=model_out,
        plot_path=args.plot,
        pace=Pacing(args.pace or cfg.control.pace),
        seed=args.seed,
        twin=args.twin,
        sim_model=sim_model,
    )
    result = run_identification(req, config_path=args.config, prompt=operator_prompt)
    print(json.dumps(result.to_json_dict()) if args.json else text_report(result))
    if result.no_fit_reason:
        print(f"seeker identify: {result.no_fit_reason}", file=sys.stderr)
    if result.recording_error:
        print(f"seeker identify: recording failed: {result.recording_error}", file=sys.stderr)
    return result.exit_code
