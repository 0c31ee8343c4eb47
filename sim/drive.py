"""A simulated CiA 402 servo drive in cyclic synchronous torque mode (mode 10).

Behaviour, per CiA 301/402 and as a real CST drive does it:

- **State machine**: :func:`drivers.cia402.next_state` runs on every controlword received
  (SDO 0x6040 or the event-driven RPDO) and once per SYNC (the drive's own cycle, which
  completes multi-step commands and the automatic transitions). Fault reset = rising edge of
  controlword bit 7. A fault enters FAULT REACTION ACTIVE (torque off at once), then FAULT.
- **Torque**: target torque 0x6071 [per mille of rated torque 0x6076] is latched from the
  RPDO (or SDO) and becomes the demand at the NEXT SYNC, clamped to ±0x6072. The motors follow
  the demand with a first-order current loop (``DriveConfig.current_loop_tau_s``, integrated
  by :class:`sim.arm.ArmSim`). No torque unless OPERATION ENABLED in mode 10; QUICK STOP
  ACTIVE = zero torque, then SWITCH ON DISABLED once stopped (0x605A option codes 1-4; 5-8
  stay in QUICK STOP ACTIVE). Rated torque 0x6076 [mN·m] is a motor constant. Leaving
  OPERATION ENABLED or NMT OPERATIONAL clears the latched target (re-enabling never applies
  a stale torque).
- **Feedback** sampled at each SYNC: position 0x6064 = the 20-bit encoder [counts] (nearest
  count), velocity 0x606C = difference of counts over the period through a first-order low
  pass (``DriveConfig.velocity_filter_s``) [counts/s], torque actual 0x6077 = the
  current-loop output [per mille], statusword 0x6041. TPDOs are sent on every n-th SYNC
  per their transmission type, only in NMT OPERATIONAL. SDO reads return the last sample.
- **Faults** (EMCY 0x080 + id, statusword fault bit, error code 0x603F): demand above 0x6072
  held longer than ``overtorque_fault_s`` (0x2310), |speed| above ``overspeed_rad_s``
  (0x8400), joint outside its limits (0xFF01), a commanded fault from the simulation-control
  node (0x5000), communication loss: no SYNC, no RPDO of its own and no master heartbeat for
  ``comm_timeout_ms`` of wall clock while OPERATION ENABLED (the SYNC and RPDO deadline
  monitoring of CiA 301), or a heartbeat missed by the
  heartbeat consumer 0x1016 (0x8130). A fault reset sends
  the EMCY "error reset" (0x0000). An RPDO of the wrong length is ignored and answered with
  EMCY 0x8210 (CiA 301), without a fault.

The cyclic methods (:meth:`SimDrive.sample`, :meth:`SimDrive.transmit`,
:meth:`SimDrive.latch_demand`, :meth:`SimDrive.check_motion`) never raise.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from enum import Enum

import canopen
from canopen.objectdictionary import ObjectDictionary

from drivers.cia402 import (
    SW_INTERNAL_LIMIT,
    DriveState,
    Obj,
    OperationMode,
    next_state,
    statusword_for,
)
from drivers.config import DriveConfig, PdoConfig
from drivers.emcy import EmcyCode, ErrorRegister
from drivers.errors import ConfigError
from drivers.nmt import NmtState
from drivers.pdo import PdoCodec
from drivers.units import DriveUnits
from sim.node import SendFn, SimNode

log = logging.getLogger(__name__)

#: CiA 402 error code "velocity speed controller" (over-speed); not in drivers.emcy.EmcyCode
EMCY_OVERSPEED = 0x8400
#: a joint slower than this has stopped (end of a quick stop) [rad/s]
_STOPPED_RAD_S = 0.01
#: CiA 402 position encoder resolution (sub 1 increments, sub 2 motor revolutions)
_OBJ_ENCODER_RESOLUTION = 0x608F
#: 0x6502 bit of cyclic synchronous torque mode
_SUPPORTS_CST = 1 << 9


class DriveFault(Enum):
    """Why a drive is in FAULT: (EMCY error code, error register bits)."""

    OVER_TORQUE = (int(EmcyCode.OVER_CURRENT), int(ErrorRegister.CURRENT))
    OVER_SPEED = (EMCY_OVERSPEED, int(ErrorRegister.DEVICE_PROFILE))
    POSITION_LIMIT = (int(EmcyCode.POSITION_LIMIT), int(ErrorRegister.MANUFACTURER))
    COMMANDED = (int(EmcyCode.DEVICE_HARDWARE), int(ErrorRegister.GENERIC))
    COMMUNICATION = (int(EmcyCode.HEARTBEAT), int(ErrorRegister.COMMUNICATION))

    @property
    def emcy_code(self) -> int:
        return self.value[0]

    @property
    def register_bits(self) -> int:
        return self.value[1]


_POWERED = (DriveState.OPERATION_ENABLED, DriveState.QUICK_STOP_ACTIVE)
_LIVE_TPDO_OBJECTS = (
    Obj.POSITION_ACTUAL,
    Obj.VELOCITY_ACTUAL,
    Obj.STATUSWORD,
    Obj.TORQUE_ACTUAL,
    Obj.MODES_OF_OPERATION_DISPLAY,
    Obj.ERROR_CODE,
)
_RPDO_OBJECTS = (Obj.TARGET_TORQUE, Obj.CONTROLWORD, Obj.MODES_OF_OPERATION)


#: statusword_for(state) per state (the cyclic sample reads it every SYNC)
_STATUSWORD: dict[DriveState, int] = {st: statusword_for(st) for st in DriveState}
#: the live objects' indices as plain ints (dict keys read every SYNC)
_POS = int(Obj.POSITION_ACTUAL)
_VEL = int(Obj.VELOCITY_ACTUAL)
_SW = int(Obj.STATUSWORD)
_TQ = int(Obj.TORQUE_ACTUAL)
_MODE_DISPLAY = int(Obj.MODES_OF_OPERATION_DISPLAY)
_ERR = int(Obj.ERROR_CODE)


def _wrap_i32(value: int) -> int:
    return ((value + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def _clamp(value: int, limit: int) -> int:
    return -limit if value < -limit else (limit if value > limit else value)


class _Tpdo:
    __slots__ = ("cob_id", "codec", "counter", "every_n", "objects", "pack")

    def __init__(self, codec: PdoCodec) -> None:
        self.codec = codec
        self.cob_id = codec.cob_id
        self.pack = codec.layout.pack
        self.every_n = codec.every_n_syncs
        self.objects = tuple(idx for idx, _, _ in codec.mapping)
        self.counter = 0


class SimDrive(SimNode):
    """One simulated servo drive (see the module docstring)."""

    def __init__(
        self,
        cfg: DriveConfig,
        od: ObjectDictionary,
        network: canopen.Network,
        send: SendFn,
        *,
        period_ns: int,
        joint_limits_rad: tuple[float, float],
        wall_clock_ns: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        super().__init__(
            cfg.node_id, od, network, send, identity=cfg.identity, heartbeat_ms=cfg.heartbeat_ms
        )
        self.cfg = cfg
        #: the drive's unit conversions (drivers.units, shared with the controller)
        self.units = DriveUnits(cfg)
        self.period_ns = period_ns
        self._period_s = period_ns * 1e-9
        self._alpha = self._period_s / (self._period_s + cfg.velocity_filter_s)
        self._limits = joint_limits_rad
        self._wall = wall_clock_ns
        assert cfg.rpdo_torque and cfg.rpdo_control and cfg.tpdo_motion and cfg.tpdo_status
        self._pdo_cfgs = (
            (cfg.rpdo_torque, True),
            (cfg.rpdo_control, True),
            (cfg.tpdo_motion, False),
            (cfg.tpdo_status, False),
        )
        self._rpdos: dict[int, PdoCodec] = {}
        self._tpdos: list[_Tpdo] = []
        self._compile_pdos([cfg.rpdo_torque, cfg.rpdo_control], [cfg.tpdo_motion, cfg.tpdo_status])
        self._live: dict[int, int] = dict.fromkeys(_LIVE_TPDO_OBJECTS, 0)
        # application state (reset by on_reset_application)
        self.state = DriveState.NOT_READY_TO_SWITCH_ON
        self.fault: DriveFault | None = None
        self.mode = int(OperationMode.NO_MODE)
        self.max_torque_permille = cfg.max_torque_permille
        self.target_permille = 0
        self.demand_permille = 0
        self.limited = False
        self._cw = 0
        #: a (state, controlword) next_state keeps (with an unchanged controlword)
        self._steady_state: DriveState | None = None
        self._steady_cw = -1
        self._over_ns = 0
        self._counts = 0
        self._velocity_cps = 0.0
        self._last_life_ns = 0
        self._consumer_node = 0
        self._consumer_ms = 0
        self._consumer_last_ns = 0
        #: counters for tests and diagnostics
        self.rpdo_length_errors = 0
        self.on_reset_application()

    # ---- lifecycle hooks

    def on_reset_application(self) -> None:
        self.state = DriveState.NOT_READY_TO_SWITCH_ON
        self.fault = None
        self.mode = int(OperationMode.NO_MODE)
        self.max_torque_permille = self.cfg.max_torque_permille
        self.target_permille = 0
        self.demand_permille = 0
        self._cw = 0
        self._over_ns = 0
        self._consumer_node = self._consumer_ms = self._consumer_last_ns = 0
        self.store(Obj.RATED_TORQUE, 0, round(self.cfg.rated_torque_nm * 1000.0))
        self.store(Obj.MAX_TORQUE, 0, self.cfg.max_torque_permille)
        self.store(Obj.SUPPORTED_DRIVE_MODES, 0, _SUPPORTS_CST)
        # position encoder resolution (increments per motor revolution), when the EDS has it
        self.store(_OBJ_ENCODER_RESOLUTION, 1, self.cfg.encoder_counts_per_rev)
        self.store(_OBJ_ENCODER_RESOLUTION, 2, 1)
        # transition 1 (automatic): the drive is ready once its self-test is done
        self.state = next_state(self.state, 0, 0)

    def on_reset_communication(self) -> None:
        self.store_identity_and_pdos(self._pdo_cfgs)
        cfg = self.cfg
        assert cfg.rpdo_torque and cfg.rpdo_control and cfg.tpdo_motion and cfg.tpdo_status
        self._compile_pdos([cfg.rpdo_torque, cfg.rpdo_control], [cfg.tpdo_motion, cfg.tpdo_status])
        self.pdo_dirty = False

    def on_nmt_state(self, old: NmtState, new: NmtState) -> None:
        if old is NmtState.OPERATIONAL:
            self.target_permille = 0  # no PDOs, no torque demand
        if new is NmtState.OPERATIONAL:
            if self.pdo_dirty:
                self.pdo_dirty = False
                try:
                    self._compile_pdos(self.pdos_from_store(True), self.pdos_from_store(False))
                except ConfigError as exc:  # checked entry by entry on write: should not happen
                    log.warning("drive %d keeps its previous PDOs: %s", self.node_id, exc)
            for t in self._tpdos:
                t.counter = 0

    def mappable(self, index: int, is_rpdo: bool) -> bool:
        return index in (_RPDO_OBJECTS if is_rpdo else _LIVE_TPDO_OBJECTS)

    def _compile_pdos(self, rpdos: list[PdoConfig], tpdos: list[PdoConfig]) -> None:
        """Compile the PDO codecs (ConfigError when an object cannot be mapped)."""
        compiled_rx: dict[int, PdoCodec] = {}
        compiled_tx: list[_Tpdo] = []
        for pdos, is_rpdo in ((rpdos, True), (tpdos, False)):
            for pdo in pdos:
                codec = PdoCodec.from_config(pdo)
                for idx, _, _ in codec.mapping:
                    if not self.mappable(idx, is_rpdo):
                        allowed = _RPDO_OBJECTS if is_rpdo else _LIVE_TPDO_OBJECTS
                        kind = "rpdo" if is_rpdo else "tpdo"
                        raise ConfigError(
                            f"nodes.{self.cfg.name} {kind} 0x{pdo.cob_id:03X}",
                            f"0x{idx:04X}",
                            f"map only {[f'0x{i:04X}' for i in allowed]}",
                        )
                if is_rpdo:
                    compiled_rx[pdo.cob_id] = codec
                else:
                    compiled_tx.append(_Tpdo(codec))
        self._rpdos = compiled_rx
        self._tpdos = compiled_tx

    # ---- object dictionary

    def read_object(self, index: int, subindex: int) -> int | float | bytes | None:
        if index in self._live:
            if index == Obj.STATUSWORD:
                return self.statusword()
            if index == Obj.MODES_OF_OPERATION_DISPLAY:
                return self.mode
            if index == Obj.ERROR_CODE:
                return self.fault.emcy_code if self.fault else 0
            return self._live[index]
        if index == Obj.MODES_OF_OPERATION:
            return self.mode
        if index == Obj.TARGET_TORQUE:
            return self.target_permille
        if index == Obj.MAX_TORQUE:
            return self.max_torque_permille
        return None

    def write_object(self, index: int, subindex: int, value: int | float | str | bytes) -> None:
        if not isinstance(value, int):
            return
        if index == Obj.CONSUMER_HEARTBEAT_TIME and subindex == 1:
            self._consumer_node = (value >> 16) & 0x7F
            self._consumer_ms = value & 0xFFFF
            self._consumer_last_ns = 0
        elif index == Obj.CONTROLWORD:
            self.on_controlword(value)
        elif index == Obj.MODES_OF_OPERATION:
            if value not in (int(OperationMode.NO_MODE), int(OperationMode.CYCLIC_SYNC_TORQUE)):
                raise self.refuse_value()
            self.mode = value
        elif index == Obj.TARGET_TORQUE:
            self.target_permille = value
        elif index == Obj.MAX_TORQUE:
            if not 0 <= value <= self.cfg.max_torque_permille:
                raise self.refuse_value()
            self.max_torque_permille = value
        elif index == Obj.RATED_TORQUE:
            # a motor constant: a master may write it back to confirm, never change it
            if value != round(self.cfg.rated_torque_nm * 1000.0):
                raise self.refuse_value()
        elif index in (Obj.POSITION_ACTUAL, Obj.VELOCITY_ACTUAL, Obj.TORQUE_ACTUAL, Obj.STATUSWORD):
            raise canopen.SdoAbortedError(0x06010002)

    # ---- CiA 402

    def statusword(self) -> int:
        sw = _STATUSWORD[self.state]
        if self.limited and self.state is DriveState.OPERATION_ENABLED:
            sw |= SW_INTERNAL_LIMIT
        return sw

    def on_controlword(self, controlword: int) -> None:
        """A controlword arrived (SDO or RPDO): run the state machine once."""
        prev = self._cw
        self._cw = controlword & 0xFFFF
        self._advance(prev)

    def _advance(self, prev_cw: int) -> None:
        old = self.state
        cw = self._cw
        if prev_cw == cw and old is self._steady_state and cw == self._steady_cw:
            return  # next_state is a pure function: this (state, controlword) stays put
        new = next_state(old, cw, prev_cw)
        if new is old:
            if prev_cw == cw:
                self._steady_state, self._steady_cw = old, cw
            return
        self.state = new
        if old is DriveState.FAULT and new is DriveState.SWITCH_ON_DISABLED:
            self.fault = None
            self.emergency(0, 0)
        if new is DriveState.OPERATION_ENABLED:
            self._last_life_ns = self._wall()
            self._over_ns = 0
        elif old is DriveState.OPERATION_ENABLED:
            self.target_permille = 0

    def trip(self, fault: DriveFault) -> None:
        """Enter FAULT REACTION ACTIVE for ``fault`` (torque off now) and send its EMCY."""
        if self.state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE):
            return
        self.fault = fault
        self.state = DriveState.FAULT_REACTION_ACTIVE
        self.target_permille = 0
        self.demand_permille = 0
        self.emergency(fault.emcy_code, fault.register_bits)

    def note_life_sign(self, wall_ns: int) -> None:
        """A SYNC or a master heartbeat arrived (wall clock [ns]); an RPDO is one too
        (:meth:`on_rpdo`)."""
        self._last_life_ns = wall_ns

    def note_heartbeat(self, node_id: int, wall_ns: int) -> None:
        """A heartbeat of another node arrived: a life sign, and the consumer's input."""
        self._last_life_ns = wall_ns
        if node_id == self._consumer_node:
            self._consumer_last_ns = wall_ns

    def check_comm(self, wall_ns: int, scale: int = 1) -> None:
        """Communication-loss reaction while OPERATION ENABLED: trip (EMCY 0x8130) when no
        life sign for comm_timeout_ms, or when the heartbeat consumer (0x1016:01 = node id
        << 16 | time [ms], armed by the first heartbeat of that node) misses its time; both
        times ``scale`` times longer (a lockstep master, sim.simulator)."""
        if self.state is not DriveState.OPERATION_ENABLED:
            return
        timeout_ms = self.cfg.comm_timeout_ms
        silent = timeout_ms > 0 and wall_ns - self._last_life_ns > scale * timeout_ms * 1_000_000
        missed = (
            self._consumer_ms > 0
            and self._consumer_last_ns > 0
            and wall_ns - self._consumer_last_ns > scale * self._consumer_ms * 1_000_000
        )
        if silent or missed:
            log.warning(
                "%s (node %d): communication loss, %s for %.0f ms: EMCY 0x8130",
                self.cfg.name,
                self.node_id,
                "no SYNC, RPDO or master heartbeat" if silent else "the consumed heartbeat",
                (wall_ns - (self._last_life_ns if silent else self._consumer_last_ns)) / 1e6,
            )
            self.trip(DriveFault.COMMUNICATION)

    def excuse_silence(self, stall_ns: int) -> None:
        """The simulator itself was not running for ``stall_ns`` [ns] (its host did not
        schedule it): that time does not count as bus silence (a real drive never stalls,
        and what the master sent meanwhile waits, unread, in the simulator's socket)."""
        self._last_life_ns += stall_ns
        if self._consumer_last_ns > 0:
            self._consumer_last_ns += stall_ns

    def tick(self) -> None:
        """The drive's internal cycle without a SYNC (automatic transitions only)."""
        self._advance(self._cw)

    # ---- cyclic path

    def on_rpdo(self, cob_id: int, data: bytes | bytearray) -> bool:
        """Handle an RPDO frame; False when cob_id is not one of this drive's RPDOs."""
        codec = self._rpdos.get(cob_id)
        if codec is None:
            return False
        if not self.operational:
            return True
        if len(data) != codec.size:
            self.rpdo_length_errors += 1
            self.emergency(int(EmcyCode.PDO_LENGTH), int(ErrorRegister.COMMUNICATION))
            return True
        self._last_life_ns = self._wall()  # the master is there: RPDO deadline monitoring
        values = codec.layout.unpack(data)
        for (idx, _, _), value in zip(codec.mapping, values, strict=True):
            if idx == Obj.TARGET_TORQUE:
                self.target_permille = value
            elif idx == Obj.CONTROLWORD:
                self.on_controlword(value)
            elif idx == Obj.MODES_OF_OPERATION and value in (
                0,
                int(OperationMode.CYCLIC_SYNC_TORQUE),
            ):
                self.mode = value
        return True

    def resync(self, q_rad: float) -> None:
        """Forget the velocity history (the arm was teleported to q)."""
        self._counts = self.units.counts(q_rad)
        self._velocity_cps = 0.0
        self._live[Obj.POSITION_ACTUAL] = _wrap_i32(self._counts)
        self._live[Obj.VELOCITY_ACTUAL] = 0

    def sample(self, q_rad: float, tau_joint_nm: float) -> None:
        """Sample the feedback at a SYNC: encoder, velocity estimate, torque actual."""
        counts = self.units.counts(q_rad)
        raw_cps = (counts - self._counts) / self._period_s
        self._velocity_cps += self._alpha * (raw_cps - self._velocity_cps)
        self._counts = counts
        live = self._live
        live[_POS] = _wrap_i32(counts)
        live[_VEL] = _clamp(round(self._velocity_cps), 0x7FFFFFFF)
        live[_TQ] = _clamp(round(self.units.permille(tau_joint_nm)), 0x7FFF)
        sw = _STATUSWORD[self.state]
        if self.limited and self.state is DriveState.OPERATION_ENABLED:
            sw |= SW_INTERNAL_LIMIT
        live[_SW] = sw
        live[_MODE_DISPLAY] = self.mode
        live[_ERR] = self.fault.value[0] if self.fault else 0

    def transmit(self) -> None:
        """Send the TPDOs due at this SYNC (NMT OPERATIONAL only)."""
        if self.nmt_state is not NmtState.OPERATIONAL:
            return
        get = self._live.__getitem__
        for t in self._tpdos:
            if t.every_n is None:
                continue
            t.counter += 1
            if t.counter >= t.every_n:
                t.counter = 0
                self.send(t.cob_id, t.pack(*map(get, t.objects)))

    def latch_demand(self) -> float:
        """At SYNC: run the drive cycle, latch the target, return the joint torque [N·m]
        the current loop drives towards during the coming period."""
        self._advance(self._cw)
        limit = self.max_torque_permille
        target = self.target_permille
        self.limited = abs(target) > limit
        if (
            self.state is DriveState.OPERATION_ENABLED
            and self.mode == OperationMode.CYCLIC_SYNC_TORQUE
        ):
            if self.limited:
                self._over_ns += self.period_ns
                if self._over_ns > self.cfg.overtorque_fault_s * 1e9:
                    self.trip(DriveFault.OVER_TORQUE)
                    return 0.0
            else:
                self._over_ns = 0
            self.demand_permille = _clamp(target, limit)
        else:
            self.demand_permille = 0
            self._over_ns = 0
        return self.units.tau_nm(self.demand_permille)

    def check_motion(self, q_rad: float, dq_rad_s: float) -> None:
        """After the period's physics: over-speed and joint-limit monitoring (powered only),
        and the end of a quick stop per 0x605A (0: at once, 1-4: once stopped -> SWITCH ON
        DISABLED; 5-8: stay in QUICK STOP ACTIVE)."""
        if self.state not in _POWERED:
            return
        if self.state is DriveState.QUICK_STOP_ACTIVE:
            code = int(self.stored(Obj.QUICK_STOP_OPTION_CODE))
            if code == 0 or (1 <= code <= 4 and abs(dq_rad_s) < _STOPPED_RAD_S):
                self.state = DriveState.SWITCH_ON_DISABLED
                return
        if abs(dq_rad_s) > self.cfg.overspeed_rad_s or not math.isfinite(dq_rad_s):
            self.trip(DriveFault.OVER_SPEED)
        elif not self._limits[0] <= q_rad <= self._limits[1]:
            self.trip(DriveFault.POSITION_LIMIT)
