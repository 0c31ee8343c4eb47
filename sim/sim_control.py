"""The simulation-control node (node ``cfg.sim_control.node_id`` = 0x7D; simulator only).

A trial tool places the coin over SDO the way it would prompt a person on real hardware;
tests inject faults and read the true state. EDS: ``drivers/data/seeker_simctl.eds``.
Manufacturer-specific objects (REAL32 in SI units):

======  ===  =====================================================================
index   sub  meaning
======  ===  =====================================================================
0x2001  1,2  coin centre x_m, y_m (REAL32, rw)
        3    present (UNSIGNED8): write 1 = place the coin at (x_m, y_m), 0 = remove
0x2002  1,2  q1_rad, q2_rad (REAL32, rw)
        3    apply (UNSIGNED8): write 1 = put the arm at rest at (q1, q2)
0x2003  1    drive fault: write a drive's node id, that drive trips (EMCY 0x5000)
        2    sensor miss: 1 = the sensor never switches on, 0 = normal
        3    false trigger: write 1 = a 2 ms spurious output pulse now
        4    silence node id: that node sends nothing from now on (0 = un-silence all)
        5    frame drop rate [per mille] of the bus model (UNSIGNED16)
        6    silence burst [ms]: the bus drops everything for that long (UNSIGNED16)
        7    reboot node id: that node resets (boot-up message, PRE-OPERATIONAL)
        8    added bus latency [µs] (UNSIGNED32)
             (5, 6, 8 need the embedded bus server; otherwise SDO abort 0x08000022)
0x2004  1,2  model perturbation: mass scale, friction scale (REAL32 > 0 / >= 0)
        3    sensor noise standard deviation [m] (REAL32)
0x2005  1    foreign SYNC producer: another node sends SYNC every that many ms of wall
             clock (UNSIGNED16; 0 = stop)
        2    foreign RPDO COB-ID: another node sends on it (UNSIGNED16 1..0x7FF; 0 = stop)
        3,4  that RPDO's value (INTEGER16 little-endian, default 1000 per mille) and
             period [ms] (UNSIGNED16, default 2), read when sub 2 is written
        5    duration [ms] of the foreign producers started next (UNSIGNED32; 0 = until
             stopped). Their frames reach every other client and the simulated nodes
             (:class:`ForeignProducer`).
0x2006  1    master pacing (UNSIGNED8): 0 realtime (the drives' communication watchdog
             on the wall clock, as on real drives; the default), 1 lockstep: the master
             does not keep real time (a trial waits for every answer, a loaded host may
             stall it for a second), so the watchdog allows LOCKSTEP_SILENCE_FACTOR times
             ``comm_timeout_ms`` and counts the normal time again once a client of the
             bus server leaves (a killed master's connection closes: its drives trip as
             before)
0x2010  1-7  true state (ro REAL32): q1, q2 [rad], dq1, dq2 [rad/s], tool x, y [m],
             distance sensor axis -> coin centre [m] (-1 without a coin)
        8    simulated time [ns] (UNSIGNED64)     9  sensor output (UNSIGNED8)
        10   SYNC count (UNSIGNED32)              11 sensor output edges (UNSIGNED32)
0x2011  0    the same 11 values packed as struct ``<7fQBII`` (ro DOMAIN, one transfer)
======  ===  =====================================================================

:class:`SimControlClient` wraps these for the trial tool and tests.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import can
import canopen
from canopen.objectdictionary import ObjectDictionary

from drivers.cia301 import connect_network, release_network
from drivers.config import SimControlConfig
from drivers.errors import DeviceError
from drivers.sdo import eds_path
from sim.node import SendFn, SimNode

OBJ_COIN = 0x2001
OBJ_ARM_RESET = 0x2002
OBJ_FAULTS = 0x2003
OBJ_MODEL = 0x2004
OBJ_FOREIGN = 0x2005
OBJ_MASTER = 0x2006
OBJ_TRUE_STATE = 0x2010
OBJ_TRUE_STATE_PACKED = 0x2011

#: layout of 0x2011
TRUE_STATE_LAYOUT = struct.Struct("<7fQBII")

#: the packaged EDS of this node
EDS_PATH = str(eds_path("simctl"))

_ABORT_DEVICE_STATE = 0x08000022
_ABORT_NO_OBJECT = 0x06020000
#: SDO request retries of the client (a frame-drop fault may swallow requests or answers)
SDO_RETRIES = 8
#: how long the client waits for an answer before it retries [s]: canopen's 0.3 s is less
#: than a simulator on a loaded host may take, and a retry sent while the late answer is on
#: its way breaks a segmented transfer ("Unexpected response 0x41")
SDO_RESPONSE_TIMEOUT_S = 1.0


@dataclass(frozen=True)
class TrueState:
    """What only the simulator knows (SI units)."""

    q_rad: tuple[float, float]
    dq_rad_s: tuple[float, float]
    tool_m: tuple[float, float]
    #: sensor axis to coin centre [m]; -1 without a coin
    coin_distance_m: float
    time_ns: int
    sensor_on: bool
    sync_count: int
    sensor_edges: int

    def pack(self) -> bytes:
        """The 0x2011 representation (REAL32 values, so rounded to float32)."""
        return TRUE_STATE_LAYOUT.pack(
            *self.q_rad,
            *self.dq_rad_s,
            *self.tool_m,
            self.coin_distance_m,
            self.time_ns,
            int(self.sensor_on),
            self.sync_count,
            self.sensor_edges,
        )

    @classmethod
    def unpack(cls, data: bytes) -> TrueState:
        if len(data) != TRUE_STATE_LAYOUT.size:
            raise DeviceError(
                f"true state object 0x2011 has {len(data)} bytes, expected {TRUE_STATE_LAYOUT.size}"
            )
        q1, q2, w1, w2, x, y, d, t, on, k, e = TRUE_STATE_LAYOUT.unpack(data)
        return cls((q1, q2), (w1, w2), (x, y), d, t, bool(on), k, e)


class World(Protocol):
    """What the simulation-control node acts on (implemented by sim.simulator.Simulator)."""

    def place_coin(self, coin_m: tuple[float, float] | None) -> None: ...
    def reset_arm(self, q_rad: tuple[float, float]) -> None: ...
    def trip_drive(self, node_id: int) -> bool: ...
    def set_sensor_miss(self, miss: bool) -> None: ...
    def false_trigger(self) -> None: ...
    def silence_node(self, node_id: int) -> bool: ...
    def reboot_node(self, node_id: int) -> bool: ...
    def set_bus_faults(
        self, *, drop_rate: float | None, silence_ms: float | None, delay_s: float | None
    ) -> bool: ...
    def set_model(self, mass_scale: float, friction_scale: float) -> None: ...
    def set_sensor_noise(self, noise_m: float) -> None: ...
    def send_foreign(self, cob_id: int, data: bytes) -> None: ...
    def set_lockstep_master(self, lockstep: bool) -> None: ...
    def model(self) -> tuple[float, float, float]: ...
    def coin(self) -> tuple[float, float] | None: ...
    def true_state(self) -> TrueState: ...


class ForeignProducer:
    """Another producer on the bus (fault injection): ``send(cob_id, data)`` every
    ``period_s`` of wall clock, from now for ``duration_s`` (0 = until :meth:`stop`), in a
    daemon thread. ``sent`` counts the frames."""

    def __init__(
        self,
        send: Callable[[int, bytes], None],
        cob_id: int,
        data: bytes,
        period_s: float,
        duration_s: float = 0.0,
    ) -> None:
        self.cob_id = cob_id
        self.data = data
        self.period_s = period_s
        self.duration_s = duration_s
        self.sent = 0
        self._send = send
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=self._run, name=f"sim-foreign-0x{cob_id:03X}", daemon=True
        )
        self._thread.start()

    def _run(self) -> None:
        start = time.monotonic()
        end = start + self.duration_s if self.duration_s > 0 else math.inf
        k = 0
        while not self._stop.is_set() and time.monotonic() < end:
            try:
                self._send(self.cob_id, self.data)
            except Exception:  # a closed bus: the producer is gone with it
                return
            self.sent += 1
            k += 1
            self._stop.wait(max(0.0, start + k * self.period_s - time.monotonic()))

    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def stop(self, join_s: float = 0.0) -> None:
        """Stop sending (wait up to ``join_s`` for the thread: never while holding a lock
        the sending thread may need)."""
        self._stop.set()
        if join_s > 0 and self._thread is not threading.current_thread():
            self._thread.join(join_s)


class SimControlNode(SimNode):
    """The node itself (see the module docstring)."""

    def __init__(
        self,
        cfg: SimControlConfig,
        od: ObjectDictionary,
        network: canopen.Network,
        send: SendFn,
        world: World,
        sync_cob_id: int = 0x080,
    ) -> None:
        super().__init__(cfg.node_id, od, network, send, identity=cfg.identity, heartbeat_ms=0)
        self.world = world
        self.sync_cob_id = sync_cob_id
        #: the running foreign producers: "sync" and "rpdo"
        self.foreign: dict[str, ForeignProducer] = {}

    def on_reset_communication(self) -> None:
        self.store_identity_and_pdos(())

    def read_object(self, index: int, subindex: int) -> int | float | bytes | None:
        if index == OBJ_MODEL and 1 <= subindex <= 3:
            return self.world.model()[subindex - 1]
        if index == OBJ_COIN and subindex == 3:
            return int(self.world.coin() is not None)
        if index == OBJ_COIN and subindex in (1, 2):
            coin = self.world.coin()
            return None if coin is None else coin[subindex - 1]
        if index == OBJ_TRUE_STATE_PACKED:
            return self.world.true_state().pack()
        if index == OBJ_TRUE_STATE and subindex > 0:
            s = self.world.true_state()
            values: tuple[int | float, ...] = (
                *s.q_rad,
                *s.dq_rad_s,
                *s.tool_m,
                s.coin_distance_m,
                s.time_ns,
                int(s.sensor_on),
                s.sync_count,
                s.sensor_edges,
            )
            return values[subindex - 1] if subindex <= len(values) else None
        return None

    def write_object(self, index: int, subindex: int, value: int | float | str | bytes) -> None:
        if isinstance(value, str | bytes):
            raise self.refuse_value()
        if index in (OBJ_TRUE_STATE, OBJ_TRUE_STATE_PACKED):
            raise canopen.SdoAbortedError(0x06010002)
        if (
            index in (OBJ_COIN, OBJ_ARM_RESET, OBJ_MODEL)
            and subindex in (1, 2)
            and not math.isfinite(value)
        ):
            raise self.refuse_value()
        if index == OBJ_COIN and subindex == 3:
            if value == 1:
                self.world.place_coin(
                    (float(self.stored(OBJ_COIN, 1)), float(self.stored(OBJ_COIN, 2)))
                )
            elif value == 0:
                self.world.place_coin(None)
            else:
                raise self.refuse_value()
        elif index == OBJ_ARM_RESET and subindex == 3:
            if value != 1:
                raise self.refuse_value()
            self.world.reset_arm(
                (float(self.stored(OBJ_ARM_RESET, 1)), float(self.stored(OBJ_ARM_RESET, 2)))
            )
        elif index == OBJ_FAULTS:
            self._fault(subindex, int(value))
        elif index == OBJ_MODEL:
            self._model(subindex, float(value))
        elif index == OBJ_FOREIGN:
            self._foreign(subindex, int(value))
        elif index == OBJ_MASTER and subindex == 1:
            if value not in (0, 1):
                raise self.refuse_value()
            self.world.set_lockstep_master(bool(value))

    def _fault(self, sub: int, value: int) -> None:
        w = self.world
        ok = True
        if sub == 1:
            ok = w.trip_drive(value)
        elif sub == 2:
            ok = value in (0, 1)
            if ok:
                w.set_sensor_miss(bool(value))
        elif sub == 3:
            if value == 1:
                w.false_trigger()
        elif sub == 4:
            ok = w.silence_node(value)
        elif sub == 5:
            ok = value <= 1000
            if ok and not w.set_bus_faults(drop_rate=value / 1000.0, silence_ms=None, delay_s=None):
                raise canopen.SdoAbortedError(_ABORT_DEVICE_STATE)
        elif sub == 6:
            if not w.set_bus_faults(drop_rate=None, silence_ms=float(value), delay_s=None):
                raise canopen.SdoAbortedError(_ABORT_DEVICE_STATE)
        elif sub == 7:
            ok = w.reboot_node(value)
        elif sub == 8:
            ok = value <= 10_000_000
            if ok and not w.set_bus_faults(drop_rate=None, silence_ms=None, delay_s=value * 1e-6):
                raise canopen.SdoAbortedError(_ABORT_DEVICE_STATE)
        if not ok:
            raise self.refuse_value()

    def _foreign(self, sub: int, value: int) -> None:
        """0x2005: start or stop a foreign SYNC (sub 1) or RPDO (sub 2) producer."""
        if sub not in (1, 2):
            return  # 3..5 are parameters, stored as written
        if not 0 <= value <= (0xFFFF if sub == 1 else 0x7FF):
            raise self.refuse_value()
        key = "sync" if sub == 1 else "rpdo"
        old = self.foreign.pop(key, None)
        if old is not None:
            old.stop()
        if value == 0:
            return
        duration_s = int(self.stored(OBJ_FOREIGN, 5)) / 1000.0
        if sub == 1:
            cob, data, period_ms = self.sync_cob_id, b"", value
        else:
            raw = int(self.stored(OBJ_FOREIGN, 3))
            cob, data = value, struct.pack("<h", raw)
            period_ms = int(self.stored(OBJ_FOREIGN, 4))
            if period_ms <= 0:
                raise self.refuse_value()
        self.foreign[key] = ForeignProducer(
            self.world.send_foreign, cob, data, period_ms / 1000.0, duration_s
        )

    def stop_injections(self, join_s: float = 1.0) -> None:
        """Stop every foreign producer (the simulator stops)."""
        for producer in self.foreign.values():
            producer.stop(join_s)
        self.foreign.clear()

    def _model(self, sub: int, value: float) -> None:
        mass, friction, _ = self.world.model()
        if sub == 1:
            if not value > 0:
                raise self.refuse_value()
            self.world.set_model(value, friction)
        elif sub == 2:
            if not value >= 0:
                raise self.refuse_value()
            self.world.set_model(mass, value)
        elif sub == 3:
            if not value >= 0:
                raise self.refuse_value()
            self.world.set_sensor_noise(value)


class SimControlClient:
    """Typed access to the simulation-control node over SDO (canopen RemoteNode).

    ``network_or_bus``: a connected ``canopen.Network`` (the node is added to it), or a
    python-can bus (a Network connected on it, canopen's notifier: :meth:`close` stops that
    notifier but leaves the bus open). Every failure is a
    :class:`~drivers.errors.DeviceError` naming the object.
    """

    def __init__(self, network_or_bus: canopen.Network | can.BusABC, node_id: int = 0x7D) -> None:
        self._own = not isinstance(network_or_bus, canopen.Network)
        if isinstance(network_or_bus, canopen.Network):
            self.network = network_or_bus
        else:
            self.network = connect_network(network_or_bus)
        self.node_id = node_id
        self.node = canopen.RemoteNode(node_id, EDS_PATH)
        # fault injection talks over a lossy bus: retry a lost SDO request a few times
        self.node.sdo.MAX_RETRIES = SDO_RETRIES
        self.node.sdo.RESPONSE_TIMEOUT = SDO_RESPONSE_TIMEOUT_S
        self.network.add_node(self.node)

    def close(self) -> None:
        if self._own:
            release_network(self.network)

    def __enter__(self) -> SimControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---- SDO helpers

    def _write(self, index: int, sub: int, value: int | float, absent_ok: bool = False) -> bool:
        """Write index:sub; False (instead of DeviceError) when ``absent_ok`` and the
        simulator has no such object."""
        try:
            self.node.sdo[index][sub].raw = value
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            if absent_ok and getattr(exc, "code", None) == _ABORT_NO_OBJECT:
                return False
            raise DeviceError(
                f"simulation control 0x{index:04X}:{sub} = {value!r} failed: {exc}", self.node_id
            ) from None
        return True

    def _upload(self, index: int) -> bytes:
        try:
            data: bytes = self.node.sdo.upload(index, 0)
            return data
        except (canopen.SdoAbortedError, canopen.SdoCommunicationError) as exc:
            raise DeviceError(
                f"simulation control 0x{index:04X} read failed: {exc}", self.node_id
            ) from None

    # ---- the world

    def place_coin(self, x_m: float, y_m: float) -> None:
        """Put the coin centre at (x, y) [m]."""
        self._write(OBJ_COIN, 1, x_m)
        self._write(OBJ_COIN, 2, y_m)
        self._write(OBJ_COIN, 3, 1)

    def remove_coin(self) -> None:
        self._write(OBJ_COIN, 3, 0)

    def declare_pacing(self, lockstep: bool) -> bool:
        """Tell the simulator how this master paces its SYNCs (0x2006:1): lockstep, and a
        host that stalls it does not trip the drives' communication watchdog. False when the
        simulator has no such object (an older one: its watchdog stays on the wall clock)."""
        return self._write(OBJ_MASTER, 1, int(lockstep), absent_ok=True)

    def reset_arm(self, q1_rad: float, q2_rad: float) -> None:
        """Put the arm at rest at joint angles (q1, q2) [rad]."""
        self._write(OBJ_ARM_RESET, 1, q1_rad)
        self._write(OBJ_ARM_RESET, 2, q2_rad)
        self._write(OBJ_ARM_RESET, 3, 1)

    def inject(
        self,
        *,
        drive_fault: int | None = None,
        sensor_miss: bool | None = None,
        false_trigger: bool = False,
        silence_node: int | None = None,
        drop_rate_permille: int | None = None,
        silence_burst_ms: int | None = None,
        reboot_node: int | None = None,
        latency_us: int | None = None,
    ) -> None:
        """Inject faults (see the module docstring, object 0x2003); None leaves one alone."""
        if drive_fault is not None:
            self._write(OBJ_FAULTS, 1, drive_fault)
        if sensor_miss is not None:
            self._write(OBJ_FAULTS, 2, int(sensor_miss))
        if false_trigger:
            self._write(OBJ_FAULTS, 3, 1)
        if silence_node is not None:
            self._write(OBJ_FAULTS, 4, silence_node)
        if drop_rate_permille is not None:
            self._write(OBJ_FAULTS, 5, drop_rate_permille)
        if silence_burst_ms is not None:
            self._write(OBJ_FAULTS, 6, silence_burst_ms)
        if reboot_node is not None:
            self._write(OBJ_FAULTS, 7, reboot_node)
        if latency_us is not None:
            self._write(OBJ_FAULTS, 8, latency_us)

    def foreign(
        self,
        *,
        sync_period_ms: int | None = None,
        rpdo_cob_id: int | None = None,
        rpdo_value: int = 1000,
        rpdo_period_ms: int = 2,
        duration_ms: int = 0,
    ) -> None:
        """Start (or with 0 stop) another producer on the bus: a SYNC every
        ``sync_period_ms``, or ``rpdo_value`` (INTEGER16) on ``rpdo_cob_id`` every
        ``rpdo_period_ms``, for ``duration_ms`` (0 = until stopped); object 0x2005."""
        self._write(OBJ_FOREIGN, 5, duration_ms)
        if sync_period_ms is not None:
            self._write(OBJ_FOREIGN, 1, sync_period_ms)
        if rpdo_cob_id is not None:
            self._write(OBJ_FOREIGN, 3, rpdo_value)
            self._write(OBJ_FOREIGN, 4, rpdo_period_ms)
            self._write(OBJ_FOREIGN, 2, rpdo_cob_id)

    def set_model(self, mass_scale: float = 1.0, friction_scale: float = 1.0) -> None:
        """Perturb the simulated arm (1.0 = nominal)."""
        self._write(OBJ_MODEL, 2, friction_scale)
        self._write(OBJ_MODEL, 1, mass_scale)

    def set_sensor_noise(self, noise_m: float) -> None:
        self._write(OBJ_MODEL, 3, noise_m)

    def true_state(self) -> TrueState:
        """The simulator's true state (one segmented SDO transfer of 0x2011)."""
        return TrueState.unpack(self._upload(OBJ_TRUE_STATE_PACKED))
