"""Benchmarks of the trial logger and of campaigns.

Run from the repository root::

    .venv/bin/python benchmarks/bench_log.py                 # recorder figures only (~20 s)
    .venv/bin/python benchmarks/bench_log.py --real          # + real trials: overhead in the
                                                             #   controller, bytes/s, trials/min

Figures:

1. recorder cost per TelemetrySink call [µs] (median of batches, writer running), for
   ``can_frame`` and ``cycle``, for both writers (thread, process) against ``NullSink``;
2. a synthetic 1 kHz loop (absolute 1 ms deadlines on the wall clock, ~150 µs of numpy work
   per cycle, the controller's telemetry per cycle: 5-7 CAN frames + one cycle record)
   without recording and with each writer, interleaved rounds: compute time per cycle and
   lateness (p50 / p99 / max);
3. MCAP bytes per simulated second (synthetic loop; with --real: real lockstep trials);
4. with --real: controller compute time and deadline misses of realtime trials with and
   without ``--out``, and campaign trials per minute with 1 and 2 workers.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from control.coins import CoinOnPath  # noqa: E402
from control.telemetry import CycleRecord, NullSink, TelemetrySink  # noqa: E402
from drivers.config import SeekerConfig  # noqa: E402
from tools.foxglove.arm_frames import ArmFrames  # noqa: E402
from tools.recording.recorder import open_recorder  # noqa: E402

CFG = SeekerConfig()
META: dict[str, Any] = {
    "policy": "optimal",
    "coin_s_m": 0.25,
    "coin_xy_m": [-0.25, 0.45],
    "path_points_m": [[-0.5, 0.45], [0.5, 0.45]],
    "sensing_radius_m": 0.015,
}


#: the one writer (a thread); the shared-memory ring writer measured no better and was dropped
WRITERS = ("thread",)


def _recorder(path: str, writer: str = "thread", live: Any = None) -> Any:
    return open_recorder(path, CFG, META, frames=ArmFrames.from_config(CFG), live=live)


def _drain(sink: TelemetrySink) -> None:
    """Wait until the recorder's writer thread has caught up."""
    queue = getattr(sink, "_queue", None)
    while queue:
        time.sleep(0.01)


def per_call_us(sink: TelemetrySink, n: int = 5_000, batches: int = 30) -> dict[str, float]:
    data = bytes(8)
    res: dict[str, list[float]] = {"can_frame": [], "cycle": []}
    q = (0.1, 0.2)
    # the records are built by the loop as part of its compute: time the sink call alone
    records = [CycleRecord(k, *q, *q, *q, *q, *q, *q, *q, *q, 0.1, "search") for k in range(n)]
    for _ in range(batches):
        t0 = time.perf_counter_ns()
        for k in range(n):
            sink.can_frame(k, 0x181, data, True)
        t1 = time.perf_counter_ns()
        for rec in records:
            sink.cycle(rec)
        t2 = time.perf_counter_ns()
        res["can_frame"].append((t1 - t0) / n / 1000)
        res["cycle"].append((t2 - t1) / n / 1000)
        _drain(sink)  # let the writer drain so the queue never fills
    return {k: statistics.median(v) for k, v in res.items()}


