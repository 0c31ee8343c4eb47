"""What one trial's control loop measured (:class:`LoopOutcome`, made by
:class:`control.loop.ControlLoop` at its end)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from control.pacing import timing_stats_us
from control.safety import StopReason


@dataclass
class LoopOutcome:
    """What the loop measured (arrays are trimmed to ``cycles``)."""

    reason: StopReason
    message: str
    cycles: int
    detect_cycle: int  #: cycle of the rising edge, -1 when none
    settle_cycle: int  #: first cycle of the final at-rest window, -1 when none
    coin_estimate_m: float
    handover_sva: tuple[float, float, float]
    return_duration_s: float
    max_tracking_error_m: float
    #: RMS of |x_ref − x| over the tracked cycles [m]
    rms_tracking_error_m: float
    deadline_misses: int
    bad_frames: int
    final_x_m: tuple[float, float]
    final_q_rad: tuple[float, float]
    #: per cycle: feedback complete -> torques ready to send [ns]
    compute_ns: np.ndarray
    #: per cycle (realtime): SYNC sent minus its deadline [ns]; 0 in lockstep
    lateness_ns: np.ndarray
    rt_features: tuple[str, ...]
    #: wall-clock duration of the cycles [s]
    wall_s: float
    #: control period [s]
    period_s: float

    @property
    def simulated_per_wall(self) -> float:
        """Bus-clock seconds per wall-clock second of the loop."""
        return self.cycles * self.period_s / self.wall_s if self.wall_s > 0 else 0.0

    def stats_us(self) -> dict[str, float]:
        """Compute time and lateness statistics [µs] (:func:`control.pacing.timing_stats_us`)."""
        return timing_stats_us(self.compute_ns, self.lateness_ns)
