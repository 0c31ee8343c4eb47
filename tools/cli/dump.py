"""``seeker dump``: a candump-like live view of any bus, one decoded line per frame.

Timestamps are the bus's (wall-clock seconds on SocketCAN and the socketcand server). When
the bus goes away (the simulator was stopped) it says so in one line and exits 1."""

from __future__ import annotations

import argparse
import sys
import time

from tools.cli import argtypes as at
from tools.cli.busopts import add_bus_arguments

HELP = "show the frames on a CAN bus, decoded (NMT/SYNC/PDO/SDO/EMCY/heartbeat, CiA 402 units)"


def configure(parser: argparse.ArgumentParser) -> None:
    add_bus_arguments(parser)
    parser.add_argument(
        "--count",
        type=at.int_in(example="100"),
        default=0,
        help="stop after N frames (0 = run until Ctrl-C)",
    )
    parser.add_argument(
        "--timeout",
        type=at.finite_float("s", "2.0"),
        default=0.0,
        help="stop after S seconds without a frame (0 = never)",
    )
    parser.add_argument(
        "--filter",
        action="append",
        default=[],
        metavar="ID[:MASK]",
        help="show only ids matching (hex, e.g. 181 or 180:780); repeat for several",
    )
    parser.add_argument("--budget", action="store_true", help="print the bus-load budget and exit")


def parse_filters(items: list[str]) -> list[dict[str, int | bool]]:
    """--filter values as python-can can_filters (ConfigError naming a bad one)."""
    from drivers.errors import ConfigError

    out: list[dict[str, int | bool]] = []
    for item in items:
        ident, _, mask = item.partition(":")
        try:
            can_id = int(ident, 16)
            can_mask = int(mask, 16) if mask else 0x1FFFFFFF
        except ValueError:
            raise ConfigError("--filter", item, "hex ID or ID:MASK, e.g. 181 or 180:780") from None
        if not 0 <= can_id <= 0x1FFFFFFF or not 0 <= can_mask <= 0x1FFFFFFF:
            raise ConfigError("--filter", item, "29-bit values at most (0..1FFFFFFF)")
        out.append({"can_id": can_id, "can_mask": can_mask, "extended": can_id > 0x7FF})
    return out


def run(args: argparse.Namespace) -> int:
    import can

    from drivers.budget import budget_from_config
    from drivers.bus import open_bus
    from drivers.can_errors import decode_error_frame
    from drivers.decode import FrameDecoder
    from drivers.errors import ConfigError
    from drivers.link import link_failure
    from tools.cli.busopts import bus_spec_from_args, config_from_args

    if args.count < 0:
        raise ConfigError("--count", args.count, "a number of frames >= 0 (0 = unlimited)")
    if args.timeout < 0:
        raise ConfigError("--timeout", args.timeout, "seconds >= 0 (0 = wait forever)")
    cfg = config_from_args(args)
    if args.budget:
        print(budget_from_config(cfg).table())
        return 0
    spec = bus_spec_from_args(args, cfg)
    filters = parse_filters(args.filter)
    decoder = FrameDecoder(cfg)
    bus = open_bus(spec, can_filters=filters or None)
    print(f"# listening on {spec.describe()}", file=sys.stderr, flush=True)
    seen = 0
    last = time.monotonic()
    failure: str | None = None
    try:
        while args.count == 0 or seen < args.count:
            try:
                msg = bus.recv(0.25)
            except can.CanError as exc:  # the bus went away (drivers.link names what failed)
                failure = link_failure(bus) or f"the bus failed: {exc}"
                break
            now = time.monotonic()
            if msg is None:
                if args.timeout and now - last >= args.timeout:
                    break
                continue
            last = now
            if msg.is_error_frame:
                err = decode_error_frame(msg.arbitration_id, msg.data)
                print(f"({msg.timestamp:17.6f}) error frame: {err.text()}", flush=True)
            elif msg.is_remote_frame:
                ident = f"{msg.arbitration_id:03X}"
                print(f"({msg.timestamp:17.6f}) {ident:>8} [{msg.dlc}] remote request", flush=True)
            else:
                print(
                    decoder.line(
                        msg.timestamp, msg.arbitration_id, bytes(msg.data), msg.is_extended_id
                    ),
                    flush=True,
                )
            seen += 1
    except KeyboardInterrupt:
        pass  # Ctrl-C is how a live view ends
    finally:
        bus.shutdown()
    if failure is not None:
        print(f"seeker dump: {failure} after {seen} frames", file=sys.stderr, flush=True)
        return 1
    print(f"# {seen} frames", file=sys.stderr)
    return 0
