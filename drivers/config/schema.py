"""The configuration schema: one pydantic dataclass per TOML table, each constraint on its field.

Every model is a *pydantic dataclass* (frozen, ``extra="forbid"``): the rest of the code reads
plain typed attributes, builds configurations positionally (``PdoConfig(0x181, 1, ...)``)
and derives variants with :func:`dataclasses.replace`, which validates again. Scalars are
strict (``"5"`` or ``true`` is not a number; an integer is accepted where a float is asked);
floats are finite. Each field carries its description, and ``allowed`` where the
constraint needs words; :mod:`drivers.config.explain` turns them into docs/CONFIG.md and
:mod:`drivers.config.loading` into the one-line errors. Relations between fields and
tables are in :mod:`drivers.config.relations`.
"""

from __future__ import annotations

import math
from dataclasses import field as dc_field
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import can
import numpy as np
from pydantic import AfterValidator, ConfigDict, Field, Strict
from pydantic.dataclasses import dataclass

from drivers.errors import ConfigError

#: packaged data: EDS files and the URDF of the simulated arm
DATA_DIR = Path(__file__).resolve().parent.parent / "data"

#: unknown keys are errors; frozen is set on each decorator (mypy sees it there)
MODEL = ConfigDict(extra="forbid")

# ----------------------------------------------------------------------------- scalar types

Int = Annotated[int, Strict()]
Float = Annotated[float, Strict(), Field(allow_inf_nan=False)]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]
PosFloat = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0)]
NonNegFloat = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0)]
JointSpeed = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0, le=1000)]
Inertia = Annotated[float, Strict(), Field(allow_inf_nan=False, ge=0, le=10)]
Extent = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0, le=10)]
#: a point (x, y) [m] in the base frame: two finite numbers
Point = tuple[Float, Float]
NodeId = Annotated[int, Strict(), Field(ge=1, le=127)]
CobId = Annotated[int, Strict(), Field(ge=0x001, le=0x7FF)]
U32 = Annotated[int, Strict(), Field(ge=0, le=0xFFFFFFFF)]
U16 = Annotated[int, Strict(), Field(ge=0, le=0xFFFF)]
#: a wait in ms, at most 10 s
Ms = Annotated[float, Strict(), Field(allow_inf_nan=False, gt=0, le=10_000)]


def _transmission_type(value: int) -> int:
    if not (1 <= value <= 240 or value in (254, 255)):
        raise ValueError("1..240 (every n-th SYNC) or 254/255 (event-driven)")
    return value


def _interface(value: str) -> str:
    if value and value not in can.interfaces.VALID_INTERFACES:
        raise ValueError("a python-can interface")
    return value


def _latency(value: float) -> float:
    if not (value == -1.0 or 0.0 <= value < 0.1):
        raise ValueError("-1 (derived) or 0 <= x < 0.1 s")
    return value


def _bits(value: int) -> int:
    if value not in (8, 16, 32):
        raise ValueError("8, 16 or 32 bits")
    return value


def choice(*options: Any) -> Any:
    """A field that must be one of ``options`` (strings or integers, strictly typed)."""
    base = type(options[0])

    def check(value: Any) -> Any:
        if value not in options:
            raise ValueError(f"one of {options}")
        return value

    allowed = "one of " + ", ".join(repr(o) for o in options)
    return Annotated[
        base,
        Strict(),
        AfterValidator(check),
        Field(json_schema_extra={"allowed": allowed, "choices": list(options)}),
    ]


if TYPE_CHECKING:  # plain str to the type checker (callers pass strings)
    PathKind = str
    Sign = int
    Bitrate = int
    ReturnModel = str
    Pace = str
    RasterLocate = str
else:
    PathKind = choice("line", "raster", "polyline")
    Sign = choice(1, -1)
    Bitrate = choice(125_000, 250_000, 500_000, 800_000, 1_000_000)
    ReturnModel = choice("ideal", "ruckig")
    Pace = choice("lockstep", "realtime")
    RasterLocate = choice("chord", "first-edge")

