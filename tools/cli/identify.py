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
import sys
from pathlib import Path

from control.loop import Pacing
from drivers.errors import ConfigError
from tools.cli.busopts import config_from_args, trial_bus
from tools.cli.outputs import check_output_file
from tools.cli.trial import operator_prompt
from tools.trial.identify import IdentifyRequest, run_identification, text_report


def default_model_out(config_path: str | None) -> str:
    """<config>.identified.toml beside the configuration, else identified.toml here."""
    if not config_path:
        return "identified.toml"
    p = Path(config_path)
    return str(p.with_name(p.stem + ".identified.toml"))


def run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    bus = trial_bus(args, cfg)
    sim_model = (args.sim_mass_scale, args.sim_friction_scale)
    if bus is not None and (args.twin or sim_model != (1.0, 1.0)):
        raise ConfigError(
            "--twin/--sim-*-scale", True, "the embedded simulator only: drop the bus options"
        )
    if args.out is not None:
        check_output_file("--out", args.out, (".mcap",))
    model_out = check_output_file(
        "--model-out", args.model_out or default_model_out(args.config), (".toml",)
    )
    if args.plot is not None:
        check_output_file("--plot", args.plot)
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
