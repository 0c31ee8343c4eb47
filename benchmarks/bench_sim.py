"""Simulator benchmark: simulated seconds per wall-clock second.

    .venv/bin/python benchmarks/bench_sim.py            # full run (~1 min)
    .venv/bin/python benchmarks/bench_sim.py --quick    # smaller counts

Rows:

- physics alone: ``sim.arm.ArmSim.step`` (Pinocchio ABA, RK4) for 1 ms periods at 1, 4 (the
  default) and 8 substeps, friction and current-loop lag on;
- the whole simulator without a bus: ``Simulator.handle`` fed SYNC + two torque RPDOs per
  cycle (drives enabled, TPDOs encoded into a capturing bus);
- the whole simulator answering SYNCs over the socketcand bus, lock-step: a python-can
  socketcand client sends the two torque RPDOs and a SYNC, then waits for both drives'
  motion TPDOs of that SYNC before the next cycle. ``seeker sim`` runs in another process
  (its own interpreter), and, for comparison, embedded in the benchmark's process;
- one whole lockstep trial on the in-process twin (tools/trial/twin.py: bring-up, search, return,
  shutdown, the controller and the simulator in one thread): simulated seconds per wall
  second of its control loop, and of the whole trial (bring-up and shutdown included), as a
  campaign runs it (no mlockall); ``--profile`` prints where a twin trial's time goes.
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import can  # noqa: E402

from control.coins import CoinOnPath  # noqa: E402
from drivers.config import SeekerConfig  # noqa: E402
from drivers.robot import load_robot  # noqa: E402
from sim.arm import ArmSim  # noqa: E402
from sim.embedded import run_embedded  # noqa: E402
from sim.simulator import Simulator  # noqa: E402

CFG = SeekerConfig()
PERIOD_S = CFG.control.period_ns * 1e-9


class _NullBus(can.BusABC):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(channel="null", **kwargs)
        self._is_shutdown = True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return None, False


def bench_physics(substeps: int, periods: int) -> float:
    robot = load_robot(CFG)
    lag = (CFG.drives[0].current_loop_tau_s, CFG.drives[1].current_loop_tau_s)
    arm = ArmSim(robot, substeps=substeps, current_lag_s=lag)
    arm.reset((0.3, 1.0), (1.0, -1.0))
    tau = (0.5, -0.2)
    t0 = time.perf_counter()
    for _ in range(periods):
        arm.step(tau, PERIOD_S)
    return periods * PERIOD_S / (time.perf_counter() - t0)


def _msg(cob: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False)


def _enable_frames() -> list[can.Message]:
    frames = [_msg(0x000, b"\x01\x00")]
    for d in CFG.drives:
        # mode 10 by expedited SDO download, then shutdown / switch on / enable by RPDO
        frames.append(_msg(0x600 + d.node_id, struct.pack("<BHB4s", 0x2F, 0x6060, 0, b"\x0a")))
        for cw in (0x06, 0x07, 0x0F):
            frames.append(_msg(0x300 + d.node_id, struct.pack("<H", cw)))
    return frames


def bench_handle(periods: int) -> float:
    sim = Simulator(CFG)
    sim.connect(_NullBus())
    for f in _enable_frames():
        sim.handle(f)
    sync = _msg(CFG.control.sync_cob_id)
    t1 = _msg(0x201, struct.pack("<h", 50))
    t2 = _msg(0x202, struct.pack("<h", -30))
    t0 = time.perf_counter()
    for _ in range(periods):
        sim.handle(t1)
        sim.handle(t2)
        sim.handle(sync)
    return periods * PERIOD_S / (time.perf_counter() - t0)


def _lockstep(port: int, periods: int) -> tuple[float, int]:
    """Lock-step cycles over socketcand; returns (sim s per wall s, cycles that timed out)."""
    bus = can.Bus(
        interface="socketcand", channel="vcan0", host="127.0.0.1", port=port, tcp_tune=True
    )
    try:
        for f in _enable_frames():
            bus.send(f)
        time.sleep(0.2)
        while bus.recv(0.0) is not None:
            pass
        sync = _msg(CFG.control.sync_cob_id)
        t1 = _msg(0x201, struct.pack("<h", 50))
        t2 = _msg(0x202, struct.pack("<h", -30))
        motion = {0x181, 0x182}
        timeouts = 0
        t0 = time.perf_counter()
        for _ in range(periods):
            bus.send(t1)
            bus.send(t2)
            bus.send(sync)
            seen: set[int] = set()
            while seen != motion:
                m = bus.recv(1.0)
                if m is None:
                    timeouts += 1
                    break
                if m.arbitration_id in motion:
                    seen.add(m.arbitration_id)
        elapsed = time.perf_counter() - t0
        return periods * PERIOD_S / elapsed, timeouts
    finally:
        bus.shutdown()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def bench_socketcand_process(periods: int) -> tuple[float, int]:
    port = _free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools.cli", "sim", "--port", str(port)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        text=True,
    )
    try:
        assert proc.stdout is not None
        proc.stdout.readline()
        return _lockstep(port, periods)
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def bench_socketcand_embedded(periods: int) -> tuple[float, int]:
    with run_embedded(CFG, "127.0.0.1", 0) as emb:
        return _lockstep(emb.port, periods)


def _twin_request(seed: int) -> Any:
    from dataclasses import replace

    from control.loop import Pacing
    from tools.trial.runner import TrialRequest

    cfg = replace(CFG, control=replace(CFG.control, lock_memory=False))  # as campaigns do
    return TrialRequest(
        "optimal", CoinOnPath(0.3), pace=Pacing.LOCKSTEP, config=cfg, twin=True, seed=seed
    )


def bench_twin_trial(repeats: int) -> tuple[float, float, float]:
    """Medians over ``repeats`` lockstep trials on the twin (after one warm-up trial): loop
    simulated s per wall s, whole-trial simulated s per wall s, whole-trial wall [s]."""
    import statistics

    from tools.trial.runner import run_trial

    run_trial(_twin_request(0))  # imports, caches
    loop, whole, walls = [], [], []
    for i in range(repeats):
        t0 = time.perf_counter()
        r = run_trial(_twin_request(i))
        wall = time.perf_counter() - t0
        assert r.found and r.outcome is not None, r.stop_message
        loop.append(r.outcome.simulated_per_wall)
        whole.append(r.cycles * PERIOD_S / wall)
        walls.append(wall)
    return statistics.median(loop), statistics.median(whole), statistics.median(walls)


def profile_twin_trial(top: int = 30) -> None:
    """cProfile of one twin trial (after a warm-up), by cumulative time."""
    import cProfile
    import pstats

    from tools.trial.runner import run_trial

    run_trial(_twin_request(0))
    prof = cProfile.Profile()
    prof.enable()
    run_trial(_twin_request(1))
    prof.disable()
    pstats.Stats(prof).sort_stats("cumulative").print_stats(top)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="smaller counts")
    p.add_argument("--profile", action="store_true", help="profile one twin trial and stop")
    args = p.parse_args()
    if args.profile:
        profile_twin_trial()
        return 0
    n = 1000 if args.quick else 5000
    print(
        f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, "
        f"Python {platform.python_version()}; "
        f"date {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}"
    )
    print("| run | simulated s | sim s / wall s | µs per 1 ms period | lock-step timeouts |")
    print("|---|---:|---:|---:|---:|")
    rows: list[tuple[str, float, int | None]] = []
    for sub in (1, CFG.sim_control.physics_substeps, 8):
        rows.append((f"physics alone, {sub} RK4 substeps", bench_physics(sub, n), None))
    rows.append(("simulator, Simulator.handle, no bus", bench_handle(n), None))
    rate, to = bench_socketcand_process(n)
    rows.append(("simulator over socketcand, `seeker sim` in another process", rate, to))
    rate, to = bench_socketcand_embedded(n)
    rows.append(("simulator over socketcand, embedded in the client's process", rate, to))
    for name, rate, timeouts in rows:
        us = PERIOD_S / rate * 1e6
        to_text = "" if timeouts is None else str(timeouts)
        print(f"| {name} | {n * PERIOD_S:.1f} | {rate:.2f} | {us:.0f} | {to_text} |")
    loop, whole, wall = bench_twin_trial(3 if args.quick else 7)
    print(
        f"lockstep trial on the in-process twin: loop {loop:.2f} simulated s per wall s, "
        f"whole trial {whole:.2f} (median wall {wall:.2f} s, bring-up and shutdown included)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
