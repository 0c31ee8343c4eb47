"""sim.sensor: the 15 mm switching circle, hysteresis, delay, noise, injected faults."""

from __future__ import annotations

import math
import struct

from sim_harness import Master

from drivers.config import SeekerConfig
from drivers.sensor_io import DetectionCodec

CFG = SeekerConfig()
PERIOD_NS = CFG.control.period_ns
R_M = 0.75  # straight arm: tool radius = l1 + l2
W_RAD_S = 2.0  # straight arm spinning about the shoulder: q1 = w t exactly (no friction)
SIMCTL = CFG.sim_control.node_id
CODEC = DetectionCodec.from_config(CFG.sensor)


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def _spinning(coin_m: tuple[float, float], **kwargs: object) -> Master:
    m = Master(friction_scale=0.0, **kwargs)  # type: ignore[arg-type]
    m.nmt(0x01)
    m.sim.reset_arm((0.0, 0.0))
    m.sim.arm.reset((0.0, 0.0), (W_RAD_S, 0.0))
    m.sdo_write(SIMCTL, 0x2001, 1, struct.pack("<f", coin_m[0]))
    m.sdo_write(SIMCTL, 0x2001, 2, struct.pack("<f", coin_m[1]))
    m.sdo_write(SIMCTL, 0x2001, 3, b"\x01")
    return m


def _edges(m: Master) -> list[tuple[bool, int]]:
    """The edges the detection frames carry, each once (the sensor repeats every frame at the
    next cfg.sensor.edge_repeats SYNCs; test_each_edge_frame_is_repeated_unchanged checks it)."""
    out: list[tuple[bool, int]] = []
    for data in m.sent(CODEC.cob_id):
        det = CODEC.decode(data)
        if not out or out[-1] != (det.detected, det.time_us):
            out.append((det.detected, det.time_us))
    return out


def test_each_edge_frame_is_repeated_unchanged_at_the_next_syncs() -> None:
    coin = (R_M * math.cos(0.1), R_M * math.sin(0.1))
    m = _spinning(coin)
    frames_at: list[tuple[int, bytes]] = []
    for k in range(1, 400):
        mark = m.mark()
        m.sync(1)
        frames_at += [(k, data) for data in m.sent(CODEC.cob_id, mark)]
    repeats = CFG.sensor.edge_repeats
    assert repeats >= 1
    assert len(frames_at) == 2 * (1 + repeats)  # rising and falling edge, each 1 + repeats
    for first in (0, 1 + repeats):
        k0, data0 = frames_at[first]
        group = frames_at[first : first + 1 + repeats]
        assert [k for k, _ in group] == list(range(k0, k0 + 1 + repeats))  # consecutive SYNCs
        assert all(data == data0 for _, data in group)  # same input state and edge time
    assert CODEC.decode(frames_at[0][1]).detected
    assert not CODEC.decode(frames_at[1 + repeats][1]).detected


def test_fires_within_one_period_of_the_analytic_crossing_and_releases_after_hysteresis() -> None:
    theta_c = 0.3
    coin = (_f32(R_M * math.cos(theta_c)), _f32(R_M * math.sin(theta_c)))
    m = _spinning(coin)
    m.sync(250)
    radius = math.hypot(*coin)
    theta = math.atan2(coin[1], coin[0])
    # tool and coin centre on circles about the base: chord between them = switching distance
    half = math.acos((R_M**2 + radius**2 - CFG.sensor.sensing_radius_m**2) / (2 * R_M * radius))
    half_off = math.acos(
        (R_M**2 + radius**2 - (CFG.sensor.sensing_radius_m + CFG.sensor.hysteresis_m) ** 2)
        / (2 * R_M * radius)
    )
    delay_ns = CFG.sensor.switching_delay_s * 1e9
    on_ns = (theta - half) / W_RAD_S * 1e9 + delay_ns
    off_ns = (theta + half_off) / W_RAD_S * 1e9 + delay_ns
    edges = _edges(m)
    assert [state for state, _ in edges] == [True, False]
    for (_, t_us), expected_ns in zip(edges, (on_ns, off_ns), strict=True):
        assert abs(t_us * 1000 - expected_ns) < PERIOD_NS  # the requirement
        assert abs(t_us * 1000 - expected_ns) < 5_000  # interpolated between substeps: µs-exact


