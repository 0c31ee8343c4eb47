"""A command's help and its argument errors load no arm model, schema or planner (issue 22).

``tools.cli`` builds the whole command line from the light argument modules
(``tools.cli.args``) and imports a command's implementation only when it runs. Each case
runs ``tools.cli.main`` in a fresh interpreter and reads ``sys.modules`` when it has
finished: the set of modules, not the time, is asserted (benchmarks/bench_cli.py times it).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tools.cli import COMMANDS

ROOT = Path(__file__).resolve().parents[1]
#: what a help text or an argument error must not load
HEAVY = ("pinocchio", "pydantic", "ruckig", "matplotlib")


#: runs ``seeker ARGV`` as the console script does, then prints what it imported
_DRIVER = """
import json, sys
import tools.cli
try:
    code = tools.cli.main(sys.argv[1:])
except SystemExit as exc:  # --help and argparse errors exit
    code = exc.code
sys.stdout.flush()
print("\\nMODULES " + json.dumps(sorted(sys.modules)))
sys.exit(code)
"""


def imported_modules(*argv: str) -> tuple[int, set[str], str]:
    """(exit code, modules imported, stderr) of ``seeker ARGV`` in a fresh interpreter."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run(
        [sys.executable, "-c", _DRIVER, *argv],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )
    marker = proc.stdout.rpartition("\nMODULES ")[2]
    modules = set(json.loads(marker)) if marker.startswith("[") else set()
    return proc.returncode, modules, proc.stderr


def _heavy(modules: set[str]) -> list[str]:
    return sorted(m for m in modules if m.split(".")[0] in HEAVY)


def test_the_module_set_is_read() -> None:
    """The reader sees what a command that runs does import (else the cases below prove
    nothing): `seeker plan` runs its implementation, which plans with the planner's numerics
    and reads the configuration's schema."""
    code, modules, err = imported_modules("plan", "--json")
    assert code == 0, err
    assert {"tools.cli.plan", "planner.policies", "numpy", "pydantic"} <= modules


@pytest.mark.parametrize(
    "argv",
    [["--help"]] + [[name, "--help"] for name in COMMANDS],
    ids=lambda argv: " ".join(argv),
)
def test_help_loads_no_arm_model_schema_or_planner(argv: list[str]) -> None:
    code, modules, err = imported_modules(*argv)
    assert code == 0, err
    assert not _heavy(modules), f"seeker {' '.join(argv)} imported {_heavy(modules)}"
    implementations = {f"tools.cli.{name}" for name in COMMANDS}
    assert not modules & implementations, "a help text imported a command's implementation"


@pytest.mark.parametrize(
    "argv",
    [
        ["trial", "--coin", "abc"],
        ["plan", "--policy", "nope"],
        ["campaign", "--targets", "0", "--out", "x"],
        ["nosuchcommand"],
    ],
    ids=lambda argv: " ".join(argv),
)
def test_argument_errors_load_no_arm_model_schema_or_planner(argv: list[str]) -> None:
    code, modules, err = imported_modules(*argv)
    assert code == 2, err
    assert "error:" in err and "Traceback" not in err, err
    assert not _heavy(modules), f"seeker {' '.join(argv)} imported {_heavy(modules)}"
