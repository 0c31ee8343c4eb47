"""``seeker bus``: run the socketcand-protocol bus server in the foreground with load stats."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from drivers.budget import budget_from_config
from drivers.errors import ConfigError
from drivers.validation import load_config
from sim.arbitration import ArbitrationSettings
from sim.bus_server import BusServer
from tools.cli.busopts import checked_bitrate
from tools.cli.stop_signal import StopSignal

if TYPE_CHECKING:
    from sim.bus_stats import BusStats


def _check_options(args: argparse.Namespace) -> None:
    """ConfigError naming the first bad statistics or fault option."""
    if args.stats_interval < 0:
        raise ConfigError(
            "--stats-interval", args.stats_interval, "seconds >= 0 (0 = no statistics)"
        )
    if not 0.0 <= args.drop_rate <= 1.0:
        raise ConfigError("--drop-rate", args.drop_rate, "a probability 0..1")
    if not 0.0 <= args.delay_ms <= 10_000:
        raise ConfigError("--delay-ms", args.delay_ms, "0..10000 ms")
    if args.max_pending < 1:
        raise ConfigError("--max-pending", args.max_pending, "at least 1 frame per client")


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    host = cfg.bus.host if args.host is None else args.host
    port = cfg.bus.port if args.port is None else args.port
    channel = cfg.bus.channel if args.channel is None else args.channel
    bitrate = checked_bitrate(cfg, args.bitrate)
    if not 0 <= port < 65536:
        raise ConfigError("--port", port, "a TCP port 0..65535 (0 = any free port)")
    _check_options(args)
    arbitration = (
        None if args.no_arbitration else ArbitrationSettings.from_config(cfg, args.max_pending)
    )
    # `kill` stops it as cleanly as Ctrl-C; the handlers only set a flag (issue 23)
    with StopSignal() as stop:
        return _serve(args, cfg, host, port, channel, bitrate, arbitration, stop)


def _serve(
    args: argparse.Namespace,
    cfg: Any,
    host: str,
    port: int,
    channel: str,
    bitrate: int,
    arbitration: Any,
    stop: StopSignal,
) -> int:
    server = BusServer(
        host=host,
        port=port,
        channel=channel,
        bitrate=bitrate,
        seed=args.seed,
        arbitration=arbitration,
        max_pending=args.max_pending,
    )
    server.start()
    try:
        server.set_faults(drop_rate=args.drop_rate, delay_s=args.delay_ms / 1e3)
        print(
            f"seeker bus: socketcand on {host}:{server.port} channel {channel}, {bitrate} bit/s",
            flush=True,
        )
        if arbitration is None:
            print("arbitration: off (any load is carried)", flush=True)
        else:
            print(
                f"arbitration: on at {bitrate} bit/s, lowest CAN id first; bursts up to "
                f"{arbitration.window_s * 1e3:g} ms pass unqueued; a client with "
                f"{arbitration.max_pending} frames waiting is held back (its send blocks), "
                "nothing is dropped unless injected",
                flush=True,
            )
        print(budget_from_config(cfg).table(), flush=True)
        server.stats()
        while server.running:
            if stop.wait(args.stats_interval if args.stats_interval > 0 else 0.5):
                break
            if args.stats_interval > 0:
                _print_stats(server.stats())
        if not server.running:
            print("seeker bus: the dispatch loop stopped (see the log)", flush=True)
            return 1
    finally:
        final = server.stats()
        server.stop()
    print(
        f"seeker bus: stopped; {final.frames_total} frames, {final.dropped_total} dropped "
        f"(injected), {final.bad_total} bad, {final.clients_dropped} clients kicked, "
        f"{final.queued_total} queued, senders held back {final.held_total_s:.3f} s",
        flush=True,
    )
    for line in final.sender_lines():
        print(f"  {line}", flush=True)
    return 0


def _print_stats(stats: BusStats) -> None:
    """The statistics line, then one indented line per sender that was queued, held back
    or hit by an injected drop."""
    print(stats.line(), flush=True)
    for line in stats.sender_lines():
        print(f"  {line}", flush=True)
