"""The physics floor: the reference every cycle figure is divided by (issue 27).

One RK4 step of the simulated arm as ``sim/arm.py`` takes it: ``ArmSim.step`` with one
substep, so four Pinocchio ABA calls (``pin.aba`` on the default URDF, friction and the
current-loop lag on) and the scalar RK4 arithmetic around them. It is the least a simulated
period can cost on this machine with this Pinocchio, so figures from different machines
compare as ratios to it. Measured in the same run as the figure it divides (the machine is
shared: never compare absolute times across runs).

    .venv/bin/python benchmarks/floor.py            # prints the floor [µs]

Import it from another benchmark (``benchmarks/`` on ``sys.path``, as ``seeker bench`` puts
it)::

    from floor import physics_floor_us
    floor_us = physics_floor_us()
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # appended: a checkout already first on sys.path wins
    sys.path.append(str(ROOT))

from drivers.config import SeekerConfig  # noqa: E402
from drivers.robot import load_robot  # noqa: E402
from sim.arm import ArmSim  # noqa: E402


def floor_samples_us(
    batches: int = 31, steps_per_batch: int = 200, *, cpu: bool = False
) -> list[float]:
    """µs per RK4 step (four ABA calls), one figure per batch of ``steps_per_batch`` steps.

    The arm is reset to the same mid-motion state before each batch so every batch times
    the same arithmetic; one warm-up batch is discarded. cpu: time the batches by this
    thread's CPU time (``time.thread_time``: the time another process took the CPU does
    not count) instead of the wall clock (``time.perf_counter``).
    """
    clock = time.thread_time if cpu else time.perf_counter
    cfg = SeekerConfig()
    period_s = cfg.control.period_ns * 1e-9
    lag_s = (cfg.drives[0].current_loop_tau_s, cfg.drives[1].current_loop_tau_s)
    arm = ArmSim(load_robot(cfg), substeps=1, current_lag_s=lag_s)
    tau_nm = (0.5, -0.2)
    out: list[float] = []
    for b in range(batches + 1):
        arm.reset((0.3, 1.0), (1.0, -1.0))
        t0 = clock()
        for _ in range(steps_per_batch):
            arm.step(tau_nm, period_s)
        dt_us = (clock() - t0) * 1e6 / steps_per_batch
        if b > 0:
            out.append(dt_us)
    return out


def physics_floor_us(batches: int = 31, steps_per_batch: int = 200, *, cpu: bool = False) -> float:
    """Median µs of one RK4 step of four Pinocchio ABA calls, as ``sim/arm.py`` does it
    (wall clock; cpu: this thread's CPU time)."""
    return statistics.median(floor_samples_us(batches, steps_per_batch, cpu=cpu))


def main() -> int:
    for cpu in (False, True):
        samples = floor_samples_us(cpu=cpu)
        print(
            f"physics floor (one RK4 step, 4 x pin.aba), {'CPU' if cpu else 'wall'} time: "
            f"median {statistics.median(samples):.2f} µs, min {min(samples):.2f}, "
            f"max {max(samples):.2f} over {len(samples)} batches"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
