"""``seeker bus``: run the socketcand-protocol bus server in the foreground with load stats."""

from __future__ import annotations

import argparse
import signal
import time
from types import FrameType
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim.bus_stats import BusStats

from tools.cli import argtypes as at

HELP = "serve a simulated CAN bus (socketcand protocol) and print bus-load statistics"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--host", default=None, help="address to bind (default 127.0.0.1; others must be explicit)"
    )
    parser.add_argument(
        "--port",
        type=at.int_in(0, 65535, "29536"),
        default=None,
        help="TCP port (default 29536; 0 = any free)",
    )
    parser.add_argument(
        "-c", "--channel", default=None, help="channel name clients open (default vcan0)"
    )
    parser.add_argument(
        "-b",
        "--bitrate",
        type=at.int_in(1, 10_000_000, "1000000"),
        default=None,
        help="nominal bitrate in bit/s (default 1000000)",
    )
    parser.add_argument(
        "--stats-interval",
        type=at.finite_float("s", "1.0"),  # range: run(), with the meaning
        default=1.0,
        metavar="S",
        help="seconds between statistics lines (0 = none)",
    )
    parser.add_argument(
        "--drop-rate",
        type=at.finite_float(example="0.05"),
        default=0.0,
        help="fault: drop each frame with this probability",
    )
    parser.add_argument(
        "--delay-ms",
        type=at.finite_float("ms", "2.0"),
        default=0.0,
        help="fault: deliver every frame this much later",
    )
    parser.add_argument(
        "--seed", type=at.int_in(0, example="0"), default=0, help="seed of the drop-rate RNG"
    )
    parser.add_argument(
        "--no-arbitration",
        action="store_true",
        help="carry any load (default: the bitrate is enforced; lowest CAN id first)",
    )
    parser.add_argument(
        "--max-pending",
        type=at.int_in(example="1024"),
        default=1024,
        metavar="N",
        help="frames a client may have waiting on a saturated bus; beyond that the server "
        "stops reading it until half have gone out (back-pressure: its send blocks)",
    )
    parser.add_argument("--config", default=None, metavar="FILE", help="seeker TOML configuration")


def _interrupt(signum: int, frame: FrameType | None) -> None:
    raise KeyboardInterrupt


def _check_options(args: argparse.Namespace) -> None:
    """ConfigError naming the first bad statistics or fault option."""
    from drivers.errors import ConfigError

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
    from drivers.budget import budget_from_config
    from drivers.errors import ConfigError
    from drivers.validation import load_config
    from sim.arbitration import ArbitrationSettings
    from sim.bus_server import BusServer

    cfg = load_config(args.config)
    host = cfg.bus.host if args.host is None else args.host
    port = cfg.bus.port if args.port is None else args.port
    channel = cfg.bus.channel if args.channel is None else args.channel
    bitrate = cfg.bus.bitrate if args.bitrate is None else args.bitrate
    if not 0 <= port < 65536:
        raise ConfigError("--port", port, "a TCP port 0..65535 (0 = any free port)")
    if bitrate <= 0:
        raise ConfigError("--bitrate", bitrate, "a positive bitrate in bit/s, e.g. 1000000")
    _check_options(args)
    arbitration = (
        None if args.no_arbitration else ArbitrationSettings.from_config(cfg, args.max_pending)
    )
    signal.signal(signal.SIGTERM, _interrupt)  # `kill` stops it as cleanly as Ctrl-C
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:  # started in the background
        signal.signal(signal.SIGINT, _interrupt)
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
        try:
            while server.running:
                time.sleep(args.stats_interval if args.stats_interval > 0 else 0.5)
                if args.stats_interval > 0:
                    _print_stats(server.stats())
        except KeyboardInterrupt:
            pass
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
