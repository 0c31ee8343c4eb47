"""The configuration: defaults are the simulator, files are validated key by key."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from drivers.config import SeekerConfig, config_from_dict, load_config
from drivers.errors import ConfigError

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
