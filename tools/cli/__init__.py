"""The ``seeker`` command line: one console script, one module per subcommand.

Each subcommand module in :data:`COMMANDS` exposes ``HELP`` (one line), ``configure(parser)``
and ``run(args) -> int``. Modules keep heavy imports (Pinocchio, matplotlib) inside ``run`` so
that ``seeker --help`` stays fast.

Exit codes: 0 success; 1 a trial or run ended in a fault; 2 bad input (configuration, CLI
value, file); 130 interrupted by Ctrl-C.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

#: subcommand -> module; the order is the order of ``seeker --help``.
COMMANDS: dict[str, str] = {
    "plan": "tools.cli.plan",
    "sim": "tools.cli.sim",
    "bus": "tools.cli.bus",
    "dump": "tools.cli.dump",
    "probe": "tools.cli.probe",
    "trial": "tools.cli.trial",
    "campaign": "tools.cli.campaign",
    "report": "tools.cli.report",
    "bench": "tools.cli.bench",
}

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def build_parser() -> argparse.ArgumentParser:
    from tools.cli.argtypes import allow_negative_values

    parser = argparse.ArgumentParser(
        prog="seeker",
        description=(
            "Optimal linear search on a two-link arm over CANopen (planner, controller, simulator)."
        ),
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.configure(p)
        allow_negative_values(p)  # --coin-xy -0.04,0.40 is a value, not an option
        p.set_defaults(_run=module.run, _parser=p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from drivers.errors import SeekerError
    from planner.errors import PlanningError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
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


if __name__ == "__main__":
    sys.exit(main())
