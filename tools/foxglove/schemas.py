"""JSON schemas of the MCAP channels a trial recording carries.

Two families:

* Foxglove's well-known schemas (``foxglove.FrameTransforms``, ``foxglove.SceneUpdate``,
  ``foxglove.Log``), with Foxglove's exact names, field names and ``required`` lists as
  published in foxglove-sdk ``schemas/jsonschema/*.json``, so that Foxglove's 3D and Log panels
  recognise the channels. (Foxglove's optional provenance fields ``message_id``/``lineage``
  are left out; they are optional and never written.)
* seeker's own schemas (``seeker.*``) for raw CAN frames, joint states, task-space state,
  planner segments, sensor edges and the trial summary.

All schemas use schema encoding :data:`SCHEMA_ENCODING` ("jsonschema") and their messages the
message encoding :data:`MESSAGE_ENCODING` ("json"). Times inside messages are Foxglove
``time`` objects ``{"sec": int, "nsec": int}``; the MCAP log/publish times are integer
nanoseconds on the bus clock.

The tests check every recorded message against its channel's schema with ``jsonschema``
(draft 2020-12, the dialect of Foxglove's published schemas), and the foxglove.* messages also
against the definitions foxglove-sdk ships with its message classes
(``tests/foxglove_published.py``), so that a field that drifts from Foxglove's is caught.
"""

from __future__ import annotations

import json
from typing import Any

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

Schema = dict[str, Any]


# --------------------------------------------------------------------------- building blocks


def _num(description: str) -> Schema:
    return {"type": "number", "description": description}


def _int(description: str, minimum: int | None = None) -> Schema:
    s: Schema = {"type": "integer", "description": description}
    if minimum is not None:
        s["minimum"] = minimum
    return s


def _str(description: str) -> Schema:
    return {"type": "string", "description": description}


def _bool(description: str) -> Schema:
    return {"type": "boolean", "description": description}


def _array(items: Schema, description: str) -> Schema:
    return {"type": "array", "items": items, "description": description}


def _enum(title: str, description: str, values: list[tuple[str, int]]) -> Schema:
    return {
        "title": title,
        "description": description,
        "oneOf": [{"title": name, "const": value} for name, value in values],
    }


def time_schema(description: str) -> Schema:
    """Foxglove ``time``: seconds and nanoseconds (both non-negative)."""
    return {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "description": description,
    }


