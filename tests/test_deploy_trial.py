"""Deployment end to end: bring-up refuses mismatching hardware; a trial runs unchanged on
devices with other node ids and encoders when the configuration file says so.

The simulator runs in-process (``sim.embedded.run_embedded`` on a free port) from its own
configuration (what the "hardware" is); the controller gets the configuration under test.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import can
import pytest

from control.bringup import BringUp
from control.coins import CoinOnPath
from control.safety import StopReason
from control.telemetry import NullSink
from drivers.bus import open_bus, socketcand_spec
from drivers.cia402 import DriveState
from drivers.config import Identity, SeekerConfig
from drivers.errors import DeviceError, IdentityMismatchError
from drivers.probe import FindingKind, probe
from drivers.validation import load_config
from sim.embedded import EmbeddedSimulator, run_embedded
from tools.trial.runner import TrialRequest, TrialResult, run_trial

ROOT = Path(__file__).resolve().parents[1]
SIM_TOML = ROOT / "configs" / "sim.toml"
DEFAULT = SeekerConfig()
#: generous: a loaded 2-core machine can delay the simulator's answers by a second
SDO_TIMEOUT_S = 2.0

#: (text in configs/sim.toml, replacement, expected count): node ids 1/2/3 -> 11/12/13 with
#: their COB-IDs, 17-bit encoders instead of 20-bit, the elbow encoder counting backwards
_REWRITES = [
    ("node_id = 1\n", "node_id = 11\n", 1),
    ("node_id = 2\n", "node_id = 12\n", 1),
    ("node_id = 3\n", "node_id = 13\n", 1),
    ("encoder_counts_per_rev = 1048576", "encoder_counts_per_rev = 131072", 2),
    *[
        (f"cob_id = 0x{base + n:03X}", f"cob_id = 0x{base + n + 10:03X}", 1)
        for base in (0x180, 0x200, 0x280, 0x300)
        for n in (1, 2)
    ],
    ("cob_id = 0x183", "cob_id = 0x18D", 1),
]


def reconfigured_toml(tmp_path: Path) -> Path:
    """configs/sim.toml rewritten for devices at other node ids with other encoders."""
    text = SIM_TOML.read_text(encoding="utf-8")
    for old, new, count in _REWRITES:
        assert text.count(old) == count, old
        text = text.replace(old, new)
    elbow = text.index("[nodes.elbow]")
    head, tail = text[:elbow], text[elbow:]
    assert tail.count("direction = 1\n") == 1
    path = tmp_path / "moved.toml"
    path.write_text(head + tail.replace("direction = 1\n", "direction = -1\n"), encoding="utf-8")
    return path


@contextmanager
def simulated(hw: SeekerConfig) -> Iterator[tuple[EmbeddedSimulator, can.BusABC]]:
    with run_embedded(hw, "127.0.0.1", 0) as emb:
        # python-can's socketcand client, as `seeker probe` / `seeker trial` use it
        bus = open_bus(socketcand_spec("127.0.0.1", emb.port, hw.bus.channel))
        try:
            yield emb, bus
        finally:
            bus.shutdown()


def trial(hw: SeekerConfig, cfg: SeekerConfig, coin_s_m: float = 0.3) -> TrialResult:
    with run_embedded(hw, "127.0.0.1", 0) as emb:
        spec = socketcand_spec("127.0.0.1", emb.port, cfg.bus.channel, bitrate=cfg.bus.bitrate)
        return run_trial(
            TrialRequest(policy="optimal", coin=CoinOnPath(coin_s_m), config=cfg, bus=spec)
        )


def test_same_trial_runs_unchanged_on_reconfigured_devices(tmp_path: Path) -> None:
    base = load_config(SIM_TOML)
    moved = load_config(reconfigured_toml(tmp_path))
    assert [d.node_id for d in moved.drives] == [11, 12] and moved.sensor.node_id == 13
    assert moved.drives[1].tpdo_motion is not None and moved.drives[1].tpdo_motion.cob_id == 0x18C
    assert [d.encoder_counts_per_rev for d in moved.drives] == [131072, 131072]
    # the probe agrees with the rewritten file, and not with the old one
    with simulated(moved) as (_, bus):
        assert probe(bus, moved, listen_s=0.25, timeout_s=SDO_TIMEOUT_S).ok
        stale = probe(bus, base, listen_s=0.25, timeout_s=SDO_TIMEOUT_S)
    assert {f.node_id for f in stale.findings if f.kind is FindingKind.MISSING_NODE} == {1, 2, 3}
    assert {f.node_id for f in stale.findings if f.kind is FindingKind.UNEXPECTED_NODE} == {
        11,
        12,
        13,
    }
    ref = trial(base, base)
    got = trial(moved, moved)
    for r in (ref, got):
        assert r.stop_reason is StopReason.COMPLETED_FOUND, r.stop_message
        assert r.final_error_m is not None and r.final_error_m < 0.002
    assert ref.detect_time_s is not None and got.detect_time_s is not None
    # 17-bit instead of 20-bit encoders: the same trial to within a few cycles
    assert abs(got.detect_time_s - ref.detect_time_s) <= 0.003
    assert abs(got.total_time_s - ref.total_time_s) <= 0.02
    assert got.max_tracking_error_m < 2 * ref.max_tracking_error_m + 0.001


def test_trial_on_the_old_configuration_is_refused_before_anything_moves(tmp_path: Path) -> None:
    moved = load_config(reconfigured_toml(tmp_path))
    with pytest.raises(DeviceError) as err:
        trial(moved, load_config(SIM_TOML))
    assert err.value.node_id == 1
    assert "node 1: cannot read vendor id 0x1018:1" in str(err.value)


def _other_identity(cfg: SeekerConfig) -> SeekerConfig:
    d = replace(cfg.drives[0], identity=Identity(0x0000009A, 0x00030924, 0x00010001))
    return replace(cfg, drives=(d, cfg.drives[1]))


def _other_rated_torque(cfg: SeekerConfig) -> SeekerConfig:
    return replace(cfg, drives=(cfg.drives[0], replace(cfg.drives[1], rated_torque_nm=2.0)))


def _elbow_elsewhere(cfg: SeekerConfig) -> SeekerConfig:
    d = cfg.drives[1]
    moved = replace(
        d, node_id=6, rpdo_torque=None, rpdo_control=None, tpdo_motion=None, tpdo_status=None
    )
    return replace(cfg, drives=(cfg.drives[0], moved))


@pytest.mark.parametrize(
    ("pose", "error", "node_id", "words", "finding"),
    [
        (
            _other_identity,
            IdentityMismatchError,
            1,
            "nothing was enabled",
            FindingKind.IDENTITY_MISMATCH,
        ),
        (_other_rated_torque, DeviceError, 2, "rated_torque_nm", FindingKind.RATED_TORQUE_MISMATCH),
        (_elbow_elsewhere, DeviceError, 2, "node 2", FindingKind.MISSING_NODE),
    ],
    ids=["identity", "rated-torque", "missing-node"],
)
def test_bringup_refuses_to_enable_mismatching_hardware(
    pose: object, error: type[Exception], node_id: int, words: str, finding: FindingKind
) -> None:
    assert callable(pose)
    hw: SeekerConfig = pose(DEFAULT)
    with simulated(hw) as (emb, bus):
        report = probe(bus, DEFAULT, listen_s=0.25, timeout_s=SDO_TIMEOUT_S)
        bringup = BringUp(DEFAULT, bus, NullSink())
        with pytest.raises(error) as err:
            bringup.start()
        bringup.shutdown()
        states = [d.state for d in emb.simulator.drives]
    assert finding in report.kinds() and not report.ok
    assert isinstance(err.value, DeviceError) and err.value.node_id == node_id
    assert words in str(err.value)
    assert DriveState.OPERATION_ENABLED not in states
