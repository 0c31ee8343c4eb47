"""Realtime trials over the wire beside a busy core (issue 27), and the simulator's answer
to a SYNC over the wire.

    .venv/bin/python benchmarks/bench_realtime_wire.py                # 20 trials × 2 × 2 (~8 min)
    .venv/bin/python benchmarks/bench_realtime_wire.py --trials 5 --rounds 1 --sync 1000

One ``seeker sim --port P`` process and, one after the other, ``seeker trial --port P
--pace realtime --coin X --json --out F.mcap`` processes with the coins spread over the
search interval (midpoints of ``--trials`` equal cells), while another process keeps one
core busy (``python -c 'while True: pass'``, started before the simulator, stopped after
the last trial). Two variants, interleaved, ``--rounds`` times each:

- ``normal``: the default configuration (``[control] rt_priority = 0``, no SCHED_FIFO
  anywhere);
- ``rt_priority``: ``[control] rt_priority = 50`` for the trial and ``[sim_control]
  rt_priority = 50`` for ``seeker sim`` (its bus-dispatch and ticker threads): what each
  process obtained is printed (the trial's ``rt_features``, the simulator's ready line);
  where the OS refuses it the variant runs at normal priority and says so.

Per round and variant: trials completed (exit 0), their stop reasons, the worst lateness of
a SYNC deadline (``lateness_max_us`` of the trial's JSON) and the deadline misses, and the
longest gap between two TPDOs of one drive (0x181/0x182 received, from each trial's MCAP,
in bus time: 1 ms when none is missing; the feedback watchdog stops a trial at 5).

The SYNC answer: a python-can socketcand client (no controller) brings both drives to
operation enabled, then sends the two torque RPDOs and a SYNC on absolute 1 ms deadlines
(sleep, then spin, as the controller paces) and times SYNC sent -> both motion TPDOs
received, ``--sync`` cycles per variant, beside the burner. The answer's p99 is also given
as a ratio to the period (the bound: the controller collects feedback until 0.7 of it) and
to the physics floor measured in the same run (tools.cli.bench_ratios.physics_floor_us:
one RK4 step of four Pinocchio ABA calls; the simulator takes four per SYNC), so that
machines compare.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import can  # noqa: E402
import numpy as np  # noqa: E402

import drivers.realtime as rt  # noqa: E402
from control.pacing import wait_for_deadline  # noqa: E402
from drivers.config import SeekerConfig  # noqa: E402
from tools.cli.bench_ratios import physics_floor_us  # noqa: E402
from tools.recording.mcap_read import read_mcap  # noqa: E402
from tools.trial.runner import free_port, wait_for_line  # noqa: E402

CFG = SeekerConfig()
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
SEEKER = (sys.executable, "-m", "tools.cli")
VARIANTS: dict[str, str] = {
    "normal": "",
    "rt_priority": "[control]\nrt_priority = 50\n\n[sim_control]\nrt_priority = 50\n",
}
MOTION = (0x181, 0x182)


@dataclass
class Round:
    """One round of one variant: every trial's result and what the simulator obtained."""

    variant: str
    sim_realtime: str = ""
    trials: list[dict[str, Any]] = field(default_factory=list)

    @property
    def completed(self) -> int:
        return sum(t["exit"] == 0 for t in self.trials)

    def worst(self, key: str) -> float:
        vals = [t[key] for t in self.trials if isinstance(t.get(key), int | float)]
        return max(vals) if vals else float("nan")


def burner() -> subprocess.Popen[bytes]:
    """Another process keeping one core busy."""
    return subprocess.Popen([sys.executable, "-c", "while True: pass"])


