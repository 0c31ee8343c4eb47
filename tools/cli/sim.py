"""``seeker sim``: the simulated arm (two CiA 402 drives, the sensor, the sim-control node).

By default it serves the socketcand bus itself (127.0.0.1:29536, channel vcan0; ``--port 0``
picks any free port and the ready line names it) with every simulated node attached
in-process; with ``-i/-c`` (e.g. ``-i socketcan -c vcan0``) or a
python-can configuration it joins that bus instead. Prints one line when ready and runs until
SIGINT/SIGTERM. The ready line also says which real-time measures are in effect
(``[sim_control] rt_priority``, ``lock_memory``, ``cpu``: sim.realtime) and which the OS
refused.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from drivers.bus import open_bus
from drivers.errors import ConfigError
from drivers.link import link_failure
from sim.embedded import run_embedded
from sim.realtime import apply_realtime, attached_threads
from sim.simulator import Simulator
from tools.cli.busopts import bus_spec_from_args, config_from_args
from tools.cli.stop_signal import StopSignal
from tools.foxglove.live import SimLiveView


def _live_view(args: argparse.Namespace, cfg: Any, sim: Any, server: Any) -> Any:
    """The --live view of the simulator's ground truth, or None."""
    if args.live is None:
        return None

    view = SimLiveView(sim, server, cfg, args.live)
    print(f"seeker sim: live view on ws://{view.server.address}", flush=True)
    return view


def run(args: argparse.Namespace) -> int:
    if args.mass_scale <= 0:
        raise ConfigError("--mass-scale", args.mass_scale, "a positive factor (1 = nominal)")
    cfg = config_from_args(args)
    spec = bus_spec_from_args(args, cfg, any_port=True)
    if args.port == 0 and not spec.embedded:
        raise ConfigError("--port", 0, "0 (any free port) only for the embedded bus server")
    # SIGINT/SIGTERM only set a flag (a handler that takes a lock can deadlock: issue 23)
    with StopSignal() as stop:
        if spec.embedded:
            host = str(spec.kwargs.get("host", cfg.bus.host))
            port = int(spec.kwargs.get("port", cfg.bus.port))
            embedded = run_embedded(
                cfg,
                host,
                port,
                seed=args.seed,
                mass_scale=args.mass_scale,
                friction_scale=args.friction_scale,
            )
            try:
                realtime = apply_realtime(cfg, embedded.threads())
                view = _live_view(args, cfg, embedded.simulator, embedded.server)
                print(
                    f"seeker sim: listening on {host}:{embedded.port} "
                    f"(socketcand, channel {cfg.bus.channel}); realtime: "
                    f"{realtime.describe()}; Ctrl-C to stop",
                    flush=True,
                )
                try:
                    while not stop.wait(0.2):
                        pass
                finally:
                    if view is not None:
                        view.stop()
            finally:
                embedded.stop()
        else:
            sim = Simulator(
                cfg,
                seed=args.seed,
                mass_scale=args.mass_scale,
                friction_scale=args.friction_scale,
            )
            bus = open_bus(spec)
            view = None
            try:
                sim.attach(bus)
                realtime = apply_realtime(cfg, attached_threads(sim))
                view = _live_view(args, cfg, sim, None)
                print(
                    f"seeker sim: attached to {spec.describe()}; realtime: "
                    f"{realtime.describe()}; Ctrl-C to stop",
                    flush=True,
                )
                while not stop.wait(0.2) and link_failure(bus) is None:
                    pass
                failure = link_failure(bus)
            finally:
                if view is not None:
                    view.stop()
                sim.stop()
                bus.shutdown()
            if failure is not None:  # the bus it joined went away
                print(f"seeker sim: {failure}; stopped", file=sys.stderr, flush=True)
                return 1
    print("seeker sim: stopped", file=sys.stderr, flush=True)
    return 0