def duration_schema(description: str) -> Schema:
    """Foxglove ``duration``: signed seconds and non-negative nanoseconds."""
    return {
        "type": "object",
        "title": "duration",
        "properties": {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "description": description,
    }


def vector3_schema(description: str) -> Schema:
    return {
        "title": "foxglove.Vector3",
        "description": description,
        "type": "object",
        "properties": {
            "x": _num("x coordinate length"),
            "y": _num("y coordinate length"),
            "z": _num("z coordinate length"),
        },
        "required": ["x", "y", "z"],
    }


def point3_schema(description: str) -> Schema:
    return {
        "title": "foxglove.Point3",
        "description": description,
        "type": "object",
        "properties": {
            "x": _num("x coordinate position"),
            "y": _num("y coordinate position"),
            "z": _num("z coordinate position"),
        },
        "required": ["x", "y", "z"],
    }


def quaternion_schema(description: str) -> Schema:
    return {
        "title": "foxglove.Quaternion",
        "description": description,
        "type": "object",
        "properties": {
            "x": _num("x value"),
            "y": _num("y value"),
            "z": _num("z value"),
            "w": _num("w value"),
        },
        "required": ["x", "y", "z", "w"],
    }


def pose_schema(description: str) -> Schema:
    return {
        "title": "foxglove.Pose",
        "description": description,
        "type": "object",
        "properties": {
            "position": vector3_schema("Point denoting position in 3D space"),
            "orientation": quaternion_schema("Quaternion denoting orientation in 3D space"),
        },
        "required": ["position", "orientation"],
    }


def color_schema(description: str) -> Schema:
    return {
        "title": "foxglove.Color",
        "description": description,
        "type": "object",
        "properties": {
            "r": _num("Red value between 0 and 1"),
            "g": _num("Green value between 0 and 1"),
            "b": _num("Blue value between 0 and 1"),
            "a": _num("Alpha value between 0 and 1"),
        },
        "required": ["r", "g", "b", "a"],
    }


def _indices() -> Schema:
    return _array({"type": "integer", "minimum": 0}, "Indices into the points and colors arrays")


# --------------------------------------------------------------------------- Foxglove schemas


def frame_transform_schema() -> Schema:
    return {
        "title": "foxglove.FrameTransform",
        "description": "A transform between two reference frames in 3D space",
        "type": "object",
        "properties": {
            "timestamp": time_schema("Timestamp of transform"),
            "parent_frame_id": _str("Name of the parent frame"),
            "child_frame_id": _str("Name of the child frame"),
            "translation": vector3_schema("Translation component of the transform"),
            "rotation": quaternion_schema("Rotation component of the transform"),
        },
        "required": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    }


FRAME_TRANSFORMS: Schema = {
    "title": "foxglove.FrameTransforms",
    "description": "An array of FrameTransform messages",
    "type": "object",
    "properties": {"transforms": _array(frame_transform_schema(), "Array of transforms")},
    "required": ["transforms"],
}


LOG: Schema = {
    "title": "foxglove.Log",
    "description": "A log message",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Timestamp of log message"),
        "level": _enum(
            "foxglove.LogLevel",
            "Log level",
            [("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)],
        ),
        "message": _str("Log message"),
        "name": _str("Process or node name"),
        "file": _str("Filename"),
        "line": _int("Line number in the file", minimum=0),
    },
    "required": ["timestamp", "level", "message", "name", "file", "line"],
}


def _arrow_primitive() -> Schema:
    return {
        "title": "foxglove.ArrowPrimitive",
        "description": "A primitive representing an arrow",
        "type": "object",
        "properties": {
            "pose": pose_schema("Position of the arrow's tail and orientation of the arrow"),
            "shaft_length": _num("Length of the arrow shaft"),
            "shaft_diameter": _num("Diameter of the arrow shaft"),
            "head_length": _num("Length of the arrow head"),
            "head_diameter": _num("Diameter of the arrow head"),
            "color": color_schema("Color of the arrow"),
        },
        "required": [
            "pose",
            "shaft_length",
            "shaft_diameter",
            "head_length",
            "head_diameter",
            "color",
        ],
    }


def _box_like(title: str, description: str) -> Schema:
    return {
        "title": title,
        "description": description,
        "type": "object",
        "properties": {
            "pose": pose_schema("Position of the center and orientation"),
            "size": vector3_schema("Size along each axis"),
            "color": color_schema("Color"),
        },
        "required": ["pose", "size", "color"],
    }


def _cylinder_primitive() -> Schema:
    return {
        "title": "foxglove.CylinderPrimitive",
        "description": "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
        "type": "object",
        "properties": {
            "pose": pose_schema(
                "Position of the center of the cylinder and orientation of the cylinder. "
                "The flat face(s) are perpendicular to the z-axis."
            ),
            "size": vector3_schema("Size of the cylinder's bounding box"),
            "bottom_scale": _num(
                "0-1, ratio of the diameter of the bottom face to the bounding box"
            ),
            "top_scale": _num("0-1, ratio of the diameter of the top face to the bounding box"),
            "color": color_schema("Color of the cylinder"),
        },
        "required": ["pose", "size", "bottom_scale", "top_scale", "color"],
    }


def _line_primitive() -> Schema:
    return {
        "title": "foxglove.LinePrimitive",
        "description": "A primitive representing a series of points connected by lines",
        "type": "object",
        "properties": {
            "type": _enum(
                "foxglove.LineType",
                "Drawing primitive to use for lines",
                [("LINE_STRIP", 0), ("LINE_LOOP", 1), ("LINE_LIST", 2)],
            ),
            "pose": pose_schema("Origin of lines relative to reference frame"),
            "thickness": _num("Line thickness"),
            "scale_invariant": _bool("Thickness in screen pixels (true) or world units (false)"),
            "points": _array(
                point3_schema("A point representing a position in 3D space"),
                "Points along the line",
            ),
            "color": color_schema(
                "Solid color to use for the whole line. Ignored if `colors` is non-empty."
            ),
            "colors": _array(color_schema("A color in RGBA format"), "Per-point colors"),
            "indices": _indices(),
        },
        "required": [
            "type",
            "pose",
            "thickness",
            "scale_invariant",
            "points",
            "color",
            "colors",
            "indices",
        ],
    }


def _triangle_list_primitive() -> Schema:
    return {
        "title": "foxglove.TriangleListPrimitive",
        "description": "A primitive representing a set of triangles or a surface tiled by "
        "triangles",
        "type": "object",
        "properties": {
            "pose": pose_schema("Origin of triangles relative to reference frame"),
            "points": _array(
                point3_schema("A point representing a position in 3D space"), "Vertices"
            ),
            "color": color_schema("Solid color to use for the whole shape"),
            "colors": _array(color_schema("A color in RGBA format"), "Per-vertex colors"),
            "indices": _indices(),
        },
        "required": ["pose", "points", "color", "colors", "indices"],
    }


def _text_primitive() -> Schema:
    return {
        "title": "foxglove.TextPrimitive",
        "description": "A primitive representing a text label",
        "type": "object",
        "properties": {
            "pose": pose_schema(
                "Position of the center of the text box and orientation of the text"
            ),
            "billboard": _bool("Whether the text always faces the camera"),
            "font_size": _num("Font size (height of one line of text)"),
            "scale_invariant": _bool("Font size in screen pixels (true) or world units (false)"),
            "color": color_schema("Color of the text"),
            "text": _str("Text"),
        },
        "required": ["pose", "billboard", "font_size", "scale_invariant", "color", "text"],
    }


def _model_primitive() -> Schema:
    return {
        "title": "foxglove.ModelPrimitive",
        "description": "A primitive representing a 3D model file loaded from an external URL "
        "or embedded data",
        "type": "object",
        "properties": {
            "pose": pose_schema("Origin of model relative to reference frame"),
            "scale": vector3_schema("Scale factor to apply to the model along each axis"),
            "color": color_schema(
                "Solid color to use for the whole model if `override_color` is true."
            ),
            "override_color": _bool("Whether to use `color` instead of embedded materials"),
            "url": _str("URL pointing to model file"),
            "media_type": _str("Media type of embedded model"),
            "data": {
                "type": "string",
                "contentEncoding": "base64",
                "description": "Embedded model",
            },
        },
        "required": ["pose", "scale", "color", "override_color", "url", "media_type", "data"],
    }


def _key_value_pair() -> Schema:
    return {
        "title": "foxglove.KeyValuePair",
        "description": "A key with its associated value",
        "type": "object",
        "properties": {"key": _str("Key"), "value": _str("Value")},
        "required": ["key", "value"],
    }


def scene_entity_schema() -> Schema:
    return {
        "title": "foxglove.SceneEntity",
        "description": "A visual element in a 3D scene. An entity may be composed of multiple "
        "primitives which all share the same frame of reference.",
        "type": "object",
        "properties": {
            "timestamp": time_schema("Timestamp of the entity"),
            "frame_id": _str("Frame of reference"),
            "id": _str("Identifier for the entity"),
            "lifetime": duration_schema(
                "Length of time after which the entity is removed (0 = never)"
            ),
            "frame_locked": _bool("Whether the entity follows the frame given in `frame_id`"),
            "metadata": _array(_key_value_pair(), "Additional user-provided metadata"),
            "arrows": _array(_arrow_primitive(), "Arrow primitives"),
            "cubes": _array(
                _box_like(
                    "foxglove.CubePrimitive", "A primitive representing a cube or rectangular prism"
                ),
                "Cube primitives",
            ),
            "spheres": _array(
                _box_like(
                    "foxglove.SpherePrimitive", "A primitive representing a sphere or ellipsoid"
                ),
                "Sphere primitives",
            ),
            "cylinders": _array(_cylinder_primitive(), "Cylinder primitives"),
            "lines": _array(_line_primitive(), "Line primitives"),
            "triangles": _array(_triangle_list_primitive(), "Triangle list primitives"),
            "texts": _array(_text_primitive(), "Text primitives"),
            "models": _array(_model_primitive(), "Model primitives"),
        },
        "required": [
            "timestamp",
            "frame_id",
            "id",
            "lifetime",
            "frame_locked",
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ],
    }


def _scene_entity_deletion() -> Schema:
    return {
        "title": "foxglove.SceneEntityDeletion",
        "description": "Command to remove previously published entities",
        "type": "object",
        "properties": {
            "timestamp": time_schema("Only matching entities earlier than this are deleted"),
            "type": _enum(
                "foxglove.SceneEntityDeletionType",
                "Type of deletion action to perform",
                [("MATCHING_ID", 0), ("ALL", 1)],
            ),
            "id": _str("Identifier which must match if `type` is `MATCHING_ID`."),
        },
        "required": ["timestamp", "type", "id"],
    }


SCENE_UPDATE: Schema = {
    "title": "foxglove.SceneUpdate",
    "description": "An update to the entities displayed in a 3D scene",
    "type": "object",
    "properties": {
        "deletions": _array(_scene_entity_deletion(), "Scene entities to delete"),
        "entities": _array(scene_entity_schema(), "Scene entities to add or replace"),
    },
    "required": ["deletions", "entities"],
}


# --------------------------------------------------------------------------- seeker schemas


def _pair(description: str) -> Schema:
    return {
        "type": "array",
        "items": {"type": "number"},
        "minItems": 2,
        "maxItems": 2,
        "description": description,
    }


CAN_FRAME: Schema = {
    "title": "seeker.CanFrame",
    "description": "One raw CAN frame as the controller saw it",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Bus time of the frame"),
        "id": _int("Arbitration id (COB-ID)", minimum=0),
        "extended": _bool("29-bit identifier"),
        "dlc": _int("Data length code (bytes)", minimum=0),
        "data": _str("Payload as lowercase hex, two digits per byte"),
        "direction": {
            "type": "string",
            "enum": ["rx", "tx"],
            "description": "rx: received, tx: sent by the controller",
        },
        "error_frame": _bool("An error frame: id holds the error classes (linux/can/error.h)"),
        "remote_frame": _bool("A remote (RTR) frame: a request, no data"),
    },
    "required": ["timestamp", "id", "extended", "dlc", "data", "direction"],
}

JOINT_STATES: Schema = {
    "title": "seeker.JointStates",
    "description": "Joint feedback and torques of one control cycle",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Bus time of the cycle (SYNC)"),
        "name": {"type": "array", "items": {"type": "string"}, "description": "Joint names"},
        "position_rad": _pair("Joint angles [rad]"),
        "velocity_rad_s": _pair("Joint velocities [rad/s]"),
        "torque_cmd_nm": _pair("Commanded torques [N·m]"),
        "torque_meas_nm": _pair("Measured torques from 0x6077 [N·m]"),
    },
    "required": [
        "timestamp",
        "name",
        "position_rad",
        "velocity_rad_s",
        "torque_cmd_nm",
        "torque_meas_nm",
    ],
}

