"""Where each microsecond of a lockstep twin cycle goes (issue 27), component by component.

    .venv/bin/python benchmarks/bench_cycle.py                  # this tree (~1 min)
    .venv/bin/python benchmarks/bench_cycle.py --quick          # smaller counts
    .venv/bin/python benchmarks/bench_cycle.py --compare DIR    # DIR (another checkout,
                                                                # e.g. a worktree of main)
                                                                # against this tree

Every figure is µs per 1 ms control cycle and, beside it, its ratio to the **physics floor**
measured in the same process (``benchmarks/floor.py``: one RK4 step of four Pinocchio ABA
calls), so figures from different machines and loads compare. The machine is shared: each
tree is measured ``--rounds`` times in fresh child processes, the trees alternating, and
the table shows the medians.

Rows:

- *physics at the default substeps*: ``ArmSim.step`` as the simulator takes it per period;
  the rate of the twin trial loop (simulated s per wall s) is compared against the rate of
  this alone (the issue's target: at least 0.4);
- *Simulator.handle, no bus*: SYNC + the two torque RPDOs into a simulator whose bus
  discards what it sends (drives enabled), and that minus physics: the simulated nodes'
  per-SYNC work;
- *controller compute*: the loop's own measure (feedback in to torques ready) of a lockstep
  twin trial, median and p99 over its cycles;
- *the twin cycle by component*: one lockstep twin trial (optimal, coin 0.3 m) with every
  component's functions wrapped in a timer that charges the time spent inside it
  (exclusive of the wrapped functions it calls) to that component: physics
  (``ArmSim.step``), the sensor's substep observer, the simulated nodes beyond physics
  (``Simulator.handle``/``handle_data`` and what they call unwrapped: drives'
  sample/transmit/latch, PDO packing, frame objects), the bus (``LocalBus``/``TwinBus``
  send and receive, ``BusServer.pump``: routing, fault injection, the controller's receive
  queue), the
  guarded bus (``GuardedBus`` send/recv: own-frame screening), the controller's feedback
  decoding (``Feedback.collect`` and what it calls), its compute (``ControlLoop._step``
  and what it calls: reference, computed torque, safety, settle), the telemetry calls
  (the sink), GC pauses (``gc.callbacks``) and the rest of the loop (pacing, SYNC). The
  wrappers cost about a quarter of a µs per call, charged to their callers; the sum is
  the instrumented cycle, shown beside the uninstrumented one;
- *recorder*: the same trial recording to MCAP (the writer thread shares the GIL) minus
  without, per cycle (wall), and the writer thread's own CPU time per cycle.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


# --------------------------------------------------------------------------- child side


def _setup_child(root: Path) -> None:
    """Import the code of ``root`` (first on sys.path) and this tree's floor."""
    sys.path.insert(0, str(root))
    sys.path.append(str(HERE))


def _cfg() -> Any:
    from dataclasses import replace

    from drivers.config import SeekerConfig

    cfg = SeekerConfig()
    return replace(cfg, control=replace(cfg.control, lock_memory=False))  # as campaigns


def physics_us(batches: int, steps: int) -> float:
    """Median µs of ``ArmSim.step`` per 1 ms period at the configured substeps."""
    from drivers.robot import load_robot
    from sim.arm import ArmSim

    cfg = _cfg()
    lag = (cfg.drives[0].current_loop_tau_s, cfg.drives[1].current_loop_tau_s)
    arm = ArmSim(load_robot(cfg), substeps=cfg.sim_control.physics_substeps, current_lag_s=lag)
    period_s = cfg.control.period_ns * 1e-9
    out = []
    for _ in range(batches):
        arm.reset((0.3, 1.0), (1.0, -1.0))
        t0 = time.thread_time()
        for _ in range(steps):
            arm.step((0.5, -0.2), period_s)
        out.append((time.thread_time() - t0) * 1e6 / steps)
    return statistics.median(out)


