"""Foxglove messages of the 3D view: the scene (path, coin, sensing disc, links) and the
arm's frame transforms, as JSON-ready dicts following Foxglove's published schemas
(``foxglove.SceneUpdate``, ``foxglove.FrameTransforms``)."""

from __future__ import annotations

from typing import Any

from control.telemetry import LocateRecord
from tools.foxglove.arm_frames import FRAMES, ArmFrames, Quat, Transform, Vec3

_IDENTITY: Quat = (0.0, 0.0, 0.0, 1.0)

Message = dict[str, Any]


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


def _pose(x: float, y: float, z: float = 0.0) -> Message:
    return {"position": _vec((x, y, z)), "orientation": _quat(_IDENTITY)}


def _entity(
    ts_ns: int,
    frame_id: str,
    entity_id: str,
    *,
    frame_locked: bool = False,
    lines: list[Message] | None = None,
    cylinders: list[Message] | None = None,
    spheres: list[Message] | None = None,
    metadata: list[Message] | None = None,
) -> Message:
    return {
        "timestamp": stamp(ts_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": frame_locked,
        "metadata": metadata or [],
        "arrows": [],
        "cubes": [],
        "spheres": spheres or [],
        "cylinders": cylinders or [],
        "lines": lines or [],
        "triangles": [],
        "texts": [],
        "models": [],
    }


def _line(points: list[Vec3], thickness_m: float, color: dict[str, float]) -> Message:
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
) -> Message:
    return {
        "pose": _pose(x, y),
        "size": _vec((diameter_m, diameter_m, height_m)),
        "bottom_scale": 1.0,
        "top_scale": 1.0,
        "color": color,
    }


def scene_update(
    ts_ns: int,
    path_points_m: list[tuple[float, float]],
    coin_xy_m: tuple[float, float] | None,
    coin_diameter_m: float,
    sensing_radius_m: float,
    frames: ArmFrames,
) -> Message:
    """The static scene: path (base frame), coin, sensing disc (locked to the sensor frame)
    and the two links (locked to their frames); no coin entity when coin_xy_m is None."""
    path_pts = [(float(x), float(y), 0.0) for x, y in path_points_m]
    grey = _color(0.7, 0.7, 0.75, 1.0)
    origin: Vec3 = (0.0, 0.0, 0.0)
    entities = [
        _entity(
            ts_ns, FRAMES[0], "path", lines=[_line(path_pts, 0.004, _color(0.2, 0.5, 1.0, 1.0))]
        ),
        _entity(
            ts_ns,
            FRAMES[3],
            "sensing_disc",
            frame_locked=True,
            cylinders=[_disc(0.0, 0.0, 2 * sensing_radius_m, 0.001, _color(0.1, 0.9, 0.3, 0.35))],
        ),
        _entity(
            ts_ns,
            FRAMES[1],
            "link1",
            frame_locked=True,
            lines=[_line([origin, frames.elbow_in_link1_m], 0.02, grey)],
        ),
        _entity(
            ts_ns,
            FRAMES[2],
            "link2",
            frame_locked=True,
            lines=[_line([origin, frames.tool_in_link2_m], 0.016, grey)],
        ),
    ]
    if coin_xy_m is not None:
        cx, cy = coin_xy_m
        gold = _color(0.85, 0.65, 0.1, 1.0)
        coin = _entity(
            ts_ns, FRAMES[0], "coin", cylinders=[_disc(cx, cy, coin_diameter_m, 0.002, gold)]
        )
        entities.insert(1, coin)
    return {"deletions": [], "entities": entities}


def _sphere(x: float, y: float, diameter_m: float, color: dict[str, float]) -> Message:
    return {"pose": _pose(x, y, 0.001), "size": _vec((diameter_m,) * 3), "color": color}


def locate_scene_update(ts_ns: int, rec: LocateRecord, sensing_radius_m: float) -> Message:
    """The "locate" entity (base frame): the chord between the rising and falling edge (red
    and blue dots), the two candidates (white: possible, grey: ruled out), the cross line and
    its edge when there is one, and the estimate (green), with the numbers as metadata."""
    z = 0.001
    red, blue = _color(0.95, 0.2, 0.2, 1.0), _color(0.2, 0.4, 1.0, 1.0)
    (xa, ya), (xb, yb) = rec.rising_m, rec.falling_m
    lines = [_line([(xa, ya, z), (xb, yb, z)], 0.0015, _color(1.0, 0.5, 0.0, 1.0))]
    spheres = [_sphere(xa, ya, 0.003, red), _sphere(xb, yb, 0.003, blue)]
    for (cx, cy), ok in zip(rec.candidates_m, rec.feasible, strict=True):
        shade = _color(1.0, 1.0, 1.0, 0.9) if ok else _color(0.5, 0.5, 0.5, 0.5)
        spheres.append(_sphere(cx, cy, 0.0025, shade))
    if rec.step != "return":
        (x0, y0), (x1, y1) = rec.cross_start_m, rec.cross_end_m
        lines.append(_line([(x0, y0, z), (x1, y1, z)], 0.001, _color(0.8, 0.3, 0.9, 1.0)))
    if rec.cross_edge_m is not None:
        ex, ey = rec.cross_edge_m
        spheres.append(_sphere(ex, ey, 0.003, red if rec.cross_rising else blue))
    gx, gy = rec.estimate_m
    spheres.append(_sphere(gx, gy, 0.004, _color(0.1, 0.95, 0.3, 1.0)))
    meta = {
        "step": rec.step,
        "rising_m": f"{xa:.5f},{ya:.5f}",
        "falling_m": f"{xb:.5f},{yb:.5f}",
        "chord_m": f"{rec.chord_m:.5f}",
        "offset_m": f"{rec.offset_m:.5f}",
        "estimate_m": f"{gx:.5f},{gy:.5f}",
        "sensing_radius_m": f"{sensing_radius_m:g}",
    }
    if rec.cross_edge_m is not None:
        meta["cross_edge_m"] = f"{rec.cross_edge_m[0]:.5f},{rec.cross_edge_m[1]:.5f}"
    entity = _entity(
        ts_ns,
        FRAMES[0],
        "locate",
        lines=lines,
        spheres=spheres,
        metadata=[{"key": k, "value": v} for k, v in meta.items()],
    )
    return {"deletions": [], "entities": [entity]}


def frame_transforms(ts_ns: int, transforms: list[Transform]) -> Message:
    """A foxglove.FrameTransforms message of the given tree edges."""
    t = stamp(ts_ns)
    return {
        "transforms": [
            {
                "timestamp": t,
                "parent_frame_id": tf.parent,
                "child_frame_id": tf.child,
                "translation": _vec(tf.translation_m),
                "rotation": _quat(tf.rotation),
            }
            for tf in transforms
        ]
    }