TASK_STATE: Schema = {
    "title": "seeker.TaskState",
    "description": "Task-space reference and actual state of the sensor in the base frame",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Bus time of the cycle"),
        "phase": _str("Controller phase (search, return, ...)"),
        "s_ref_m": _num("Reference path coordinate [m]"),
        "x_ref_m": _pair("Reference position (x, y) [m]"),
        "x_act_m": _pair("Actual position (x, y) [m]"),
        "v_ref_mps": _pair("Reference velocity (vx, vy) [m/s]"),
        "v_act_mps": _pair("Actual velocity (vx, vy) [m/s]"),
        "speed_ref_mps": _num(
            "Reference velocity along the path tangent [m/s] (negative = backwards)"
        ),
        "speed_act_mps": _num(
            "Actual velocity along the path tangent [m/s] (negative = backwards)"
        ),
        "error_m": _num("Distance between reference and actual position [m]"),
    },
    "required": [
        "timestamp",
        "phase",
        "s_ref_m",
        "x_ref_m",
        "x_act_m",
        "v_ref_mps",
        "v_act_mps",
        "speed_ref_mps",
        "speed_act_mps",
        "error_m",
    ],
}

SEGMENTS: Schema = {
    "title": "seeker.PlannerSegments",
    "description": "Constant-acceleration segments now in force "
    "(search at start, return at hand-over)",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Bus time the segments take effect"),
        "phase": _str("search or return"),
        "segments": _array(
            {"type": "object", "additionalProperties": {"type": "number"}},
            "Segments: t_start_s, duration_s, s_start_m, v_start_mps, accel_mps2",
        ),
    },
    "required": ["timestamp", "phase", "segments"],
}