#: one mapped object (index, subindex, bits), as the rest of the code reads it
MappingEntry = tuple[int, int, int]
#: ... as the schema checks it (index 0x1000..0xFFFF, subindex 0..255, size 8/16/32 bits)
_Entry = tuple[
    Annotated[int, Strict(), Field(ge=0x1000, le=0xFFFF)],
    Annotated[int, Strict(), Field(ge=0, le=0xFF)],
    Annotated[int, Strict(), AfterValidator(_bits)],
]


def F(default: Any, doc: str, allowed: str | None = None, **constraints: Any) -> Any:
    """A field: default, description (shown in docs/CONFIG.md) and, where the type's own
    constraints need words, the allowed values as text."""
    extra: dict[str, Any] | None = {"allowed": allowed} if allowed else None
    if extra is None:
        return Field(default, description=doc, **constraints)
    return Field(default, description=doc, json_schema_extra=extra, **constraints)


# ----------------------------------------------------------------------------- models


@dataclass(frozen=True, config=MODEL)
class PdoConfig:
    """One PDO: its COB-ID, CiA 301 transmission type and mapped objects."""

    cob_id: CobId = F(..., "11-bit COB-ID of the PDO", "an 11-bit COB-ID 0x001..0x7FF")
    transmission_type: Annotated[int, Strict(), AfterValidator(_transmission_type)] = F(
        ...,
        "1..240: synchronous, sent on every n-th SYNC; 254/255: event-driven",
        "1..240 (every n-th SYNC) or 254/255 (event-driven)",
    )
    mapping: tuple[_Entry, ...] = F(
        ...,
        "mapped objects [[index, subindex, bits], ...], at most 64 bits of objects the device has",
        "1..8 entries [index 0x1000..0xFFFF, subindex 0..255, bits 8/16/32]",
        min_length=1,
        max_length=8,
    )

    @property
    def data_bytes(self) -> int:
        return sum(bits for _, _, bits in self.mapping) // 8

    @property
    def every_n_syncs(self) -> int | None:
        """Sync period in cycles, or None when event-driven."""
        return self.transmission_type if 1 <= self.transmission_type <= 240 else None


@dataclass(frozen=True, config=MODEL)
class Identity:
    """CiA 301 identity object 0x1018 (sub 1..3)."""

    vendor_id: U32 = F(..., "0x1018:01 vendor id", "an UNSIGNED32 0..0xFFFFFFFF")
    product_code: U32 = F(..., "0x1018:02 product code", "an UNSIGNED32 0..0xFFFFFFFF")
    revision: U32 = F(..., "0x1018:03 revision number", "an UNSIGNED32 0..0xFFFFFFFF")


@dataclass(frozen=True, config=MODEL)
class BusConfig:
    """Which python-can bus to use. interface = "" means the embedded simulator."""

    interface: Annotated[str, Strict(), AfterValidator(_interface)] = F(
        "",
        'python-can interface; "" = the embedded simulator (socketcand)',
        'an interface python-can knows ("" = the embedded simulator); an unknown python-can '
        "interface is refused: use socketcan, socketcand, virtual, pcan, kvaser, ...",
    )
    channel: Str = F("vcan0", "channel, e.g. can0 or vcan0")
    bitrate: Bitrate = F(1_000_000, "nominal bitrate [bit/s] of the interface and every node")
    host: Str = F("127.0.0.1", "socketcand server host", min_length=1)
    port: Int = F(29536, "socketcand server TCP port", ge=1, le=65535)
    listen_first_ms: Int = F(
        300,
        "how long a command that writes to the drives (seeker trial on a bus it joins, probe "
        "--write) listens before its first frame [ms]; SYNC, NMT, RPDOs or SDO requests to "
        "the configured nodes from another master in that window refuse the command (exit 2, "
        "nothing sent); 0 = do not listen (only where no other master can be on the bus)",
        ge=0,
        le=10_000,
    )
    kwargs: dict[str, Any] = Field(
        default_factory=dict,
        description="extra keyword arguments for can.Bus",
        json_schema_extra={"allowed": "a table of can.Bus keyword arguments"},
    )


