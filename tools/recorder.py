"""Trial recorder: the controller's telemetry to one MCAP file, without ever blocking the cycle.

:class:`McapRecorder` implements :class:`control.telemetry.TelemetrySink`. Each sink method
runs in the 1 kHz cycle and does O(1) work: it appends one tuple to a bounded deque (or counts
a drop when the deque is full). A writer thread pops the tuples, builds the JSON messages and
writes them with ``mcap.writer.Writer`` in small chunks (``chunk_size_bytes``, 64 KiB
uncompressed) and flushes the file at least every ``flush_interval_s`` of wall time, so a
process killed with SIGKILL leaves a file whose every chunk but the last fraction of a second
can be recovered (:func:`tools.mcap_read.read_mcap` with ``recover=True``).

Channels (schemas in :mod:`tools.foxglove_schemas`): ``/can/raw``, ``/joint_states``,
``/task``, ``/planner/segments``, ``/sensor/edges``, ``/log`` (foxglove.Log),
``/trial/summary``, ``/tf`` (foxglove.FrameTransforms: base → link1 → link2 → sensor, from the
URDF's joint placements and the measured joint angles, at most every ``tf_period_ns`` of bus
time) and ``/scene`` (foxglove.SceneUpdate: the path, the coin, the sensing disc, the links).
MCAP log and publish times are the integer-nanosecond bus times the caller passes.

:meth:`McapRecorder.close` drains the queue and finalises the file (summary section and
footer); it is idempotent and may be called from a signal handler
(:func:`install_signal_finaliser`).
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass
from enum import Enum
from pathlib import Path
from types import FrameType
from typing import IO, Any

from control.telemetry import LogLevel
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from tools import foxglove_schemas as fx

#: Frame names of the Foxglove transform tree (root first).
FRAMES: tuple[str, str, str, str] = ("base", "link1", "link2", "sensor")

Quat = tuple[float, float, float, float]  # x, y, z, w
Vec3 = tuple[float, float, float]


class _Kind(Enum):
    CAN = 1
    CYCLE = 2
    SEGMENTS = 3
    EDGE = 4
    EVENT = 5
    SUMMARY = 6


class RecorderState(Enum):
    OPEN = 1
    CLOSING = 2
    CLOSED = 3


@dataclass(frozen=True)
class RecorderStats:
    """What the recorder did: messages written, dropped (queue full), and the file size."""

    written: int
    dropped: int
    queue_high_water: int
    bytes: int
    path: str


# --------------------------------------------------------------------------- kinematics


def _qmul(a: Quat, b: Quat) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


_IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class PlanarKinematics:
    """Constant placements of the two z-axis revolute joints and the tool frame.

    joint{1,2}_xyz_m / joint{1,2}_quat: placement of each joint frame in its parent frame (base,
    link1) at q = 0; tool_xyz_m / tool_quat: the sensor frame in the link2 frame.
    """

    joint1_xyz_m: Vec3
    joint1_quat: Quat
    joint2_xyz_m: Vec3
    joint2_quat: Quat
    tool_xyz_m: Vec3
    tool_quat: Quat

    @classmethod
    def from_link_lengths(cls, l1_m: float, l2_m: float) -> PlanarKinematics:
        """Joints at the base and at (l1, 0, 0) in link1, the tool at (l2, 0, 0) in link2."""
        return cls(
            (0.0, 0.0, 0.0), _IDENTITY, (l1_m, 0.0, 0.0), _IDENTITY, (l2_m, 0.0, 0.0), _IDENTITY
        )

    @classmethod
    def from_config(cls, cfg: SeekerConfig) -> PlanarKinematics:
        """Read the placements from the configured URDF (drivers.robot.load_robot validates it)."""
        import pinocchio as pin

        from drivers.robot import load_robot

        robot = load_robot(cfg)
        model = robot.model
        frame = model.frames[robot.tool_frame_id]
        if frame.parentJoint != 2:
            raise ConfigError("arm.tool_frame", cfg.arm.tool_frame, "a frame on the second joint")

        def split(m: Any) -> tuple[Vec3, Quat]:
            t = m.translation
            c = pin.Quaternion(m.rotation).coeffs()  # x, y, z, w
            return (float(t[0]), float(t[1]), float(t[2])), (
                float(c[0]),
                float(c[1]),
                float(c[2]),
                float(c[3]),
            )

        j1 = split(model.jointPlacements[1])
        j2 = split(model.jointPlacements[2])
        tool = split(frame.placement)
        return cls(j1[0], j1[1], j2[0], j2[1], tool[0], tool[1])

    def transforms(self, q_rad: tuple[float, float]) -> list[tuple[str, str, Vec3, Quat]]:
        """(parent, child, translation, rotation) of base→link1, link1→link2, link2→sensor."""
        r1 = _qmul(self.joint1_quat, (0.0, 0.0, math.sin(q_rad[0] / 2), math.cos(q_rad[0] / 2)))
        r2 = _qmul(self.joint2_quat, (0.0, 0.0, math.sin(q_rad[1] / 2), math.cos(q_rad[1] / 2)))
        return [
            (FRAMES[0], FRAMES[1], self.joint1_xyz_m, r1),
            (FRAMES[1], FRAMES[2], self.joint2_xyz_m, r2),
            (FRAMES[2], FRAMES[3], self.tool_xyz_m, self.tool_quat),
        ]


# --------------------------------------------------------------------------- message helpers


def stamp(ts_ns: int) -> dict[str, int]:
    """Foxglove time {sec, nsec} of an integer-nanosecond time (clamped at 0)."""
    ts = max(int(ts_ns), 0)
    return {"sec": ts // 1_000_000_000, "nsec": ts % 1_000_000_000}


def _vec(v: Vec3) -> dict[str, float]:
    return {"x": v[0], "y": v[1], "z": v[2]}


def _quat(q: Quat) -> dict[str, float]:
    return {"x": q[0], "y": q[1], "z": q[2], "w": q[3]}


def _color(r: float, g: float, b: float, a: float) -> dict[str, float]:
    return {"r": r, "g": g, "b": b, "a": a}


def _pose(x: float, y: float, z: float = 0.0) -> dict[str, Any]:
    return {"position": _vec((x, y, z)), "orientation": _quat(_IDENTITY)}


def _entity(
    ts_ns: int,
    frame_id: str,
    entity_id: str,
    *,
    frame_locked: bool = False,
    lines: list[dict[str, Any]] | None = None,
    cylinders: list[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    return {
        "timestamp": stamp(ts_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": frame_locked,
        "metadata": [],
        "arrows": [],
        "cubes": [],
        "spheres": [],
        "cylinders": cylinders or [],
        "lines": lines or [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def _line(points: list[Vec3], thickness_m: float, color: dict[str, float]) -> dict[str, Any]:
    return {
        "type": 0,  # LINE_STRIP
        "pose": _pose(0.0, 0.0),
        "thickness": thickness_m,
        "scale_invariant": False,
        "points": [_vec(p) for p in points],
        "color": color,
        "colors": [],
        "indices": [],
    }


def _disc(
    x: float, y: float, diameter_m: float, height_m: float, color: dict[str, float]
) -> dict[str, Any]:
    return {
        "pose": _pose(x, y),
        "size": _vec((diameter_m, diameter_m, height_m)),
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": color,
    }


class _PathTangent:
    """Unit tangent of a polyline at the point nearest to a query point (for signed speeds).

    Collinear consecutive segments are merged; a query first looks at the segment of the
    previous answer and its neighbours (the sensor moves little per cycle) and searches the
    whole polyline only when the point is off those.
    """

    #: a point farther than this from the neighbourhood's segments triggers a full search [m]
    NEAR_M = 1e-3

    def __init__(self, points: list[tuple[float, float]]) -> None:
        self._segs: list[tuple[float, float, float, float, float]] = []  # x0, y0, ux, uy, length
        for (x0, y0), (x1, y1) in itertools.pairwise(points):
            length = math.hypot(x1 - x0, y1 - y0)
            if length <= 0:
                continue
            ux, uy = (x1 - x0) / length, (y1 - y0) / length
            if self._segs:
                px, py, pux, puy, plen = self._segs[-1]
                if abs(pux * uy - puy * ux) < 1e-12 and pux * ux + puy * uy > 0:
                    self._segs[-1] = (px, py, pux, puy, plen + length)
                    continue
            self._segs.append((x0, y0, ux, uy, length))
        if not self._segs:
            self._segs.append((0.0, 0.0, 1.0, 0.0, 0.0))
        self._last = 0

    def _distance(self, i: int, x: float, y: float) -> float:
        x0, y0, ux, uy, length = self._segs[i]
        t = min(max((x - x0) * ux + (y - y0) * uy, 0.0), length)
        return math.hypot(x0 + ux * t - x, y0 + uy * t - y)

    def _best(self, indices: range, x: float, y: float) -> tuple[int, float]:
        best_i, best_d = self._last, math.inf
        for i in indices:
            d = self._distance(i, x, y)
            if d < best_d:
                best_i, best_d = i, d
        return best_i, best_d

    def at(self, x: float, y: float) -> tuple[float, float]:
        n = len(self._segs)
        i, d = self._best(range(max(self._last - 1, 0), min(self._last + 2, n)), x, y)
        if d > self.NEAR_M:
            i, d = self._best(range(n), x, y)
        self._last = i
        seg = self._segs[i]
        return seg[2], seg[3]


# --------------------------------------------------------------------------- GIL switching

# Plain module state, no lock: open/close run in the owner's thread, and a lock could
# deadlock when close() runs from a signal handler.
_switch_users = 0
_switch_saved_s = 0.0


def _lower_switch_interval(interval_s: float) -> None:
    global _switch_users, _switch_saved_s
    if _switch_users == 0:
        _switch_saved_s = sys.getswitchinterval()
    _switch_users += 1
    if sys.getswitchinterval() > interval_s:
        sys.setswitchinterval(interval_s)


def _restore_switch_interval() -> None:
    global _switch_users
    _switch_users -= 1
    if _switch_users == 0:
        sys.setswitchinterval(_switch_saved_s)


# --------------------------------------------------------------------------- the recorder


class McapRecorder:
    """A TelemetrySink that writes one MCAP file per trial (see the module docstring).

    Args:
        path: the MCAP file to create (parent directories are created).
        cfg: the setup (joint names, URDF for the transforms, sensing radius).
        meta: trial description: "policy", "coin_s_m", "coin_xy_m" [x, y], "path_points_m"
            (polyline [[x, y], ...]), "sensing_radius_m"; optional "coin_diameter_m"; any other
            JSON-serialisable keys are stored in the file's metadata record "seeker.trial".
        kinematics: transform placements; None reads them from cfg's URDF.
        queue_capacity: bounded queue length (items); beyond it telemetry is dropped and counted.
        chunk_size_bytes: MCAP chunk size (uncompressed bytes).
        flush_interval_s: the writer finishes the chunk and flushes the file at least this often
            (wall time) while data arrives.
        tf_period_ns: bus-time interval between /tf messages (0 = every cycle).
        compress: zstd chunk compression (when the zstandard module is present).
        switch_interval_s: while recorders are open, the interpreter's thread switch interval
            (``sys.setswitchinterval``) is lowered to this, so that the cycle waits at most
            about this long for the GIL when the writer thread holds it (CPython's default,
            5 ms, would make a 1 kHz loop miss deadlines); None leaves it alone. The previous
            value is restored when the last recorder closes.
        yield_every: the writer releases the GIL (``time.sleep(0)``) after every this many
            items (a power of two; 0 = never), so that the cycle rarely waits for it.
    """

    def __init__(
        self,
        path: str,
        cfg: SeekerConfig,
        meta: dict[str, Any],
        *,
        kinematics: PlanarKinematics | None = None,
        queue_capacity: int = 1 << 18,
        chunk_size_bytes: int = 64 * 1024,
        flush_interval_s: float = 0.2,
        tf_period_ns: int = 10_000_000,
        compress: bool = True,
        switch_interval_s: float | None = 2e-4,
        yield_every: int = 0,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        if queue_capacity < 16:
            raise ConfigError("queue_capacity", queue_capacity, "at least 16 items")
        if yield_every < 0 or (yield_every & (yield_every - 1)) != 0:
            raise ConfigError("yield_every", yield_every, "0 or a power of two (1, 2, 4, 8, ...)")
        if chunk_size_bytes < 1024:
            raise ConfigError("chunk_size_bytes", chunk_size_bytes, "at least 1024 bytes")
        if not 0 < flush_interval_s <= 10:
            raise ConfigError("flush_interval_s", flush_interval_s, "0 < interval <= 10 s")
        for key in ("path_points_m", "coin_xy_m"):
            if key not in meta:
                raise ConfigError(
                    f"meta[{key!r}]", None, "required: the trial's path polyline and coin position"
                )
        self.path = str(path)
        self._cfg = cfg
        self._meta = dict(meta)
        self._kin = kinematics if kinematics is not None else PlanarKinematics.from_config(cfg)
        self._tangent = _PathTangent([(float(p[0]), float(p[1])) for p in meta["path_points_m"]])
        self._joint_names = [d.name for d in cfg.drives]
        self._capacity = queue_capacity
        self._queue: deque[tuple[Any, ...]] = deque()
        self._chunk_size = chunk_size_bytes
        self._flush_interval_s = flush_interval_s
        self._tf_period_ns = tf_period_ns
        self._last_tf_ns = -(1 << 62)
        self._scene_written = False
        self._last_ts_ns = 0
        self.dropped = 0
        self.written = 0
        self.high_water = 0
        self._state = RecorderState.OPEN
        self._stop = threading.Event()
        self._error: BaseException | None = None

        try:
            Path(self.path).parent.mkdir(parents=True, exist_ok=True)
            self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed by the writer)
        except (OSError, ValueError) as exc:
            reason = getattr(exc, "strerror", None) or str(exc)
            raise ConfigError("--out", self.path, f"a writable file path ({reason})") from None
        compression = CompressionType.NONE
        if compress:
            try:
                import zstandard  # noqa: F401

                compression = CompressionType.ZSTD
            except ImportError:
                compression = CompressionType.NONE
        self._writer = Writer(self._stream, chunk_size=chunk_size_bytes, compression=compression)
        self._writer.start(profile="", library="seeker recorder")
        self._writer.add_metadata(
            "seeker.trial", {k: json.dumps(v, default=str) for k, v in self._meta.items()}
        )
        self._writer.add_metadata(
            "seeker.config",
            {
                section: json.dumps(asdict(getattr(cfg, section)), default=str)
                for section in ("path", "ret", "sensor", "control")
            },
        )
        self._channels: dict[str, int] = {}
        for topic, schema in fx.TOPICS.items():
            sid = self._writer.register_schema(
                schema["title"], fx.SCHEMA_ENCODING, fx.schema_bytes(schema)
            )
            self._channels[topic] = self._writer.register_channel(topic, fx.MESSAGE_ENCODING, sid)
        self._stream.flush()
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._yield_mask = yield_every - 1 if yield_every > 0 else -1
        self._switch = switch_interval_s is not None
        if switch_interval_s is not None:
            _lower_switch_interval(switch_interval_s)
        self._thread.start()

    # ----------------------------------------------------------------- TelemetrySink (cycle side)

    def _put(self, item: tuple[Any, ...]) -> None:
        q = self._queue
        n = len(q)
        if n >= self._capacity or self._state is not RecorderState.OPEN:
            self.dropped += 1
            return
        q.append(item)
        if n >= self.high_water:
            self.high_water = n + 1

    def can_frame(self, ts_ns: int, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        self._put((_Kind.CAN, ts_ns, arbitration_id, data, is_rx))

    def cycle(
        self,
        ts_ns: int,
        q_rad: tuple[float, float],
        dq_rad_s: tuple[float, float],
        tau_cmd_nm: tuple[float, float],
        tau_meas_nm: tuple[float, float],
        x_ref_m: tuple[float, float],
        x_act_m: tuple[float, float],
        v_ref_mps: tuple[float, float],
        v_act_mps: tuple[float, float],
        s_ref_m: float,
        phase: str,
    ) -> None:
        self._put(
            (
                _Kind.CYCLE,
                ts_ns,
                q_rad,
                dq_rad_s,
                tau_cmd_nm,
                tau_meas_nm,
                x_ref_m,
                x_act_m,
                v_ref_mps,
                v_act_mps,
                s_ref_m,
                phase,
            )
        )

    def segments(self, ts_ns: int, phase: str, segments: list[dict[str, float]]) -> None:
        self._put((_Kind.SEGMENTS, ts_ns, phase, segments))

    def sensor_edge(self, ts_ns: int, active: bool, device_time_us: int, s_ref_m: float) -> None:
        self._put((_Kind.EDGE, ts_ns, active, device_time_us, s_ref_m))

    def event(self, ts_ns: int, level: LogLevel, text: str) -> None:
        self._put((_Kind.EVENT, ts_ns, level, text))

    def summary(self, ts_ns: int, result: dict[str, object]) -> None:
        self._put((_Kind.SUMMARY, ts_ns, result))

    # ----------------------------------------------------------------- lifecycle

    @property
    def state(self) -> RecorderState:
        return self._state

    def close(self, timeout_s: float = 30.0) -> RecorderStats:
        """Drain the queue, write the summary section and close the file. Idempotent.

        Safe to call from a signal handler in the main thread, also while another close() is in
        progress (it then waits for the same writer thread).
        """
        if self._state is RecorderState.OPEN:
            self._state = RecorderState.CLOSING
            self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        if self._state is not RecorderState.CLOSED and self._switch:
            _restore_switch_interval()
        self._state = RecorderState.CLOSED
        size = Path(self.path).stat().st_size if Path(self.path).exists() else 0
        return RecorderStats(self.written, self.dropped, self.high_water, size, self.path)

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def error(self) -> BaseException | None:
        """An exception that stopped the writer thread (e.g. disk full), else None."""
        return self._error

    # ----------------------------------------------------------------- writer thread

    def _run(self) -> None:
        q = self._queue
        last_flush = time.monotonic()
        pending = False
        handled = 0
        try:
            while True:
                try:
                    item = q.popleft()
                except IndexError:
                    if self._stop.is_set():
                        break
                    if pending and time.monotonic() - last_flush >= self._flush_interval_s:
                        self._writer.flush()
                        pending = False
                        last_flush = time.monotonic()
                    time.sleep(0.002)
                    continue
                self._handle(item)
                pending = True
                handled += 1
                if (handled & self._yield_mask) == 0:
                    time.sleep(0)  # a switch point: lets a waiting cycle take the GIL now
                if (
                    handled & 0x3F
                ) == 0 and time.monotonic() - last_flush >= self._flush_interval_s:
                    self._writer.flush()
                    pending = False
                    last_flush = time.monotonic()
            end_ns = self._last_ts_ns
            self._write(
                "/log",
                end_ns,
                {
                    "timestamp": stamp(end_ns),
                    "level": LogLevel.INFO.value,
                    "message": f"recorder closed: {self.written} messages written, "
                    f"{self.dropped} dropped",
                    "name": "seeker.recorder",
                    "file": "",
                    "line": 0,
                },
            )
            self._writer.finish()
        except BaseException as exc:  # disk full, bad data: keep the error for the owner
            self._error = exc
        finally:
            with contextlib.suppress(OSError):
                self._stream.close()

    def _write(self, topic: str, ts_ns: int, msg: dict[str, Any]) -> None:
        ts = max(int(ts_ns), 0)
        data = json.dumps(msg, separators=(",", ":"), default=str).encode("utf-8")
        self._writer.add_message(
            self._channels[topic], log_time=ts, data=data, publish_time=ts, sequence=self.written
        )
        self.written += 1
        self._last_ts_ns = ts

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        ts_ns = item[1]
        if not self._scene_written:
            self._write_scene(ts_ns)
        if kind is _Kind.CAN:
            _, _, can_id, data, is_rx = item
            self._write(
                "/can/raw",
                ts_ns,
                {
                    "timestamp": stamp(ts_ns),
                    "id": can_id,
                    "extended": can_id > 0x7FF,
                    "dlc": len(data),
                    "data": bytes(data).hex(),
                    "direction": "rx" if is_rx else "tx",
                },
            )
        elif kind is _Kind.CYCLE:
            self._write_cycle(item)
        elif kind is _Kind.SEGMENTS:
            _, _, phase, segments = item
            self._write(
                "/planner/segments",
                ts_ns,
                {
                    "timestamp": stamp(ts_ns),
                    "phase": phase,
                    "segments": [{k: float(v) for k, v in seg.items()} for seg in segments],
                },
            )
        elif kind is _Kind.EDGE:
            _, _, active, device_time_us, s_ref_m = item
            self._write(
                "/sensor/edges",
                ts_ns,
                {
                    "timestamp": stamp(ts_ns),
                    "active": bool(active),
                    "device_time_us": int(device_time_us),
                    "s_ref_m": float(s_ref_m),
                },
            )
        elif kind is _Kind.EVENT:
            _, _, level, text = item
            self._write(
                "/log",
                ts_ns,
                {
                    "timestamp": stamp(ts_ns),
                    "level": int(level.value),
                    "message": str(text),
                    "name": "seeker.control",
                    "file": "",
                    "line": 0,
                },
            )
        elif kind is _Kind.SUMMARY:
            _, _, result = item
            self._write(
                "/trial/summary",
                ts_ns,
                {
                    "timestamp": stamp(ts_ns),
                    "result": result,
                    "recorder_dropped": self.dropped,
                },
            )

    def _write_cycle(self, item: tuple[Any, ...]) -> None:
        (_, ts_ns, q, dq, tau_cmd, tau_meas, x_ref, x_act, v_ref, v_act, s_ref, phase) = item
        t = stamp(ts_ns)
        self._write(
            "/joint_states",
            ts_ns,
            {
                "timestamp": t,
                "name": self._joint_names,
                "position_rad": [float(q[0]), float(q[1])],
                "velocity_rad_s": [float(dq[0]), float(dq[1])],
                "torque_cmd_nm": [float(tau_cmd[0]), float(tau_cmd[1])],
                "torque_meas_nm": [float(tau_meas[0]), float(tau_meas[1])],
            },
        )
        ux, uy = self._tangent.at(float(x_ref[0]), float(x_ref[1]))
        self._write(
            "/task",
            ts_ns,
            {
                "timestamp": t,
                "phase": str(phase),
                "s_ref_m": float(s_ref),
                "x_ref_m": [float(x_ref[0]), float(x_ref[1])],
                "x_act_m": [float(x_act[0]), float(x_act[1])],
                "v_ref_mps": [float(v_ref[0]), float(v_ref[1])],
                "v_act_mps": [float(v_act[0]), float(v_act[1])],
                "speed_ref_mps": float(v_ref[0]) * ux + float(v_ref[1]) * uy,
                "speed_act_mps": float(v_act[0]) * ux + float(v_act[1]) * uy,
                "error_m": math.hypot(
                    float(x_ref[0]) - float(x_act[0]), float(x_ref[1]) - float(x_act[1])
                ),
            },
        )
        if ts_ns - self._last_tf_ns >= self._tf_period_ns:
            self._last_tf_ns = ts_ns
            self._write(
                "/tf",
                ts_ns,
                {
                    "transforms": [
                        {
                            "timestamp": t,
                            "parent_frame_id": parent,
                            "child_frame_id": child,
                            "translation": _vec(xyz),
                            "rotation": _quat(rot),
                        }
                        for parent, child, xyz, rot in self._kin.transforms(
                            (float(q[0]), float(q[1]))
                        )
                    ]
                },
            )

    def _write_scene(self, ts_ns: int) -> None:
        self._scene_written = True
        meta = self._meta
        path_pts = [(float(p[0]), float(p[1]), 0.0) for p in meta["path_points_m"]]
        cx, cy = (float(v) for v in meta["coin_xy_m"])
        radius_m = float(meta.get("sensing_radius_m", self._cfg.sensor.sensing_radius_m))
        coin_d_m = float(meta.get("coin_diameter_m", self._cfg.sensor.target_diameter_m))
        k = self._kin
        entities = [
            _entity(
                ts_ns, FRAMES[0], "path", lines=[_line(path_pts, 0.004, _color(0.2, 0.5, 1.0, 1.0))]
            ),
            _entity(
                ts_ns,
                FRAMES[0],
                "coin",
                cylinders=[_disc(cx, cy, coin_d_m, 0.002, _color(0.85, 0.65, 0.1, 1.0))],
            ),
            _entity(
                ts_ns,
                FRAMES[3],
                "sensing_disc",
                frame_locked=True,
                cylinders=[_disc(0.0, 0.0, 2 * radius_m, 0.001, _color(0.1, 0.9, 0.3, 0.35))],
            ),
            _entity(
                ts_ns,
                FRAMES[1],
                "link1",
                frame_locked=True,
                lines=[_line([(0.0, 0.0, 0.0), k.joint2_xyz_m], 0.02, _color(0.7, 0.7, 0.75, 1.0))],
            ),
            _entity(
                ts_ns,
                FRAMES[2],
                "link2",
                frame_locked=True,
                lines=[_line([(0.0, 0.0, 0.0), k.tool_xyz_m], 0.016, _color(0.7, 0.7, 0.75, 1.0))],
            ),
        ]
        self._write("/scene", ts_ns, {"deletions": [], "entities": entities})


def open_recorder(
    path: str, cfg: SeekerConfig, meta: dict[str, Any], **options: Any
) -> McapRecorder:
    """Create the MCAP file at path and start its writer thread (options: see McapRecorder)."""
    return McapRecorder(path, cfg, meta, **options)


SignalHandler = Callable[[int, FrameType | None], Any] | int | None


def install_signal_finaliser(
    recorder: McapRecorder, signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
) -> Callable[[], None]:
    """Finalise recorder on SIGINT/SIGTERM, then behave as before (previous handler or default).

    With the default handlers, SIGINT then raises KeyboardInterrupt and SIGTERM exits with
    status 128 + 15. Call from the main thread. Returns a function restoring the old handlers.
    """
    previous: dict[signal.Signals, SignalHandler] = {s: signal.getsignal(s) for s in signals}

    def handler(signum: int, frame: FrameType | None) -> None:
        recorder.close()
        prev = previous.get(signal.Signals(signum))
        if callable(prev):
            prev(signum, frame)
        elif signum == signal.SIGINT:
            raise KeyboardInterrupt
        else:
            raise SystemExit(128 + signum)

    for s in signals:
        signal.signal(s, handler)

    def restore() -> None:
        for s, prev in previous.items():
            signal.signal(s, prev if prev is not None else signal.SIG_DFL)

    return restore
