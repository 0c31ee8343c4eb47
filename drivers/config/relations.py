"""Relations between fields and tables of a configuration: the one place they are checked.

The schema (:mod:`drivers.config.schema`) checks each field on its own; :func:`check`
checks what involves several: node ids, COB-IDs, PDO mappings against the devices'
dictionaries, timeouts against the period and the producers, the arm's joint limits against
the start pose, and the path against the arm's reach. Each failure is a
:class:`~drivers.errors.ConfigError` naming the full key (``nodes.elbow.tpdo_motion.cob_id``,
``arm.joint_limits_rad[1]``), the value and what is allowed. :data:`RELATIONS` lists them
for docs/CONFIG.md.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import os
import sys
from collections.abc import Iterator

from drivers.config.schema import DRIVE_PDO_KEYS, SeekerConfig
from drivers.errors import ConfigError, TrialError

#: the relations, as docs/CONFIG.md states them
RELATIONS: tuple[str, ...] = (
    "Node ids (`nodes.*.node_id`, `sensor.node_id`, `sim_control.node_id` unless 0) are "
    "1..127 and distinct.",
    "Every COB-ID is 11-bit and distinct across nodes and services: SYNC "
    "(`control.sync_cob_id`), each node's EMCY (0x080 + id), SDO (0x580/0x600 + id) and "
    "heartbeat (0x700 + id), and every PDO.",
    "A PDO maps at most 64 bits, of objects the device's dictionary has, with their sizes.",
    "`arm.joint_limits_rad`: each pair ordered (lower < upper) and containing the joint "
    "angles of the path's start point.",
    "The path lies in the arm's reach (|l1 − l2| .. l1 + l2 of the URDF); a line's "
    "`search_length_m` is at most its length; a raster's `raster_spacing_m` is 0 or at most "
    "2 × `sensor.sensing_radius_m`.",
    "`sensor.hysteresis_m` < `sensor.sensing_radius_m`.",
    "`control.heartbeat_timeout_ms` above every node's producer `heartbeat_ms` and at least "
    "2 periods; `control.watchdog_cycles` >= 2; `control.spin_ns` < `control.period_ns`.",
    "Lockstep: twice `control.lockstep_timeout_ms` below every drive's `comm_timeout_ms` "
    "(unless 0), and `lockstep_partial_timeout_ms` <= `lockstep_timeout_ms`.",
    "A drive's `tpdo_motion` is synchronous, every n-th SYNC with n < "
    "`control.watchdog_cycles`; a raster has at most 1000 passes.",
)


#: a raster with more passes than this is a mistake (a spacing in mm written in m, ...)
MAX_RASTER_PASSES = 1000


def _fail(key: str, value: object, allowed: str) -> None:
    raise ConfigError(key, value, allowed)


def _nodes(cfg: SeekerConfig) -> Iterator[tuple[str, int]]:
    for d in cfg.drives:
        yield f"nodes.{d.name}", d.node_id
    yield "sensor", cfg.sensor.node_id
    if cfg.sim_control.node_id != 0:
        yield "sim_control", cfg.sim_control.node_id


def check_node_ids(cfg: SeekerConfig) -> None:
    names = [d.name for d in cfg.drives]
    if len(set(names)) != len(names):
        _fail("nodes", names, "two drives with distinct names (shoulder, elbow)")
    seen: dict[int, str] = {}
    for key, node_id in _nodes(cfg):
        if node_id in seen:
            _fail(f"{key}.node_id", node_id, f"a node id not used already ({seen[node_id]})")
        seen[node_id] = key


def check_cob_ids(cfg: SeekerConfig) -> None:
    """SYNC, EMCY, SDO, heartbeat and PDO COB-IDs pairwise distinct."""
    used: dict[int, str] = {}

    def take(cob: int, key: str, what: str) -> None:
        if cob in used:
            _fail(key, cob, f"a COB-ID not used already: 0x{cob:03X} is {used[cob]}")
        used[cob] = what

    # the nodes' own services first (distinct node ids never collide), so that a SYNC or a
    # PDO on one of them is named by its own key
    services = ((0x80, "EMCY"), (0x580, "SDO tx"), (0x600, "SDO rx"), (0x700, "heartbeat"))
    for key, nid in _nodes(cfg):
        for base, service in services:
            take(base + nid, f"{key}.node_id", f"the {service} of node {nid} ({key})")
    take(cfg.control.sync_cob_id, "control.sync_cob_id", "SYNC (control.sync_cob_id)")
    for d in cfg.drives:
        for pk, pdo in d.pdos().items():
            k = f"nodes.{d.name}.{pk}.cob_id"
            take(pdo.cob_id, k, k)
    take(cfg.sensor.tpdo_input.cob_id, "sensor.tpdo_input.cob_id", "sensor.tpdo_input.cob_id")


def check_pdo_mappings(cfg: SeekerConfig) -> None:
    """At most 64 bits each, of objects (with their sizes) the device dictionary has."""
    pdos = [(f"nodes.{d.name}.{k}", getattr(d, k)) for d in cfg.drives for k in DRIVE_PDO_KEYS]
    pdos.append(("sensor.tpdo_input", cfg.sensor.tpdo_input))
    for key, pdo in pdos:
        bits = sum(b for _, _, b in pdo.mapping)
        if bits > 64:
            _fail(f"{key}.mapping", [list(e) for e in pdo.mapping], f"at most 64 bits (has {bits})")
    from drivers import eds  # the dictionaries of the devices (eds imports this package)

    for device in (*(d.name for d in cfg.drives), "sensor"):
        eds.entries(cfg, device)  # ConfigError naming <device>.<pdo>.mapping otherwise


def check_timing(cfg: SeekerConfig) -> None:
    c = cfg.control
    period_ms = c.period_ns / 1e6
    if c.spin_ns >= c.period_ns:
        _fail("control.spin_ns", c.spin_ns, f"0 <= spin_ns < control.period_ns ({c.period_ns})")
    producers = [(f"nodes.{d.name}.heartbeat_ms", d.heartbeat_ms) for d in cfg.drives]
    producers.append(("sensor.heartbeat_ms", cfg.sensor.heartbeat_ms))
    slowest_key, slowest = max(producers, key=lambda kv: kv[1])
    if c.heartbeat_timeout_ms <= slowest or c.heartbeat_timeout_ms < 2 * period_ms:
        _fail(
            "control.heartbeat_timeout_ms",
            c.heartbeat_timeout_ms,
            f"above the producer time {slowest} ms of {slowest_key} and at least 2 periods "
            f"({2 * period_ms:g} ms)",
        )
    if c.lockstep_partial_timeout_ms > c.lockstep_timeout_ms:
        _fail(
            "control.lockstep_partial_timeout_ms",
            c.lockstep_partial_timeout_ms,
            f"at most control.lockstep_timeout_ms ({c.lockstep_timeout_ms:g} ms)",
        )
    for d in cfg.drives:
        motion = d.pdos()["tpdo_motion"]
        n = motion.every_n_syncs
        if n is None or n >= c.watchdog_cycles:
            _fail(
                f"nodes.{d.name}.tpdo_motion.transmission_type",
                motion.transmission_type,
                f"synchronous, every n-th SYNC with n < control.watchdog_cycles "
                f"({c.watchdog_cycles}): the loop needs the drive's position every cycle",
            )
        if d.comm_timeout_ms and 2 * c.lockstep_timeout_ms >= d.comm_timeout_ms:
            _fail(
                f"nodes.{d.name}.comm_timeout_ms",
                d.comm_timeout_ms,
                f"0 (off) or above twice control.lockstep_timeout_ms "
                f"({2 * c.lockstep_timeout_ms:g} ms): a lost SYNC must not trip the drive",
            )
    s = cfg.sensor
    if s.hysteresis_m >= s.sensing_radius_m:
        _fail(
            "sensor.hysteresis_m",
            s.hysteresis_m,
            f"0 <= hysteresis < sensor.sensing_radius_m ({s.sensing_radius_m:g} m)",
        )


def path_start_m(cfg: SeekerConfig) -> tuple[float, float]:
    """Where the path of the configuration starts (the arm's start pose) [m]."""
    p = cfg.path
    if p.kind == "line":
        return p.start_m
    if p.kind == "raster":
        return p.raster_origin_m[0], p.raster_origin_m[1] - p.raster_lead_in_m
    return p.polyline_m[0]


Piece = tuple[str, tuple[tuple[float, float], tuple[float, float]]]


def _pieces(cfg: SeekerConfig) -> list[Piece]:
    """Points and straight pieces bounding the path geometry, each with the key it comes
    from (a raster: its rectangle's sides)."""
    p = cfg.path
    if p.kind == "line":  # one piece, named by its end farther from the base
        far_end = math.hypot(*p.end_m) > math.hypot(*p.start_m)
        return [("path.end_m" if far_end else "path.start_m", (p.start_m, p.end_m))]
    if p.kind == "raster":
        (x0, y0), (w, h) = p.raster_origin_m, p.raster_size_m
        y0 -= p.raster_lead_in_m
        h += p.raster_lead_in_m
        c = [(x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h)]
        return [("path.raster_origin_m", (c[i], c[(i + 1) % 4])) for i in range(4)]
    pts = p.polyline_m
    out: list[Piece] = [(f"path.polyline_m[{i}]", (q, q)) for i, q in enumerate(pts)]
    out += [(f"path.polyline_m[{i}]", (a, b)) for i, (a, b) in enumerate(itertools.pairwise(pts))]
    return out


def _dist_to_segment(a: tuple[float, float], b: tuple[float, float]) -> float:
    ax, ay = a
    dx, dy = b[0] - ax, b[1] - ay
    n2 = dx * dx + dy * dy
    t = 0.0 if n2 == 0 else max(0.0, min(1.0, -(ax * dx + ay * dy) / n2))
    return math.hypot(ax + t * dx, ay + t * dy)


def check_path(cfg: SeekerConfig) -> None:
    """Path geometry on its own (no arm needed)."""
    p = cfg.path
    if p.kind == "line":
        length = math.dist(p.start_m, p.end_m)
        if length <= 0:
            _fail("path.end_m", list(p.end_m), "a point other than path.start_m")
        if p.search_length_m > length + 1e-12:
            _fail(
                "path.search_length_m",
                p.search_length_m,
                f"at most the path length {length:.4f} m (path.start_m to path.end_m)",
            )
    elif p.kind == "raster":
        two_r = 2.0 * cfg.sensor.sensing_radius_m
        spacing = p.raster_spacing_m if p.raster_spacing_m > 0 else 0.9 * two_r
        height = p.raster_size_m[1] + p.raster_lead_in_m
        passes = math.ceil(height / spacing - 1e-9)
        if passes > MAX_RASTER_PASSES:
            _fail(
                "path.raster_spacing_m",
                p.raster_spacing_m,
                f"a spacing giving at most {MAX_RASTER_PASSES} passes over the {height:g} m "
                f"height (this one gives {passes})",
            )
        if p.raster_spacing_m > two_r * (1 + 1e-12):
            _fail(
                "path.raster_spacing_m",
                p.raster_spacing_m,
                f"0 (derived) or at most 2 × sensor.sensing_radius_m = {two_r:g} m, else the "
                "scan misses points between passes",
            )
    else:
        for i, (a, b) in enumerate(zip(p.polyline_m[:-1], p.polyline_m[1:], strict=True)):
            if math.dist(a, b) <= 0:
                _fail(f"path.polyline_m[{i + 1}]", list(b), "a point other than the one before")


@functools.lru_cache(maxsize=16)
def _link_lengths(urdf: str, mtime_ns: int, tool_frame: str) -> tuple[float, float]:
    """Link lengths [m] of the URDF (cached per file version and tool frame)."""
    from drivers.config.schema import ArmConfig
    from drivers.robot import load_robot  # robot imports this package

    del mtime_ns  # a cache key only: the file's version
    arm = ArmConfig(urdf=urdf, tool_frame=tool_frame)
    with _quiet_stderr():  # the URDF parser prints its own lines; the error says it all
        return load_robot(SeekerConfig(arm=arm)).link_lengths_m


@contextlib.contextmanager
def _quiet_stderr() -> Iterator[None]:
    """File descriptor 2 to /dev/null (C++ libraries write there directly)."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def check_kinematics(cfg: SeekerConfig) -> None:
    """Joint limits ordered and containing the start pose; the path within the arm's reach."""
    for i, (lo, hi) in enumerate(cfg.arm.joint_limits_rad):
        if not lo < hi:
            _fail(
                f"arm.joint_limits_rad[{i}]",
                [lo, hi],
                "an ordered pair [lower, upper], lower < upper",
            )
    path = cfg.urdf_path()
    try:
        mtime = path.stat().st_mtime_ns
    except OSError:
        mtime = -1
    l1, l2 = _link_lengths(str(path.resolve()), mtime, cfg.arm.tool_frame)
    inner, outer = abs(l1 - l2), l1 + l2
    for where, (a, b) in _pieces(cfg):
        near = _dist_to_segment(a, b)
        far = max(math.hypot(*a), math.hypot(*b))
        if near < inner or far > outer:
            value = list(a) if a == b else [list(a), list(b)]
            _fail(
                where,
                value,
                f"a path inside the arm's reach, {inner:.3f} .. {outer:.3f} m from the base "
                f"(this spans {near:.3f} .. {far:.3f} m)",
            )
    x, y = path_start_m(cfg)
    q = _ik(l1, l2, x, y, cfg.arm.elbow_sign)
    for i, qi in enumerate(q):
        lo, hi = cfg.arm.joint_limits_rad[i]
        if not lo <= qi <= hi:
            _fail(
                f"arm.joint_limits_rad[{i}]",
                [lo, hi],
                f"limits containing the start pose: the path starts at ({x:g}, {y:g}) m, "
                f"joint {i + 1} at {qi:.4f} rad (arm.elbow_sign {cfg.arm.elbow_sign})",
            )


def _ik(l1: float, l2: float, x: float, y: float, elbow: int) -> tuple[float, float]:
    """Two-link inverse kinematics (the convention of drivers.robot.Robot.ik)."""
    c2 = (x * x + y * y - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    q2 = elbow * math.acos(max(-1.0, min(1.0, c2)))
    q1 = math.atan2(y, x) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    return math.atan2(math.sin(q1), math.cos(q1)), q2


def check(cfg: SeekerConfig, *, kinematics: bool = True) -> SeekerConfig:
    """Every relation; raises ConfigError naming the first key that breaks one. Returns cfg.

    kinematics=False skips the checks that load the URDF (the simulator's own setup)."""
    check_node_ids(cfg)
    check_cob_ids(cfg)
    check_pdo_mappings(cfg)
    check_timing(cfg)
    check_path(cfg)
    if kinematics:
        try:
            check_kinematics(cfg)
        except TrialError as exc:  # an unusable URDF
            raise ConfigError("arm.urdf", cfg.arm.urdf, str(exc)) from None
    return cfg