def drive_pdos(node_id: int) -> dict[str, PdoConfig]:
    """The default PDOs of a drive with this node id (CiA 301 predefined connection set)."""
    return {
        # target torque, every SYNC (applied at the next SYNC)
        "rpdo_torque": PdoConfig(0x200 + node_id, 1, ((0x6071, 0, 16),)),
        # controlword, event-driven (state changes only: not part of the cyclic budget)
        "rpdo_control": PdoConfig(0x300 + node_id, 255, ((0x6040, 0, 16),)),
        # position + velocity actual, every SYNC
        "tpdo_motion": PdoConfig(0x180 + node_id, 1, ((0x6064, 0, 32), (0x606C, 0, 32))),
        # statusword + torque actual, every 2nd SYNC (keeps the cyclic load under 60 %)
        "tpdo_status": PdoConfig(0x280 + node_id, 2, ((0x6041, 0, 16), (0x6077, 0, 16))),
    }


#: the PDO keys of a drive, in the order of its EDS (RPDO1, RPDO2, TPDO1, TPDO2)
DRIVE_PDO_KEYS = ("rpdo_torque", "rpdo_control", "tpdo_motion", "tpdo_status")


@dataclass(frozen=True, config=MODEL)
class DriveConfig:
    """A CiA 402 servo drive in cyclic synchronous torque mode (mode 10).

    Joint angle q [rad] = direction * position_counts * 2*pi / encoder_counts_per_rev /
    gear_ratio + offset_rad. Target torque 0x6071 is in per mille of rated_torque_nm (0x6076).
    """

    name: Str = F(..., "the drive's name (the TOML table: nodes.shoulder, nodes.elbow)")
    node_id: NodeId = F(..., "CANopen node id of the drive")
    identity: Identity = F(..., "expected 0x1018 identity; bring-up refuses another device")
    rated_torque_nm: PosFloat = F(
        ..., "0x6076 rated torque [N·m] (motor rated torque × gear)", le=100_000
    )
    max_torque_permille: Int = F(
        ..., "0x6072 torque limit, per mille of rated_torque_nm", ge=1, le=32767
    )
    encoder_counts_per_rev: Int = F(
        1 << 20, "encoder counts per motor revolution", ge=256, le=1 << 31
    )
    direction: Sign = F(1, "-1 if positive counts turn the joint the other way")
    offset_rad: Float = F(
        0.0, "joint angle at encoder zero (homing offset) [rad]", ge=-2 * math.pi, le=2 * math.pi
    )
    gear_ratio: PosFloat = F(
        1.0, "motor revolutions per joint revolution (1 = direct drive)", ge=0.001, le=10_000
    )
    heartbeat_ms: U16 = F(100, "0x1017 producer heartbeat time [ms] (0 = off)")
    current_loop_tau_s: Float = F(
        0.0002, "simulated first-order current (torque) loop time constant [s]", ge=0, lt=0.01
    )
    velocity_filter_s: Float = F(
        0.0005, "simulated velocity estimate time constant [s]", ge=0, lt=1
    )
    overtorque_fault_s: PosFloat = F(
        0.2, "a torque demand above the 0x6072 limit held this long trips the drive [s]", le=60
    )
    overspeed_rad_s: PosFloat = F(14.0, "|joint speed| above this trips the drive [rad/s]", le=1000)
    comm_timeout_ms: U16 = F(
        500,
        "no SYNC and no master heartbeat for this long while enabled: disable voltage, "
        "EMCY 0x8130 [ms] (0 = off)",
    )
    rpdo_torque: PdoConfig | None = F(None, "RPDO1 target torque (default: 0x200 + node id)")
    rpdo_control: PdoConfig | None = F(None, "RPDO2 controlword (default: 0x300 + node id)")
    tpdo_motion: PdoConfig | None = F(
        None, "TPDO1 position + velocity actual (default: 0x180 + node id)"
    )
    tpdo_status: PdoConfig | None = F(
        None, "TPDO2 statusword + torque actual (default: 0x280 + node id)"
    )

    def __post_init__(self) -> None:
        for key, pdo in drive_pdos(self.node_id).items():
            if getattr(self, key) is None:
                object.__setattr__(self, key, pdo)

    @property
    def max_torque_nm(self) -> float:
        return self.rated_torque_nm * self.max_torque_permille / 1000.0

    @property
    def counts_per_rad(self) -> float:
        return self.encoder_counts_per_rev * self.gear_ratio / (2.0 * math.pi)

    def pdos(self) -> dict[str, PdoConfig]:
        """The four PDOs by key (never None after construction)."""
        out = {k: getattr(self, k) for k in DRIVE_PDO_KEYS}
        assert all(isinstance(p, PdoConfig) for p in out.values())
        return out