def synthetic_loop(sink: TelemetrySink, seconds: float) -> dict[str, float]:
    """A 1 kHz loop on absolute deadlines doing ~150 µs of small numpy work per cycle."""
    period_ns = CFG.control.period_ns
    n = int(seconds * 1e9 / period_ns)
    m = np.eye(2) + 0.01
    v: Any = np.ones(2)
    compute_us: list[float] = []
    late_us: list[float] = []
    frames = (bytes(0), bytes(2), bytes(2), bytes(8), bytes(8), bytes(4), bytes(4))
    t_start = time.perf_counter_ns() + 5_000_000
    for k in range(n):
        deadline = t_start + k * period_ns
        while True:
            now = time.perf_counter_ns()
            if now >= deadline:
                break
            if deadline - now > 200_000:
                time.sleep((deadline - now - 150_000) / 1e9)
        late_us.append((now - deadline) / 1000)
        c0 = time.perf_counter_ns()
        for _ in range(40):  # stand-in for the computed-torque law
            v = np.asarray(np.linalg.solve(m, v) * 0.999 + 0.001, dtype=float)
        ts = k * period_ns
        ids = (0x80, 0x201, 0x202, 0x181, 0x182, 0x281, 0x282)
        for i, (cid, data) in enumerate(zip(ids, frames, strict=True)):
            if i < 5 or k % 2 == 0:
                sink.can_frame(ts, cid, data, cid >= 0x180)
        sink.cycle(
            CycleRecord(
                ts,
                0.1,
                0.2,
                0.0,
                0.0,
                1.0,
                1.0,
                1.0,
                1.0,
                0.0,
                0.45,
                0.0,
                0.45,
                0.3,
                0.0,
                0.3,
                0.0,
                0.2,
                "search",
            )
        )
        compute_us.append((time.perf_counter_ns() - c0) / 1000)
    c = np.array(compute_us)
    lat = np.array(late_us)
    return {
        "compute_p50_us": float(np.percentile(c, 50)),
        "compute_p99_us": float(np.percentile(c, 99)),
        "late_p50_us": float(np.percentile(lat, 50)),
        "late_p99_us": float(np.percentile(lat, 99)),
        "late_max_us": float(lat.max()),
        "misses_gt_1ms": int((lat > 1000).sum()),
        "cycles": n,
    }


def _sample_messages(n_cycles: int) -> list[tuple[str, int, bytes]]:
    """The encoded messages of n_cycles synthetic cycles, as the recorder's writer sees them."""
    import json

    from tools.foxglove.arm_frames import ArmFrames
    from tools.recording.messages import TrialEncoder

    out: list[tuple[str, int, bytes]] = []

    def emit(topic: str, ts_ns: int, msg: dict[str, Any]) -> None:
        out.append((topic, ts_ns, json.dumps(msg, separators=(",", ":")).encode()))

    from control.path_setup import path_from_config

    enc = TrialEncoder(
        CFG, META, ArmFrames.from_config(CFG), path_from_config(CFG.path), 10_000_000, emit
    )
    period_ns = CFG.control.period_ns
    for k in range(n_cycles):
        ts = k * period_ns
        for cid in (0x80, 0x201, 0x202, 0x181, 0x182, 0x281):
            enc.handle((ts, cid, bytes(8), cid >= 0x180))
        enc.handle(
            CycleRecord(
                ts,
                0.1,
                0.2,
                0.0,
                0.0,
                1.0,
                1.0,
                1.0,
                1.0,
                0.0,
                0.45,
                0.0,
                0.45,
                0.3,
                0.0,
                0.3,
                0.0,
                0.001 * k,
                "search",
            )
        )
    return out