SENSOR_EDGE: Schema = {
    "title": "seeker.SensorEdge",
    "description": "A rising or falling edge of the proximity sensor",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Bus time the controller received the edge"),
        "active": _bool("True for a rising edge (target detected)"),
        "device_time_us": _int("The sensor's own time stamp of the edge [µs]", minimum=0),
        "s_ref_m": _num("Reference path coordinate at reception [m]"),
    },
    "required": ["timestamp", "active", "device_time_us", "s_ref_m"],
}

TRIAL_SUMMARY: Schema = {
    "title": "seeker.TrialSummary",
    "description": "The trial summary (the fields of `seeker trial --json`) "
    "and recorder statistics",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Bus time of the end of the trial"),
        "result": {"type": "object", "description": "Trial result fields"},
        "recorder_dropped": _int("Messages the recorder dropped so far (queue full)", minimum=0),
    },
    "required": ["timestamp", "result", "recorder_dropped"],
}


#: topic -> schema, in registration order.
TOPICS: dict[str, Schema] = {
    "/can/raw": CAN_FRAME,
    "/joint_states": JOINT_STATES,
    "/task": TASK_STATE,
    "/planner/segments": SEGMENTS,
    "/sensor/edges": SENSOR_EDGE,
    "/log": LOG,
    "/trial/summary": TRIAL_SUMMARY,
    "/tf": FRAME_TRANSFORMS,
    "/scene": SCENE_UPDATE,
}