@dataclass(frozen=True, config=MODEL)
class SensorConfig:
    """The inductive proximity sensor: a CiA 401-style digital input node.

    Its event-driven TPDO carries 0x6000:01 (input byte) and 0x2100:00 (UNSIGNED32 device time
    of the edge, microseconds).
    """

    node_id: NodeId = F(3, "CANopen node id of the input module")
    identity: Identity = F(Identity(0x00000A5E, 0x00005E03, 0x00010000), "expected 0x1018 identity")
    input_bit: Int = F(0, "which input of 0x6000:01 the sensor is wired to", ge=0, le=7)
    active_high: Bool = F(True, "true: the input is 1 over metal (PNP normally open)")
    sensing_radius_m: Float = F(
        0.015, "switching distance for the target metal [m]", ge=0.0005, lt=0.2
    )
    target_diameter_m: Float = F(
        0.0265, "diameter of the target (a coin); display only [m]", gt=0, lt=1
    )
    hysteresis_m: NonNegFloat = F(
        0.0015, "switching hysteresis, below sensing_radius_m [m]", le=0.1
    )
    switching_delay_s: Float = F(0.0005, "output delay of the sensor [s]", ge=0, lt=0.1)
    heartbeat_ms: U16 = F(100, "0x1017 producer heartbeat time [ms] (0 = off)")
    tpdo_input: PdoConfig = F(
        PdoConfig(0x183, 255, ((0x6000, 1, 8), (0x2100, 0, 32))),
        "the detection TPDO: 0x6000:01 input byte, 0x2100 edge time [µs]",
    )
    edge_repeats: Int = F(
        2,
        "the simulated sensor sends its detection frame again at this many following SYNCs "
        "(one lost frame loses no edge; a real module: its TPDO event timer 0x1800:05)",
        ge=0,
        le=10,
    )


#: an ordered pair of joint limits [rad] within ±2π
JointRange = tuple[
    Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-2 * math.pi, le=2 * math.pi)],
    Annotated[float, Strict(), Field(allow_inf_nan=False, ge=-2 * math.pi, le=2 * math.pi)],
]


@dataclass(frozen=True, config=MODEL)
class ArmConfig:
    """The robot description and its placement. urdf = "" means the packaged seeker arm."""

    urdf: Str = F("", 'URDF file (relative to the TOML file); "" = the packaged two-link arm')
    tool_frame: Str = F("sensor", "URDF frame of the sensor", min_length=1)
    elbow_sign: Sign = F(1, "inverse-kinematics branch (sign of the elbow angle)")
    joint_limits_rad: tuple[JointRange, JointRange] = F(
        ((-math.pi, math.pi), (-2.9, 2.9)),
        "[[lower, upper] shoulder, [lower, upper] elbow] [rad]; must contain the start pose",
        "two ordered pairs [lower, upper] within ±2π rad",
    )
    max_joint_speed_rad_s: tuple[JointSpeed, JointSpeed] = F(
        (8.0, 10.0), "joint speed limits [rad/s]", "two speeds 0 < x ≤ 1000 rad/s"
    )
    armature_kgm2: tuple[Inertia, Inertia] = F(
        (0.003, 0.0012),
        "motor rotor inertia reflected to each joint [kg·m²]",
        "two inertias 0 ≤ x ≤ 10 kg·m²",
    )
    coulomb_smoothing_rad_s: PosFloat = F(
        0.01, "simulator's smooth Coulomb friction: tau = -Fc·tanh(dq / this) [rad/s]", le=100
    )


