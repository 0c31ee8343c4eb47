"""Bring-up and shutdown of the drives and the sensor over CANopen (outside the 1 kHz cycle).

:meth:`BringUp.start`, on the python-can bus the controller opened, with the ``canopen``
package through :mod:`drivers.cia301` (a :class:`canopen.Network` on that bus with canopen's
notifier, one :class:`~drivers.cia301.Device` per node: a ``canopen.RemoteNode`` with SDO
retries, NMT by its ``NmtMaster``, PDOs by canopen's ``PdoMap``):

1. NMT pre-operational for every configured node;
2. every node must answer SDO (:class:`~drivers.errors.DeviceError` naming the node when
   not), then :func:`drivers.probe.check_nodes` compares it with the configuration: device
   type 0x1000, identity 0x1018 (:class:`~drivers.errors.IdentityMismatchError`), drives'
   supported modes 0x6502 (cyclic synchronous torque), rated torque 0x6076 and encoder
   resolution 0x608F (when the drive has it). Every ERROR finding of the probe refuses the
   bring-up with the probe's message (DeviceError): nothing is enabled;
3. drives: mode 0x6060 = 10 (cyclic synchronous torque), max torque 0x6072; each PDO that
   differs from the configuration (COB-ID, transmission type, mapping) saved by canopen's
   ``PdoMap.save()``;
   heartbeat producer 0x1017; the sensor's TPDO and heartbeat likewise;
4. NMT start; target torque 0 sent; CiA 402 to OPERATION ENABLED (Shutdown → Switch on →
   Enable operation, a fault reset first when a drive is in FAULT), statusword polled by SDO
   while SYNC is produced (drives evaluate their state machine per SYNC);
5. the canopen notifier is stopped: from here the control loop alone reads the bus.

:meth:`BringUp.shutdown` works without SDO and notifier (PDO frames, NMT commands): zero
torque, quick stop (or disable operation), SYNCs until the drives are stopped, disable
voltage, NMT pre-operational, so the nodes answer SDO for the next tool (``seeker probe``,
the next bring-up). It is idempotent and never raises: the trial calls it in ``finally``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable

import can
import canopen

from control.telemetry import LogLevel, TelemetrySink
from drivers.can_errors import is_data_frame
from drivers.cia301 import (
    Device,
    SdoAbortedError,
    SdoError,
    configured_mappings,
    connect_network,
    object_dictionary,
    pdo_slots,
    release_network,
    resume_network,
)
from drivers.cia402 import (
    Command,
    DriveState,
    Obj,
    OperationMode,
    controlword_for,
    state_from_statusword,
)
from drivers.config import DriveConfig, SeekerConfig
from drivers.errors import BringUpError, DeviceError, IdentityMismatchError
from drivers.link import link_failure
from drivers.nmt import NmtCommand
from drivers.pdo import PdoCodec
from drivers.probe import FindingKind, check_nodes, refusals

#: SDO exchanges are repeated this often when no answer comes (a lost frame)
SDO_ATTEMPTS = 5
#: SDO answer timeout of one attempt [s]
SDO_TIMEOUT_S = 0.3
#: how long one CiA 402 transition may take [s]
STATE_TIMEOUT_S = 1.0
#: at most this many SYNCs are sent after a quick stop for the arm to come to rest
SHUTDOWN_SYNCS = 1500
#: joint speed [rad/s] below which a stopping drive counts as at rest
REST_SPEED_RAD_S = 0.01
#: how long one shutdown SYNC waits for the drives' motion TPDOs [s]
REST_WAIT_S = 0.02
#: at most this many frames read per shutdown SYNC (a flood of other traffic cannot hold it)
REST_MAX_FRAMES = 256
#: wait after an NMT command for the node to act on it [s]
NMT_SETTLE_S = 0.02


class BringUp:
    """Bring-up/shutdown of the configured drives and sensor on an opened bus."""

    def __init__(
        self,
        cfg: SeekerConfig,
        bus: can.BusABC,
        sink: TelemetrySink,
        network: canopen.Network | None = None,
        rest_wait_s: float = REST_WAIT_S,
    ) -> None:
        """``network``: a canopen Network already on ``bus`` (e.g. shared with the
        simulation-control client); None makes one. Its notifier is stopped after start.
        ``rest_wait_s``: how long each braking SYNC of the shutdown waits for the drives'
        motion TPDOs (a lockstep trial waits as its cycle does, so that a loaded host does
        not end the braking early and the final pose is the same on every bus)."""
        self.cfg = cfg
        self.bus = bus
        self._rest_wait_s = rest_wait_s
        #: a bus whose send() has every node act on the frame before it returns (the
        #: in-process twin) needs no wall-clock moment for the nodes after an NMT command
        self._settle_s = 0.0 if getattr(bus, "dispatches_synchronously", False) else NMT_SETTLE_S
        self.sink = sink
        self.network: canopen.Network | None = network
        self.nodes: dict[int, Device] = {}
        self.started = False
        self._shut = False
        #: what failed when shutdown lost the bus (the drives may still be enabled), else None
        self.shutdown_failure: str | None = None
        #: the sensor's logical state read at bring-up (a coin already under it)
        self.sensor_on_at_start = False
        d0, d1 = cfg.drives
        assert d0.rpdo_control and d1.rpdo_control and d0.rpdo_torque and d1.rpdo_torque
        self._control = (
            PdoCodec.from_config(d0.rpdo_control),
            PdoCodec.from_config(d1.rpdo_control),
        )
        self._torque = (PdoCodec.from_config(d0.rpdo_torque), PdoCodec.from_config(d1.rpdo_torque))

    # ------------------------------------------------------------------ helpers

    def _log(self, text: str, level: LogLevel = LogLevel.INFO) -> None:
        self.sink.event(0, level, text)

    def _send(self, cob_id: int, data: bytes) -> None:
        self.bus.send(can.Message(arbitration_id=cob_id, data=data, is_extended_id=False))

    def _nmt_all(self, command: NmtCommand) -> None:
        """``command`` to every configured node (canopen's NmtMaster; sending needs no
        notifier), then a moment for the nodes to act on it."""
        for nid in [d.node_id for d in self.cfg.drives] + [self.cfg.sensor.node_id]:
            self._node(nid).nmt(command)
        self._settle()

    def _settle(self) -> None:
        if self._settle_s > 0.0:
            time.sleep(self._settle_s)

    def _sync(self) -> None:
        self._send(self.cfg.control.sync_cob_id, b"")

    def _node(self, node_id: int) -> Device:
        """The node's Device (made on first use)."""
        if node_id in self.nodes:
            return self.nodes[node_id]
        assert self.network is not None
        od = object_dictionary(configured_mappings(self.cfg))
        node = Device(self.network, node_id, od=od, timeout_s=SDO_TIMEOUT_S, attempts=SDO_ATTEMPTS)
        self.nodes[node_id] = node
        return node

    @staticmethod
    def _read(node: Device, index: int, sub: int, what: str) -> int:
        try:
            return node.read(index, sub)
        except SdoAbortedError as exc:  # the device said no: asking again will not help
            raise DeviceError(
                f"node {node.node_id}: cannot read {what} 0x{index:04X}:{sub}: {exc}", node.node_id
            ) from None
        except SdoError as exc:  # no (valid) answer in SDO_ATTEMPTS tries
            raise DeviceError(
                f"node {node.node_id}: cannot read {what} 0x{index:04X}:{sub} "
                f"({SDO_ATTEMPTS} attempts): {exc}",
                node.node_id,
            ) from None

    @staticmethod
    def _write(node: Device, index: int, sub: int, value: int, what: str) -> None:
        try:
            node.write(index, sub, value)
        except SdoError as exc:
            raise DeviceError(
                f"node {node.node_id}: cannot write {what} 0x{index:04X}:{sub} = {value}: {exc}",
                node.node_id,
            ) from None

    def _refuse_mismatches(self) -> None:
        """Raise when the probe's checks find the hardware contradicting the configuration:
        IdentityMismatchError when the first refusal is an identity, else DeviceError; the
        message lists every refusal (the probe's own words)."""
        _, findings = check_nodes(self.cfg, self.nodes, pdos=False)
        bad = refusals(findings)
        for f in findings:
            if f not in bad:
                self._log(f"bring-up check: {f.message}", LogLevel.INFO)
        if not bad:
            return
        first = bad[0]
        cls = IdentityMismatchError if first.kind is FindingKind.IDENTITY_MISMATCH else DeviceError
        raise cls(
            "refusing to enable the drives: "
            + "; ".join(f"[{f.kind.value}] {f.message}" for f in bad)
            + "; nothing was enabled",
            first.node_id,
        )

    def _configure_pdos(self, node: Device) -> None:
        """Check the node's PDOs against the configuration and (re)configure each one that
        differs (canopen's PdoMap.save()). DeviceError when the node refuses."""
        for slot in pdo_slots(self.cfg, node.node_id):
            pdo = slot.pdo
            try:
                node.configure_pdo(slot)
            except SdoError as exc:
                what = (
                    f"{slot.name} (configured COB-ID 0x{pdo.cob_id:03X}, type "
                    f"{pdo.transmission_type}, mapping "
                    f"{[f'0x{i:04X}:{s}/{b}' for i, s, b in pdo.mapping]})"
                )
                raise DeviceError(
                    f"node {node.node_id}: {what} differs from the device and it refuses "
                    f"the change ({exc}): make the configuration match the device",
                    node.node_id,
                ) from None

    def _configure_drive(self, node: Device, d: DriveConfig) -> None:
        self._write(node, Obj.MODES_OF_OPERATION, 0, OperationMode.CYCLIC_SYNC_TORQUE, "mode")
        self._write(node, Obj.MAX_TORQUE, 0, d.max_torque_permille, "max torque")
        self._configure_pdos(node)
        self._write(node, Obj.PRODUCER_HEARTBEAT_TIME, 0, d.heartbeat_ms, "heartbeat time")
        mode = self._read(node, Obj.MODES_OF_OPERATION_DISPLAY, 0, "mode display")
        if mode != OperationMode.CYCLIC_SYNC_TORQUE:
            raise BringUpError(
                f"{d.name} (node {d.node_id}) shows mode {mode} after 0x6060 = 10", d.node_id
            )

    def _drive_state(self, node: Device) -> tuple[DriveState, int]:
        sw = self._read(node, Obj.STATUSWORD, 0, "statusword")
        return state_from_statusword(sw), sw

    def _goto(self, index: int, command: Command, target: DriveState) -> None:
        d = self.cfg.drives[index]
        node = self.nodes[d.node_id]
        self._write(node, Obj.CONTROLWORD, 0, controlword_for(command), "controlword")
        end = time.monotonic() + STATE_TIMEOUT_S
        state, sw = DriveState.UNKNOWN, 0
        while time.monotonic() < end:
            self._sync()
            state, sw = self._drive_state(node)
            if state is target:
                return
            time.sleep(0.002)
        raise BringUpError(
            f"{d.name} (node {d.node_id}) did not reach {target.value} after {command.value}: it "
            f"is in {state.value} (statusword 0x{sw:04X})",
            d.node_id,
        )

    def _enable(self, index: int) -> None:
        d = self.cfg.drives[index]
        node = self.nodes[d.node_id]
        state, _ = self._drive_state(node)
        if state in (DriveState.FAULT, DriveState.FAULT_REACTION_ACTIVE, DriveState.UNKNOWN):
            self._write(node, Obj.CONTROLWORD, 0, 0, "controlword")
            self._goto(index, Command.FAULT_RESET, DriveState.SWITCH_ON_DISABLED)
        if state is DriveState.OPERATION_ENABLED:
            self._goto(index, Command.SHUTDOWN, DriveState.READY_TO_SWITCH_ON)
        self._goto(index, Command.SHUTDOWN, DriveState.READY_TO_SWITCH_ON)
        self._goto(index, Command.SWITCH_ON, DriveState.SWITCHED_ON)
        self._goto(index, Command.ENABLE_OPERATION, DriveState.OPERATION_ENABLED)

    def _send_zero_torque(self) -> None:
        for codec in self._torque:
            self._send(codec.cob_id, codec.pack(0))

    def _send_controlword(self, command: Command) -> None:
        for codec in self._control:
            self._send(codec.cob_id, codec.pack(controlword_for(command)))

    # ------------------------------------------------------------------ public

    def start(self, enable: bool = True, before_enable: Callable[[], None] | None = None) -> None:
        """Bring every configured node up; with enable False (dry run) the drives stay
        disabled (SWITCH ON DISABLED) but are configured and operational. ``before_enable``
        (e.g. the operator's "place the coin, press Enter" on real hardware) runs once every
        check has passed and the nodes are configured, before NMT start and enabling; what
        it raises aborts the bring-up with nothing enabled."""
        cfg = self.cfg
        if self.network is None:
            self.network = connect_network(self.bus)
        else:
            resume_network(self.network)
        self.started = True
        try:
            devices = [d.node_id for d in cfg.drives] + [cfg.sensor.node_id]
            self._nmt_all(NmtCommand.ENTER_PRE_OPERATIONAL)
            for nid in devices:
                node = self._node(nid)
                self._read(node, Obj.IDENTITY, 1, "vendor id")  # answers SDO at all?
            self._refuse_mismatches()
            self._log("identity, device type, modes, rated torque, encoder: as configured")
            for d in cfg.drives:
                self._configure_drive(self.nodes[d.node_id], d)
                self._log(f"{d.name}: mode 10, max torque {d.max_torque_permille} ‰, PDOs mapped")
            s = cfg.sensor
            sensor = self.nodes[s.node_id]
            self._configure_pdos(sensor)
            self._write(sensor, Obj.PRODUCER_HEARTBEAT_TIME, 0, s.heartbeat_ms, "heartbeat time")
            if before_enable is not None:
                before_enable()
            self._send_zero_torque()
            self._nmt_all(NmtCommand.START)
            if enable:
                for i in range(2):
                    self._enable(i)
                self._log("drives in operation enabled")
            else:
                self._log("dry run: drives stay disabled", LogLevel.WARNING)
            # the sensor's state now (after SYNCs, so the simulator evaluated the new pose)
            for _ in range(2):
                self._sync()
            self._settle()
            inputs = self._read(sensor, Obj.DIGITAL_INPUTS_8, 1, "digital inputs")
            level = bool(inputs & (1 << s.input_bit))
            self.sensor_on_at_start = level == s.active_high
        finally:
            # the loop owns bus.recv from here on (also when bring-up failed: shutdown reads it)
            release_network(self.network)

    def shutdown(self, quick_stop: bool = True) -> None:
        """Zero torque, quick stop (or disable operation), disable voltage, NMT
        pre-operational (the nodes answer SDO again for the next tool: probe, bring-up).

        Idempotent and never raises (a dead bus is reported as an event)."""
        if self._shut or not self.started:
            return
        self._shut = True
        try:
            self._send_zero_torque()
            self._send_controlword(Command.QUICK_STOP if quick_stop else Command.DISABLE_OPERATION)
            self._until_at_rest()
            self._send_controlword(Command.DISABLE_VOLTAGE)
            for _ in range(5):
                self._sync()
                self._drain(0.001)
            self._nmt_all(NmtCommand.ENTER_PRE_OPERATIONAL)
            self._log("drives disabled (quick stop, disable voltage), NMT pre-operational")
        except (can.CanError, OSError, ValueError) as exc:
            self.shutdown_failure = link_failure(self.bus) or str(exc)
            self._log(f"shutdown: bus error {exc}", LogLevel.ERROR)

    def _until_at_rest(self) -> None:
        """SYNC until both drives report (almost) zero speed for a while, or SHUTDOWN_SYNCS."""
        motion = []
        for d in self.cfg.drives:
            assert d.tpdo_motion is not None
            codec = PdoCodec.from_config(d.tpdo_motion)
            motion.append((codec, codec.index_of(Obj.VELOCITY_ACTUAL), d.counts_per_rad))
        by_id = {m[0].cob_id: i for i, m in enumerate(motion)}
        still = 0
        for _ in range(SHUTDOWN_SYNCS):
            self._sync()
            speeds = [float("inf"), float("inf")]
            end = time.monotonic() + self._rest_wait_s
            # past the wait, what has already arrived still counts (recv(0)): how many SYNCs
            # the stop takes must not depend on whether this thread had the CPU (issue 23)
            for _ in range(REST_MAX_FRAMES):
                if float("inf") not in speeds:
                    break
                msg = self.bus.recv(max(end - time.monotonic(), 0.0))
                if msg is None:
                    break
                i = by_id.get(msg.arbitration_id)
                if i is not None and is_data_frame(msg) and len(msg.data) == motion[i][0].size:
                    vals = motion[i][0].layout.unpack(msg.data)
                    speeds[i] = abs(vals[motion[i][1]]) / motion[i][2]
            still = still + 1 if max(speeds) < REST_SPEED_RAD_S else 0
            if still >= 10 or float("inf") in speeds:
                return

    def _drain(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            with contextlib.suppress(can.CanError, OSError, ValueError):
                if self.bus.recv(max(left, 0.0)) is None:
                    return
            if left <= 0:
                return
