"""Bus budget: frame bit lengths and the 60 % worst-case limit of the cyclic traffic."""

from __future__ import annotations

from dataclasses import replace

import pytest

from drivers.budget import TrafficKind, budget_from_config, frame_bits
from drivers.config import PdoConfig, SeekerConfig
from drivers.errors import ConfigError


def test_frame_bits_match_the_can_spec_figures() -> None:
    assert frame_bits(8, worst_case=False) == 111
    assert frame_bits(8) == 135
    assert frame_bits(0, worst_case=False) == 47
    assert frame_bits(0) == 47 + (34 - 1) // 4
    for n in range(9):
        assert frame_bits(n, worst_case=False) == 47 + 8 * n
        assert frame_bits(n) - frame_bits(n, worst_case=False) == (34 + 8 * n - 1) // 4
        assert frame_bits(n, extended=True, worst_case=False) == 67 + 8 * n
        assert frame_bits(n, extended=True) == 67 + 8 * n + (54 + 8 * n - 1) // 4
    with pytest.raises(ConfigError):
        frame_bits(9)


def _expected_cyclic_percent(cfg: SeekerConfig) -> float:
    """Independent recomputation from the configuration."""
    per_cycle = float(frame_bits(0))  # SYNC
    for d in cfg.drives:
        for pdo in (d.rpdo_torque, d.rpdo_control, d.tpdo_motion, d.tpdo_status):
            assert pdo is not None
            if 1 <= pdo.transmission_type <= 240:
                per_cycle += frame_bits(pdo.data_bytes) / pdo.transmission_type
    sync_hz = 1e9 / cfg.control.period_ns
    return 100.0 * per_cycle * sync_hz / cfg.bus.bitrate


def test_default_config_fits_in_60_percent_at_1_mbit_1_khz() -> None:
    cfg = SeekerConfig()
    b = budget_from_config(cfg)
    assert cfg.bus.bitrate == 1_000_000 and cfg.control.period_ns == 1_000_000
    assert b.cyclic_percent == pytest.approx(_expected_cyclic_percent(cfg))
    assert b.cyclic_percent <= 60.0
    assert b.fits
    assert b.total_percent > b.cyclic_percent  # heartbeats add on top
    names = {r.name for r in b.rows}
    assert {"SYNC", "shoulder.tpdo_motion", "elbow.rpdo_torque", "sensor.heartbeat"} <= names
    event = [r for r in b.rows if r.kind is TrafficKind.EVENT]
    assert {r.name for r in event} == {
        "shoulder.rpdo_control",
        "elbow.rpdo_control",
        "sensor.tpdo_input",
    }
    assert all(r.frames_per_s == 0 for r in event)
    text = b.table()
    assert "fits" in text and "SYNC" in text


def test_status_every_sync_exceeds_the_limit() -> None:
    cfg = SeekerConfig()
    fast_list = [
        replace(d, tpdo_status=PdoConfig(0x280 + d.node_id, 1, ((0x6041, 0, 16), (0x6077, 0, 16))))
        for d in cfg.drives
    ]
    fast = replace(cfg, drives=(fast_list[0], fast_list[1]))
    b = budget_from_config(fast)
    assert b.cyclic_percent == pytest.approx(_expected_cyclic_percent(fast))
    assert not b.fits
    assert "EXCEEDS" in b.table()


def test_slower_bitrate_scales_the_load() -> None:
    cfg = SeekerConfig()
    slow = replace(cfg, bus=replace(cfg.bus, bitrate=500_000))
    assert budget_from_config(slow).cyclic_percent == pytest.approx(
        2 * budget_from_config(cfg).cyclic_percent
    )
