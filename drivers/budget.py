"""Bus load: frame bit lengths and the worst-case budget of the configured cyclic traffic.

A classic CAN data frame with n data bytes is 47 + 8n bits nominal with a standard (11-bit)
id and 67 + 8n with an extended (29-bit) id, counting the 3-bit interframe space. Bit
stuffing adds at most floor((34 + 8n - 1) / 4) bits (standard) or floor((54 + 8n - 1) / 4)
(extended): one stuff bit per 4 bits of the stuffed region after the first. A standard
8-byte frame is therefore 111 bits nominal and 135 bits worst case.

:func:`budget_from_config` adds SYNC and every synchronous PDO of the configuration at their
per-cycle rates (a PDO with transmission type n is sent every n-th SYNC) and reports
heartbeats and event-driven PDOs as separate rows that do not count against the cyclic
limit (60 % at the configured bitrate).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Any

from drivers.config import PdoConfig, SeekerConfig
from drivers.errors import ConfigError

#: the cyclic traffic must stay at or below this worst-case load
CYCLIC_LOAD_LIMIT_PERCENT = 60.0


def frame_bits(data_bytes: int, *, extended: bool = False, worst_case: bool = True) -> int:
    """Bits one data frame occupies on the wire, interframe space included."""
    if not 0 <= data_bytes <= 8:
        raise ConfigError("data_bytes", data_bytes, "0..8 bytes in a classic CAN frame")
    n8 = 8 * data_bytes
    nominal = (67 if extended else 47) + n8
    if not worst_case:
        return nominal
    stuffed_region = (54 if extended else 34) + n8
    return nominal + (stuffed_region - 1) // 4


#: worst-case and nominal bit lengths by (extended, data bytes): allocation-free look-ups
WORST_BITS: tuple[tuple[int, ...], tuple[int, ...]] = (
    tuple(frame_bits(n) for n in range(9)),
    tuple(frame_bits(n, extended=True) for n in range(9)),
)
NOMINAL_BITS: tuple[tuple[int, ...], tuple[int, ...]] = (
    tuple(frame_bits(n, worst_case=False) for n in range(9)),
    tuple(frame_bits(n, extended=True, worst_case=False) for n in range(9)),
)


class TrafficKind(Enum):
    """How a row of the budget recurs."""

    CYCLIC = "cyclic"  # every n-th SYNC: counts against the limit
    PERIODIC = "periodic"  # its own period (heartbeats)
    EVENT = "event"  # event-driven: no steady rate


@dataclass(frozen=True)
class BudgetRow:
    """One frame of the budget: frames per second and worst-case bits per second."""

    name: str
    cob_id: int
    data_bytes: int
    kind: TrafficKind
    frames_per_s: float
    bits_worst: int
    bits_nominal: int

    @property
    def bits_per_s(self) -> float:
        """Worst-case bit/s this frame uses."""
        return self.frames_per_s * self.bits_worst


@dataclass(frozen=True)
class BusBudget:
    """The load of a configuration's traffic at ``bitrate`` [bit/s] and ``period_ns``."""

    bitrate: int
    period_ns: int
    rows: tuple[BudgetRow, ...]
    limit_percent: float = CYCLIC_LOAD_LIMIT_PERCENT

    def _percent(self, kinds: tuple[TrafficKind, ...]) -> float:
        bits = sum(r.bits_per_s for r in self.rows if r.kind in kinds)
        return 100.0 * bits / self.bitrate

    @property
    def cyclic_percent(self) -> float:
        """Worst-case load of SYNC + synchronous PDOs [% of bitrate]."""
        return self._percent((TrafficKind.CYCLIC,))

    @property
    def periodic_percent(self) -> float:
        """Worst-case load of heartbeats [% of bitrate]."""
        return self._percent((TrafficKind.PERIODIC,))

    @property
    def total_percent(self) -> float:
        """Cyclic + periodic (event-driven rows have no steady rate)."""
        return self._percent((TrafficKind.CYCLIC, TrafficKind.PERIODIC))

    @property
    def fits(self) -> bool:
        """True when the cyclic worst-case load is within the limit."""
        return self.cyclic_percent <= self.limit_percent

    def to_dict(self) -> dict[str, Any]:
        """The budget as plain data (for ``--json``): loads in percent of the bitrate."""
        return {
            "bitrate": self.bitrate,
            "period_ns": self.period_ns,
            "cyclic_percent": round(self.cyclic_percent, 3),
            "total_percent": round(self.total_percent, 3),
            "limit_percent": self.limit_percent,
            "fits": self.fits,
            "rows": [
                {
                    "name": r.name,
                    "cob_id": r.cob_id,
                    "data_bytes": r.data_bytes,
                    "kind": r.kind.value,
                    "frames_per_s": r.frames_per_s,
                    "bits_worst": r.bits_worst,
                }
                for r in self.rows
            ],
        }

    def table(self) -> str:
        """The budget as a fixed-width text table (for reports and ``seeker bus``)."""
        lines = [
            f"bus budget at {self.bitrate / 1e6:g} Mbit/s, cycle {self.period_ns / 1e6:g} ms",
            f"{'frame':<24} {'COB-ID':>6} {'bytes':>5} {'kind':>8} {'frames/s':>9} "
            f"{'bits':>5} {'kbit/s':>8} {'load %':>7}",
        ]
        for r in self.rows:
            lines.append(
                f"{r.name:<24} 0x{r.cob_id:03X} {r.data_bytes:>6} {r.kind.value:>8} "
                f"{r.frames_per_s:>9.1f} {r.bits_worst:>5} {r.bits_per_s / 1e3:>8.1f} "
                f"{100.0 * r.bits_per_s / self.bitrate:>7.2f}"
            )
        verdict = "fits" if self.fits else "EXCEEDS"
        lines.append(
            f"cyclic worst case {self.cyclic_percent:.1f} % ({verdict} the "
            f"{self.limit_percent:g} % limit); with heartbeats {self.total_percent:.1f} %"
        )
        return "\n".join(lines)