def schema_bytes(schema: Schema) -> bytes:
    """The schema as the UTF-8 JSON stored in the MCAP Schema record."""
    return json.dumps(schema, separators=(",", ":")).encode("utf-8")


SIM_STATE: Schema = {
    "title": "seeker.SimState",
    "description": "The simulator's ground truth (seeker sim --live): sensor, coin, drives, bus",
    "type": "object",
    "properties": {
        "timestamp": time_schema("Simulator (bus) time"),
        "sync_count": _int("SYNCs received so far", minimum=0),
        "coin_xy_m": {
            "type": ["array", "null"],
            "items": {"type": "number"},
            "description": "Coin position (x, y) [m], null when no coin is placed",
        },
        "sensor_output": _bool("The sensor's switching output"),
        "sensor_distance_m": {
            "type": ["number", "null"],
            "description": "Distance sensor axis → coin [m] (null: no coin)",
        },
        "drive_states": {
            "type": "array",
            "items": {"type": "string"},
            "description": "CiA 402 state of each drive (shoulder, elbow)",
        },
        "bus_load_percent": {
            "type": ["number", "null"],
            "description": "Worst-case bus load over the last interval [%] (null: not our bus)",
        },
        "bus_frames_per_s": {
            "type": ["number", "null"],
            "description": "Frames per second over the last interval (null: not our bus)",
        },
        "bus_clients": {
            "type": ["integer", "null"],
            "description": "Connected TCP clients (null: not our bus)",
        },
    },
    "required": [
        "timestamp",
        "sync_count",
        "coin_xy_m",
        "sensor_output",
        "sensor_distance_m",
        "drive_states",
        "bus_load_percent",
        "bus_frames_per_s",
        "bus_clients",
    ],
}

#: what `seeker sim --live` serves: the simulator's ground truth
SIM_TOPICS: dict[str, Schema] = {
    "/sim/state": SIM_STATE,
    "/joint_states": JOINT_STATES,
    "/tf": FRAME_TRANSFORMS,
    "/scene": SCENE_UPDATE,
}
