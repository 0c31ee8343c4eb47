"""``seeker bench``: every benchmark of the project in one go, one table in BENCHMARKS.md.

The benchmarks (``benchmarks/bench_*.py``) each print their own figures in their own format;
this command calls their measuring functions through one adapter per benchmark, each in a
child process of its own (``python -m tools.cli.bench CHILD``, so that a benchmark's
processes, signal handlers and real-time settings never mix), and collects the figures as
rows of (benchmark, figure, median, unit, ratio, note). Every row's ratio starts with the
figure divided by a reference measured in the same child process, so that figures from
different machines compare (:func:`with_ratios`): a time (a compute figure, a latency, the
wall time per simulated period or per trial, per frame) to the physics floor
(:func:`physics_floor_us`: one RK4 step of four Pinocchio ABA calls, as ``sim.arm.ArmSim``
takes one substep), the lateness of a deadline to the bare timer's, a campaign's rate to one
worker's, a recording's cost to the same run without it, a command's start-up to
python-can's. It then rewrites the ``## All benchmarks``
section at the top of BENCHMARKS.md (the per-benchmark sections below it are left alone)
with the machine (lscpu model name, cores), the date and the table, and prints the table.

``--quick`` uses smaller counts (about two minutes here); the full run stays under ten.
Exit codes: 0 every benchmark ran, 1 one failed (its row says why), 2 bad input.
"""

from __future__ import annotations

import argparse
import importlib
import inspect
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from types import ModuleType

from drivers.budget import frame_bits
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from tools.campaign.executors import start_method
from tools.cli.args.bench import BENCHMARKS, ROOT
from tools.cli.bench_ratios import Row, period_us, physics_floor_us, with_ratios
from tools.cli.outputs import check_output_file

BENCH_DIR = ROOT / "benchmarks"
SECTION_TITLE = "## All benchmarks (`seeker bench`)"
#: wall-clock limit of one benchmark's child process [s]
CHILD_TIMEOUT_S = 420.0


# --------------------------------------------------------------------------- adapters


def _module(name: str) -> ModuleType:
    """Import benchmarks/<name>.py as a top-level module (multiprocessing can find it)."""
    if str(BENCH_DIR) not in sys.path:
        sys.path.insert(0, str(BENCH_DIR))
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    return importlib.import_module(name)


def bench_planner(quick: bool) -> list[Row]:
    m = _module("bench_planner")
    period = period_us()
    med_s, _, err = m.bench_solver(m.Grid(), 2 if quick else 5)
    sample_us, _ = m.bench_sample(10 if quick else 50)
    step_us, start_us = m.bench_streamer(10 if quick else 30)
    ideal_ms, ruckig_ms = m.bench_cost(5 if quick else 20)
    return [
        Row(
            "planner",
            "numeric solver, L = 1 m, A = 1 m/s², default grid",
            med_s * 1e3,
            "ms",
            f"J/J* − 1 = {err:.1e}",
        ),
        Row(
            "planner",
            "Profile.sample per 1 kHz tick",
            sample_us,
            "µs",
            f"{sample_us / period:.4f} of the period",
        ),
        Row(
            "planner",
            "ReturnStreamer.step (Ruckig) per tick",
            step_us,
            "µs",
            f"{step_us / period:.4f} of the period",
        ),
        Row("planner", "ReturnStreamer.start (once per detection)", start_us, "µs"),
        Row(
            "planner",
            "expected_time_s, Ruckig return (r = 15 mm)",
            ruckig_ms,
            "ms",
            f"{ruckig_ms / ideal_ms:.1f} × the ideal return ({ideal_ms:.2f} ms)",
        ),
    ]