@dataclass(frozen=True, config=MODEL)
class PathConfig:
    """The search path in task space (metres, base frame) and the motion bounds along it.

    kind "line": from start to end. The search interval is the first search_length_m of the
    path; the rest is runout. accel_mps2 is the task-space acceleration bound A.
    """

    kind: PathKind = F(
        "line",
        "search path: line or raster for `seeker trial`, `campaign` and `plan`; polyline "
        "for `seeker plan --path polyline` only (no trial runs on it yet)",
    )
    start_m: Point = F((-0.5, 0.45), "line: first point [x, y] [m]", "two finite numbers [x, y]")
    end_m: Point = F((0.5, 0.45), "line: last point [x, y] [m]", "two finite numbers [x, y]")
    search_length_m: PosFloat = F(
        0.5, "line: the coin lies in the first this of the path; the rest is runout [m]", le=10
    )
    accel_mps2: Float = F(2.0, "task-space acceleration bound A [m/s²]", ge=0.01, le=100)
    raster_origin_m: Point = F(
        (-0.25, 0.35), "raster: lower-left corner of the rectangle [m]", "two finite numbers [x, y]"
    )
    raster_size_m: tuple[Extent, Extent] = F(
        (0.5, 0.2), "raster: width, height of the rectangle [m]", "two lengths 0 < x ≤ 10 m [w, h]"
    )
    raster_spacing_m: NonNegFloat = F(
        0.0, "raster: pass spacing, at most 2·sensing radius (0 = 0.9 × 2·sensing radius) [m]", le=1
    )
    raster_lead_in_m: NonNegFloat = F(
        0.0, "raster: passes start this far below the rectangle (first edge locates) [m]", le=1
    )
    raster_locate: RasterLocate = F(
        "chord",
        "raster: how the coin is located after its detection: chord (the rising and falling "
        "edges along the pass, and one short move across it when the side is unknown) or "
        "first-edge (the first rising edge alone: needs dense passes)",
    )
    fillet_radius_m: NonNegFloat = F(0.03, "polyline: corner rounding radius [m]", le=1)
    normal_accel_mps2: Float = F(
        2.0, "centripetal acceleration bound on curves [m/s²]", ge=0.01, le=100
    )
    polyline_m: tuple[Point, ...] = F(
        ((-0.4, 0.4), (-0.1, 0.55), (0.2, 0.4), (0.45, 0.5)),
        "polyline: corner points [[x, y], ...] [m]",
        "at least two points [x, y] of finite numbers",
        min_length=2,
    )


@dataclass(frozen=True, config=MODEL)
class ReturnConfig:
    """Limits of the jerk-limited (Ruckig) return to the coin, along the path."""

    model: ReturnModel = F("ruckig", "return model of planning and prediction")
    jerk_mps3: Float = F(200.0, "jerk limit of the return [m/s³]", ge=0.1, le=1e6)
    accel_mps2: Float = F(2.0, "acceleration limit of the return [m/s²]", ge=0.01, le=100)
    speed_mps: Float = F(2.0, "speed limit of the return [m/s]", ge=0.001, le=20)


