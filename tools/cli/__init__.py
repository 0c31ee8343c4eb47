"""The ``seeker`` command line: one console script, one module per subcommand.

Each subcommand has two modules: ``tools.cli.args.<command>`` (``HELP``, one line, and
``configure(parser)``: argparse only) and ``tools.cli.<command>`` (``run(args) -> int``, with
everything it needs imported at its top). :func:`build_parser` builds the whole command line
from the light argument modules; :func:`main` imports the one implementation that runs, so
that ``seeker --help``, a command's ``--help`` and an argument error load no Pinocchio,
pydantic schema or planner (tests/test_cli_imports.py).

Exit codes: 0 success; 1 a trial or run ended in a fault; 2 bad input (configuration, CLI
value, file); 130 interrupted by Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence
from types import ModuleType

from drivers.errors import SeekerError
from planner.errors import PlanningError
from tools.cli.args import bench, bus, campaign, dump, identify, plan, probe, report, sim, trial
from tools.cli.argtypes import allow_negative_values
from tools.cli.stop_signal import ignore_late_stop_signals

#: subcommand -> its argument module; the order is the order of ``seeker --help``
COMMANDS: dict[str, ModuleType] = {
    "plan": plan,
    "sim": sim,
    "bus": bus,
    "dump": dump,
    "probe": probe,
    "identify": identify,
    "trial": trial,
    "campaign": campaign,
    "report": report,
    "bench": bench,
}

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="seeker",
        description=(
            "Optimal linear search on a two-link arm over CANopen (planner, controller, simulator)."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, arguments in COMMANDS.items():
        p = sub.add_parser(name, help=arguments.HELP, description=arguments.HELP)
        arguments.configure(p)
        allow_negative_values(p)  # --coin-xy -0.04,0.40 is a value, not an option
    return parser


def implementation(command: str) -> ModuleType:
    """The module that runs ``command`` (``tools.cli.<command>``), imported now: the one
    import by name of the command line, so that only the command that runs is loaded."""
    return importlib.import_module(f"tools.cli.{command}")


def main(argv: Sequence[str] | None = None) -> int:
    """The ``seeker`` command; ``argv`` None: this process's own command line, which exits
    next (a stop signal that came makes any later one ignored: see
    :func:`~tools.cli.stop_signal.ignore_late_stop_signals`)."""
    code = _main(argv)
    if argv is None:
        ignore_late_stop_signals()
    return code


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(implementation(args.command).run(args))
    except (SeekerError, PlanningError) as exc:
        print(f"seeker {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"seeker {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # the reader went away (e.g. `seeker plan --json | head`): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