def handle_us(batches: int, steps: int) -> float:
    """Median µs per cycle of Simulator.handle fed two torque RPDOs and a SYNC, no bus."""
    import struct

    import can

    from sim.simulator import Simulator

    class _Null(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="null")
            self._is_shutdown = True

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[None, bool]:
            return None, False

    cfg = _cfg()

    def msg(cob: int, data: bytes = b"") -> can.Message:
        return can.Message(arbitration_id=cob, data=data, is_extended_id=False)

    sim = Simulator(cfg)
    sim.connect(_Null())
    frames = [msg(0x000, b"\x01\x00")]
    for d in cfg.drives:
        frames.append(msg(0x600 + d.node_id, struct.pack("<BHB4s", 0x2F, 0x6060, 0, b"\x0a")))
        frames += [msg(0x300 + d.node_id, struct.pack("<H", cw)) for cw in (0x06, 0x07, 0x0F)]
    for f in frames:
        sim.handle(f)
    sync = msg(cfg.control.sync_cob_id)
    t1, t2 = msg(0x201, struct.pack("<h", 50)), msg(0x202, struct.pack("<h", -30))
    out = []
    for _ in range(batches):
        sim.reset_arm((0.3, 1.0))
        t0 = time.thread_time()
        for _ in range(steps):
            sim.handle(t1)
            sim.handle(t2)
            sim.handle(sync)
        out.append((time.thread_time() - t0) * 1e6 / steps)
    return statistics.median(out)


def _trial(out_path: str | None = None) -> Any:
    from control.coins import CoinOnPath
    from control.loop import Pacing
    from tools.trial.runner import TrialRequest, run_trial

    req = TrialRequest(
        "optimal",
        CoinOnPath(0.3),
        pace=Pacing.LOCKSTEP,
        config=_cfg(),
        twin=True,
        seed=1,
        out_path=out_path,
    )
    import control.loop as loop_mod

    run = loop_mod.ControlLoop._run
    cpu: dict[str, float] = {}

    def cpu_timed(self: Any, rt: list[str]) -> Any:
        t0 = time.thread_time()
        out = run(self, rt)
        cpu["s"] = time.thread_time() - t0
        return out

    loop_mod.ControlLoop._run = cpu_timed  # type: ignore[method-assign]
    try:
        r = run_trial(req)
    finally:
        loop_mod.ControlLoop._run = run  # type: ignore[method-assign]
    assert r.found and r.outcome is not None, r.stop_message
    r.loop_cpu_us = cpu["s"] * 1e6 / r.outcome.cycles  # type: ignore[attr-defined]
    return r


#: (component, "module:Class.method") wrapped by the instrumented trial
WRAPPED: tuple[tuple[str, str], ...] = (
    ("physics (ArmSim.step)", "sim.arm:ArmSim.step"),
    ("sensor substep observer", "sim.sensor:InductiveSensor.observe"),
    ("simulated nodes beyond physics", "sim.simulator:Simulator.handle"),
    ("simulated nodes beyond physics", "sim.simulator:Simulator.handle_data"),
    ("bus: local ports, pump, routing", "sim.local_bus:LocalBus.send"),
    ("bus: local ports, pump, routing", "sim.local_bus:LocalBus._recv_internal"),
    ("bus: local ports, pump, routing", "tools.trial.twin:TwinBus.send"),
    ("bus: local ports, pump, routing", "tools.trial.twin:TwinBus._recv_internal"),
    ("bus: local ports, pump, routing", "sim.bus_server:BusServer.pump"),
    ("guarded bus (own-frame screening)", "drivers.foreign:GuardedBus.send"),
    ("guarded bus (own-frame screening)", "drivers.foreign:GuardedBus.recv"),
    ("controller feedback decoding", "control.feedback:Feedback.collect"),
    ("controller compute (_step)", "control.loop:ControlLoop._step"),
    ("telemetry sink calls", "control.telemetry:NullSink.can_frame"),
    ("telemetry sink calls", "control.telemetry:NullSink.cycle"),
)
REST = "loop rest (pacing, SYNC, phases)"
GC = "GC pauses"


class _Ledger:
    """Exclusive time per component: a stack of the wrapped calls under way."""

    def __init__(self) -> None:
        self.ns: dict[str, int] = {}
        self.stack: list[str] = [REST]
        self.mark = time.perf_counter_ns()

    def switch(self, to: str | None) -> None:
        now = time.perf_counter_ns()
        top = self.stack[-1]
        self.ns[top] = self.ns.get(top, 0) + now - self.mark
        self.mark = now
        if to is None:
            self.stack.pop()
        else:
            self.stack.append(to)


