"""``seeker bus``: its arguments (light: argparse only; tools.cli.bus runs it)."""

from __future__ import annotations

import argparse

import tools.cli.argtypes as at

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
        help="nominal bitrate in bit/s: 125000, 250000, 500000, 800000 or 1000000 (default "
        "bus.bitrate of --config, 1000000)",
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
