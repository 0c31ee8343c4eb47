"""A saturated bus: arbitration at the configured bitrate (sim.arbitration, sim.bus_server).

The model is tested on synthetic time first (deterministic: the arbiter reads no clock),
then over TCP with eight socketcand clients carrying the full 1 kHz control traffic plus a
flood client at the bitrate's limit.

The timing stated and checked here: with the senders on time, a control frame on a bus
saturated by a lower-priority flood is never queued: it outranks every waiting flood frame
and goes out at once (wait 0), while the flood gets what the bus has left; every frame of
cycle k is delivered before SYNC k+1. A frame that does have to queue (its sender's own
frames wait, e.g. after a catch-up burst) waits for the frames ahead of it in its queue and
those of lower id, one worst-case frame time (135 µs at 1 Mbit/s) each.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Hashable
from dataclasses import dataclass, field

import pytest

from drivers.budget import frame_bits
from drivers.config import SeekerConfig
from drivers.errors import BusError
from sim.arbitration import Arbiter, ArbitrationSettings, Offer, priority
from sim.bus_server import BusServer
from sim.traffic import FLOOD_ID, SENDERS, RawPeer, run_load_pattern, send_element, sync_counter

CFG = SeekerConfig()
PERIOD_S = CFG.control.period_ns / 1e9
BITRATE = CFG.bus.bitrate
SETTINGS = ArbitrationSettings.from_config(CFG)
_U32 = struct.Struct("<I")
#: 8-byte standard frames back to back fill the bitrate exactly
FLOOD_RATE_HZ = BITRATE / frame_bits(8)


@dataclass(frozen=True)
class Tx:
    """A frame offered at ``t_s`` by ``origin`` with sequence ``seq`` (cycle or flood index)."""

    arbitration_id: int
    is_extended_id: bool
    data: bytes
    origin: Hashable
    t_s: float
    seq: int


def control_cycle(k: int, t0_s: float = 0.0, period_s: float = PERIOD_S) -> list[Tx]:
    """One cycle of the controller, both drives (status TPDO every 2nd SYNC) as the
    configuration defines it: SYNC, TPDOs right after it, torque RPDOs 0.3 periods later."""
    t = t0_s + k * period_s
    out = [Tx(CFG.control.sync_cob_id, False, bytes([sync_counter(k)]), "master", t, k)]
    for i, d in enumerate(CFG.drives):
        name = f"drive{i + 1}"
        assert d.tpdo_motion and d.tpdo_status and d.rpdo_torque
        out.append(Tx(d.tpdo_motion.cob_id, False, bytes(8), name, t + 20e-6, k))
        if k % d.tpdo_status.transmission_type == 0:
            out.append(Tx(d.tpdo_status.cob_id, False, bytes(4), name, t + 20e-6, k))
    for d in CFG.drives:
        assert d.rpdo_torque
        out.append(Tx(d.rpdo_torque.cob_id, False, bytes(2), "master", t + 0.3 * period_s, k))
    return out


def flood(duration_s: float, rate_hz: float = FLOOD_RATE_HZ) -> list[Tx]:
    n = int(duration_s * rate_hz)
    return [Tx(FLOOD_ID, False, bytes(8), "flood", i / rate_hz, i) for i in range(n)]


@dataclass
class Run:
    """What a simulated server did with every offered frame."""

    delivered: list[tuple[float, Tx]] = field(default_factory=list)  # (wall time, frame)
    verdicts: dict[int, Offer] = field(default_factory=dict)  # by id(Tx)


def simulate(offers: list[Tx], arbiter: Arbiter[Tx]) -> Run:
    """Feed the offers in time order, releasing waiting frames exactly when the arbiter
    says they may go (what the server's select timeout does)."""
    run = Run()
    now = 0.0

    def release_until(t_s: float) -> None:
        nonlocal now
        while True:
            w = arbiter.wait_s(now)
            if w is None or now + w > t_s:
                return
            now += w
            frame = arbiter.pop_ready(now)
            if frame is not None:
                run.delivered.append((now, frame))

    for tx in sorted(offers, key=lambda x: x.t_s):
        release_until(tx.t_s)
        now = max(now, tx.t_s)
        verdict = arbiter.offer(tx, now)
        run.verdicts[id(tx)] = verdict
        if verdict is Offer.NOW:
            run.delivered.append((now, tx))
        elif verdict is Offer.QUEUED:
            release_until(now)
    release_until(1e9)
    return run


def _cycle_bits() -> int:
    """Worst-case bits of the largest control cycle (with the status TPDOs)."""
    return sum(frame_bits(len(tx.data)) for tx in control_cycle(0))


# ----------------------------------------------------------------- the model, synthetic time


def test_control_traffic_alone_passes_without_added_latency() -> None:
    cycles = 2000
    offers = [tx for k in range(cycles) for tx in control_cycle(k)]
    assert _cycle_bits() / (BITRATE * PERIOD_S) < 0.7  # ~57 % average, 66.5 % on even cycles
    arb: Arbiter[Tx] = Arbiter(BITRATE, SETTINGS)
    run = simulate(offers, arb)
    assert set(run.verdicts.values()) == {Offer.NOW}
    assert [tx for _, tx in run.delivered] == sorted(offers, key=lambda x: x.t_s)
    assert all(t == tx.t_s for t, tx in run.delivered)  # delivered when offered
    st = arb.stats()
    assert (st.queued_total, st.dropped_total, st.max_wait_s) == (0, 0, 0.0)


def test_lockstep_faster_than_real_time_is_not_throttled() -> None:
    """SYNC every 0.3 ms of wall time: each SYNC stands for one period of bus time."""
    offers = [tx for k in range(2000) for tx in control_cycle(k, period_s=0.3e-3)]
    arb: Arbiter[Tx] = Arbiter(BITRATE, SETTINGS)
    run = simulate(offers, arb)
    assert set(run.verdicts.values()) == {Offer.NOW}
    # without the SYNC rule the same traffic (190 % of the bitrate) queues and waits
    wall_only: Arbiter[Tx] = Arbiter(BITRATE, ArbitrationSettings(sync_period_s=0.0))
    simulate(offers, wall_only)
    assert wall_only.stats().queued_total > 0


def test_a_flood_at_the_bitrate_limit_loses_its_own_frames_only() -> None:
    cycles = 1000
    duration_s = cycles * PERIOD_S
    control = [tx for k in range(cycles) for tx in control_cycle(k)]
    flooding = flood(duration_s)
    arb: Arbiter[Tx] = Arbiter(BITRATE, SETTINGS)
    run = simulate(control + flooding, arb)
    delivered = [tx for _, tx in run.delivered]
    # every control frame arrives, each sender's in the order sent
    ctl = [tx for tx in delivered if tx.origin != "flood"]
    assert len(ctl) == len(control)
    for origin in ("master", "drive1", "drive2"):
        sent = [tx for tx in control if tx.origin == origin]
        assert [tx for tx in ctl if tx.origin == origin] == sent
    # on time: within the stated bound, and before the next SYNC
    assert all(run.verdicts[id(tx)] is Offer.NOW for tx in control)  # never queued: wait 0
    assert all(t == tx.t_s for t, tx in run.delivered if tx.origin != "flood")
    sync_times = [t for t, tx in run.delivered if tx.arbitration_id == CFG.control.sync_cob_id]
    for t, tx in run.delivered:
        if tx.origin != "flood" and tx.seq + 1 < cycles:
            assert t < sync_times[tx.seq + 1]
    # the flood is what was dropped, and it was throttled to what the bus had left
    st = arb.stats()
    assert st.dropped_total > 0
    assert arb.dropped_by_origin == {"flood": st.dropped_total}
    got = [tx.seq for tx in delivered if tx.origin == "flood"]
    assert got == sorted(got) and len(got) + st.dropped_total == len(flooding)
    # the bus never carried more than the bitrate (plus one window of burst)
    end = max(t for t, _ in run.delivered)
    carried = sum(frame_bits(len(tx.data)) for tx in delivered)
    assert carried <= BITRATE * (end + SETTINGS.window_s) + frame_bits(8) + 1  # 1: rounding
    assert carried >= 0.95 * BITRATE * duration_s  # and it was kept busy


def test_a_flood_at_twice_the_bitrate_is_held_back_not_dropped() -> None:
    """The server's back-pressure on synthetic time: the flood offers 2x what the wire
    carries, but a sender with max_pending frames waiting is held back (offers nothing)
    until half have gone out. Control frames still go out at once, all of them, in order;
    the flood loses nothing and is slowed to what the bus leaves it."""
    cycles = 1000
    duration_s = cycles * PERIOD_S
    control = sorted((tx for k in range(cycles) for tx in control_cycle(k)), key=lambda x: x.t_s)
    wanted = flood(duration_s, 2 * FLOOD_RATE_HZ)
    arb: Arbiter[Tx] = Arbiter(BITRATE, SETTINGS)
    limit, resume_below = SETTINGS.max_pending, SETTINGS.max_pending // 2
    delivered: list[tuple[float, Tx]] = []
    verdicts: dict[int, Offer] = {}
    held, in_flight, ci, fi = False, 0, 0, 0
    step_s = 20e-6
    now = 0.0
    while ci < len(control) or fi < len(wanted) or arb.pending:
        while (frame := arb.pop_ready(now)) is not None:
            delivered.append((now, frame))
            in_flight -= frame.origin == "flood"
        held = held and in_flight >= resume_below
        while ci < len(control) and control[ci].t_s <= now:
            verdicts[id(control[ci])] = v = arb.offer(control[ci], now)
            if v is Offer.NOW:
                delivered.append((now, control[ci]))
            ci += 1
        while not held and fi < len(wanted) and wanted[fi].t_s <= now:
            v = arb.offer(wanted[fi], now)
            assert v is not Offer.DROPPED
            if v is Offer.NOW:
                delivered.append((now, wanted[fi]))
            else:
                in_flight += 1
            fi += 1
            held = in_flight >= limit
        now += step_s
    assert all(v is Offer.NOW for v in verdicts.values())  # control: wait 0, none lost
    ctl = [tx for _, tx in delivered if tx.origin != "flood"]
    for origin in ("master", "drive1", "drive2"):
        assert [tx for tx in ctl if tx.origin == origin] == [
            tx for tx in control if tx.origin == origin
        ]
    got = [tx.seq for _, tx in delivered if tx.origin == "flood"]
    assert got == list(range(len(wanted)))  # the whole flood, in order
    st = arb.stats()
    assert st.dropped_total == 0
    # slowed: while the control traffic ran, the flood got what the bus left, far below
    # its offer, and the rest went out afterwards at the bitrate
    during = sum(1 for t, tx in delivered if tx.origin == "flood" and t <= duration_s)
    left_s = duration_s - sum(frame_bits(len(tx.data)) for tx in control) / BITRATE
    assert during <= (left_s + SETTINGS.window_s + SETTINGS.preempt_s) / (frame_bits(8) / BITRATE)
    assert during < 0.3 * len(wanted)
    end = max(t for t, _ in delivered)
    assert end >= 0.95 * len(wanted) * frame_bits(8) / BITRATE


def test_arbitration_order_lowest_id_first_fifo_per_sender() -> None:
    arb: Arbiter[Tx] = Arbiter(
        BITRATE, ArbitrationSettings(window_s=0.0, sync_period_s=0.0, preempt_s=0.0)
    )
    first = Tx(0x700, False, bytes(8), "a", 0.0, 0)
    assert arb.offer(first, 0.0) is Offer.NOW  # the wire is busy for 135 µs
    queued = [
        Tx(0x300, False, bytes(8), "b", 0.0, 1),
        Tx(0x100, False, bytes(8), "b", 0.0, 2),  # behind 0x300 in b's queue
        Tx(0x200, False, bytes(8), "c", 0.0, 3),
        Tx(0x200 << 18, True, bytes(8), "d", 0.0, 4),  # same base id as 0x200, extended
        Tx(0x050, False, bytes(8), "e", 0.0, 5),
    ]
    assert [arb.offer(tx, 0.0) for tx in queued] == [Offer.QUEUED] * 5
    order = []
    now = 0.0
    while arb.pending:
        w = arb.wait_s(now)
        assert w is not None
        now += w
        tx = arb.pop_ready(now)
        assert tx is not None
        order.append(tx.seq)
    assert order == [5, 3, 4, 1, 2]
    assert priority(0x200, False) < priority(0x200 << 18, True) < priority(0x201, False)


def test_a_frame_that_outranks_everything_waiting_goes_out_at_once() -> None:
    settings = ArbitrationSettings(window_s=0.0, preempt_s=0.001, sync_period_s=0.0)
    arb: Arbiter[Tx] = Arbiter(BITRATE, settings)
    assert arb.offer(Tx(0x7F0, False, bytes(8), "flood", 0.0, 0), 0.0) is Offer.NOW
    assert arb.offer(Tx(0x7F0, False, bytes(8), "flood", 0.0, 1), 0.0) is Offer.QUEUED
    assert arb.offer(Tx(0x7F1, False, bytes(8), "other", 0.0, 0), 0.0) is Offer.QUEUED
    # SYNCs outrank the waiting heads: out at once until the backlog passes window + preempt
    verdicts = [arb.offer(Tx(0x080, False, b"", "master", 0.0, i), 0.0) for i in range(30)]
    n_now = verdicts.index(Offer.QUEUED)
    assert verdicts[:n_now] == [Offer.NOW] * n_now
    assert n_now == 1 + int(0.001 * BITRATE - frame_bits(8)) // frame_bits(0)
    assert set(verdicts[n_now:]) == {Offer.QUEUED}  # then FIFO behind its own waiting frame


def test_a_late_dispatch_counts_as_host_lateness_not_as_arbitration_wait() -> None:
    """A server that pops 8 ms late (its process was not run): the frame's wait is what the
    bus imposed (one frame in transmission), the 8 ms are the host's."""
    arb: Arbiter[Tx] = Arbiter(
        BITRATE, ArbitrationSettings(window_s=0.0, sync_period_s=0.0, preempt_s=0.0)
    )
    assert arb.offer(Tx(0x700, False, bytes(8), "a", 0.0, 0), 0.0) is Offer.NOW
    assert arb.offer(Tx(0x182, False, bytes(8), "b", 0.0, 1), 0.0) is Offer.QUEUED
    frame_s = frame_bits(8) / BITRATE
    assert arb.pop_ready(0.008) is not None
    st = arb.stats()
    assert st.max_wait_s == pytest.approx(frame_s, abs=1e-9)
    assert st.max_release_late_s == pytest.approx(0.008 - frame_s, abs=1e-9)
    # popped on time: no lateness, the same wait
    arb2: Arbiter[Tx] = Arbiter(
        BITRATE, ArbitrationSettings(window_s=0.0, sync_period_s=0.0, preempt_s=0.0)
    )
    arb2.offer(Tx(0x700, False, bytes(8), "a", 0.0, 0), 0.0)
    arb2.offer(Tx(0x182, False, bytes(8), "b", 0.0, 1), 0.0)
    w = arb2.wait_s(0.0)
    assert w is not None and arb2.pop_ready(w) is not None
    assert arb2.stats().max_wait_s == pytest.approx(frame_s, abs=1e-9)
    assert arb2.stats().max_release_late_s == pytest.approx(0.0, abs=1e-9)


def test_a_full_transmit_queue_drops_the_excess_and_counts_it() -> None:
    arb: Arbiter[Tx] = Arbiter(
        BITRATE, ArbitrationSettings(window_s=0.0, max_pending=3, preempt_s=0.0)
    )
    assert arb.offer(Tx(0x10, False, b"", "x", 0.0, 0), 0.0) is Offer.NOW
    verdicts = [arb.offer(Tx(0x10, False, b"", "x", 0.0, i), 0.0) for i in range(1, 6)]
    assert verdicts == [Offer.QUEUED] * 3 + [Offer.DROPPED] * 2
    assert arb.offer(Tx(0x11, False, b"", "y", 0.0, 9), 0.0) is Offer.QUEUED  # own queue
    assert arb.dropped_by_origin == {"x": 2}
    assert arb.stats().pending == 4


@pytest.mark.parametrize(
    "kwargs",
    [{"window_s": -1.0}, {"max_pending": 0}, {"sync_period_s": 2.0}],
)
def test_bad_settings_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(BusError, match=next(iter(kwargs)).split("_")[0]):
        ArbitrationSettings(**kwargs)  # type: ignore[arg-type]
    with pytest.raises(BusError, match="bitrate"):
        Arbiter(0)


# ----------------------------------------------------------------- over TCP, 8 clients + flood


def test_eight_clients_at_1khz_and_a_flood_over_tcp() -> None:
    """Master, both drives and five observers (8 clients) with the 1 kHz control pattern,
    plus a flood client at the bitrate's limit; senders and observers are child processes."""
    cycles = 1500
    with BusServer(port=0, bitrate=BITRATE, arbitration=SETTINGS) as srv:
        out = run_load_pattern(srv.port, CFG, cycles, FLOOD_RATE_HZ)
        st = srv.stats()
    assert len(out.seen) + len(SENDERS) == 8
    # every control frame reached every observer, once and in order
    assert out.control_faults(CFG) == []
    for seen in out.seen.values():  # the flood's delivered frames: in order, once each
        got = seen.get(FLOOD_ID, [])
        assert got == sorted(set(got))
    # the flood did flood, and it was slowed, not dropped: every observer got all of it
    assert out.flood_sent >= 0.9 * FLOOD_RATE_HZ * cycles * PERIOD_S
    assert st.arbitration and st.throttled_total == 0 and st.pending_frames == 0
    assert set(out.flood_received()) == {out.flood_sent}
    assert st.clients_dropped == 0 and st.dropped_total == 0
    senders = {s.name: s for s in st.senders}
    flood = senders[out.flood_address]
    assert flood.queued_total > 0 and flood.holds > 0 and flood.held_s > 0  # held back
    assert sum(s.holds for s in st.senders) == flood.holds  # the flood alone
    ctl_waits = [w for cob, w in st.max_wait_us_by_id if cob != FLOOD_ID]
    print(
        f"flood sent {out.flood_sent}, held back {flood.held_s:.3f} s; longest control wait "
        f"{max(ctl_waits, default=0.0):.0f} us; by id {st.max_wait_us_by_id}"
    )
    assert "held back" in st.line() and any(out.flood_address in x for x in st.sender_lines())


def test_the_unlimited_bus_carries_a_flood_untouched() -> None:
    with BusServer(port=0, arbitration=None) as srv:
        rx = RawPeer(srv.port, "rx")
        tx = RawPeer(srv.port, "tx", raw=False)
        try:
            # not an assertion: past the rawmode handshake grace
            time.sleep(0.1)
            n = 3000  # ~0.4 s of a 1 Mbit/s bus, sent in one go
            tx.send(b"".join(send_element(FLOOD_ID, _U32.pack(i) + bytes(4)) for i in range(n)))
            deadline = time.monotonic() + 10
            while len(rx.seen.get(FLOOD_ID, [])) < n and time.monotonic() < deadline:
                time.sleep(0.02)
            st = srv.stats()
        finally:
            rx.close()
            tx.close()
    assert rx.seen[FLOOD_ID] == list(range(n))
    assert not st.arbitration and st.throttled_total == 0 and st.queued_total == 0


def test_the_same_burst_on_the_arbitrated_bus_arrives_whole_at_the_bitrate() -> None:
    """Back-pressure, not loss: the sender is held back while its transmit queue of 500 is
    full; every frame arrives, in order, and no faster than the bitrate carries them."""
    settings = ArbitrationSettings(max_pending=500)
    n = 3000
    frame_s = frame_bits(8) / 1_000_000
    with BusServer(port=0, arbitration=settings) as srv:
        rx = RawPeer(srv.port, "rx")
        tx = RawPeer(srv.port, "tx", raw=False)
        try:
            # not an assertion: past the rawmode handshake grace
            time.sleep(0.1)
            t0 = time.monotonic()
            tx.send(b"".join(send_element(FLOOD_ID, _U32.pack(i) + bytes(4)) for i in range(n)))
            deadline = time.monotonic() + 30
            while len(rx.seen.get(FLOOD_ID, [])) < n and time.monotonic() < deadline:
                time.sleep(0.01)
            elapsed_s = rx.last_rx_s - t0
            st = srv.stats()
        finally:
            rx.close()
            tx.close()
    assert rx.seen.get(FLOOD_ID, []) == list(range(n))
    assert st.throttled_total == 0 and st.dropped_total == 0 and st.pending_frames == 0
    (sender,) = (s for s in st.senders if s.name == tx.address)
    assert sender.frames == n and sender.holds >= 1 and sender.queued_total > 0
    # the window's worth passes at once, the rest one frame time each (bus clock = wall)
    assert elapsed_s >= 0.95 * (n * frame_s - settings.window_s)