def _wrap(ledger: _Ledger, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    switch = ledger.switch

    def wrapped(*args: Any, **kwargs: Any) -> Any:
        switch(name)
        try:
            return fn(*args, **kwargs)
        finally:
            switch(None)

    return wrapped


@contextmanager
def _instrumented(ledger: _Ledger) -> Iterator[None]:
    import importlib

    saved: list[tuple[type, str, Any]] = []
    for name, where in WRAPPED:
        mod_name, qual = where.split(":")
        cls_name, meth = qual.split(".")
        try:
            cls = getattr(importlib.import_module(mod_name), cls_name)
        except (ImportError, AttributeError):
            continue
        if meth not in cls.__dict__:
            continue
        orig = cls.__dict__[meth]
        saved.append((cls, meth, orig))
        setattr(cls, meth, _wrap(ledger, name, orig))

    def on_gc(phase: str, info: dict[str, int]) -> None:
        ledger.switch(GC if phase == "start" else None)

    gc.callbacks.append(on_gc)
    try:
        yield
    finally:
        gc.callbacks.remove(on_gc)
        for cls, meth, orig in saved:
            setattr(cls, meth, orig)


@contextmanager
def _writer_cpu() -> Iterator[list[float]]:
    """The recorder's writer thread's CPU time [s], one entry per recorder closed."""
    from tools.recording.recorder import McapRecorder

    run = McapRecorder._run
    times: list[float] = []

    def timed(self: Any) -> None:
        t0 = time.thread_time()
        try:
            run(self)
        finally:
            times.append(time.thread_time() - t0)

    McapRecorder._run = timed  # type: ignore[method-assign]
    try:
        yield times
    finally:
        McapRecorder._run = run  # type: ignore[method-assign]


def breakdown_us(trials: int = 3) -> tuple[dict[str, float], float]:
    """Exclusive µs per cycle (wall) per component over ``trials`` instrumented lockstep
    twin trials' loops, and those loops' µs per cycle."""
    import control.loop as loop_mod

    ledger = _Ledger()
    run = loop_mod.ControlLoop._run
    window: dict[str, Any] = {}

    def timed_run(self: Any, rt: list[str]) -> Any:
        ledger.ns.clear()
        ledger.stack[:] = [REST]
        ledger.mark = time.perf_counter_ns()
        out = run(self, rt)
        ledger.switch(REST)  # close the open interval
        window["ns"] = dict(ledger.ns)
        return out

    total_ns: dict[str, int] = {}
    cycles = 0
    loop_mod.ControlLoop._run = timed_run  # type: ignore[method-assign]
    try:
        for _ in range(trials):
            with _instrumented(ledger):  # before the twin is built: it binds Simulator.handle
                r = _trial()
            cycles += r.outcome.cycles
            for k, v in window["ns"].items():
                total_ns[k] = total_ns.get(k, 0) + v
    finally:
        loop_mod.ControlLoop._run = run  # type: ignore[method-assign]
    per = {k: v / 1e3 / cycles for k, v in total_ns.items()}
    return per, sum(per.values())


def child(quick: bool) -> dict[str, Any]:
    """Every figure of one tree, measured in this process (one round). Each figure comes
    with the floor measured right before and after it (``floor_<figure>``): the load of a
    shared machine changes within a round, so each ratio uses its own floor."""
    from floor import physics_floor_us

    n_b, n_s = (9, 100) if quick else (21, 200)
    trials = 3 if quick else 5
    gc.collect()
    out: dict[str, Any] = {}

    def measure(key: str, fn: Callable[[], float]) -> None:
        before = physics_floor_us(9, 100, cpu=True)
        out[key] = fn()
        out[f"floor_{key}"] = 0.5 * (before + physics_floor_us(9, 100, cpu=True))

    measure("floor_us", lambda: physics_floor_us(n_b, n_s, cpu=True))
    measure("physics_us", lambda: physics_us(n_b, n_s))
    measure("handle_us", lambda: handle_us(n_b, n_s))
    _trial()  # warm-up: imports, plan cache
    loops: list[float] = []
    med: list[float] = []
    p99: list[float] = []
    floors: list[float] = []
    walls: list[float] = []
    for _ in range(trials):
        before = physics_floor_us(9, 100, cpu=True)
        r = _trial()
        floors.append(0.5 * (before + physics_floor_us(9, 100, cpu=True)))
        loops.append(r.loop_cpu_us)
        walls.append(r.outcome.wall_s * 1e6 / r.outcome.cycles)
        med.append(r.stats_us["compute_median_us"])
        p99.append(r.stats_us["compute_p99_us"])
    figures = (
        ("loop_us", loops),
        ("loop_wall_us", walls),
        ("compute_median_us", med),
        ("compute_p99_us", p99),
    )
    for key, vals in figures:
        out[key] = statistics.median(vals)
        out[f"ratio_{key}"] = statistics.median(v / f for v, f in zip(vals, floors, strict=True))
    with tempfile.TemporaryDirectory() as tmp, _writer_cpu() as writer_s:
        rec = []
        rec_floors = []
        writer = []
        for i in range(trials):
            before = physics_floor_us(9, 100, cpu=True)
            r = _trial(str(Path(tmp) / f"t{i}.mcap"))
            rec_floors.append(0.5 * (before + physics_floor_us(9, 100, cpu=True)))
            rec.append(r.outcome.wall_s * 1e6 / r.outcome.cycles)  # the writer's share: wall
            writer.append(writer_s.pop() * 1e6 / r.outcome.cycles)
    out["writer_cpu_us"] = statistics.median(writer)
    out["ratio_writer_cpu_us"] = statistics.median(
        v / f for v, f in zip(writer, rec_floors, strict=True)
    )
    out["loop_recording_us"] = statistics.median(rec)
    out["ratio_loop_recording_us"] = statistics.median(
        v / f for v, f in zip(rec, rec_floors, strict=True)
    )
    before = physics_floor_us(9, 100, cpu=True)
    comp, total = breakdown_us()
    out["floor_components"] = 0.5 * (before + physics_floor_us(9, 100, cpu=True))
    out["components_us"] = comp
    out["instrumented_loop_us"] = total
    for key in ("floor_us", "physics_us", "handle_us"):
        out[f"ratio_{key}"] = out[key] / out[f"floor_{key}"]
    out["ratio_handle_beyond_us"] = (out["handle_us"] - out["physics_us"]) / out["floor_handle_us"]
    out["ratio_recorder_us"] = out["ratio_loop_recording_us"] - out["ratio_loop_wall_us"]
    return out


# --------------------------------------------------------------------------- parent side


def _run_child(root: Path, quick: bool) -> dict[str, Any]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(root)]
    if quick:
        cmd.append("--quick")
    env = {**os.environ, "PYTHONPATH": str(root)}
    p = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root, check=False)
    if p.returncode != 0:
        raise SystemExit(f"child for {root} failed:\n{p.stderr[-3000:]}")
    result: dict[str, Any] = json.loads(p.stdout.strip().splitlines()[-1])
    return result