def stop(proc: subprocess.Popen[Any]) -> None:
    """SIGINT, then SIGKILL; this process only."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def start_sim(port: int, config: str | None) -> tuple[subprocess.Popen[str], str]:
    """``seeker sim --port port`` and the realtime part of its ready line."""
    cmd = [*SEEKER, "sim", "--port", str(port)] + (["--config", config] if config else [])
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=ENV, cwd=ROOT)
    line = wait_for_line(proc, ("listening on",), 90.0)
    if line is None:
        stop(proc)
        raise RuntimeError("seeker sim did not start")
    rt = line.split("realtime: ", 1)[1].rsplit("; Ctrl-C", 1)[0] if "realtime: " in line else ""
    return proc, rt


def tpdo_gap_ms(path: Path) -> float:
    """The longest gap between two motion TPDOs of one drive in the recording [ms, bus time]."""
    last: dict[int, int] = {}
    worst = 0
    for m in read_mcap(path, recover=True).topic("/can/raw"):
        d = m.data
        if d.get("direction") == "rx" and d["id"] in MOTION:
            t = d["timestamp"]["sec"] * 1_000_000_000 + d["timestamp"]["nsec"]
            if d["id"] in last:
                worst = max(worst, t - last[d["id"]])
            last[d["id"]] = t
    return worst / 1e6


def run_trial(port: int, coin: float, config: str | None, out: Path) -> dict[str, Any]:
    cmd = [*SEEKER, "trial", "--port", str(port), "--pace", "realtime", "--coin", f"{coin:.4f}"]
    cmd += ["--json", "--out", str(out)] + (["--config", config] if config else [])
    proc = subprocess.run(cmd, capture_output=True, text=True, env=ENV, cwd=ROOT, timeout=120)
    try:
        res: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        res = {"stop_reason": f"no JSON: {proc.stderr.strip()[-200:]}"}
    res["exit"] = proc.returncode
    res["tpdo_gap_ms"] = tpdo_gap_ms(out) if out.exists() else float("nan")
    return res


def run_round(variant: str, n: int, tmp: Path) -> Round:
    """n realtime trials against one `seeker sim`, beside a burner."""
    config = None
    if VARIANTS[variant]:
        f = tmp / f"{variant}.toml"
        f.write_text(VARIANTS[variant])
        config = str(f)
    rnd = Round(variant)
    burn = burner()
    try:
        port = free_port()
        sim, rnd.sim_realtime = start_sim(port, config)
        try:
            length = CFG.path.search_length_m
            for i in range(n):
                coin = length * (i + 0.5) / n
                rnd.trials.append(run_trial(port, coin, config, tmp / f"{variant}_{i}.mcap"))
        finally:
            stop(sim)
    finally:
        burn.kill()
        burn.wait()
    return rnd


# --------------------------------------------------------------------------- SYNC answer


def _msg(cob: int, data: bytes = b"") -> can.Message:
    return can.Message(arbitration_id=cob, data=data, is_extended_id=False)


def _enable(bus: can.BusABC) -> None:
    bus.send(_msg(0x000, b"\x01\x00"))
    for d in CFG.drives:
        bus.send(_msg(0x600 + d.node_id, struct.pack("<BHB4s", 0x2F, 0x6060, 0, b"\x0a")))
        for cw in (0x06, 0x07, 0x0F):
            bus.send(_msg(0x200 + d.node_id, struct.pack("<h", 0)))
            bus.send(_msg(0x300 + d.node_id, struct.pack("<H", cw)))
            bus.send(_msg(CFG.control.sync_cob_id))
            time.sleep(0.01)
    time.sleep(0.2)
    while bus.recv(0.0) is not None:
        pass


def sync_answer(port: int, cycles: int) -> dict[str, float]:
    """SYNC sent -> both motion TPDOs received [µs], on absolute 1 ms deadlines, and the
    lateness of those deadlines."""
    bus = can.Bus(interface="socketcand", channel="vcan0", host="127.0.0.1", port=port,
                  tcp_tune=True)  # fmt: skip
    period = CFG.control.period_ns
    answer = np.zeros(cycles)
    late = np.zeros(cycles)
    lost = 0
    try:
        _enable(bus)
        t1, t2 = _msg(0x201, struct.pack("<h", 0)), _msg(0x202, struct.pack("<h", 0))
        sync = _msg(CFG.control.sync_cob_id)
        deadline = time.monotonic_ns() + period
        for k in range(cycles):
            deadline, late_ns, _ = wait_for_deadline(deadline, CFG.control.spin_ns, period)
            late[k] = late_ns / 1e3
            bus.send(t1)
            bus.send(t2)
            t0 = time.monotonic_ns()
            bus.send(sync)
            seen: set[int] = set()
            end = deadline + int(0.9 * period)
            while len(seen) < 2:
                m = bus.recv(max(0.0, (end - time.monotonic_ns()) / 1e9))
                if m is None:
                    break
                if m.arbitration_id in MOTION:
                    seen.add(m.arbitration_id)
            answer[k] = (time.monotonic_ns() - t0) / 1e3 if len(seen) == 2 else np.nan
            lost += len(seen) < 2
            deadline += period
    finally:
        bus.shutdown()
    ok = answer[~np.isnan(answer)]
    return {
        "answer_p50_us": float(np.median(ok)) if len(ok) else float("nan"),
        "answer_p99_us": float(np.percentile(ok, 99)) if len(ok) else float("nan"),
        "answer_max_us": float(ok.max()) if len(ok) else float("nan"),
        "late_cycles": float(lost),
        "client_late_p99_us": float(np.percentile(late, 99)),
        "cycles": float(cycles),
    }


def sync_round(variant: str, cycles: int, tmp: Path) -> dict[str, Any]:
    config = None
    if VARIANTS[variant]:
        f = tmp / f"sync_{variant}.toml"
        f.write_text(VARIANTS[variant].split("\n\n", 1)[1])  # the simulator's table only
        config = str(f)
    burn = burner()
    old = rt.get_policy(0)
    client = ""
    try:
        port = free_port()
        sim, sim_rt = start_sim(port, config)  # started first: it must not inherit FIFO
        try:
            if config is not None:  # the client asks for what the controller would
                client = rt.set_fifo(0, 50) or "SCHED_FIFO 50"
            res: dict[str, Any] = sync_answer(port, cycles)
        finally:
            rt.restore_policy(0, old)
            stop(sim)
    finally:
        burn.kill()
        burn.wait()
    res["floor_us"] = physics_floor_us()
    res["sim_realtime"] = sim_rt
    res["client"] = client or "normal scheduling"
    return res


# --------------------------------------------------------------------------- report


def trial_table(rounds: list[Round]) -> str:
    lines = [
        "| round | variant | simulator obtained | controller obtained | completed | stops "
        "| worst lateness [µs] | misses (worst trial) | longest TPDO gap [ms] |",
        "|---|---|---|---|---:|---|---:|---:|---:|",
    ]
    for i, r in enumerate(rounds):
        reasons: dict[str, int] = {}
        for t in r.trials:
            reasons[str(t.get("stop_reason"))] = reasons.get(str(t.get("stop_reason")), 0) + 1
        feats = {", ".join(t.get("rt_features", [])) for t in r.trials}
        lines.append(
            f"| {i // len(VARIANTS) + 1} | {r.variant} | {r.sim_realtime} | "
            f"{' / '.join(sorted(feats))} | {r.completed} of {len(r.trials)} | "
            f"{', '.join(f'{k} {v}' for k, v in sorted(reasons.items()))} | "
            f"{r.worst('lateness_max_us'):.0f} | {r.worst('deadline_misses'):.0f} | "
            f"{r.worst('tpdo_gap_ms'):.0f} |"
        )
    return "\n".join(lines)


def sync_table(results: dict[str, dict[str, Any]]) -> str:
    lines = [
        "| variant | simulator obtained | client | SYNC → both TPDOs p50 [µs] | p99 [µs] "
        "| max [µs] | p99 / period | p99 / physics floor | unanswered within 0.9 ms |",
        "|---|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    period_us = CFG.control.period_ns / 1e3
    for v, r in results.items():
        floor = r["floor_us"]
        lines.append(
            f"| {v} | {r['sim_realtime']} | {r['client']} | {r['answer_p50_us']:.0f} "
            f"| {r['answer_p99_us']:.0f} "
            f"| {r['answer_max_us']:.0f} | {r['answer_p99_us'] / period_us:.2f} | "
            f"{r['answer_p99_us'] / floor:.1f} (floor {floor:.1f} µs) | "
            f"{r['late_cycles']:.0f} of {r['cycles']:.0f} |"
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=20, help="trials per round and variant")
    ap.add_argument("--rounds", type=int, default=2, help="rounds (each variant once per round)")
    ap.add_argument("--sync", type=int, default=5000, help="SYNC-answer cycles per variant")
    ap.add_argument("--json", type=Path, help="also write the raw results here")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    rounds: list[Round] = []
    sync: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.sync:
            for v in VARIANTS:
                sync[v] = sync_round(v, args.sync, tmp)
        for _ in range(args.rounds):
            for v in VARIANTS:
                rounds.append(run_round(v, args.trials, tmp))
                print(trial_table(rounds[-1:]).splitlines()[-1], file=sys.stderr, flush=True)
    print(f"machine: {os.cpu_count()} CPUs; load {load0:.1f} before, "
          f"{os.getloadavg()[0]:.1f} after; {time.monotonic() - t0:.0f} s")  # fmt: skip
    if sync:
        print(sync_table(sync))
        print()
    print(trial_table(rounds))
    if args.json:
        raw = {"sync": sync, "rounds": [r.__dict__ for r in rounds]}
        args.json.write_text(json.dumps(raw, indent=1, default=str))
    return 0 if all(r.completed == len(r.trials) for r in rounds) else 1


if __name__ == "__main__":
    sys.exit(main())
