"""Injected wire faults: seeded frame loss, silence bursts and a fixed delay.

The only way a frame the bus accepted is lost. :class:`FaultInjector` decides, frame by
frame, whether a frame survives (a seeded RNG for the drop rate, so a seed and a sequence of
:meth:`FaultInjector.admit` calls give the same losses every run); :class:`DelayLine` holds
frames back by a fixed time. Neither reads a clock nor knows about sockets: the bus server
and an in-process bus use them alike. Times are integer nanoseconds of one monotonic clock.
"""

from __future__ import annotations

import collections
import random
from typing import Generic, TypeVar

from drivers.errors import BusError

T = TypeVar("T")

#: upper bounds of the fault parameters
MAX_DELAY_S = 10.0
MAX_SILENCE_MS = 600_000.0


class FaultInjector:
    """Drop each frame with probability ``drop_rate`` (seeded) and everything during a
    silence burst.

    A burst requested by :meth:`silence` at ``now_ns`` begins with the first frame offered
    at or after ``now_ns`` (frames already on their way are not part of it, so an injected
    burst always hits traffic) and lasts ``silence_ms`` from that frame."""

    def __init__(self, seed: int = 0, drop_rate: float = 0.0) -> None:
        self._rng = random.Random(seed)
        self._silence_from_ns = 0
        self._silence_ns = 0
        self._silence_until_ns = 0
        #: frames lost to the faults since the injector was made
        self.dropped = 0
        #: a fault is set (callers may skip :meth:`admit` while False: it would admit all)
        self.armed = False
        self.drop_rate = 0.0
        self.set_drop_rate(drop_rate)

    def set_drop_rate(self, drop_rate: float, seed: int | None = None) -> None:
        """Drop each frame with probability ``drop_rate`` from now on (0 = off); a seed
        restarts the RNG."""
        if not 0.0 <= drop_rate <= 1.0:
            raise BusError(f"drop_rate {drop_rate} must be within 0..1")
        if seed is not None:
            self._rng = random.Random(seed)
        self.drop_rate = drop_rate
        self._arm()

    def _arm(self) -> None:
        self.armed = bool(self.drop_rate or self._silence_ns or self._silence_until_ns)

    def silence(self, silence_ms: float, now_ns: int) -> None:
        """Request a burst of ``silence_ms`` (0 cancels one) beginning with the next frame."""
        if not 0.0 <= silence_ms <= MAX_SILENCE_MS:
            raise BusError(f"silence_ms {silence_ms} must be within 0..{MAX_SILENCE_MS:.0f} ms")
        self._silence_from_ns = now_ns
        self._silence_ns = round(silence_ms * 1e6)
        self._silence_until_ns = 0
        self._arm()

    def admit(self, t_ns: int) -> bool:
        """Whether the frame offered at ``t_ns`` survives (False: it is lost, and counted)."""
        if self._silence_ns and t_ns >= self._silence_from_ns:
            self._silence_until_ns = t_ns + self._silence_ns
            self._silence_ns = 0
        if self._silence_until_ns:
            if t_ns < self._silence_until_ns:
                self.dropped += 1
                return False
            self._silence_until_ns = 0
            self._arm()
        if self.drop_rate and self._rng.random() < self.drop_rate:
            self.dropped += 1
            return False
        return True


class DelayLine(Generic[T]):
    """Frames held back by ``delay_ns`` each, released in order.

    ``active``: a delay is set or frames are still in the line (new frames must queue
    behind); ``pending``: frames are in the line. Both plain attributes, kept up to date by
    every method (the bus reads them for every frame)."""

    def __init__(self) -> None:
        self.delay_ns = 0
        self._items: collections.deque[tuple[int, T]] = collections.deque()
        self.active = False
        self.pending = False

    def _update(self) -> None:
        self.pending = bool(self._items)
        self.active = bool(self.delay_ns) or self.pending

    def set_delay(self, delay_s: float) -> None:
        if not 0.0 <= delay_s <= MAX_DELAY_S:
            raise BusError(f"delay_s {delay_s} must be within 0..{MAX_DELAY_S:g} s")
        self.delay_ns = round(delay_s * 1e9)
        self._update()

    def push(self, item: T, now_ns: int) -> None:
        self._items.append((now_ns + self.delay_ns, item))
        self._update()

    def next_due_ns(self) -> int | None:
        return self._items[0][0] if self._items else None

    def pop_due(self, now_ns: int) -> T | None:
        """The oldest item whose time has come, or None."""
        if self._items and self._items[0][0] <= now_ns:
            item = self._items.popleft()[1]
            self._update()
            return item
        return None