def _rows(rounds: list[dict[str, Any]]) -> list[tuple[str, float, float]]:
    """(figure, median µs, median ratio to its own floor) for one tree."""
    rows: list[tuple[str, float, float]] = []

    def add(name: str, us: Callable[[dict[str, Any]], float], ratio: str) -> None:
        """ratio: the child's own ratio key, "comp:" (the breakdown's wall floor) or
        "share:" (a share of the CPU loop over the round's floor)."""

        def ratio_of(r: dict[str, Any]) -> float:
            if ratio == "comp:":
                return float(us(r) / r["floor_components"])
            if ratio == "share:":
                return float(us(r) / r["floor_us"])
            return float(r[ratio])

        rows.append(
            (
                name,
                statistics.median(us(r) for r in rounds),
                statistics.median(ratio_of(r) for r in rounds),
            )
        )

    add("physics floor (1 RK4 step, 4 x pin.aba)", lambda r: r["floor_us"], "ratio_floor_us")
    add(
        "physics at the default substeps (ArmSim.step)",
        lambda r: r["physics_us"],
        "ratio_physics_us",
    )
    add("Simulator.handle per cycle, no bus", lambda r: r["handle_us"], "ratio_handle_us")
    add(
        "  of which beyond physics",
        lambda r: r["handle_us"] - r["physics_us"],
        "ratio_handle_beyond_us",
    )
    add("controller compute, median", lambda r: r["compute_median_us"], "ratio_compute_median_us")
    add("controller compute, p99", lambda r: r["compute_p99_us"], "ratio_compute_p99_us")
    add("twin trial loop per cycle, CPU (no recording)", lambda r: r["loop_us"], "ratio_loop_us")
    add(
        "twin trial loop per cycle, wall (no recording)",
        lambda r: r["loop_wall_us"],
        "ratio_loop_wall_us",
    )
    add(
        "twin trial loop per cycle, wall, recording MCAP",
        lambda r: r["loop_recording_us"],
        "ratio_loop_recording_us",
    )
    add(
        "  recorder's writer thread, CPU per cycle",
        lambda r: r["writer_cpu_us"],
        "ratio_writer_cpu_us",
    )
    add(
        "  recorder's share (recording - not)",
        lambda r: r["loop_recording_us"] - r["loop_wall_us"],
        "ratio_recorder_us",
    )
    names = list(dict.fromkeys([n for n, _ in WRAPPED] + [GC, REST]))
    for n in names:
        add(f"  [share of the CPU loop] {n}", lambda r, n=n: _share_us(r, n), "share:")
    add(
        "  [instrumented loop, wall] (wrappers included)",
        lambda r: r["instrumented_loop_us"],
        "comp:",
    )
    return rows


