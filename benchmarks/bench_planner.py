"""Planner benchmark: numeric solver (time, J* error), Profile.sample and ReturnStreamer.step cost.

Run ``.venv/bin/python benchmarks/bench_planner.py`` to print the figures as a Markdown
section; ``--write`` replaces the "## Planner" section of BENCHMARKS.md with it (other
sections are left alone).
"""

from __future__ import annotations

import argparse
import datetime as dt
import platform
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from planner.cost import expected_time_s  # noqa: E402
from planner.optimizer import Grid, optimize  # noqa: E402
from planner.path_plan import plan_path  # noqa: E402
from planner.paths import raster  # noqa: E402
from planner.policies import OPTIMAL_EXPECTED_TIME, Policy, plan  # noqa: E402
from planner.returns import ReturnStreamer, RuckigReturn  # noqa: E402


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return platform.processor() or "unknown CPU"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def bench_solver(grid: Grid, repeats: int) -> tuple[float, float, float]:
    """(median seconds, min seconds, relative J error) of optimize(1, 1) on the grid."""
    times = []
    prof = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        prof = optimize(1.0, 1.0, grid=grid)
        times.append(time.perf_counter() - t0)
    assert prof is not None
    err = (expected_time_s(prof) - OPTIMAL_EXPECTED_TIME) / OPTIMAL_EXPECTED_TIME
    return statistics.median(times), min(times), err


def bench_sample(batches: int = 50, per_batch: int = 20_000) -> tuple[float, float]:
    """(median, worst) batch-mean microseconds per Profile.sample call over 1 kHz ticks."""
    prof = optimize(1.0, 1.0)  # the numeric profile has the most segments (worst bisect)
    out = np.empty(3)
    ticks = [k * 1e-3 for k in range(int(prof.end_time_s * 1000) + 10)]
    per_call = []
    sample = prof.sample
    for _ in range(batches):
        t0 = time.perf_counter()
        n = 0
        while n < per_batch:
            for t in ticks:
                sample(t, out)
            n += len(ticks)
        per_call.append((time.perf_counter() - t0) / n * 1e6)
    per_call.sort()
    return statistics.median(per_call), per_call[-1]


def bench_streamer(runs: int = 30) -> tuple[float, float]:
    """(median µs per step, median µs per start) of the streamed Ruckig return."""
    streamer = ReturnStreamer(RuckigReturn(2.0, 2.0, 200.0), 1e-3)
    out = np.empty(3)
    step_us = []
    start_us = []
    for k in range(runs):
        t0 = time.perf_counter()
        streamer.start(0.3, 0.5 + 0.01 * k, 1.0, 0.315)
        t1 = time.perf_counter()
        n = 0
        while not streamer.step(out):
            n += 1
        t2 = time.perf_counter()
        start_us.append((t1 - t0) * 1e6)
        step_us.append((t2 - t1) / (n + 1) * 1e6)
    return statistics.median(step_us), statistics.median(start_us)


def bench_cost(repeats: int = 20) -> tuple[float, float]:
    """(ms ideal, ms Ruckig) for expected_time_s of the closed-form optimal profile."""
    prof = plan(Policy.OPTIMAL, 0.5, 2.0)
    ret = RuckigReturn(2.0, 2.0, 200.0)
    a = []
    b = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        expected_time_s(prof, sensor_radius_m=0.015)
        t1 = time.perf_counter()
        expected_time_s(prof, None, ret, 0.015)
        t2 = time.perf_counter()
        a.append((t1 - t0) * 1e3)
        b.append((t2 - t1) * 1e3)
    return statistics.median(a), statistics.median(b)


