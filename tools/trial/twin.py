"""The in-process digital twin: the simulator stepped synchronously behind a python-can bus.

:func:`open_twin` builds, in the controller's own process and thread, what ``seeker sim``
serves over the wire: a :class:`~sim.bus_server.BusServer` that is never started (no socket,
no dispatch thread) with the :class:`~sim.simulator.Simulator` on one local port and the
controller's :class:`TwinBus` on another. Every frame the controller sends goes through the
server's own routing and seeded fault injection (drop rate, delay, silence:
:meth:`BusServer.pump`, the code of the dispatch loop) in the sending thread: a SYNC runs
the simulator's period at once and the nodes' answers are queued for :meth:`TwinBus.recv`
before ``send`` returns. The controller's frames, CANopen codecs, bring-up, safety and
recorder are the wire's; only the two TCP hops and the simulator process are gone, so a
lockstep trial runs several times faster than over the wire and gives the same result and
the same frames (tests/test_twin_equivalence.py).

The bitrate's arbitration (sim/arbitration.py) is off by default: it never holds a lockstep
controller's frames back (its SYNC clock grants one period of bus time per cycle, so the
control traffic stays below saturation) and costs a fifth of the twin's cycle;
``arbitration=True`` puts it in (a twin paced in real time with extra traffic).

A housekeeping thread runs the simulator's wall-clock :meth:`~sim.simulator.Simulator.tick`
every ``sim.simulator.TICK_S`` (heartbeats while idle), as the wire's simulator does, and
dispatches what it sent. The drives' communication-loss watchdog (EMCY 0x8130 after
``comm_timeout_ms`` of wall clock without a SYNC or RPDO) is off in the twin: the
controller steps the simulator in its own thread, so a host that stalls the controller
stalls the bus with it, and a lockstep trial must not fault because the machine was busy.
The wire's simulator, a process of its own, keeps it (tests/test_faults_matrix.py).

``control/`` never imports ``sim/``: this module (the tools layer) composes them.
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import can

from drivers.config import SeekerConfig
from sim.arbitration import ArbitrationSettings
from sim.bus_server import BusServer, LocalPort
from sim.local_bus import LocalBus
from sim.simulator import TICK_S, FrameLoss, Simulator


class _Pump:
    """Serialises :meth:`BusServer.pump` between the threads that send (the controller, a
    canopen notifier, the housekeeping thread); a pump started from within a pump (the
    simulator answering inside the dispatch) returns at once: the running one drains it."""

    def __init__(self, server: BusServer) -> None:
        self._server = server
        self._lock = threading.Lock()
        self._owner = 0

    def __call__(self) -> None:
        if not self._lock.locked() and self._server.idle():
            return  # nothing sent, nothing under way: a pump would do nothing
        me = threading.get_ident()
        if self._owner == me:
            return
        with self._lock:
            self._owner = me
            try:
                self._server.pump()
            finally:
                self._owner = 0


class TwinBus(LocalBus):
    """The controller's python-can bus on a twin: :meth:`send` dispatches the frame (and what
    the simulator answers) before it returns; :meth:`recv` reads the answers."""

    #: send() returns after every node acted on the frame (bring-up and drivers.cia301 read it)
    dispatches_synchronously = True

    def __init__(self, port: LocalPort, pump: _Pump, channel: str, **kwargs: Any) -> None:
        super().__init__(port, channel=channel, **kwargs)
        self._pump = pump
        self.channel_info = "in-process digital twin (tools.trial.twin)"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        super().send(msg, timeout)
        self._pump()

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        self._pump()
        return super()._recv_internal(timeout)


@dataclass
class Twin:
    """A running twin: the controller's :attr:`bus`, the :attr:`simulator`, the bus model
    (:attr:`server`: its ``stats()`` count the frames, drops and bad frames)."""

    server: BusServer
    simulator: Simulator
    bus: TwinBus
    _sim_bus: LocalBus
    _stop: threading.Event
    _ticker: threading.Thread | None = None

    def start(self) -> None:
        self._ticker = threading.Thread(target=self._tick_loop, name="twin-ticker", daemon=True)
        self._ticker.start()

    def _tick_loop(self) -> None:
        pump = self.bus._pump
        while not self._stop.wait(TICK_S):
            try:
                self.simulator.tick()
                pump()
            except Exception:  # keep the housekeeping alive whatever one tick did

                logging.getLogger(__name__).exception("twin tick failed")

    def close(self) -> None:
        """Stop the housekeeping thread and detach both ports (idempotent)."""
        self._stop.set()
        if self._ticker is not None and self._ticker is not threading.current_thread():
            self._ticker.join(timeout=2.0)
        self._ticker = None
        with contextlib.suppress(Exception):
            self.bus.shutdown()
        with contextlib.suppress(Exception):
            self._sim_bus.shutdown()


def build_twin(
    cfg: SeekerConfig,
    *,
    seed: int = 0,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
    frame_loss: FrameLoss | None = None,
    arbitration: bool = False,
) -> Twin:
    """A twin of the hardware ``cfg`` describes, powered on (boot-up messages queued) and its
    housekeeping thread running; ``close()`` it (or use :func:`open_twin`). seed: the sensor
    noise and the bus faults' RNG, as ``seeker sim --seed``. arbitration: model the bitrate
    (see the module docstring)."""
    server = BusServer(
        cfg.bus.host,
        0,
        channel=cfg.bus.channel,
        bitrate=cfg.bus.bitrate,
        seed=seed,
        arbitration=ArbitrationSettings.from_config(cfg) if arbitration else None,
    )
    sim = Simulator(
        cfg,
        seed=seed,
        mass_scale=mass_scale,
        friction_scale=friction_scale,
        bus_faults=server.set_faults,
        frame_loss=frame_loss,
        comm_watchdog=False,
    )
    pump = _Pump(server)
    sim_port = server.attach_local("simulator")
    sim_bus = LocalBus(sim_port)
    sim_port.on_frame = None
    sim_port.on_data = sim.handle_data  # synchronous, in the thread that pumps
    sim.connect(sim_bus)
    pump()  # the boot-up messages go out before the controller joins, as over the wire
    bus = TwinBus(server.attach_local("controller"), pump, cfg.bus.channel)
    twin = Twin(server, sim, bus, sim_bus, threading.Event())
    twin.start()
    return twin


@contextlib.contextmanager
def open_twin(
    cfg: SeekerConfig,
    *,
    seed: int = 0,
    mass_scale: float = 1.0,
    friction_scale: float = 1.0,
    frame_loss: FrameLoss | None = None,
    arbitration: bool = False,
) -> Iterator[Twin]:
    """:func:`build_twin` as a context manager (closed on every exit path)."""
    twin = build_twin(
        cfg,
        seed=seed,
        mass_scale=mass_scale,
        friction_scale=friction_scale,
        frame_loss=frame_loss,
        arbitration=arbitration,
    )
    try:
        yield twin
    finally:
        twin.close()
