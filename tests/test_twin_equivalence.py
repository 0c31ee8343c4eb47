"""The in-process twin against the wire: the same trial result and the same CAN frames.

For the same seed and coin, a lockstep trial on the twin (``TrialRequest.twin``,
tools/trial/twin.py) and over the wire (a ``seeker sim`` subprocess on socketcand, or the bus
server of ``sim.embedded.run_embedded`` for the seeded frame loss) must give the same
result field for field and the same decoded CAN frame sequence in the MCAP (every frame the
controller sent and received, with its bus-clock time stamp and direction): the three
policies, one raster trial, and a seeded frame-loss fault drawn by the bus server's own
fault injection (``BusServer.set_faults``, reached through ``BusServer.pump`` in the twin).

The wire is lockstep only as long as the host runs the simulator process in time: a wire
trial whose recording shows a cycle without both motion TPDOs (the loaded host broke the
lockstep, see ``lockstep_held``) is run again, at most twice; the twin must hold it always.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from control.coins import CoinInPlane, CoinOnPath
from control.loop import Pacing
from control.safety import StopReason
from drivers.bus import socketcand_spec
from drivers.config import SeekerConfig
from drivers.validation import load_config
from sim.embedded import run_embedded
from sim.simulator import FrameLoss
from tools.recording.mcap_read import read_mcap
from tools.trial.runner import TrialRequest, TrialResult, run_trial

ROOT = Path(__file__).resolve().parents[1]
#: lockstep waits up to lockstep_partial_timeout_ms for the second drive's answer once the
#: first is in; over the wire on a loaded machine 20 ms (the default) is sometimes missed,
#: and the cycle then runs on an extrapolated sample (the twin never waits: its answers are
#: queued before send returns). 100 ms keeps the wire in lockstep here; both sides use it.
CFG = replace(
    SeekerConfig(),
    control=replace(SeekerConfig().control, lockstep_partial_timeout_ms=100.0),
)
MOTION = tuple(d.tpdo_motion.cob_id for d in SeekerConfig().drives if d.tpdo_motion)
FIELDS = (
    "found",
    "detect_time_s",
    "total_time_s",
    "final_error_m",
    "coin_estimate_m",
    "max_tracking_error_m",
    "cycles",
    "stop_reason",
    "stop_message",
)

pytestmark = pytest.mark.slow


def _frames(path: Path) -> list[tuple[int, int, str, str]]:
    """(bus time [ns], CAN id, data hex, direction) of every frame the MCAP recorded."""
    out = []
    for m in read_mcap(path).topic("/can/raw"):
        d = m.data
        out.append((m.log_time_ns, int(d["id"]), str(d["data"]), str(d["direction"])))
    return out


def lockstep_held(frames: list[tuple[int, int, str, str]]) -> bool:
    """Every cycle of the recording received both drives' motion TPDOs once (over the wire a
    host that did not run the simulator for 100 ms makes a cycle go on without one)."""
    per_cycle: dict[int, list[int]] = {}
    for ts, cob, _, direction in frames:
        if direction == "rx" and cob in MOTION and ts > 0:
            per_cycle.setdefault(ts, []).append(cob)
    return all(sorted(v) == sorted(MOTION) for v in per_cycle.values())


def _host_held(wire: TrialResult, mcap: Path) -> bool:
    """The wire trial ran as the host allows a lockstep comparison: its lockstep held, and
    its separate simulator process did not see the controller silent for the drives'
    wall-clock comm_timeout_ms (EMCY 0x8130, which a host that starves either process for
    half a second gives; the twin keeps no such watchdog, docs/ARCHITECTURE.md)."""
    starved = wire.stop_reason is StopReason.EMCY and "0x8130" in wire.stop_message
    return lockstep_held(_frames(mcap)) and not starved


def _fields(r: TrialResult) -> dict[str, Any]:
    d = r.to_json_dict()
    return {k: d[k] for k in FIELDS}


def _assert_same(twin: TrialResult, wire: TrialResult, tmp_path: Path) -> None:
    assert _fields(twin) == _fields(wire)
    a, b = _frames(tmp_path / "twin.mcap"), _frames(tmp_path / "wire.mcap")
    assert len(a) > 1000  # a whole trial: SYNC, TPDOs, RPDOs, heartbeats...
    first = next((i for i, (x, y) in enumerate(zip(a, b, strict=False)) if x != y), None)
    assert first is None and len(a) == len(b), (
        f"frames differ from #{first}: twin {a[first : first + 4] if first is not None else ''}"
        f" wire {b[first : first + 4] if first is not None else ''} ({len(a)} vs {len(b)})"
    )


@pytest.mark.parametrize(
    ("policy", "coin_s_m", "seed"),
    [("optimal", 0.31, 1), ("bang-bang", 0.12, 2), ("certainty-equivalence", 0.43, 3)],
)
def test_twin_equals_wire_for_each_policy(
    policy: str, coin_s_m: float, seed: int, tmp_path: Path
) -> None:
    req = TrialRequest(
        policy=policy, coin=CoinOnPath(coin_s_m), pace=Pacing.LOCKSTEP, config=CFG, seed=seed
    )
    twin = run_trial(replace(req, twin=True, out_path=str(tmp_path / "twin.mcap")))
    assert lockstep_held(_frames(tmp_path / "twin.mcap"))  # the twin always is
    for _ in range(3):  # the wire again only when the loaded host broke its lockstep
        wire = run_trial(replace(req, out_path=str(tmp_path / "wire.mcap")))
        if _host_held(wire, tmp_path / "wire.mcap"):
            break
        print(f"the loaded host broke the wire's lockstep ({wire.stop_message}); again")
    assert twin.found and twin.stop_reason.completed
    _assert_same(twin, wire, tmp_path)


def test_twin_equals_wire_for_a_raster_trial(tmp_path: Path) -> None:
    path = ROOT / "configs" / "raster.toml"
    cfg = load_config(path)
    cfg = replace(cfg, control=replace(cfg.control, lockstep_partial_timeout_ms=100.0))
    coin = CoinInPlane(0.01, 0.41)
    req = TrialRequest(policy="optimal", coin=coin, pace=Pacing.LOCKSTEP, config=cfg, seed=4)
    twin = run_trial(
        replace(req, twin=True, out_path=str(tmp_path / "twin.mcap")), config_path=str(path)
    )
    for _ in range(3):  # the wire again only when the loaded host broke its lockstep
        wire = run_trial(replace(req, out_path=str(tmp_path / "wire.mcap")), config_path=str(path))
        if _host_held(wire, tmp_path / "wire.mcap"):
            break
    assert twin.found
    _assert_same(twin, wire, tmp_path)


def test_twin_equals_wire_under_seeded_frame_loss(tmp_path: Path) -> None:
    """1 % of the frames lost from the first commanded torque, drawn by the bus server's
    seeded RNG: the same frames are lost in the twin and on the wire."""
    loss = FrameLoss(rate=0.01, seed=7)
    req = TrialRequest(
        policy="bang-bang", coin=CoinOnPath(0.22), pace=Pacing.LOCKSTEP, config=CFG, seed=3
    )
    run_trial(replace(req, twin=True, out_path=str(tmp_path / "clean.mcap")))
    twin = run_trial(replace(req, twin=True, frame_loss=loss, out_path=str(tmp_path / "twin.mcap")))
    with run_embedded(CFG, "127.0.0.1", 0, seed=3, frame_loss=loss) as emb:
        spec = socketcand_spec("127.0.0.1", emb.port, CFG.bus.channel, bitrate=CFG.bus.bitrate)
        wire = run_trial(replace(req, bus=spec, out_path=str(tmp_path / "wire.mcap")))
        dropped = emb.server.stats().dropped_total
    assert dropped > 20  # the fault really lost frames
    assert twin.found
    _assert_same(twin, wire, tmp_path)
    # the lost frames are missing from the recording: fewer frames than without the fault
    clean = _frames(tmp_path / "clean.mcap")
    assert len(_frames(tmp_path / "twin.mcap")) < len(clean)
