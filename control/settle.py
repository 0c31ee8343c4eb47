"""When the arm is at rest: the tool moved less than a speed × window over the last cycles.

A displacement over ``control.settle_cycles`` cycles (not a speed sample) is immune to the
encoder's speed quantisation. The ring of positions is preallocated (two lists of floats);
:meth:`SettleWindow.update` is O(1), allocation-free and never raises.
"""

from __future__ import annotations

import math


class SettleWindow:
    """At-rest detection over the last ``cycles`` cycles of holding.

    Args:
        cycles: the window [cycles] (control.settle_cycles).
        speed_mps: at rest = moved less than this × the window's duration.
        period_s: control period [s].
    """

    def __init__(self, cycles: int, speed_mps: float, period_s: float) -> None:
        self.cycles = cycles
        #: the ring of tool positions x, y [m] (plain lists: the cycle reads floats)
        self._ring_x = [0.0] * (cycles + 1)
        self._ring_y = [0.0] * (cycles + 1)
        self._limit_m = speed_mps * cycles * period_s
        self._run = 0
        #: first cycle of the last at-rest window, -1 before one
        self.start_cycle = -1

    def reset(self) -> None:
        """Start counting the holding cycles again (a brake began)."""
        self._run = 0

    def update(self, cycle: int, x_m: float, y_m: float, holding: bool) -> bool:
        """Record the tool position (x, y) [m] of ``cycle``; True when the arm has been
        holding for the whole window and moved less than the limit over it."""
        n = self.cycles
        ring_x, ring_y = self._ring_x, self._ring_y
        slot = cycle % (n + 1)
        ring_x[slot] = float(x_m)
        ring_y[slot] = float(y_m)
        self._run = self._run + 1 if holding else 0
        if self._run <= n:
            return False
        old = (cycle - n) % (n + 1)
        dx = x_m - ring_x[old]
        dy = y_m - ring_y[old]
        if math.sqrt(dx * dx + dy * dy) < self._limit_m:
            self.start_cycle = cycle - n
            return True
        return False
