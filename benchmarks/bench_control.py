"""Controller benchmark: compute time per cycle, realtime lateness, lockstep speed.

Runs trials against one simulator subprocess over the socketcand bus (the embedded setup):

- realtime: trials back to back until at least ``--realtime-s`` seconds of cycles (default
  10 s) have run; reports lateness p50/p99/p99.9/max and missed cycles over all cycles;
- lockstep: the same trials, simulated seconds per wall second;
- compute time per cycle (median, p99) in both pacings;
- the machine's own floor: a bare loop with the controller's sleep-then-spin pacing and no
  work, for as many cycles as the realtime trials ran, in the same run (what any 1 kHz
  process gets from this OS, scheduler and virtual machine).

Usage: ``.venv/bin/python benchmarks/bench_control.py [--realtime-s 10] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from control.coins import CoinOnPath
from control.pacing import Pacing, wait_for_deadline
from drivers.config import SeekerConfig
from tools.trial.runner import TrialRequest, embedded_simulator, run_trial

POLICIES = ("optimal", "bang-bang", "certainty-equivalence")
COINS_M = (0.1, 0.25, 0.45)


def _machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} CPUs, Python {platform.python_version()}, {platform.system()}"


def bare_timer(cycles: int, cfg: SeekerConfig) -> dict[str, float]:
    """Lateness of absolute 1 kHz deadlines with the loop's own pacing
    (:func:`control.loop.wait_for_deadline`) and no work: the floor the OS gives any realtime
    loop here."""
    import gc

    period_ns, spin_ns = cfg.control.period_ns, cfg.control.spin_ns
    late = np.zeros(cycles, dtype=np.int64)
    misses = 0
    gc.freeze()
    deadline = time.monotonic_ns() + period_ns
    for k in range(cycles):
        deadline, late[k], skipped = wait_for_deadline(deadline, spin_ns, period_ns)
        misses += skipped
        deadline += period_ns
    gc.unfreeze()
    lat = late / 1e3
    return {
        "cycles": cycles,
        "lateness_p50_us": float(np.median(lat)),
        "lateness_p99_us": float(np.percentile(lat, 99)),
        "lateness_p999_us": float(np.percentile(lat, 99.9)),
        "lateness_max_us": float(np.max(lat)),
        "missed_cycles": misses,
    }


def bench(realtime_s: float, rt_priority: int = 0) -> dict[str, object]:
    """rt_priority: SCHED_FIFO priority of the realtime trials (0 = none, the default
    configuration; only where the OS permits it)."""
    base = SeekerConfig()
    cfg = replace(base, control=replace(base.control, rt_priority=rt_priority))
    out: dict[str, object] = {
        "machine": _machine(),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    with embedded_simulator(cfg) as spec:
        for pace in (Pacing.LOCKSTEP, Pacing.REALTIME):
            compute: list[np.ndarray] = []
            late: list[np.ndarray] = []
            misses = 0
            cycles = 0
            wall = 0.0
            trials = 0
            errors: list[float] = []
            reasons: dict[str, int] = {}
            while True:
                for policy in POLICIES:
                    for coin in COINS_M:
                        r = run_trial(TrialRequest(policy, CoinOnPath(coin), pace, cfg, bus=spec))
                        o = r.outcome
                        assert o is not None
                        compute.append(o.compute_ns)
                        late.append(o.lateness_ns)
                        misses += r.deadline_misses
                        cycles += o.cycles
                        wall += o.wall_s
                        trials += 1
                        reasons[r.stop_reason.value] = reasons.get(r.stop_reason.value, 0) + 1
                        if not r.found:
                            print(
                                f"{pace.value} {policy} {coin}: {r.stop_message}", file=sys.stderr
                            )
                        if r.found and r.final_error_m is not None:
                            errors.append(r.final_error_m)
                if pace is Pacing.LOCKSTEP or cycles * cfg.control.period_ns / 1e9 >= realtime_s:
                    break
            c = np.concatenate(compute) / 1e3
            lat = np.concatenate(late) / 1e3
            entry: dict[str, object] = {
                "stop_reasons": reasons,
                "trials": trials,
                "cycles": cycles,
                "simulated_s": cycles * cfg.control.period_ns / 1e9,
                "wall_s": wall,
                "compute_median_us": float(np.median(c)),
                "compute_p99_us": float(np.percentile(c, 99)),
                "max_final_error_mm": 1000 * max(errors) if errors else float("nan"),
            }
            if pace is Pacing.REALTIME:
                entry.update(
                    {
                        "lateness_p50_us": float(np.median(lat)),
                        "lateness_p99_us": float(np.percentile(lat, 99)),
                        "lateness_p999_us": float(np.percentile(lat, 99.9)),
                        "lateness_max_us": float(np.max(lat)),
                        "missed_cycles": misses,
                    }
                )
            else:
                entry["simulated_s_per_wall_s"] = cycles * cfg.control.period_ns / 1e9 / wall
            out[pace.value] = entry
    rt = out["realtime"]
    assert isinstance(rt, dict)
    out["bare_timer"] = bare_timer(int(rt["cycles"]), cfg)
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--realtime-s", type=float, default=10.0, help="realtime cycles to run [s]")
    p.add_argument("--json", action="store_true", help="print JSON only")
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        choices=range(100),
        metavar="0..99",
        help="SCHED_FIFO priority of the loop (default 0: none; it starves a shared machine)",
    )
    args = p.parse_args()
    res = bench(args.realtime_s, args.rt_priority)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"machine: {res['machine']}  date: {res['date']}")
    for pace in ("lockstep", "realtime", "bare_timer"):
        e = res[pace]
        assert isinstance(e, dict)
        print(
            pace
            + ": "
            + ", ".join(
                f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in e.items()
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
