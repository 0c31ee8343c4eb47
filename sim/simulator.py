"""The digital twin: one arm, two CiA 402 drives, the inductive sensor, the sim-control node.

:class:`Simulator` is fed CAN frames through :meth:`Simulator.handle` (called synchronously by
the bus server's dispatch thread, or by a receive thread on a foreign bus) and sends through
the python-can bus given to :meth:`Simulator.connect`.

Time: the physics advances exactly one period (``control.period_ns``) per SYNC received.
At SYNC k (bus time t_k = k x period): the sensor releases its edges up to t_k; each drive
samples its feedback at t_k and sends its TPDOs; each drive latches the target torque
received before this SYNC as the demand for [t_k, t_k+1]; the arm integrates that period
(the sensor is evaluated at every substep). So torques sent after feedback k are applied at
SYNC k+1, as real CST drives do, and the same frame sequence gives bit-identical TPDOs: the
wall clock is read only for heartbeats and the communication-loss watchdog, never for the
physics. While SYNCs flow, heartbeats go with the bus clock alone, every node at the control
loop's first RPDO and then every period of bus time (the wall clock takes over after
``SYNC_FLOW_NS`` without SYNC): a lockstep trial sends the same frames on every run, over
the wire and in the in-process twin (tools/trial/twin.py). :class:`FrameLoss` is a seeded
frame-loss fault of the bus model that starts at the first commanded torque, for the same
reason.

:func:`sim.embedded.run_embedded` serves the socketcand bus with the simulator attached
in-process (the default of ``seeker sim``); :meth:`Simulator.attach` joins another bus (e.g.
``socketcan`` on ``vcan0``) with a receive thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import can
import canopen

from drivers.cia402 import DriveState
from drivers.config import SeekerConfig
from drivers.eds import node_id_of, object_dictionary, render_eds
from drivers.errors import BusError, FrameError, TrialError
from drivers.foreign import GuardedBus, OwnFrames
from drivers.nmt import HEARTBEAT_BASE, NMT_COB_ID, decode_nmt
from drivers.robot import Robot, load_robot
from drivers.sdo import eds_path as _eds_file
from drivers.validation import validate
from sim.arm import ArmSim
from sim.drive import DriveFault, SimDrive
from sim.local_bus import LocalBus
from sim.node import SimNode, load_od
from sim.sensor import InductiveSensor
from sim.sim_control import SimControlNode, TrueState

log = logging.getLogger(__name__)

_SDO_RX = 0x600
_SDO_TX = 0x580
#: wall-clock housekeeping period (heartbeats when idle, communication-loss watchdog) [s]
TICK_S = 0.01

#: a gap between two housekeeping ticks beyond this [wall ns] is the simulator not running
#: (its host did not schedule it): the communication-loss watchdog does not count it
STALL_NS = 4 * int(TICK_S * 1e9)

#: while SYNCs came within this long [wall ns], heartbeats follow the bus clock alone (more
#: than a lockstep controller waits for a lost SYNC's answers, control.lockstep_timeout_ms)
SYNC_FLOW_NS = 1_000_000_000

#: a lockstep master (sim-control 0x2006:1) may be silent this many times the drives'
#: comm_timeout_ms (a loaded host stalls it) until a bus client leaves (sim.sim_control)
LOCKSTEP_SILENCE_FACTOR = 10


class BusFaultsFn(Protocol):
    """set_faults of the bus model (sim.bus_server.BusServer.set_faults)."""

    def __call__(
        self, drop_rate: float, delay_s: float, silence_ms: float, seed: int | None = None
    ) -> None: ...


@dataclass(frozen=True)
class FrameLoss:
    """A seeded frame-loss fault that begins with the trial's first commanded torque (the
    first RPDO with a non-zero target torque): each frame from then on is lost with
    probability ``rate``, drawn by the bus model's RNG restarted with ``seed``. Bring-up's
    wall-clock timing never reaches the draws, so a lockstep trial loses the same frames on
    every run, over the wire and in the twin."""

    rate: float
    seed: int


def eds_path(device: str) -> str:
    """The packaged EDS of a simulated device as the str canopen wants (drivers.sdo.eds_path).

    The drives and the sensor serve the dictionary rendered from the simulator's own
    configuration (drivers.eds.object_dictionary), so a Simulator built from another
    SeekerConfig poses as that hardware; only the sim-control node loads its packaged EDS."""
    return str(_eds_file(device))


#: parsed object dictionaries by (EDS text or file, node id): the simulated nodes only read
#: them (values live in each node's data store), so a worker process that builds a simulator
#: per trial parses each EDS once
_OD_CACHE: dict[tuple[str, int], canopen.ObjectDictionary] = {}
_OD_CACHE_MAX = 32
_OD_LOCK = threading.Lock()


def _cached(key: tuple[str, int], make: Callable[[], canopen.ObjectDictionary]) -> Any:
    with _OD_LOCK:
        od = _OD_CACHE.get(key)
    if od is None:
        od = make()
        with _OD_LOCK:
            if len(_OD_CACHE) >= _OD_CACHE_MAX:
                _OD_CACHE.clear()
            _OD_CACHE[key] = od
    return od


def _object_dictionary(cfg: SeekerConfig, device: str) -> Any:
    """drivers.eds.object_dictionary, parsed once per rendered EDS."""
    key = (render_eds(cfg, device), node_id_of(cfg, device))
    return _cached(key, lambda: object_dictionary(cfg, device))


def _load_od(path: str, node_id: int) -> Any:
    """sim.node.load_od, parsed once per file."""
    return _cached((path, node_id), lambda: load_od(path, node_id))


def true_robot(cfg: SeekerConfig, mass_scale: float, friction_scale: float) -> Robot:
    """The simulated arm: the URDF's (a configuration's identified ``[model]`` is the
    controller's estimate, not the truth), perturbed by the known model error."""
    return load_robot(cfg, mass_scale=mass_scale, friction_scale=friction_scale, identified=False)