def _pdo_row(name: str, pdo: PdoConfig, sync_hz: float) -> BudgetRow:
    n = pdo.every_n_syncs
    kind = TrafficKind.EVENT if n is None else TrafficKind.CYCLIC
    rate = 0.0 if n is None else sync_hz / n
    return BudgetRow(
        name,
        pdo.cob_id,
        pdo.data_bytes,
        kind,
        rate,
        frame_bits(pdo.data_bytes),
        frame_bits(pdo.data_bytes, worst_case=False),
    )


def budget_from_config(cfg: SeekerConfig) -> BusBudget:
    """The worst-case budget of ``cfg``: SYNC, all drive PDOs, the sensor, heartbeats."""
    sync_hz = 1e9 / cfg.control.period_ns
    rows = [
        BudgetRow(
            "SYNC",
            cfg.control.sync_cob_id,
            0,
            TrafficKind.CYCLIC,
            sync_hz,
            frame_bits(0),
            frame_bits(0, worst_case=False),
        )
    ]
    for d in cfg.drives:
        for key in ("rpdo_torque", "rpdo_control", "tpdo_motion", "tpdo_status"):
            pdo = getattr(d, key)
            if pdo is not None:
                rows.append(_pdo_row(f"{d.name}.{key}", pdo, sync_hz))
    rows.append(_pdo_row("sensor.tpdo_input", cfg.sensor.tpdo_input, sync_hz))
    producers = [(d.name, d.node_id, d.heartbeat_ms) for d in cfg.drives]
    producers.append(("sensor", cfg.sensor.node_id, cfg.sensor.heartbeat_ms))
    for name, node_id, hb_ms in producers:
        if hb_ms > 0:
            rows.append(
                BudgetRow(
                    f"{name}.heartbeat",
                    0x700 + node_id,
                    1,
                    TrafficKind.PERIODIC,
                    1000.0 / hb_ms,
                    frame_bits(1),
                    frame_bits(1, worst_case=False),
                )
            )
    return BusBudget(cfg.bus.bitrate, cfg.control.period_ns, tuple(rows))
