"""The configuration: defaults are the simulator, files are validated key by key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.validation import config_from_dict, load_config

ROOT = Path(__file__).resolve().parents[1]


def _comparable(cfg: SeekerConfig) -> SeekerConfig:
    return dataclasses.replace(cfg, base_dir=".")


def test_sim_toml_equals_builtin_defaults() -> None:
    assert _comparable(load_config(ROOT / "configs" / "sim.toml")) == _comparable(load_config(None))


def test_example_real_arm_config_loads_and_differs_where_hardware_differs() -> None:
    real = load_config(ROOT / "configs" / "real-arm.example.toml")
    assert real.bus.interface == "socketcan"
    assert real.bus.channel == "can0"
    assert real.sim_control.node_id == 0


def test_packaged_urdf_exists() -> None:
    assert load_config(None).urdf_path().is_file()


def test_defaults_match_the_brief() -> None:
    cfg = load_config(None)
    assert [d.node_id for d in cfg.drives] == [1, 2]
    assert cfg.sensor.node_id == 3
    assert cfg.sensor.sensing_radius_m == pytest.approx(0.015)
    assert cfg.control.period_ns == 1_000_000
    assert cfg.drives[0].encoder_counts_per_rev == 2**20
    assert cfg.drives[0].max_torque_nm == pytest.approx(18.0)


@pytest.mark.parametrize(
    ("doc", "key"),
    [
        ({"bus": {"bitrate": 12345}}, "bus.bitrate"),
        ({"nodes": {"shoulder": {"node_id": 0}, "elbow": {}}}, "nodes.shoulder.node_id"),
        (
            {"nodes": {"shoulder": {"rated_torque_nm": -1.0}, "elbow": {}}},
            "nodes.shoulder.rated_torque_nm",
        ),
        ({"nodes": {"shoulder": {"node_id": 2}, "elbow": {"node_id": 2}}}, "nodes.elbow.node_id"),
        ({"sensor": {"node_id": 1}}, "sensor.node_id"),
        ({"path": {"accel_mps2": 0}}, "path.accel_mps2"),
        ({"path": {"search_length_m": 5.0}}, "path.search_length_m"),
        ({"control": {"pace": "fast"}}, "control.pace"),
        ({"control": {"torque_scale": 1.5}}, "control.torque_scale"),
        ({"control": {"kp_per_s2": "high"}}, "control.kp_per_s2"),
        ({"control": {"bogus": 1}}, "control.bogus"),
        ({"bogus": {}}, "bogus"),
    ],
)
def test_bad_values_name_their_key(doc: dict[str, object], key: str) -> None:
    nodes = doc.get("nodes")
    if isinstance(nodes, dict):  # drives need their identity etc.; merge onto the defaults
        base = _node_tables()
        for name, table in nodes.items():
            base[name].update(table)
        doc = {**doc, "nodes": base}
    with pytest.raises(ConfigError) as info:
        config_from_dict(doc)
    assert info.value.key == key
    assert key in str(info.value)


def _node_tables() -> dict[str, dict[str, object]]:
    out: dict[str, dict[str, object]] = {}
    for d in SeekerConfig().drives:
        out[d.name] = {
            "node_id": d.node_id,
            "identity": dataclasses.asdict(d.identity),
            "rated_torque_nm": d.rated_torque_nm,
            "max_torque_permille": d.max_torque_permille,
        }
    return out


def test_missing_file_and_bad_toml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[bus\ninterface = ", encoding="utf-8")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)


def _as_json(cfg: SeekerConfig) -> object:
    import json

    d = dataclasses.asdict(cfg)
    d.pop("base_dir")
    return json.loads(json.dumps(d))


@pytest.mark.parametrize(
    "name",
    [
        "configs/sim.toml",
        "configs/raster.toml",
        "configs/real-arm.example.toml",
        "examples/ideal_like.toml",
    ],
)
def test_shipped_configs_load_unchanged_in_meaning(name: str) -> None:
    """tests/data/config_snapshots.json: every value of each shipped file as the loader
    before the pydantic schema read it (written once from that loader)."""
    import json

    snap = json.loads((ROOT / "tests" / "data" / "config_snapshots.json").read_text())
    assert _as_json(load_config(ROOT / name)) == snap[name]


def test_partial_tables_take_the_defaults_for_the_rest() -> None:
    cfg = config_from_dict({"nodes": {"shoulder": {"rated_torque_nm": 4.0}}})
    default = SeekerConfig()
    assert cfg.drives[0] == dataclasses.replace(default.drives[0], rated_torque_nm=4.0)
    assert cfg.drives[1] == default.drives[1]
    # a drive's PDOs follow its node id unless given; a PDO given in part keeps the rest
    moved = config_from_dict(
        {"nodes": {"elbow": {"node_id": 5, "tpdo_status": {"transmission_type": 1}}}}
    )
    elbow = moved.drive("elbow")
    assert elbow.tpdo_motion is not None and elbow.tpdo_motion.cob_id == 0x185
    assert elbow.tpdo_status is not None and elbow.tpdo_status.cob_id == 0x285
    assert elbow.tpdo_status.transmission_type == 1
    assert elbow.tpdo_status.mapping == default.drives[1].tpdo_status.mapping  # type: ignore[union-attr]
    ident = config_from_dict({"sensor": {"identity": {"revision": 7}}}).sensor.identity
    assert (ident.vendor_id, ident.revision) == (default.sensor.identity.vendor_id, 7)


@pytest.mark.parametrize(
    ("doc", "key", "words"),
    [
        ({"control": {"max_tracking_error_m": -5.0}}, "control.max_tracking_error_m", "0 < x"),
        ({"control": {"sync_cob_id": 99999}}, "control.sync_cob_id", "0x7FF"),
        (
            {"nodes": {"elbow": {"tpdo_motion": {"cob_id": 0x181}}}},
            "nodes.elbow.tpdo_motion.cob_id",
            "nodes.shoulder.tpdo_motion.cob_id",
        ),
        ({"control": {"sync_cob_id": 0x703}}, "control.sync_cob_id", "heartbeat of node 3"),
        (
            {"nodes": {"shoulder": {"rpdo_torque": {"cob_id": 0x80}}}},
            "nodes.shoulder.rpdo_torque.cob_id",
            "SYNC",
        ),
        ({"control": {"workspace_margin_m": -0.05}}, "control.workspace_margin_m", "0 ≤ x"),
        (
            {"arm": {"joint_limits_rad": [[-3.0, 3.0], [2.9, -2.9]]}},
            "arm.joint_limits_rad[1]",
            "ordered",
        ),
        (
            {"arm": {"joint_limits_rad": [[-3.0, 3.0], [1.0, 2.9]]}},
            "arm.joint_limits_rad[1]",
            "start pose",
        ),
        ({"arm": {"max_joint_speed_rad_s": [-1, 0]}}, "arm.max_joint_speed_rad_s[0]", "0 < x"),
        ({"path": {"start_m": [0.0]}}, "path.start_m", "two finite numbers"),
        ({"path": {"end_m": [0.0, 2.0]}}, "path.end_m", "reach"),
        ({"sensor": {"heartbeat_ms": -5}}, "sensor.heartbeat_ms", "0..65535"),
        ({"return": {"jerk_mps3": -1.0}}, "return.jerk_mps3", "0.1 ≤ x"),
        ({"return": {"jerkk_mps3": 1.0}}, "return.jerkk_mps3", "did you mean 'jerk_mps3'"),
        (
            {"nodes": {"shoulder": {"rated_torque": 1.0}}},
            "nodes.shoulder.rated_torque",
            "'rated_torque_nm'",
        ),
        ({"contrl": {}}, "contrl", "did you mean 'control'"),
        ({"nodes": {"shouldr": {}}}, "nodes.shouldr", "did you mean 'shoulder'"),
        ({"control": {"watchdog_cycles": 1}}, "control.watchdog_cycles", "2..1000"),
        ({"control": {"heartbeat_timeout_ms": 100}}, "control.heartbeat_timeout_ms", "producer"),
        (
            {
                "nodes": {
                    "shoulder": {
                        "tpdo_motion": {
                            "mapping": [[0x6064, 0, 32], [0x606C, 0, 32], [0x6041, 0, 16]]
                        }
                    }
                }
            },
            "nodes.shoulder.tpdo_motion.mapping",
            "64 bits",
        ),
        (
            {"nodes": {"shoulder": {"tpdo_motion": {"mapping": [[0x6078, 0, 16]]}}}},
            "nodes.shoulder.tpdo_motion.mapping",
            "can map",
        ),
        ({"sensor": {"hysteresis_m": 0.02}}, "sensor.hysteresis_m", "sensing_radius_m"),
        ({"path": {"kind": "raster", "raster_spacing_m": 0.05}}, "path.raster_spacing_m", "2 ×"),
        ({"control": {"spin_ns": 2_000_000}}, "control.spin_ns", "period_ns"),
        ({"control": {"lockstep_timeout_ms": 300.0}}, "nodes.shoulder.comm_timeout_ms", "twice"),
        ({"bus": {"interface": "nosuch"}}, "bus.interface", "python-can interface"),
        ({"path": {"kind": "raster", "raster_spacing_m": 1e-6}}, "path.raster_spacing_m", "1000"),
        (
            {"nodes": {"elbow": {"tpdo_motion": {"transmission_type": 255}}}},
            "nodes.elbow.tpdo_motion.transmission_type",
            "synchronous",
        ),
        ({"arm": {"urdf": "nope.urdf"}}, "arm.urdf", "URDF"),
        ({"arm": {"tool_frame": "tip"}}, "arm.tool_frame", "frame"),
    ],
)
def test_issue_cases_are_refused_with_key_value_and_allowed(
    doc: dict[str, object], key: str, words: str
) -> None:
    with pytest.raises(ConfigError) as info:
        config_from_dict(doc)
    assert info.value.key == key, str(info.value)
    assert words in info.value.allowed, str(info.value)
    assert "\n" not in str(info.value)