class Simulator:
    """The simulated arm and its CANopen nodes (see the module docstring)."""

    def __init__(
        self,
        cfg: SeekerConfig,
        *,
        seed: int = 0,
        mass_scale: float = 1.0,
        friction_scale: float = 1.0,
        bus_faults: BusFaultsFn | None = None,
        wall_clock_ns: Callable[[], int] = time.monotonic_ns,
        frame_loss: FrameLoss | None = None,
        comm_watchdog: bool = True,
    ) -> None:
        self.cfg = validate(cfg)
        self.comm_watchdog = comm_watchdog  # see tick()
        self.lockstep_master = False  # declared by sim-control 0x2006:1, see tick()
        self.seed = seed
        self.period_ns = cfg.control.period_ns
        self._period_s = self.period_ns * 1e-9
        self._sync_id = cfg.control.sync_cob_id
        self._wall = wall_clock_ns
        self._bus_faults = bus_faults
        self._drop_rate = 0.0
        self._delay_s = 0.0
        #: a silence burst requested over SDO, started once that SDO's answer is sent
        self._pending_silence_ms = 0.0
        self._init_lockstep_state(frame_loss)
        self.mass_scale = mass_scale
        self.friction_scale = friction_scale
        self.robot: Robot = true_robot(cfg, mass_scale, friction_scale)
        self.arm = ArmSim(
            self.robot,
            substeps=cfg.sim_control.physics_substeps,
            current_lag_s=(cfg.drives[0].current_loop_tau_s, cfg.drives[1].current_loop_tau_s),
        )
        self.network = canopen.Network()
        self._bus: can.BusABC | None = None
        #: the bus's Message-free send of a standard frame (a local port of the bus server)
        self._send_frame: Callable[[int, bytes], None] | None = None
        self._lock = threading.RLock()
        send = self._send
        self.drives: tuple[SimDrive, SimDrive] = (self._drive(0), self._drive(1))
        self.sensor = InductiveSensor(
            cfg.sensor,
            self.robot,
            _object_dictionary(cfg, "sensor"),
            self.network,
            send,
            seed=seed,
            noise_m=cfg.sim_control.sensor_noise_m,
        )
        nodes: list[SimNode] = [*self.drives, self.sensor]
        self.simctl: SimControlNode | None = None
        if cfg.sim_control.node_id:
            self.simctl = SimControlNode(
                cfg.sim_control,
                _load_od(eds_path("simctl"), cfg.sim_control.node_id),
                self.network,
                send,
                self,
                sync_cob_id=cfg.control.sync_cob_id,
            )
            nodes.append(self.simctl)
        self.nodes: tuple[SimNode, ...] = tuple(nodes)
        self._by_id = {n.node_id: n for n in self.nodes}
        self.sync_count = 0
        self.time_ns = 0
        #: frames that were not valid CANopen for us (bad NMT, wrong-length RPDO...)
        self.bad_frames = 0
        self._ticker: threading.Thread | None = None
        self._rx: threading.Thread | None = None
        self._running = False
        self.reset_arm(self._home_q())

    def _drive(self, i: int) -> SimDrive:
        d = self.cfg.drives[i]
        return SimDrive(
            d,
            _object_dictionary(self.cfg, d.name),
            self.network,
            self._send,
            period_ns=self.period_ns,
            joint_limits_rad=self.cfg.arm.joint_limits_rad[i],
            wall_clock_ns=self._wall,
        )

    def _init_lockstep_state(self, frame_loss: FrameLoss | None) -> None:
        #: armed until the first commanded torque (FrameLoss)
        self._frame_loss = frame_loss if frame_loss is not None and frame_loss.rate > 0 else None
        #: wall time of the last housekeeping tick [ns] (-1: none yet), see STALL_NS
        self._last_tick_wall_ns = -1
        #: wall time of the last SYNC [ns] (heartbeats on the bus clock while SYNCs flow)
        self._last_sync_wall_ns = -SYNC_FLOW_NS
        #: bus time the heartbeats are phased to (-1: none yet, multiples of the period)
        self._hb_anchor_ns = -1
        #: an NMT command came (bring-up): the next loop's first RPDO re-anchors them
        self._anchor_due = True

    def _home_q(self) -> tuple[float, float]:
        """Rest pose at power-on: the tool over the start of the configured path."""
        try:
            return self.robot.ik(*self.cfg.path.start_m, self.cfg.arm.elbow_sign)
        except TrialError:  # an unreachable start is the trial's problem, not the simulator's
            return (0.0, 0.5 * math.pi)

    # ------------------------------------------------------------------ bus

    def connect(self, bus: can.BusABC) -> None:
        """Send through ``bus`` and power the nodes on (boot-up messages)."""
        with self._lock:
            self._bus = bus
            self._send_frame = bus.send_frame if isinstance(bus, LocalBus) else None
            self.network.bus = bus
            wall = self._wall()
            for node in self.nodes:
                node.boot(self.time_ns, wall)
            q = self.arm.q_rad
            for i, d in enumerate(self.drives):
                d.resync(float(q[i]))

    def _send(self, cob_id: int, data: bytes) -> None:
        bus = self._bus
        if bus is None:
            return
        send_frame = self._send_frame
        try:
            if send_frame is not None:
                send_frame(cob_id, data)
            else:
                bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))
        except can.CanError as exc:
            log.warning("simulator: send 0x%03X failed: %s", cob_id, exc)

    def handle(self, msg: can.Message) -> None:
        """Process one received frame (any thread; serialised internally)."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        self.handle_data(msg.arbitration_id, False, msg.data, msg.timestamp)

    def handle_data(self, cob: int, extended: bool, data: bytes | bytearray, ts_s: float) -> None:
        """:meth:`handle` of a data frame given by its fields (a bus server's local port's
        ``on_data``: no Message object)."""
        if extended:
            return
        with self._lock:
            if cob == self._sync_id:
                self._on_sync()
            elif cob == NMT_COB_ID:
                self._on_nmt(data)
            elif _SDO_RX < cob <= _SDO_RX + 0x7F:
                node = self._by_id.get(cob - _SDO_RX)
                if node is not None and node.sdo_available:
                    self.network.notify(cob, bytearray(data), ts_s)  # as a Message holds it
                    if self._pending_silence_ms:
                        self._start_silence()
            elif HEARTBEAT_BASE < cob <= HEARTBEAT_BASE + 0x7F:
                sender = cob - HEARTBEAT_BASE
                if sender not in self._by_id:  # the master's (or another node's)
                    wall = self._wall()
                    for d in self.drives:
                        d.note_heartbeat(sender, wall)
            else:
                for d in self.drives:
                    if d.on_rpdo(cob, data):
                        if self._anchor_due and d.state is DriveState.OPERATION_ENABLED:
                            self._anchor_heartbeats()
                        if self._frame_loss is not None and d.target_permille != 0:
                            self._start_frame_loss()
                        break

    def _anchor_heartbeats(self) -> None:
        """The first RPDO to an enabled drive after an NMT command (a trial's control loop
        begins): every node sends its heartbeat now and then at this bus time plus whole
        periods, whatever bring-up's timing was (its SYNCs and wall-clock heartbeats vary
        from run to run)."""
        self._anchor_due = False
        self._hb_anchor_ns = t = self.time_ns
        for node in self.nodes:
            p = node.heartbeat_ms * 1_000_000
            if p > 0:
                node._last_hb_bus_ns = t - p  # the producer timer restarts: due now
                node.poll_heartbeat(t, 0)

    def _start_frame_loss(self) -> None:
        fl, self._frame_loss = self._frame_loss, None
        if fl is None or self._bus_faults is None:
            return
        self._drop_rate = fl.rate
        try:
            self._bus_faults(fl.rate, self._delay_s, 0.0, fl.seed)
        except BusError as exc:
            log.warning("simulator: frame loss %s refused: %s", fl.rate, exc)

    def _on_nmt(self, data: bytes | bytearray) -> None:
        try:
            command, target = decode_nmt(data)
        except FrameError:
            self.bad_frames += 1
            return
        wall = self._wall()
        self._anchor_due = True
        for node in self.nodes:
            if target in (0, node.node_id):
                node.on_nmt(command, self.time_ns, wall)

    def _on_sync(self) -> None:
        wall = self._wall()
        self.sync_count += 1
        t_ns = self.time_ns
        self.sensor.release_edges(t_ns)
        arm = self.arm
        q0, q1 = arm.q_list()
        tau0, tau1 = arm.tau_list()
        d1, d2 = self.drives
        d1.note_life_sign(wall)
        d1.sample(q0, tau0)
        d1.transmit()
        d2.note_life_sign(wall)
        d2.sample(q1, tau1)
        d2.transmit()
        demand = (d1.latch_demand(), d2.latch_demand())
        self.sensor.begin_period(t_ns)
        arm.step(demand, self._period_s, self.sensor.observe)
        self.time_ns = t_ns + self.period_ns
        q0, q1 = arm.q_list()
        dq0, dq1 = arm.dq_list()
        d1.check_motion(q0, dq0)
        d2.check_motion(q1, dq1)
        self._last_sync_wall_ns = wall
        self._beat_on_bus_clock()

    def _beat_on_bus_clock(self) -> None:
        """Heartbeats while SYNCs flow: at whole periods on the bus clock from the anchor
        (:meth:`_anchor_heartbeats`), whatever the history (a wall-clock heartbeat of
        bring-up does not shift the phase), and never on the wall clock (wall 0:
        :meth:`tick` takes over once SYNCs stop). So a lockstep trial's frames are the same
        on every run."""
        t = self.time_ns
        anchor = self._hb_anchor_ns if self._hb_anchor_ns >= 0 else 0
        for node in self.nodes:
            p = node.heartbeat_ms * 1_000_000
            if p > 0:
                bus_ns = t - (t - anchor) % p
                # poll_heartbeat's bus-clock test first (its wall-clock one, at wall 0, can
                # be due only if the last wall-clock heartbeat was p ago of time 0)
                if bus_ns - node._last_hb_bus_ns >= p or -node._last_hb_wall_ns >= p:
                    node.poll_heartbeat(bus_ns, 0)

    def tick(self) -> None:
        """Wall-clock housekeeping: heartbeats and drive cycles while no SYNC flows (while
        SYNCs flow both go with the bus clock, in :meth:`_on_sync`, so that a lockstep
        trial's automatic drive transitions, e.g. the end of a quick stop, fall on the same
        SYNC every run), and the communication-loss watchdog always (a gap between ticks
        beyond STALL_NS is the simulator's own stall and not counted as silence: the frames
        sent meanwhile wait in its socket), unless ``comm_watchdog`` is off: the in-process
        twin, where the controller steps the simulator in its own thread, so a host that
        stalls the controller stalls the bus with it and the silence is not a lost bus."""
        with self._lock:
            wall = self._wall()
            flowing = wall - self._last_sync_wall_ns < SYNC_FLOW_NS
            last, self._last_tick_wall_ns = self._last_tick_wall_ns, wall
            stall_ns = wall - last - int(TICK_S * 1e9) if last >= 0 else 0
            for d in self.drives:
                if not flowing or d.state is DriveState.FAULT_REACTION_ACTIVE:
                    d.tick()  # a fault reaction (e.g. the watchdog's) ends on the wall clock
                if self.comm_watchdog:
                    if stall_ns > STALL_NS:
                        d.excuse_silence(stall_ns)
                    d.check_comm(wall, LOCKSTEP_SILENCE_FACTOR if self.lockstep_master else 1)
            if flowing:
                return
            t = self.time_ns
            anchor = self._hb_anchor_ns if self._hb_anchor_ns >= 0 else 0
            for node in self.nodes:
                p = node.heartbeat_ms * 1_000_000
                if p > 0:  # the bus clock aligned as in _beat_on_bus_clock
                    node.poll_heartbeat(t - (t - anchor) % p, wall)

    # ------------------------------------------------------------------ threads

    def start_ticker(self) -> None:
        """Run :meth:`tick` every TICK_S in a daemon thread."""
        if self._ticker is not None:
            return
        self._running = True
        self._ticker = threading.Thread(target=self._tick_loop, name="sim-ticker", daemon=True)
        self._ticker.start()

    def _tick_loop(self) -> None:
        while self._running:
            time.sleep(TICK_S)
            try:
                self.tick()
            except Exception:  # keep the watchdog alive whatever one tick did
                log.exception("simulator tick failed")

    def attach(self, bus: can.BusABC) -> None:
        """Join a foreign bus: connect, then receive in a thread and tick on the wall clock.
        The bus is guarded (:class:`drivers.foreign.GuardedBus`): whatever the interface
        echoes of the nodes' own frames (udp_multicast all of them) never reaches them."""
        bus = GuardedBus(bus, OwnFrames(replies={_SDO_RX + n: _SDO_TX + n for n in self._by_id}))
        self.connect(bus)
        self._running = True
        self._rx = threading.Thread(target=self._rx_loop, args=(bus,), name="sim-rx", daemon=True)
        self._rx.start()
        self.start_ticker()

    def _rx_loop(self, bus: can.BusABC) -> None:
        while self._running:
            try:
                msg = bus.recv(0.05)
            except can.CanError as exc:
                log.error("simulator: bus receive failed: %s", exc)
                self._running = False
                return
            if msg is not None:
                self.handle(msg)

    def stop(self) -> None:
        """Stop the threads this simulator started (the bus stays open)."""
        self._running = False
        if self.simctl is not None:
            self.simctl.stop_injections()
        for t in (self._rx, self._ticker):
            if t is not None and t is not threading.current_thread():
                t.join(timeout=2.0)
        self._rx = self._ticker = None

    # ------------------------------------------------------------------ the world (sim control)

    def place_coin(self, coin_m: tuple[float, float] | None) -> None:
        with self._lock:
            self.sensor.place_coin(coin_m)

    def reset_arm(self, q_rad: tuple[float, float]) -> None:
        with self._lock:
            self.arm.reset(q_rad)
            for i, d in enumerate(self.drives):
                d.resync(float(q_rad[i]))
            self.sensor.forget_history()

    def trip_drive(self, node_id: int) -> bool:
        with self._lock:
            for d in self.drives:
                if d.node_id == node_id:
                    d.trip(DriveFault.COMMANDED)
                    return True
            return False

    def set_sensor_miss(self, miss: bool) -> None:
        with self._lock:
            self.sensor.miss = miss

    def false_trigger(self) -> None:
        with self._lock:
            self.sensor.false_trigger(self.time_ns)

    def silence_node(self, node_id: int) -> bool:
        with self._lock:
            if node_id == 0:
                for n in self.nodes:
                    n.silent = False
                return True
            node = self._by_id.get(node_id)
            if node is None or node is self.simctl:
                return False
            node.silent = True
            return True

    def reboot_node(self, node_id: int) -> bool:
        with self._lock:
            node = self._by_id.get(node_id)
            if node is None:
                return False
            node.boot(self.time_ns, self._wall())
            if isinstance(node, SimDrive):
                node.resync(float(self.arm.q_rad[self.drives.index(node)]))
            return True

    def set_bus_faults(
        self, *, drop_rate: float | None, silence_ms: float | None, delay_s: float | None
    ) -> bool:
        with self._lock:
            if self._bus_faults is None:
                return False
            if drop_rate is not None:
                self._drop_rate = drop_rate
            if delay_s is not None:
                self._delay_s = delay_s
            if drop_rate is not None or delay_s is not None:
                try:
                    self._bus_faults(self._drop_rate, self._delay_s, 0.0)
                except BusError:
                    return False
            if silence_ms:
                # begins after the answer of the SDO write that asked for it (handle()), so
                # that the answer is not the burst's first victim
                self._pending_silence_ms = silence_ms
            return True

    def _start_silence(self) -> None:
        ms, self._pending_silence_ms = self._pending_silence_ms, 0.0
        if self._bus_faults is not None:
            try:
                self._bus_faults(self._drop_rate, self._delay_s, ms)
            except BusError as exc:
                log.warning("simulator: silence burst of %s ms refused: %s", ms, exc)

    def set_model(self, mass_scale: float, friction_scale: float) -> None:
        with self._lock:
            self.robot = true_robot(self.cfg, mass_scale, friction_scale)
            self.mass_scale, self.friction_scale = mass_scale, friction_scale
            self.arm.set_robot(self.robot)
            self.sensor.robot = self.robot

    def set_sensor_noise(self, noise_m: float) -> None:
        self.sensor.noise_m = noise_m

    def send_foreign(self, cob_id: int, data: bytes) -> None:
        """One frame of another producer on this bus (sim-control 0x2005): every other client
        receives it, and so do the simulated nodes, as from any other node."""
        self._send(cob_id, data)
        self.handle(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def set_lockstep_master(self, lockstep: bool) -> None:
        """The master's pacing (sim-control 0x2006:1): lockstep stretches the drives'
        watchdog by LOCKSTEP_SILENCE_FACTOR, realtime keeps it as on real drives."""
        if lockstep != self.lockstep_master:
            log.info("master pacing: %s", "lockstep" if lockstep else "realtime")
        self.lockstep_master = lockstep

    def client_left(self) -> None:
        """A bus client disconnected (perhaps a killed lockstep master): watchdog as usual."""
        self.set_lockstep_master(False)

    def model(self) -> tuple[float, float, float]:
        """(mass scale, friction scale, sensor noise [m]) in effect."""
        return self.mass_scale, self.friction_scale, self.sensor.noise_m

    def coin(self) -> tuple[float, float] | None:
        return self.sensor.coin_m

    def true_state(self) -> TrueState:
        with self._lock:
            q = self.arm.q_rad
            dq = self.arm.dq_rad_s
            x, y = self.robot.tool_position(q)
            d = self.sensor.distance_at((float(q[0]), float(q[1])))
            return TrueState(
                q_rad=(float(q[0]), float(q[1])),
                dq_rad_s=(float(dq[0]), float(dq[1])),
                tool_m=(x, y),
                coin_distance_m=d if math.isfinite(d) else -1.0,
                time_ns=self.time_ns,
                sensor_on=self.sensor.output,
                sync_count=self.sync_count,
                sensor_edges=len(self.sensor.edges),
            )
