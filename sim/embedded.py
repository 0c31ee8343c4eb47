"""The simulator served on a bus of its own: what ``seeker sim`` runs by default.

:func:`run_embedded` starts a socketcand bus server (:class:`~sim.bus_server.BusServer`) and
attaches a :class:`~sim.simulator.Simulator` to it through an in-process port (no TCP hop):
controllers, ``seeker dump`` or any socketcand client join it over TCP as they would join
real drives on a bus.
"""

from __future__ import annotations

import contextlib
from types import TracebackType

import can

from drivers.config import SeekerConfig
from sim.arbitration import ArbitrationSettings
from sim.bus_server import BusServer
from sim.local_bus import LocalBus
from sim.simulator import FrameLoss, Simulator


class EmbeddedSimulator:
    """A bus server with the simulator attached in-process (``seeker sim``'s default)."""

    def __init__(self, server: BusServer, simulator: Simulator, bus: can.BusABC) -> None:
        self.server = server
        self.simulator = simulator
        self._bus = bus

    @property
    def port(self) -> int:
        return self.server.port

    def threads(self) -> dict[str, int]:
        """The native ids of the threads that answer the bus: the server's dispatch thread
        (it runs the simulator's handle for every frame) and the simulator's ticker."""
        out = {}
        for name, t in (("dispatch", self.server._thread), ("ticker", self.simulator._ticker)):
            if t is not None and t.native_id is not None:
                out[name] = t.native_id
        return out

    def stop(self) -> None:
        """Stop the simulator's threads, detach it and stop the server."""
        self.simulator.stop()
        with contextlib.suppress(Exception):
            self._bus.shutdown()
        self.server.stop()

    def __enter__(self) -> EmbeddedSimulator:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()


def run_embedded(
    cfg: SeekerConfig,
    host: str | None = None,
    port: int | None = None,
    *,
    seed: int = 0,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
    frame_loss: FrameLoss | None = None,
) -> EmbeddedSimulator:
    """Start a socketcand bus server on host:port (defaults from cfg.bus; port 0 = any free
    one) with the simulator attached through a local port. Raises BusError when the port is
    taken. Stop it with ``.stop()`` (or use it as a context manager)."""
    server = BusServer(
        cfg.bus.host if host is None else host,
        cfg.bus.port if port is None else port,
        channel=cfg.bus.channel,
        bitrate=cfg.bus.bitrate,
        seed=seed,
        arbitration=ArbitrationSettings.from_config(cfg),
    )
    sim = Simulator(
        cfg,
        seed=seed,
        mass_scale=mass_scale,
        friction_scale=friction_scale,
        bus_faults=server.set_faults,
        frame_loss=frame_loss,
    )
    server.client_left.append(sim.client_left)  # a lockstep master gone: watchdog as usual
    server.start()
    local = server.attach_local("simulator")
    bus = LocalBus(local)
    local.on_frame = sim.handle  # synchronous, in the dispatch thread (replaces the queue)
    sim.connect(bus)
    sim.start_ticker()
    return EmbeddedSimulator(server, sim, bus)
