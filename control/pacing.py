"""How the cycle is paced and interrupted: SYNC on absolute realtime deadlines or in lockstep
(:class:`Pacer`), the optional real-time measures (SCHED_FIFO, mlockall, CPU affinity, frozen
GC) for the duration of a trial (:class:`RealtimeContext`), and the controlled stop that
Ctrl-C/SIGTERM request (:class:`StopRequest`: the signal handler only sets a flag, the cycle
reads it).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import os
import signal
import threading
import time
from collections.abc import Iterator
from enum import Enum

import numpy as np

import drivers.realtime as rt


class Pacing(Enum):
    """How SYNC is paced."""

    REALTIME = "realtime"  #: absolute deadlines on the monotonic clock
    LOCKSTEP = "lockstep"  #: next SYNC as soon as the cycle is done (deterministic)


def wait_for_deadline(deadline_ns: int, spin_ns: int, period_ns: int) -> tuple[int, int, int]:
    """The realtime pacing: sleep until spin_ns before the absolute deadline [monotonic ns],
    then spin to it. Returns (deadline, lateness, skipped): a loop that woke more than one
    period late re-anchors on the latest deadline it missed (``skipped`` of them) instead of
    bursting to catch up, and ``lateness`` [ns] is measured from that deadline."""
    now = time.monotonic_ns()
    if now < deadline_ns - spin_ns:
        time.sleep((deadline_ns - spin_ns - now) / 1e9)
    while time.monotonic_ns() < deadline_ns:
        pass
    lateness = time.monotonic_ns() - deadline_ns
    skipped = 0
    if lateness > period_ns:
        skipped = lateness // period_ns
        deadline_ns += skipped * period_ns
        lateness -= skipped * period_ns
    return deadline_ns, lateness, skipped


class Pacer:
    """The cycle's clock: REALTIME waits for the absolute deadline t0 + k·period before SYNC k
    (:func:`wait_for_deadline`) and records each cycle's lateness and the deadlines missed;
    LOCKSTEP goes at once (no deadline, nothing recorded). Preallocated for max_cycles."""

    def __init__(self, pacing: Pacing, period_ns: int, spin_ns: int, max_cycles: int) -> None:
        self.realtime = pacing is Pacing.REALTIME
        self.period_ns = period_ns
        self.spin_ns = spin_ns
        #: per cycle (realtime): SYNC sent minus its deadline [ns]; 0 in lockstep
        self.lateness_ns = np.zeros(max_cycles, dtype=np.int64)
        self.misses = 0
        #: the current cycle's deadline [monotonic ns]
        self.deadline_ns = 0

    def start(self) -> int:
        """The first deadline [monotonic ns]: one period from now."""
        self.deadline_ns = time.monotonic_ns() + self.period_ns
        return self.deadline_ns

    def wait(self, cycle: int) -> None:
        """Before SYNC ``cycle``: its deadline (a loop that fell behind re-anchors on the
        latest deadline it missed and counts the missed ones)."""
        if self.realtime:
            self.deadline_ns, self.lateness_ns[cycle], skipped = wait_for_deadline(
                self.deadline_ns, self.spin_ns, self.period_ns
            )
            self.misses += skipped

    def next(self, count_overrun: bool = True) -> None:
        """After a cycle: the next deadline; ``count_overrun``: a cycle that ran past it is a
        deadline miss."""
        if (
            count_overrun
            and self.realtime
            and time.monotonic_ns() > self.deadline_ns + self.period_ns
        ):
            self.misses += 1
        self.deadline_ns += self.period_ns


def timing_stats_us(compute_ns: np.ndarray, lateness_ns: np.ndarray) -> dict[str, float]:
    """Compute time and lateness statistics [µs] of a trial's cycles (empty: no cycle)."""
    c = compute_ns / 1e3
    lat = lateness_ns / 1e3
    if len(c) == 0:
        return {}
    return {
        "compute_median_us": float(np.median(c)),
        "compute_p99_us": float(np.percentile(c, 99)),
        "compute_max_us": float(np.max(c)),
        "lateness_p50_us": float(np.median(lat)),
        "lateness_p99_us": float(np.percentile(lat, 99)),
        "lateness_p999_us": float(np.percentile(lat, 99.9)),
        "lateness_max_us": float(np.max(lat)),
    }


