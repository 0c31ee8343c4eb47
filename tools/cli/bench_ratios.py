"""The rows of ``seeker bench`` and the references their ratios are measured against.

Every figure of ``seeker bench`` is also given as a ratio to a reference measured in the same
child process (tools.cli.bench), so that figures from different machines compare: a time to
the physics floor (:func:`physics_floor_us`), and where the benchmark has a closer reference
of its own (the bare timer for lateness, one worker for campaign rates, the run without a
recording for a recording's cost, python-can for start-up), to that one.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from dataclasses import dataclass, replace

from drivers.config import SeekerConfig
from tools.cli.args.bench import ROOT


def period_us() -> float:
    return SeekerConfig().control.period_ns / 1e3


@dataclass(frozen=True)
class Row:
    """One figure: its median (or the benchmark's own summary statistic), unit and ratio."""

    bench: str
    figure: str
    median: float
    unit: str
    ratio: str = ""
    note: str = ""
    #: the figure over its reference (NaN: with_ratios takes the physics floor by the unit)
    x: float = float("nan")
    #: what x is relative to (e.g. "the bare timer's p50 (12 µs)")
    ref: str = ""


# --------------------------------------------------------------------------- references


def physics_floor_us() -> float:
    """The physics floor [µs]: one RK4 step of four Pinocchio ABA calls, as
    ``sim.arm.ArmSim`` takes one substep: benchmarks/floor.py's ``physics_floor_us`` (the one
    definition, shared with the cycle benchmarks)."""
    bench_dir = str(ROOT / "benchmarks")
    if bench_dir not in sys.path:
        sys.path.insert(0, bench_dir)
    return float(importlib.import_module("floor").physics_floor_us())


#: a figure's unit -> its value in µs per item (the time the figure stands for)
_AS_US: dict[str, Callable[[float], float]] = {
    "µs": lambda v: v,
    "ms": lambda v: v * 1e3,
    "s": lambda v: v * 1e6,
    "µs per 1 ms period": lambda v: v,
    "simulated s per wall s": lambda v: period_us() / v,
    "×": lambda v: period_us() / v,  # simulated s per wall s
    "frames/s": lambda v: 1e6 / v,
    "trials/min": lambda v: 60e6 / v,
}


def with_ratios(rows: list[Row], floor_us: float) -> list[Row]:
    """Every row's ratio column begins with ``x × reference``: the row's own reference where
    the adapter set one (x), else the figure as a time (µs per item, by its unit) over the
    physics floor; a unit that is no time (bytes per simulated second) is the same on
    every machine and says so."""
    floor_ref = f"physics floor ({floor_us:.1f} µs)"
    out = []
    for r in rows:
        x, ref = r.x, r.ref
        if x != x and r.median == r.median:
            to_us = _AS_US.get(r.unit)
            if to_us is not None and floor_us > 0:
                x, ref = to_us(r.median) / floor_us, floor_ref
        head = f"{x:.3g} × {ref}" if x == x else "machine-independent"
        out.append(replace(r, x=x, ref=ref, ratio=head + (f"; {r.ratio}" if r.ratio else "")))
    return out
