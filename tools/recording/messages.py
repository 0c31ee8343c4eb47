"""Telemetry items → the trial's channel messages (JSON-ready dicts), one place for both the
MCAP file and the live view.

Items are what :class:`tools.recording.recorder.McapRecorder` queues from the cycle: a
:class:`control.telemetry.CycleRecord`, a CAN frame as the plain tuple
``(ts_ns, arbitration_id, data, is_rx)`` (the cheapest thing to build 6 times a cycle), or one
of the rare typed items below. :class:`TrialEncoder` runs on the writer side and hands each
message to ``emit(topic, ts_ns, message)``.

The signed speeds along the path of ``/task`` project the velocities on the path's unit
tangent at the cycle's reference arc length ``s_ref_m`` (``planner.paths.Path.eval``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from control.telemetry import CycleRecord, LocateRecord, LogLevel
from drivers.can_errors import split_flags
from drivers.config import SeekerConfig
from planner.paths import Path
from tools.foxglove.arm_frames import ArmFrames
from tools.foxglove.scene import Message, frame_transforms, locate_scene_update, scene_update, stamp

_JSON_BOOL = {False: "false", True: "true"}

Emit = Callable[[str, int, Message], None]
#: hands an already JSON-encoded message (UTF-8 bytes) on: (topic, ts_ns, data)
EmitRaw = Callable[[str, int, bytes], None]
#: a CAN frame item: (ts_ns, arbitration_id, data, is_rx)
CanItem = tuple[int, int, bytes, bool]


class Segments(NamedTuple):
    ts_ns: int
    phase: str
    segments: list[dict[str, float]]


class SensorEdge(NamedTuple):
    ts_ns: int
    active: bool
    device_time_us: int
    s_ref_m: float


class Event(NamedTuple):
    ts_ns: int
    level: LogLevel
    text: str


class Summary(NamedTuple):
    ts_ns: int
    result: dict[str, object]


class Locate(NamedTuple):
    ts_ns: int
    rec: LocateRecord


Item = CycleRecord | CanItem | Segments | SensorEdge | Event | Summary | Locate


def log_message(ts_ns: int, level: LogLevel, text: str, name: str) -> Message:
    """A foxglove.Log message."""
    return {
        "timestamp": stamp(ts_ns),
        "level": int(level.value),
        "message": str(text),
        "name": name,
        "file": "",
        "line": 0,
    }


class TrialEncoder:
    """Builds the messages of one trial (see the module docstring).

    meta: "coin_xy_m", "path_points_m", optional "sensing_radius_m", "coin_diameter_m"
    (the recorder's trial metadata). The scene goes out before the first item.
    """

    def __init__(
        self,
        cfg: SeekerConfig,
        meta: dict[str, Any],
        frames: ArmFrames,
        path: Path,
        tf_period_ns: int,
        emit: Emit,
        emit_raw: EmitRaw | None = None,
    ) -> None:
        self._cfg = cfg
        self._meta = meta
        self._frames = frames
        self._path = path
        self._p, self._t, self._k = np.empty(2), np.empty(2), np.empty(2)
        self._joint_names = [d.name for d in cfg.drives]
        self._tf_period_ns = tf_period_ns
        self._last_tf_ns = -(1 << 62)
        self._scene_written = False
        self._emit = emit
        self._emit_raw = emit_raw
        #: per flagged CAN id: the JSON text of its "id", "extended" fields and of its
        #: closing error/remote flags ("" for a data frame)
        self._can_ids: dict[int, tuple[str, str]] = {}
        #: drops reported by the producer side (shown in /trial/summary)
        self.dropped = 0
        self._dispatch: dict[type, Callable[[Any], None]] = {
            CycleRecord: self._cycle,
            tuple: self._can,
            Segments: self._segments,
            SensorEdge: self._edge,
            Event: self._event,
            Summary: self._summary,
            Locate: self._locate,
        }

    def handle(self, item: Item) -> None:
        if not self._scene_written:
            self._scene_written = True
            self._scene(item[0])
        self._dispatch[type(item)](item)

    def _scene(self, ts_ns: int) -> None:
        meta, sensor = self._meta, self._cfg.sensor
        msg = scene_update(
            ts_ns,
            [(float(p[0]), float(p[1])) for p in meta["path_points_m"]],
            (float(meta["coin_xy_m"][0]), float(meta["coin_xy_m"][1])),
            float(meta.get("coin_diameter_m", sensor.target_diameter_m)),
            float(meta.get("sensing_radius_m", sensor.sensing_radius_m)),
            self._frames,
        )
        self._emit("/scene", ts_ns, msg)

    def _can(self, item: CanItem) -> None:
        if self._emit_raw is not None:
            self._can_raw(item)
            return
        ts_ns, flagged, data, is_rx = item
        can_id, error, remote, extended = split_flags(flagged)
        msg: dict[str, Any] = {
            "timestamp": stamp(ts_ns),
            "id": can_id,
            "extended": extended,
            "dlc": len(data),
            "data": bytes(data).hex(),
            "direction": "rx" if is_rx else "tx",
        }
        if error or remote:  # the id of an error frame is its error classes
            msg["error_frame"] = error
            msg["remote_frame"] = remote
        self._emit("/can/raw", ts_ns, msg)

    def _can_raw(self, item: CanItem) -> None:
        """:meth:`_can`'s message as the JSON bytes ``json.dumps(msg, separators=(",", ":"))``
        gives (tests/test_log_mcap_fast.py), without building the dict: 3 of 4 messages are
        CAN frames."""
        ts_ns, flagged, data, is_rx = item
        ids = self._can_ids.get(flagged)
        if ids is None:
            can_id, error, remote, extended = split_flags(flagged)
            flags = ""
            if error or remote:  # the id of an error frame is its error classes
                flags = f',"error_frame":{_JSON_BOOL[error]},"remote_frame":{_JSON_BOOL[remote]}'
            ids = (f'"id":{can_id},"extended":{_JSON_BOOL[extended]}', flags)
            self._can_ids[flagged] = ids
        head, tail = ids
        ts = max(int(ts_ns), 0)
        sec, nsec = divmod(ts, 1_000_000_000)
        text = (
            f'{{"timestamp":{{"sec":{sec},"nsec":{nsec}}},{head},"dlc":{len(data)},'
            f'"data":"{bytes(data).hex()}","direction":"{"rx" if is_rx else "tx"}"{tail}}}'
        )
        self._emit_raw("/can/raw", ts_ns, text.encode("ascii"))  # type: ignore[misc]

    def _tangent(self, s_m: float) -> tuple[float, float]:
        self._path.eval(s_m, self._p, self._t, self._k)
        return float(self._t[0]), float(self._t[1])

    def _cycle(self, r: CycleRecord) -> None:
        t = stamp(r.ts_ns)
        joints = {
            "timestamp": t,
            "name": self._joint_names,
            "position_rad": [r.q1_rad, r.q2_rad],
            "velocity_rad_s": [r.dq1_rad_s, r.dq2_rad_s],
            "torque_cmd_nm": [r.tau1_cmd_nm, r.tau2_cmd_nm],
            "torque_meas_nm": [r.tau1_meas_nm, r.tau2_meas_nm],
        }
        self._emit("/joint_states", r.ts_ns, joints)
        ux, uy = self._tangent(r.s_ref_m)
        task = {
            "timestamp": t,
            "phase": r.phase,
            "s_ref_m": r.s_ref_m,
            "x_ref_m": [r.x_ref_m, r.y_ref_m],
            "x_act_m": [r.x_act_m, r.y_act_m],
            "v_ref_mps": [r.vx_ref_mps, r.vy_ref_mps],
            "v_act_mps": [r.vx_act_mps, r.vy_act_mps],
            "speed_ref_mps": r.vx_ref_mps * ux + r.vy_ref_mps * uy,
            "speed_act_mps": r.vx_act_mps * ux + r.vy_act_mps * uy,
            "error_m": math.hypot(r.x_ref_m - r.x_act_m, r.y_ref_m - r.y_act_m),
        }
        self._emit("/task", r.ts_ns, task)
        if r.ts_ns - self._last_tf_ns >= self._tf_period_ns:
            self._last_tf_ns = r.ts_ns
            tfs = self._frames.transforms((r.q1_rad, r.q2_rad))
            self._emit("/tf", r.ts_ns, frame_transforms(r.ts_ns, tfs))

    def _segments(self, item: Segments) -> None:
        msg = {
            "timestamp": stamp(item.ts_ns),
            "phase": item.phase,
            "segments": [{k: float(v) for k, v in seg.items()} for seg in item.segments],
        }
        self._emit("/planner/segments", item.ts_ns, msg)

    def _edge(self, item: SensorEdge) -> None:
        msg = {
            "timestamp": stamp(item.ts_ns),
            "active": bool(item.active),
            "device_time_us": int(item.device_time_us),
            "s_ref_m": float(item.s_ref_m),
        }
        self._emit("/sensor/edges", item.ts_ns, msg)

    def _locate(self, item: Locate) -> None:
        """The localisation in the 3D scene: an update of the "locate" entity."""
        msg = locate_scene_update(item.ts_ns, item.rec, self._cfg.sensor.sensing_radius_m)
        self._emit("/scene", item.ts_ns, msg)

    def _event(self, item: Event) -> None:
        self._emit(
            "/log", item.ts_ns, log_message(item.ts_ns, item.level, item.text, "seeker.control")
        )

    def _summary(self, item: Summary) -> None:
        msg = {
            "timestamp": stamp(item.ts_ns),
            "result": item.result,
            "recorder_dropped": self.dropped,
        }
        self._emit("/trial/summary", item.ts_ns, msg)