class StopRequest:
    """A controlled stop asked for from outside the cycle, which reads :attr:`requested` once
    per cycle: by Ctrl-C/SIGTERM inside :meth:`interruptible`, or by setting it."""

    def __init__(self) -> None:
        self.requested = False

    @contextlib.contextmanager
    def interruptible(self) -> Iterator[None]:
        """A context in which SIGINT/SIGTERM request a controlled stop instead of raising.

        Only in the main thread of a process that does not ignore SIGINT (the CLI's own):
        elsewhere (a Dask worker's thread, a campaign's worker process) it changes nothing
        and whoever owns the process decides when the trial stops."""
        if (
            threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        ):
            yield
            return

        def handler(signum: int, frame: object) -> None:
            self.requested = True  # only the flag: the cycle stops in a controlled way

        old_int = signal.signal(signal.SIGINT, handler)
        old_term = signal.signal(signal.SIGTERM, handler)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, old_int)
            signal.signal(signal.SIGTERM, old_term)


#: a full collection before every this many trials of a process (young generations between)
FULL_COLLECT_EVERY = 8
_entries = 0


def _collect_before_freeze() -> None:
    """Collect garbage before the trial freezes the heap: a full collection at the first
    trial of the process and every :data:`FULL_COLLECT_EVERY` trials, the young generations
    in between. A full collection walks every object of the process (25-40 ms per trial of a
    campaign worker); what the previous trials left behind in the oldest generation waits
    at most that many trials (frozen, then back in the oldest generation after the trial)."""
    global _entries
    gc.collect(2 if _entries % FULL_COLLECT_EVERY == 0 else 1)
    _entries += 1


class RealtimeContext:
    """Optional real-time measures for the duration of a trial, each only when permitted."""

    def __init__(self, priority: int, lock_memory: bool, cpu: int) -> None:
        self.priority = priority
        self.lock_memory = lock_memory
        self.cpu = cpu
        self.features: list[str] = []
        self._old_sched: tuple[int, int] | None = None
        self._old_affinity: set[int] | None = None
        self._libc: ctypes.CDLL | None = None
        #: other threads raised with the loop: their policy before
        self._others: dict[int, tuple[int, int]] = {}

    def __enter__(self) -> RealtimeContext:
        # the rule of drivers.realtime (shared with the simulator over the wire): asked for
        # when configured, what the OS grants is listed in features, a refusal is not raised
        if self.priority > 0 and hasattr(os, "sched_getscheduler"):
            old = rt.get_policy(0)
            if not rt.set_fifo(0, self.priority):
                self._old_sched = old
                self.features.append(f"SCHED_FIFO {self.priority}")
                self._raise_others()
        if self.lock_memory:
            self._libc, _ = rt.lock_all_memory()
            if self._libc is not None:
                self.features.append("mlockall")
        if self.cpu >= 0 and hasattr(os, "sched_getaffinity"):
            old_aff = os.sched_getaffinity(0)
            if not rt.pin_cpu(0, self.cpu):
                self._old_affinity = old_aff
                self.features.append(f"cpu {self.cpu}")
        _collect_before_freeze()
        gc.freeze()
        gc.disable()
        self.features.append("gc frozen")
        return self

    def _raise_others(self) -> None:
        """Every other Python thread of the process (the recorder's writer, a live view's)
        to SCHED_FIFO one below the loop: the loop preempts it, and it is not preempted by
        normal processes while it holds the GIL the loop waits for (priority inversion
        through the GIL; drivers.realtime.python_threads)."""
        me = threading.get_native_id()
        got = 0
        for tid in rt.python_threads():
            if tid == me:
                continue
            try:
                old = rt.get_policy(tid)
            except OSError:
                continue  # the thread ended meanwhile
            if not rt.set_fifo(tid, max(1, self.priority - 1)):
                self._others[tid] = old
                got += 1
        if got:
            self.features.append(f"SCHED_FIFO {max(1, self.priority - 1)} ({got} other threads)")

    def __exit__(self, *exc: object) -> None:
        for tid, old in self._others.items():
            rt.restore_policy(tid, old)
        self._others.clear()
        gc.enable()
        gc.unfreeze()
        if self._old_affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._old_affinity)
        if self._libc is not None:
            self._libc.munlockall()
        if self._old_sched is not None:
            rt.restore_policy(0, self._old_sched)