def bench_bus(quick: bool) -> list[Row]:
    m = _module("bench_bus")
    k = 5 if quick else 1
    control_fps = 6000.0  # SYNC + 2 torque + 2 motion TPDOs per ms + status every 2nd ms
    slow = m.run("1 kHz", 5000 // k, 1000.0)
    flat = m.run("flat out", 100_000 // k, 0.0)
    lockstep_args: tuple[object, ...] = (20_000 // k,)
    if "arbitration" in inspect.signature(m.run_lockstep).parameters:
        lockstep_args += (True,)  # the bus as `seeker sim` serves it
    rate, med_us, p99_us = m.run_lockstep(*lockstep_args)
    cost_us, server_fps = m.run_server_cost(200_000 // k)
    lossy = "" if slow.lost == flat.lost == 0 else f"lost {slow.lost} + {flat.lost} frames"
    rows = [
        Row(
            "bus",
            "one-way latency at 1 kHz, two stock clients",
            slow.lat_median_us,
            "µs",
            f"p99 {slow.lat_p99_us:.0f} µs = {slow.lat_p99_us / slow.lat_median_us:.1f} × median",
            lossy,
        ),
        Row(
            "bus",
            "throughput flat out, two stock clients",
            flat.frames_per_s,
            "frames/s",
            f"{flat.frames_per_s / control_fps:.1f} × the 1 kHz control traffic",
        ),
        Row(
            "bus",
            "lockstep SYNC round trip, cycle time",
            med_us,
            "µs",
            f"{rate / 1000.0:.2f} × real time (p99 {p99_us:.0f} µs)",
        ),
        Row(
            "bus",
            "server CPU per frame (raw clients)",
            cost_us,
            "µs",
            f"{server_fps / control_fps:.1f} × the control traffic",
        ),
    ]

    # 8-byte frames back to back at the configured bitrate
    flood_hz = SeekerConfig().bus.bitrate / frame_bits(8)
    lr = m.run_load("control + flood at the bitrate", 5000 // k, flood_hz)
    rows.append(
        Row(
            "bus",
            "8 control clients + flood at the bitrate: longest control-frame wait",
            lr.control_wait_us(),
            "µs (bus clock)",
            f"flood held back {lr.flood_held_s:.2f} s, got "
            f"{lr.flood_received / max(lr.outcome.flood_offered, 1):.2f} of its offer, "
            f"lost {lr.flood_sent - lr.flood_received}",
            f"{len(lr.bad)} control frames lost or reordered; server ran up to "
            f"{lr.stats.max_release_late_us:.0f} µs late (host)",
        )
    )
    return rows


def floor_us(physics_rate: float, substeps: int) -> float:
    """The physics floor implied by physics alone's rate [µs per RK4 step]."""
    return period_us() / physics_rate / substeps


def bench_sim(quick: bool) -> list[Row]:
    m = _module("bench_sim")
    n = 1000 if quick else 5000
    period = period_us()
    substeps = m.CFG.sim_control.physics_substeps
    physics = statistics.median(m.bench_physics(substeps, n) for _ in range(3))
    handle = statistics.median(m.bench_handle(n) for _ in range(3))
    proc_rate, proc_to = m.bench_socketcand_process(n)
    emb_rate, emb_to = m.bench_socketcand_embedded(n)
    twin_loop, twin_whole, twin_wall = m.bench_twin_trial(3 if quick else 7)

    def row(figure: str, rate: float, timeouts: int | None = None) -> Row:
        note = "" if not timeouts else f"{timeouts} lockstep timeouts"
        return Row(
            "simulator",
            figure,
            period / rate,
            "µs per 1 ms period",
            f"{rate:.2f} simulated s per wall s",
            note,
        )

    return [
        row(f"physics alone (Pinocchio ABA, RK4 × {substeps})", physics),
        row("simulator, Simulator.handle, no bus", handle),
        row("simulator over socketcand, `seeker sim` in another process", proc_rate, proc_to),
        row("simulator over socketcand, embedded", emb_rate, emb_to),
        Row(
            "simulator",
            "one lockstep trial on the in-process twin (controller + simulator), its loop",
            twin_loop,
            "simulated s per wall s",
            f"{period / twin_loop / floor_us(physics, substeps):.3g} × the physics floor per "
            f"period; goal ≥ 5: {'met' if twin_loop >= 5 else 'not met'}",
            f"whole trial {twin_whole:.2f} (bring-up, shutdown; {twin_wall:.2f} s wall)",
            x=twin_loop / physics,
            ref=f"physics alone's rate ({physics:.2f}; goal ≥ 0.4)",
        ),
    ]


def bench_control(quick: bool) -> list[Row]:
    m = _module("bench_control")
    res = m.bench(1.0 if quick else 10.0)
    bare = res["bare_timer"]
    rows = []
    for pace in ("lockstep", "realtime"):
        e = res[pace]
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(e["stop_reasons"].items()))
        note = f"{e['trials']} trials: {reasons}"
        rows.append(
            Row(
                "controller",
                f"{pace}: compute per cycle",
                e["compute_median_us"],
                "µs",
                f"p99 {e['compute_p99_us']:.0f} µs; "
                f"{e['compute_median_us'] / period_us():.2f} of the period",
                note,
            )
        )
        if pace == "lockstep":
            rows.append(
                Row(
                    "controller",
                    "lockstep: simulated s per wall s",
                    e["simulated_s_per_wall_s"],
                    "×",
                    "",
                    note,
                )
            )
        else:
            rows.append(
                Row(
                    "controller",
                    "realtime: lateness of the SYNC deadline",
                    e["lateness_p50_us"],
                    "µs",
                    f"p99 {e['lateness_p99_us']:.0f} µs, p99.9 {e['lateness_p999_us']:.0f} µs, "
                    f"max {e['lateness_max_us']:.0f} µs; missed {e['missed_cycles']}/"
                    f"{e['cycles']} cycles; p99 = "
                    f"{e['lateness_p99_us'] / max(bare['lateness_p99_us'], 1e-3):.2f} × "
                    "the bare timer's",
                    note,
                    x=e["lateness_p50_us"] / max(bare["lateness_p50_us"], 1e-3),
                    ref=f"the bare timer's p50 ({bare['lateness_p50_us']:.3g} µs)",
                )
            )
    rows.append(
        Row(
            "controller",
            "bare 1 kHz timer loop, no work (this machine's floor)",
            bare["lateness_p50_us"],
            "µs",
            f"p99 {bare['lateness_p99_us']:.0f} µs, p99.9 {bare['lateness_p999_us']:.0f} µs, "
            f"max {bare['lateness_max_us']:.0f} µs; missed {bare['missed_cycles']}/"
            f"{bare['cycles']} cycles",
            "same cycles as the realtime trials, same run",
        )
    )
    return rows


def bench_log(quick: bool) -> list[Row]:
    m = _module("bench_log")
    rows = []
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        null = m.per_call_us(m.NullSink(), 2000 if quick else 5000, 10 if quick else 30)
        rec = m._recorder(str(tmp / "calls.mcap"), "thread")
        recd = m.per_call_us(rec, 2000 if quick else 5000, 10 if quick else 30)
        rec.close()
        for call in ("can_frame", "cycle"):
            rows.append(
                Row(
                    "logging",
                    f"recorder {call} call (thread writer)",
                    recd[call],
                    "µs",
                    f"{recd[call] / max(null[call], 1e-9):.0f} × NullSink",
                )
            )
        seconds = 1.0 if quick else 3.0
        bare = m.synthetic_loop(m.NullSink(), seconds)
        rec = m._recorder(str(tmp / "loop.mcap"), "thread")
        logged = m.synthetic_loop(rec, seconds)
        stats = rec.close()
        rows.append(
            Row(
                "logging",
                "synthetic 1 kHz loop with recording: compute",
                logged["compute_p50_us"],
                "µs",
                "",
                f"lateness p99 {logged['late_p99_us']:.0f} µs vs {bare['late_p99_us']:.0f} µs",
                x=logged["compute_p50_us"] / bare["compute_p50_us"],
                ref=f"the same loop without recording ({bare['compute_p50_us']:.0f} µs)",
            )
        )
        rows.append(
            Row(
                "logging",
                "MCAP bytes per simulated second (synthetic loop)",
                stats.bytes / seconds / 1024,
                "KiB/s",
                "",
                f"dropped {stats.dropped}",
            )
        )
        targets = 2 if quick else 4  # 6 or 12 trials: the workers start once
        one, one_steady = m.campaign_rates(tmp, 1, targets)
        method = start_method()  # how the 2-worker campaign's workers start (fork: warm)
        two, two_steady = m.campaign_rates(tmp, 2, targets)
        rows.append(
            Row(
                "campaign",
                "trials per minute, 1 worker (twin)",
                one,
                "trials/min",
                "",
                f"{one_steady:.0f} once running",
                x=1.0,
                ref="itself (the reference of the campaign rows)",
            )
        )
        rows.append(
            Row(
                "campaign",
                "trials per minute, 2 workers (twin)",
                two,
                "trials/min",
                f"goal ≥ 1.8 × 1 worker: {'met' if two >= 1.8 * one else 'not met'}",
                f"{two_steady:.0f} once the workers are up; workers {method}ed",
                x=two / one,
                ref=f"1 worker ({one:.0f} trials/min, start-up included)",
            )
        )
        rows.extend(_live_rows(m, tmp, 1 if quick else 2))
    return rows


def _live_rows(m: ModuleType, tmp: Path, repeats: int) -> list[Row]:
    """Realtime trials recording to MCAP without and with --live (a subscribed viewer)."""
    runs = m.live_trials(tmp, repeats)

    def med(label: str, key: str) -> float:
        return float(statistics.median(r[key] for r in runs[label]))

    rows = []
    for key, what in (("compute_median_us", "compute median"), ("lateness_p99_us", "lateness p99")):
        without, with_live = med("without --live", key), med("with --live", key)
        rows.append(
            Row(
                "logging",
                f"realtime trial with --live (viewer subscribed): {what}",
                with_live,
                "µs",
                "",
                f"{repeats} trial(s) each, interleaved",
                x=with_live / max(without, 1e-3),
                ref=f"without --live ({without:.0f} µs)",
            )
        )
    return rows


def bench_cli(quick: bool) -> list[Row]:
    m = _module("bench_cli")
    ref, *ours = m.measure(5 if quick else 15)
    rows = [Row("cli", ref.label, ref.median_s, "s", "", f"{ref.median_rss_mib:.0f} MiB")]
    for r in ours:
        goal = f"goal ≤ {m.GOAL_RATIO} × python-can's"
        rows.append(
            Row(
                "cli",
                r.label,
                r.median_s,
                "s",
                goal,
                f"{r.median_rss_mib:.0f} MiB",
                x=r.median_s / ref.median_s,
                ref=f"python-can's start-up ({ref.median_s:.2f} s)",
            )
        )
    return rows


#: one adapter per benchmark, by the names of tools.cli.args.bench.BENCHMARKS
ADAPTERS: dict[str, Callable[[bool], list[Row]]] = dict(
    zip(
        BENCHMARKS,
        (bench_planner, bench_bus, bench_sim, bench_control, bench_log, bench_cli),
        strict=True,
    )
)


# --------------------------------------------------------------------------- the command


def machine() -> str:
    """lscpu's model name and the number of CPUs, e.g. "Intel Xeon ... (2 CPUs)"."""
    model = ""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except OSError:
        pass
    return f"{model or 'unknown CPU'} ({os.cpu_count()} CPUs)"


def _run_child(name: str, quick: bool) -> tuple[list[Row], str]:
    """Run one adapter in a child process; (rows, error text or "")."""
    cmd = [sys.executable, "-m", "tools.cli.bench", name] + (["--quick"] if quick else [])
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    try:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, cwd=ROOT, env=env, timeout=CHILD_TIMEOUT_S
        )
    except subprocess.TimeoutExpired:
        return [], f"did not finish within {CHILD_TIMEOUT_S:.0f} s"
    for line in reversed(proc.stdout.splitlines()):
        if line.startswith("ROWS "):
            return [Row(**r) for r in json.loads(line[5:])], ""
    tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
    return [], f"exit {proc.returncode}: {tail}"


def _fmt(x: float) -> str:
    if x != x:
        return "–"
    if abs(x) >= 1000:
        return f"{x:,.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    return f"{x:.3g}"


def table(rows: list[Row]) -> str:
    lines = ["| benchmark | figure | median | unit | ratio | note |", "|---|---|---:|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r.bench} | {r.figure} | {_fmt(r.median)} | {r.unit} | {r.ratio} | {r.note} |"
        )
    return "\n".join(lines)


def section(rows: list[Row], quick: bool, took_s: float, load: tuple[float, float]) -> str:
    date = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    cmd = "seeker bench --quick" if quick else "seeker bench"
    return "\n".join(
        [
            SECTION_TITLE,
            "",
            f"Machine: {machine()}. Date: {date}. Command: `{cmd}` ({took_s:.0f} s; 1-minute "
            f"load average {load[0]:.1f} before, {load[1]:.1f} after). Every figure below was "
            "measured in this run; the sections after this one are written by the individual "
            "benchmarks and carry their own dates.",
            "",
            table(rows),
            "",
        ]
    )


def rewrite(path: Path, text: str) -> None:
    """Replace the 'All benchmarks' section of ``path`` (or put it first) with ``text``."""
    old = path.read_text(encoding="utf-8") if path.exists() else "# Benchmarks\n"
    head, sep, rest = old.partition(SECTION_TITLE)
    if sep:
        nxt = rest.find("\n## ")
        tail = rest[nxt + 1 :] if nxt >= 0 else ""
        new = head + text + ("\n" + tail if tail else "")
    else:
        lines = old.splitlines(keepends=True)
        at = next((i for i, ln in enumerate(lines) if ln.startswith("## ")), len(lines))
        new = "".join(lines[:at]).rstrip("\n") + "\n\n" + text + "\n" + "".join(lines[at:])
    path.write_text(new, encoding="utf-8")


def run(args: argparse.Namespace) -> int:
    out = Path(check_output_file("--out", args.out, (".md",)))
    names = list(ADAPTERS)
    if args.only:
        names = [n.strip() for n in args.only.split(",") if n.strip()]
        unknown = [n for n in names if n not in ADAPTERS]
        if unknown or not names:
            raise ConfigError(
                "--only", args.only, f"comma-separated names from {', '.join(ADAPTERS)}"
            )
    load0 = os.getloadavg()[0]
    t0 = time.monotonic()
    rows: list[Row] = []
    failed = 0
    for name in names:
        print(f"seeker bench: {name} ...", file=sys.stderr, flush=True)
        t1 = time.monotonic()
        got, error = _run_child(name, args.quick)
        if error:
            failed += 1
            rows.append(Row(name, "(benchmark failed)", float("nan"), "", "", error))
            print(f"seeker bench: {name} failed: {error}", file=sys.stderr, flush=True)
        rows.extend(got)
        print(f"seeker bench: {name} took {time.monotonic() - t1:.0f} s", file=sys.stderr)
    text = section(rows, args.quick, time.monotonic() - t0, (load0, os.getloadavg()[0]))
    rewrite(out, text)
    print(text)
    print(f"wrote {out}")
    return 1 if failed else 0


def _child_main(argv: list[str]) -> int:
    """Child process: run one adapter and print its rows as one JSON line."""
    name = argv[0]
    quick = "--quick" in argv[1:]
    sys.stdout.flush()
    before = physics_floor_us()
    rows = ADAPTERS[name](quick)
    after = physics_floor_us()
    floor = (before + after) / 2
    head = Row(
        name,
        "reference: the physics floor (one RK4 step = four Pinocchio ABA calls)",
        floor,
        "µs",
        "",
        f"mean of {before:.1f} before and {after:.1f} after this benchmark",
        x=1.0,
        ref="itself (every time below is divided by it)",
    )
    rows = with_ratios([head, *rows], floor)
    print("ROWS " + json.dumps([asdict(r) for r in rows]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