def mcap_writers(tmp: Path, n_cycles: int = 3000) -> dict[str, float]:
    """Writer-side cost per message [µs] of the same encoded messages through (a) our file
    (mcap's Writer, 64 KiB zstd chunks), (b) foxglove-sdk's MCAP sink (open_mcap, 64 KiB zstd
    chunks, channel.log), (c) our file + a foxglove-sdk WebSocket server (the --live path),
    each flushed every 200 messages' worth of time as the recorder does."""
    import foxglove
    from foxglove.mcap import MCAPWriteOptions

    from tools.foxglove import schemas as fx
    from tools.foxglove.live import LiveServer
    from tools.recording.mcap_file import McapTrialFile

    msgs = _sample_messages(n_cycles)
    res: dict[str, float] = {"messages": float(len(msgs))}
    f = McapTrialFile(str(tmp / "ours.mcap"), CFG, META, 64 * 1024, True)
    t0 = time.perf_counter_ns()
    for i, (topic, ts, data) in enumerate(msgs):
        f.write(topic, ts, data)
        if i % 1600 == 0:
            f.flush()
    f.finish()
    res["ours_us"] = (time.perf_counter_ns() - t0) / len(msgs) / 1000
    ctx = foxglove.Context()
    opts = MCAPWriteOptions(chunk_size=64 * 1024)
    w = foxglove.open_mcap(str(tmp / "sdk.mcap"), context=ctx, writer_options=opts)
    chans = {
        t: foxglove.Channel(
            t,
            schema=foxglove.Schema(name=s["title"], encoding="jsonschema", data=fx.schema_bytes(s)),
            message_encoding="json",
            context=ctx,
        )
        for t, s in fx.TOPICS.items()
    }
    t0 = time.perf_counter_ns()
    for i, (topic, ts, data) in enumerate(msgs):
        chans[topic].log(data, log_time=ts)
        if i % 1600 == 0:
            w.flush()
    w.close()
    res["sdk_us"] = (time.perf_counter_ns() - t0) / len(msgs) / 1000
    res["ours_bytes"] = float((tmp / "ours.mcap").stat().st_size)
    res["sdk_bytes"] = float((tmp / "sdk.mcap").stat().st_size)
    live = LiveServer("127.0.0.1:0")
    f = McapTrialFile(str(tmp / "ours_live.mcap"), CFG, META, 64 * 1024, True)
    t0 = time.perf_counter_ns()
    for i, (topic, ts, data) in enumerate(msgs):
        f.write(topic, ts, data)
        live.publish(topic, ts, data)
        if i % 1600 == 0:
            f.flush()
    f.finish()
    res["ours_live_us"] = (time.perf_counter_ns() - t0) / len(msgs) / 1000
    live.stop()
    return res


def live_loop(tmp: Path, seconds: float) -> list[tuple[str, dict[str, float]]]:
    """The synthetic 1 kHz loop recording without and with the live server (interleaved)."""
    from tools.foxglove.live import LiveServer

    runs = []
    for live in (False, True):
        server = LiveServer("127.0.0.1:0") if live else None
        rec = _recorder(str(tmp / f"live_{live}.mcap"), live=server)
        runs.append(("recording + --live" if live else "recording", synthetic_loop(rec, seconds)))
        rec.close()
        if server is not None:
            server.stop()
    return runs


class _Viewer:
    """A Foxglove WebSocket client subscribed to every channel (the cost of a real viewer)."""

    def __init__(self, url: str) -> None:
        import threading

        self.received = 0
        self._url = url
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import json

        from websockets.sync.client import connect

        for _ in range(200):
            try:
                ws = connect(self._url, subprotocols=["foxglove.sdk.v1"])  # type: ignore[list-item]
                break
            except OSError:
                time.sleep(0.05)
        else:
            return
        with ws:
            while not self._stop.is_set():
                try:
                    frame = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                except Exception:
                    return
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    if msg.get("op") == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                else:
                    self.received += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5)


def live_trials(tmp: Path, repeats: int) -> dict[str, list[dict[str, Any]]]:
    """Realtime trials recording to MCAP, without and with ``--live`` (a viewer subscribed to
    every channel), interleaved: the controller's compute and lateness figures."""
    from control.loop import Pacing
    from tools.foxglove.live import serving
    from tools.trial.runner import TrialRequest, free_port, run_trial

    out: dict[str, list[dict[str, Any]]] = {}
    for i in range(repeats):
        for live in (False, True):
            req = TrialRequest(
                "optimal",
                CoinOnPath(0.3),
                pace=Pacing.REALTIME,
                config=CFG,
                out_path=str(tmp / "t.mcap"),
                seed=i,
            )
            if live:
                port = free_port()
                with serving(f"127.0.0.1:{port}"):
                    viewer = _Viewer(f"ws://127.0.0.1:{port}")
                    time.sleep(0.5)  # subscribed before the trial starts
                    r = run_trial(req).to_json_dict()
                    viewer.stop()
                r["viewer_received"] = viewer.received
            else:
                r = run_trial(req).to_json_dict()
            out.setdefault("with --live" if live else "without --live", []).append(r)
    return out