@dataclass(frozen=True, config=MODEL)
class ControlConfig:
    """The 1 kHz loop: pacing, gains, safety thresholds."""

    period_ns: Int = F(1_000_000, "control (SYNC) period [ns]", ge=100_000, le=100_000_000)
    pace: Pace = F(
        "lockstep", "lockstep: one SYNC per answered cycle (simulator); realtime: wall clock"
    )
    kp_per_s2: PosFloat = F(2500.0, "task-space stiffness of the computed torque [1/s²]", le=1e7)
    kd_per_s: PosFloat = F(100.0, "task-space damping of the computed torque [1/s]", le=1e5)
    watchdog_cycles: Int = F(
        5, "cycles without a drive's cyclic feedback before the trial stops", ge=2, le=1000
    )
    heartbeat_timeout_ms: Int = F(
        350, "a node's heartbeat missing this long stops the trial [ms]", ge=1, le=65535
    )
    torque_scale: Float = F(
        1.0, "fraction of each drive's torque limit used (reduced-torque mode < 1)", gt=0, le=1
    )
    settle_speed_mps: PosFloat = F(0.002, "at rest over the coin below this speed [m/s]", le=1)
    settle_cycles: Int = F(20, "... for this many cycles", ge=1, le=100_000)
    max_tracking_error_m: Float = F(
        0.02, "|x_ref − x| above this stops the trial [m]", gt=0, le=0.5
    )
    found_tolerance_m: Float = F(
        0.005,
        "a trial at rest with the sensor on is at rest over the coin only within this true "
        "distance of it (known in simulation); beyond it: completed_off_target [m]",
        gt=0,
        le=0.5,
    )
    workspace_margin_m: Float = F(
        0.05, "the tool may leave the box of the planned motion by at most this [m]", ge=0, le=1
    )
    max_trial_s: Float = F(30.0, "a trial longer than this stops (timeout) [s]", gt=0, le=3600)
    sync_cob_id: CobId = F(0x80, "COB-ID of SYNC", "an 11-bit COB-ID 0x001..0x7FF")
    detect_offset_m: Float = F(
        0.015,
        "coin estimate = detection point + this along the path (the sensing radius) [m]",
        ge=0,
        lt=0.2,
    )
    detect_latency_s: Annotated[float, Strict(), AfterValidator(_latency)] = F(
        -1.0,
        "crossing-to-sample latency the detection point is stepped back by [s]; -1: derived "
        "(sensor.switching_delay_s + half a period)",
        "-1 (derived) or 0 <= x < 0.1 s",
    )
    delay_compensation_cycles: Float = F(
        1.0, "the controller predicts this many periods ahead (CST delay)", ge=0, le=5
    )
    lockstep_timeout_ms: Ms = F(
        200.0, "lockstep: wait for the first drive's answer [ms]; twice it < comm_timeout_ms"
    )
    lockstep_partial_timeout_ms: Ms = F(
        20.0, "lockstep: wait for the second drive once the first answered [ms]"
    )
    realtime_collect_fraction: Float = F(
        0.7, "realtime: feedback awaited until this fraction of the period", gt=0, lt=1
    )
    spin_ns: Int = F(
        200_000, "realtime: sleep until this long before the deadline, then spin [ns]", ge=0
    )
    rt_priority: Int = F(0, "SCHED_FIFO priority of the loop (0 = none)", ge=0, le=99)
    lock_memory: Bool = F(
        True, "mlockall when the OS permits it (realtime pacing: lockstep has no deadline)"
    )
    cpu: Int = F(-1, "CPU to pin the loop to (-1 = any)", ge=-1, le=4095)
    envelope_fraction: Float = F(
        0.8, "the path's feedforward may use this fraction of each torque limit", gt=0, le=1
    )
    max_brake_s: Float = F(2.0, "a controlled stop brakes for at most this long [s]", gt=0, le=60)


@dataclass(frozen=True, config=MODEL)
class SimControlConfig:
    """The simulation-control node (simulator only). node_id = 0 on real hardware."""

    node_id: Int = F(
        0x7D, "node id of the simulation-control node; 0 = none (hardware)", ge=0, le=127
    )
    identity: Identity = F(Identity(0x00000A5E, 0x00005E7D, 0x00010000), "its 0x1018 identity")
    physics_substeps: Int = F(4, "RK4 physics substeps per SYNC period", ge=1, le=1000)
    sensor_noise_m: Float = F(
        0.0, "standard deviation of the sensor's switching distance [m]", ge=0, lt=0.1
    )
    rt_priority: Int = F(
        0,
        "`seeker sim`: SCHED_FIFO priority of its bus-dispatch and ticker threads, the rule "
        "of control.rt_priority (0 = none; asked for, reported, a refusal is not an error)",
        ge=0,
        le=99,
    )
    lock_memory: Bool = F(False, "`seeker sim`: mlockall when the OS permits it")
    cpu: Int = F(-1, "`seeker sim`: CPU to pin those threads to (-1 = any)", ge=-1, le=4095)


