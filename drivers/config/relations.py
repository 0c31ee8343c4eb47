"""Relations between fields and tables of a configuration: the one place they are stated.

The schema (:mod:`drivers.config.schema`) checks each field on its own; :func:`check`
checks what involves several and needs nothing but the description: node ids, COB-IDs, the
size of PDO mappings, timeouts against the period and the producers, and the path's own
geometry. The relations that need what the configuration describes (the devices'
dictionaries, the arm's URDF) are checked one level up, by :mod:`drivers.validation`, before
any command opens a bus. Each failure is a :class:`~drivers.errors.ConfigError` naming the
full key (``nodes.elbow.tpdo_motion.cob_id``, ``arm.joint_limits_rad[1]``), the value and
what is allowed. :data:`RELATIONS` lists them all for docs/CONFIG.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

from drivers.config.schema import DRIVE_PDO_KEYS, SeekerConfig
from drivers.errors import ConfigError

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
    """At most 64 bits each (that the device dictionary has the objects, with their sizes, is
    checked by :mod:`drivers.validation`)."""
    pdos = [(f"nodes.{d.name}.{k}", getattr(d, k)) for d in cfg.drives for k in DRIVE_PDO_KEYS]
    pdos.append(("sensor.tpdo_input", cfg.sensor.tpdo_input))
    for key, pdo in pdos:
        bits = sum(b for _, _, b in pdo.mapping)
        if bits > 64:
            _fail(f"{key}.mapping", [list(e) for e in pdo.mapping], f"at most 64 bits (has {bits})")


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


def check(cfg: SeekerConfig) -> SeekerConfig:
    """Every relation the description checks by itself (:mod:`drivers.validation` adds the
    devices' dictionaries and the arm); raises ConfigError naming the first key that breaks
    one. Returns cfg."""
    check_node_ids(cfg)
    check_cob_ids(cfg)
    check_pdo_mappings(cfg)
    check_timing(cfg)
    check_path(cfg)
    return cfg
