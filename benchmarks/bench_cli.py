"""Command-line start-up benchmark: ``seeker --help`` and ``seeker trial --help`` against
``python -m can.logger --help``, side by side (issue 22: within 1.5 × python-can's own tool).

Each round runs the three commands once, in turn, as fresh processes of this interpreter
(the same ``sys.executable``, so the same site-packages and caches); the figures are the
median wall time and the median peak resident memory (``ru_maxrss`` of the child) over the
rounds, and the ratio of each seeker median to python-can's. Interleaving the rounds keeps a
busy machine's load the same for all three.

Run ``.venv/bin/python benchmarks/bench_cli.py [--rounds N]`` to print the figures as a
Markdown section.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: (label, arguments after ``python``); the first is the reference
COMMANDS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("python -m can.logger --help", ("-m", "can.logger", "--help")),
    ("seeker --help", ("-m", "tools.cli", "--help")),
    ("seeker trial --help", ("-m", "tools.cli", "trial", "--help")),
)
#: the goal: a seeker command's help within this factor of python-can's (time and memory)
GOAL_RATIO = 1.5


@dataclass(frozen=True)
class Startup:
    """Median wall time [s] and peak resident memory [MiB] of one command over the rounds."""

    label: str
    median_s: float
    median_rss_mib: float


def _run_once(args: tuple[str, ...]) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB) of one child ``python ARGS``; it must exit 0."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    t0 = time.perf_counter()
    pid = subprocess.Popen(
        [sys.executable, *args], stdout=subprocess.DEVNULL, cwd=ROOT, env=env
    ).pid
    _, status, usage = os.wait4(pid, 0)
    wall_s = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"python {' '.join(args)} exited with {status}")
    return wall_s, usage.ru_maxrss / 1024.0  # Linux: ru_maxrss in KiB


def measure(rounds: int) -> list[Startup]:
    """Every command of COMMANDS ``rounds`` times, interleaved; one Startup each."""
    walls: dict[str, list[float]] = {label: [] for label, _ in COMMANDS}
    rss: dict[str, list[float]] = {label: [] for label, _ in COMMANDS}
    for _ in range(rounds):
        for label, args in COMMANDS:
            w, m = _run_once(args)
            walls[label].append(w)
            rss[label].append(m)
    return [
        Startup(label, statistics.median(walls[label]), statistics.median(rss[label]))
        for label, _ in COMMANDS
    ]


def report(results: list[Startup]) -> str:
    """The figures as a Markdown table, each seeker row with its ratio to the reference."""
    ref = results[0]
    lines = [
        "## Command-line start-up (`seeker --help`)",
        "",
        f"Goal: within {GOAL_RATIO} × `{ref.label}` (median over interleaved rounds).",
        "",
        "| command | median time [s] | ratio | median peak RSS [MiB] | ratio |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        lines.append(
            f"| `{r.label}` | {r.median_s:.3f} | {r.median_s / ref.median_s:.2f} | "
            f"{r.median_rss_mib:.1f} | {r.median_rss_mib / ref.median_rss_mib:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=15, help="interleaved rounds (default 15)")
    args = parser.parse_args()
    if args.rounds < 1:
        print("bench_cli: --rounds must be at least 1", file=sys.stderr)
        return 2
    print(report(measure(args.rounds)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