def real_trials(tmp: Path, repeats: int) -> dict[str, Any]:
    """Pairs of trials without and with recording, lockstep and realtime, interleaved."""
    from control.loop import Pacing
    from tools.trial.runner import TrialRequest, run_trial

    out: dict[str, Any] = {}
    for pace in (Pacing.LOCKSTEP, Pacing.REALTIME):
        for i in range(repeats):
            for rec in (False, True):
                label = f"{pace.value}, {'with' if rec else 'without'} recording"
                path = str(tmp / f"{pace.value}_{int(rec)}_{i}.mcap") if rec else None
                t0 = time.perf_counter()
                r = run_trial(
                    TrialRequest(
                        "optimal", CoinOnPath(0.3), pace=pace, config=CFG, out_path=path, seed=i
                    )
                ).to_json_dict()
                r["wall_s"] = time.perf_counter() - t0
                out.setdefault(label, []).append(r)
                if rec and pace is Pacing.LOCKSTEP and r["found"]:
                    sim_s = r["cycles"] * CFG.control.period_ns * 1e-9
                    out.setdefault("bytes_per_sim_s", []).append(
                        Path(path or "").stat().st_size / sim_s
                    )
    return out


def campaign_rates(tmp: Path, workers: int, n_targets: int) -> tuple[float, float]:
    """A campaign of the three policies at n_targets grid coins on the twin (the default):
    (trials per minute over the whole campaign, worker start-up included; steady-state
    trials per minute, from the first result of each worker to the last result, from the
    result files' times)."""
    from tools.campaign.run import run_campaign
    from tools.campaign.spec import plan_campaign

    plan = plan_campaign(
        ("optimal", "bang-bang", "certainty-equivalence"), n_targets, 1, 1, True, CFG
    )
    out_dir = tmp / f"camp_w{workers}"
    t0 = time.perf_counter()
    out = run_campaign(plan, out_dir, cfg=CFG, workers=workers, progress=False)
    dt = time.perf_counter() - t0
    assert not out.failed, out.failed
    done = sorted(
        p.stat().st_mtime for p in out_dir.glob("*/t*.json")
    )  # written by the client as each trial's result arrives
    k = min(workers, len(done) - 1)
    steady = (len(done) - k) / (done[-1] - done[k - 1]) * 60.0 if k >= 1 else math.nan
    return out.ran / dt * 60.0, steady