def bench_beyond() -> list[str]:
    """Rows for the issue-7 problems: finite radius with Ruckig, raster path."""
    L, A, r = 0.5, 2.0, 0.015
    ret = RuckigReturn(2.0, 2.0, 200.0)
    paper = plan(Policy.OPTIMAL, L, A)
    t0 = time.perf_counter()
    numeric = optimize(L, A, return_model=ret, sensor_radius_m=r)
    t_radius = time.perf_counter() - t0
    j_paper = expected_time_s(paper, None, ret, r)
    j_numeric = expected_time_s(numeric, None, ret, r)
    rp = raster((-0.25, 0.35), (0.5, 0.2), 0.015)
    t0 = time.perf_counter()
    pp = plan_path(rp, 2.0, 2.0)
    t_raster = time.perf_counter() - t0
    return [
        "",
        "| beyond the paper | solve time | expected time |",
        "|---|---|---|",
        f"| L = 0.5 m, A = 2, Ruckig return (2 m/s, 2 m/s², 200 m/s³), r = 15 mm: optimum "
        f"| {t_radius * 1e3:.0f} ms | {j_numeric:.4f} s vs paper's profile {j_paper:.4f} s "
        f"({100 * (1 - j_numeric / j_paper):.2f} % saved) |",
        f"| raster 0.5 x 0.2 m, {rp.passes} passes, {rp.length_m:.3f} m, A = a_n = 2, ideal return "
        f"(optimum + naive) | {t_raster * 1e3:.0f} ms | {pp.expected_time_s:.3f} s vs naive "
        f"{pp.naive_expected_time_s:.3f} s ({100 * pp.saving:.1f} % saved) |",
    ]


def report() -> str:
    lines = ["## Planner", ""]
    lines.append(
        f"Machine: {cpu_model()} ({platform.machine()}, Python {platform.python_version()}), "
        f"{dt.date.today().isoformat()}; `.venv/bin/python benchmarks/bench_planner.py`."
    )
    lines.append("")
    lines.append(
        "| numeric solver (L = 1, A = 1, uniform, ideal) | median time | best | J − J* (rel.) |"
    )
    lines.append("|---|---|---|---|")
    default = Grid()
    for grid in (Grid(steps=100), default, Grid(steps=400)):
        med, best, err = bench_solver(grid, 5)
        tag = " (default)" if grid == default else ""
        lines.append(
            f"| steps={grid.steps}, accel_levels={grid.accel_levels}{tag} | {med * 1e3:.0f} ms "
            f"| {best * 1e3:.0f} ms | {err:.2e} |"
        )
    med, p99 = bench_sample()
    s_med, s_start = bench_streamer()
    c_ideal, c_ruckig = bench_cost()
    lines += [
        "",
        "| 1 kHz path | median per call |",
        "|---|---|",
        f"| `Profile.sample` (numeric profile, {len(optimize(1.0, 1.0).segments)} segments) "
        f"| {med:.2f} µs (slowest of 50 batches: {p99:.2f} µs) |",
        f"| `ReturnStreamer.step` (Ruckig 1-DOF online) | {s_med:.2f} µs |",
        f"| `ReturnStreamer.start` (once per detection) | {s_start:.1f} µs |",
        "",
        "| offline | median |",
        "|---|---|",
        f"| `expected_time_s`, ideal return, r = 15 mm | {c_ideal:.2f} ms |",
        f"| `expected_time_s`, Ruckig return, r = 15 mm | {c_ruckig:.1f} ms |",
        *bench_beyond(),
        "",
    ]
    return "\n".join(lines)


def write_section(section: str, path: Path) -> None:
    text = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n\n"
    pattern = re.compile(r"^## Planner\n.*?(?=^## |\Z)", re.S | re.M)
    if pattern.search(text):
        text = pattern.sub(section.rstrip("\n") + "\n\n", text)
    else:
        text = text.rstrip("\n") + "\n\n" + section.rstrip("\n") + "\n"
    path.write_text(text, encoding="utf-8")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--write", action="store_true", help="update BENCHMARKS.md")
    args = parser.parse_args()
    section = report()
    print(section)
    if args.write:
        write_section(section, ROOT / "BENCHMARKS.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