def test_the_frame_goes_out_at_the_first_sync_after_the_edge() -> None:
    coin = (R_M * math.cos(0.1), R_M * math.sin(0.1))
    m = _spinning(coin)
    sync_of_frame = None
    for k in range(1, 120):
        m.sync(1)
        if m.sent(CODEC.cob_id):
            sync_of_frame = k
            break
    assert sync_of_frame is not None
    edge_ns = m.sim.sensor.edges[0][0]
    # SYNC number k arrives at bus time (k - 1) * period
    assert (sync_of_frame - 2) * PERIOD_NS < edge_ns <= (sync_of_frame - 1) * PERIOD_NS


def test_a_coin_inside_the_switching_distance_of_the_path_fires_and_one_outside_does_not() -> None:
    near = _spinning((0.0, R_M + 0.010))
    near.sync(900)
    far = _spinning((0.0, R_M + 0.020))
    far.sync(900)
    assert [s for s, _ in _edges(near)] == [True, False]
    assert _edges(far) == []
    assert far.sim.true_state().coin_distance_m > 0.019


def _parked(distance_m: float, noise_m: float, seed: int) -> Master:
    m = Master(seed=seed)
    m.nmt(0x01)
    x, y = m.sim.robot.tool_position(m.sim.arm.q_rad)
    m.sim.place_coin((x + distance_m, y))
    m.sim.set_sensor_noise(noise_m)
    return m


def test_noise_makes_a_parked_sensor_chatter_reproducibly_with_its_seed() -> None:
    band = CFG.sensor.sensing_radius_m + 0.5 * CFG.sensor.hysteresis_m
    quiet = _parked(band, 0.0, seed=1)
    quiet.sync(300)
    assert _edges(quiet) == []  # inside the hysteresis band, coming from outside: stays off
    runs = []
    for seed in (1, 1, 2):
        m = _parked(band, 0.002, seed=seed)
        m.sync(300)
        runs.append(_edges(m))
    assert len(runs[0]) > 4
    assert runs[0] == runs[1]
    assert runs[0] != runs[2]


def test_hysteresis_holds_the_output_on_inside_the_band() -> None:
    m = _parked(0.010, 0.0, seed=0)
    m.sync(5)
    assert m.sim.sensor.output
    inside_band = CFG.sensor.sensing_radius_m + 0.5 * CFG.sensor.hysteresis_m
    x, y = m.sim.robot.tool_position(m.sim.arm.q_rad)
    m.sim.sensor.coin_m = (x + inside_band, y)
    m.sync(5)
    assert m.sim.sensor.output
    m.sim.sensor.coin_m = (x + CFG.sensor.sensing_radius_m + 2 * CFG.sensor.hysteresis_m, y)
    m.sync(5)
    assert not m.sim.sensor.output


def test_injected_miss_and_false_trigger() -> None:
    m = _spinning((R_M * math.cos(0.1), R_M * math.sin(0.1)))
    m.sdo_write(SIMCTL, 0x2003, 2, b"\x01")
    m.sync(200)
    assert _edges(m) == []
    m.sdo_write(SIMCTL, 0x2003, 2, b"\x00")
    m.sdo_write(SIMCTL, 0x2003, 3, b"\x01")
    t0_us = m.sim.time_ns // 1000
    m.sync(5)
    edges = _edges(m)
    assert edges == [(True, t0_us), (False, t0_us + 2000)]


def test_sdo_reads_the_input_byte_and_the_edge_time() -> None:
    m = _parked(0.005, 0.0, seed=0)
    m.sync(3)
    answer = m.sdo_read(CFG.sensor.node_id, 0x6000, 1)
    assert answer[4] == 1 << CFG.sensor.input_bit
    t_us = struct.unpack_from("<I", m.sdo_read(CFG.sensor.node_id, 0x2100), 4)[0]
    assert t_us == m.sim.sensor.edges[0][0] // 1000