@dataclass(frozen=True, config=MODEL)
class IdentifyConfig:
    """`seeker identify`: the excitation (a Fourier series per joint about the path's start
    pose, optimised for the regressor's condition number) and the fit."""

    base_frequency_hz: Float = F(
        0.1, "fundamental of the Fourier excitation: its period is 1 / this [Hz]", gt=0, le=10
    )
    harmonics: Int = F(5, "harmonics of the Fourier series per joint", ge=2, le=20)
    periods: Int = F(2, "periods of the excitation run (each starts and ends at rest)", ge=1, le=20)
    position_margin_rad: Float = F(
        0.1, "the excitation stays this far inside arm.joint_limits_rad [rad]", ge=0, le=1
    )
    elbow_min_rad: Float = F(
        0.3, "the elbow stays at least this bent, on its elbow_sign side (singularity) [rad]",
        ge=0, le=1.5,
    )
    speed_fraction: Float = F(
        0.5, "the excitation may use this fraction of arm.max_joint_speed_rad_s", gt=0, le=1
    )
    torque_fraction: Float = F(
        0.5, "... and this fraction of each torque limit (with the controller's model)", gt=0, le=1
    )
    max_condition: Float = F(
        300.0, "refuse an excitation whose base regressor's condition number exceeds this",
        ge=1, le=1e9,
    )
    design_seed: Int = F(0, "seed of the excitation optimiser's start", ge=0)
    design_evaluations: Int = F(
        300, "cost evaluations of the excitation optimiser (Nelder-Mead)", ge=1, le=100_000
    )
    filter_cutoff_hz: Float = F(
        10.0, "zero-phase low-pass (filtfilt) of positions and torques before the fit [Hz]",
        gt=0, le=200,
    )
    min_speed_rad_s: Float = F(
        0.5,
        "a joint's torque is not fitted where that joint moves slower than this: Coulomb "
        "friction switches there, faster than the low-pass passes [rad/s]",
        ge=0,
        le=100,
    )
    trim_s: Float = F(
        0.2, "samples this close to the start or end of the excitation are not fitted [s]",
        ge=0, le=10,
    )


def _inertia_at_com(value: tuple[float, ...]) -> tuple[float, ...]:
    ixx, iyy, izz, ixy, ixz, iyz = value
    tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    eig = np.linalg.eigvalsh(tensor)
    if eig[0] <= 0:
        raise ValueError("a positive-definite inertia [ixx, iyy, izz, ixy, ixz, iyz] kg·m²")
    a, b, c = eig
    if a + b < c * (1 - 1e-9):
        raise ValueError("a physical inertia: its principal moments obey the triangle inequality")
    return value


_Inertia6 = Annotated[
    tuple[Float, Float, Float, Float, Float, Float], AfterValidator(_inertia_at_com)
]


@dataclass(frozen=True, config=MODEL)
class LinkInertial:
    """One moving body's inertial parameters (everything that turns with its joint)."""

    mass_kg: PosFloat = F(..., "mass [kg]", le=1000)
    com_m: tuple[Float, Float, Float] = F(
        ..., "centre of mass in the joint's frame [m]", "three finite numbers [x, y, z]"
    )
    inertia_kgm2: _Inertia6 = F(
        ...,
        "inertia about the centre of mass [ixx, iyy, izz, ixy, ixz, iyz] [kg·m²]",
        "positive definite, principal moments obeying the triangle inequality",
    )