def _share_us(r: dict[str, Any], name: str) -> float:
    """The component's share of the instrumented loop, times the uninstrumented loop's CPU
    µs per cycle (the wrappers' own cost spreads over their callers)."""
    return float(r["components_us"].get(name, 0.0) / r["instrumented_loop_us"] * r["loop_us"])


def _headline(rounds: list[dict[str, Any]]) -> str:
    loop_vs_physics = statistics.median(r["ratio_physics_us"] / r["ratio_loop_us"] for r in rounds)
    med = statistics.median(r["ratio_compute_median_us"] for r in rounds)
    p99 = statistics.median(r["ratio_compute_p99_us"] for r in rounds)
    return (
        f"twin loop / physics alone rate {loop_vs_physics:.3f} (target >= 0.4); "
        f"compute median {med:.2f} x floor (<= 1.5), p99 {p99:.2f} x floor (<= 3)"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="smaller counts")
    p.add_argument("--compare", metavar="DIR", help="another checkout to measure against")
    p.add_argument("--rounds", type=int, default=3, help="child processes per tree (3)")
    p.add_argument("--child", metavar="ROOT", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        _setup_child(Path(args.child))
        print(json.dumps(child(args.quick)))
        return 0
    trees = [ROOT] if not args.compare else [Path(args.compare).resolve(), ROOT]
    rounds: dict[Path, list[dict[str, Any]]] = {t: [] for t in trees}
    for _ in range(args.rounds):
        for t in trees:
            rounds[t].append(_run_child(t, args.quick))
    cpu = _cpu_model()
    print(
        f"machine: {cpu}, {os.cpu_count()} CPUs; "
        f"date {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
        f"{args.rounds} rounds per tree, medians"
    )
    rows = {t: _rows(rounds[t]) for t in trees}
    head = "| figure | " + " | ".join(f"{_label(t)} µs | × floor" for t in trees) + " |"
    print(head)
    print("|---|" + "---:|---:|" * len(trees))
    for i, (name, _, _) in enumerate(rows[trees[0]]):
        cells = " | ".join(f"{rows[t][i][1]:.1f} | {rows[t][i][2]:.2f}" for t in trees)
        print(f"| {name} | {cells} |")
    for t in trees:
        print(f"{_label(t)}: {_headline(rounds[t])}")
    return 0


def _label(tree: Path) -> str:
    return "this tree" if tree == ROOT else tree.name


def _cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
    except OSError:
        return "unknown CPU"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


if __name__ == "__main__":
    sys.exit(main())