def campaign_rate(tmp: Path, workers: int, n_targets: int) -> float:
    """Trials per minute over a whole campaign (see campaign_rates)."""
    return campaign_rates(tmp, workers, n_targets)[0]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0, help="synthetic loop duration [s]")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved synthetic-loop rounds")
    ap.add_argument("--real", action="store_true", help="also run real trials and campaigns")
    ap.add_argument("--repeats", type=int, default=2, help="realtime trials per variant (--real)")
    ap.add_argument("--targets", type=int, default=3, help="coins per campaign-rate run (--real)")
    ap.add_argument(
        "--writers", action="store_true", help="only: our MCAP writer vs foxglove-sdk's, and --live"
    )
    args = ap.parse_args()
    print(f"machine: {os.uname().machine}, {os.cpu_count()} CPUs; python {sys.version.split()[0]}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        if args.writers:
            w = mcap_writers(tmp)
            print(
                f"writer side per message ({w['messages']:.0f} messages): our mcap file "
                f"{w['ours_us']:.2f} µs ({w['ours_bytes'] / 1024:.0f} KiB), foxglove-sdk MCAP sink "
                f"{w['sdk_us']:.2f} µs ({w['sdk_bytes'] / 1024:.0f} KiB), our file + live server "
                f"{w['ours_live_us']:.2f} µs"
            )
            for label, rows in live_trials(tmp, args.repeats).items():
                for row in rows:
                    print(
                        f"realtime trial {label}: compute median {row['compute_median_us']:.0f} "
                        f"µs, p99 {row['compute_p99_us']:.0f} µs; lateness p99 "
                        f"{row['lateness_p99_us']:.0f} µs; misses {row['deadline_misses']}/"
                        f"{row['cycles']}; {row['stop_reason']}; viewer got "
                        f"{row.get('viewer_received', '-')} messages"
                    )
            for label, r in live_loop(tmp, args.seconds):
                print(
                    f"synthetic 1 kHz loop, {label}: compute p50 {r['compute_p50_us']:.0f} µs, "
                    f"p99 {r['compute_p99_us']:.0f} µs; lateness p99 {r['late_p99_us']:.0f} µs; "
                    f"late > 1 ms: {r['misses_gt_1ms']}/{r['cycles']}"
                )
            return 0
        null = per_call_us(NullSink())
        print(
            f"per call [µs] NullSink: can_frame {null['can_frame']:.2f}, cycle {null['cycle']:.2f}"
        )
        for writer in WRITERS:
            rec = _recorder(str(tmp / f"calls_{writer}.mcap"), writer)
            recd = per_call_us(rec)
            st = rec.close()
            print(
                f"per call [µs] {writer} writer: can_frame {recd['can_frame']:.2f}, "
                f"cycle {recd['cycle']:.2f} (dropped {st.dropped})"
            )
        runs: list[tuple[str, dict[str, float]]] = []
        for _ in range(args.rounds):  # interleaved: the machine's load drifts
            runs.append(("no recording", synthetic_loop(NullSink(), args.seconds)))
            for writer in WRITERS:
                rec = _recorder(str(tmp / f"loop_{writer}.mcap"), writer)
                runs.append((f"{writer} writer", synthetic_loop(rec, args.seconds)))
                st = rec.close()
        for label, r in runs:
            print(
                f"synthetic 1 kHz loop, {label:>14}: compute p50 {r['compute_p50_us']:.0f} µs, "
                f"p99 {r['compute_p99_us']:.0f} µs; lateness p50 {r['late_p50_us']:.0f} µs, "
                f"p99 {r['late_p99_us']:.0f} µs, max {r['late_max_us']:.0f} µs; "
                f"late > 1 ms: {r['misses_gt_1ms']}/{r['cycles']}"
            )
        print(
            f"synthetic loop MCAP: {st.bytes / args.seconds / 1024:.0f} KiB per simulated second, "
            f"{st.written / args.seconds:.0f} messages/s, dropped {st.dropped}"
        )
        if args.real:
            real = real_trials(tmp, args.repeats)
            for label, rows in real.items():
                if label == "bytes_per_sim_s":
                    continue
                for row in rows:
                    print(
                        f"trial {label}: compute median "
                        f"{row.get('compute_median_us', float('nan')):.0f} µs, p99 "
                        f"{row.get('compute_p99_us', float('nan')):.0f} µs; lateness p99 "
                        f"{row.get('lateness_p99_us', float('nan')):.0f} µs; misses "
                        f"{row['deadline_misses']}/{row['cycles']} cycles; "
                        f"{row['stop_reason']}; wall {row['wall_s']:.2f} s; "
                        f"dropped {row.get('recorder_dropped')}"
                    )
            for b in real.get("bytes_per_sim_s", []):
                print(f"real lockstep trial MCAP: {b / 1024:.0f} KiB per simulated second")
            for w in (1, 2):
                whole, steady = campaign_rates(tmp, w, args.targets)
                print(
                    f"campaign: {whole:.1f} trials/minute with {w} worker(s) "
                    f"({steady:.1f} once the workers are up)"
                )
    return 0


if __name__ == "__main__":
    sys.exit(main())