@dataclass(frozen=True, config=MODEL)
class ModelConfig:
    """The controller's dynamic model written by `seeker identify`: it replaces the URDF's
    inertias, the rotor inertia and the friction in the controller (computed torque, the
    torque envelope). The simulator's true arm stays the URDF's. A key left out keeps the
    URDF's (or arm.armature_kgm2) value."""

    links: tuple[LinkInertial, LinkInertial] | None = F(
        None, "[[model.links]] shoulder link, then elbow link", "two tables [[model.links]]"
    )
    armature_kgm2: tuple[Inertia, Inertia] | None = F(
        None, "rotor inertia per joint [kg·m²]", "two inertias 0 ≤ x ≤ 10 kg·m²"
    )
    viscous_nms_per_rad: tuple[NonNegFloat, NonNegFloat] | None = F(
        None, "viscous friction per joint [N·m·s/rad]", "two numbers ≥ 0"
    )
    coulomb_nm: tuple[NonNegFloat, NonNegFloat] | None = F(
        None, "Coulomb friction per joint [N·m]", "two numbers ≥ 0"
    )


def default_drives() -> tuple[DriveConfig, DriveConfig]:
    """The simulator's two drives (shoulder, elbow)."""
    return (
        DriveConfig(
            name="shoulder",
            node_id=1,
            identity=Identity(0x00000A5E, 0x00005D01, 0x00010000),
            rated_torque_nm=6.0,
            max_torque_permille=3000,
        ),
        DriveConfig(
            name="elbow",
            node_id=2,
            identity=Identity(0x00000A5E, 0x00005D02, 0x00010000),
            rated_torque_nm=3.0,
            max_torque_permille=3000,
        ),
    )


#: TOML table names of the two drives, in the order of SeekerConfig.drives
DRIVE_NAMES = ("shoulder", "elbow")


@dataclass(frozen=True, config=MODEL)
class SeekerConfig:
    """Everything about one setup. ``SeekerConfig()`` is the simulator's setup."""

    bus: BusConfig = dc_field(default_factory=BusConfig)
    drives: tuple[DriveConfig, DriveConfig] = dc_field(default_factory=default_drives)
    sensor: SensorConfig = dc_field(default_factory=SensorConfig)
    arm: ArmConfig = dc_field(default_factory=ArmConfig)
    path: PathConfig = dc_field(default_factory=PathConfig)
    ret: ReturnConfig = dc_field(default_factory=ReturnConfig)
    control: ControlConfig = dc_field(default_factory=ControlConfig)
    sim_control: SimControlConfig = dc_field(default_factory=SimControlConfig)
    identify: IdentifyConfig = dc_field(default_factory=IdentifyConfig)
    model: ModelConfig = dc_field(default_factory=ModelConfig)
    #: directory the file was loaded from (relative paths such as arm.urdf resolve here)
    base_dir: str = "."

    def drive(self, name: str) -> DriveConfig:
        for d in self.drives:
            if d.name == name:
                return d
        raise ConfigError(
            "drives", name, f"no drive named {name!r}; have {[d.name for d in self.drives]}"
        )

    def urdf_path(self) -> Path:
        """The URDF file: the packaged arm unless arm.urdf names one (relative to base_dir)."""
        if not self.arm.urdf:
            return DATA_DIR / "seeker_arm.urdf"
        p = Path(self.arm.urdf)
        return p if p.is_absolute() else Path(self.base_dir) / p


#: TOML table -> (attribute of SeekerConfig, model); nodes.<name> are the drives
SECTIONS: dict[str, tuple[str, type]] = {
    "bus": ("bus", BusConfig),
    "sensor": ("sensor", SensorConfig),
    "arm": ("arm", ArmConfig),
    "path": ("path", PathConfig),
    "return": ("ret", ReturnConfig),
    "control": ("control", ControlConfig),
    "sim_control": ("sim_control", SimControlConfig),
    "identify": ("identify", IdentifyConfig),
    "model": ("model", ModelConfig),
}
