"""The operating system's real-time measures, each asked for and answered in one line.

The controller (control.pacing.RealtimeContext) and the simulator over the wire
(sim.realtime) follow the same rule: a measure is asked for only when configured
(``rt_priority > 0``, ``lock_memory``, ``cpu >= 0``), what the OS grants is reported, and
what it refuses is reported with its reason, never raised: a trial or a ``seeker sim`` on
a machine without the privilege runs as it would without the setting.

On Linux a scheduling policy and a CPU affinity belong to one thread: ``tid`` is a thread's
native id (``threading.get_native_id()``, ``Thread.native_id``; 0 = the calling thread).
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import threading

_MCL_CURRENT = 1
_MCL_FUTURE = 2

#: the interpreter's switch interval while real-time measures are in force [s]: a thread
#: waiting for the GIL waits about this long for a running holder (CPython's default 5 ms
#: is five periods of a 1 kHz cycle); the recorder uses the same value in realtime trials
SWITCH_INTERVAL_S = 2e-4


def python_threads() -> dict[int, str]:
    """Native id -> name of every running Python thread of this process. Every one of them
    takes the GIL: one left at normal priority that the OS preempts while holding it stalls
    a SCHED_FIFO thread of the same process until it runs again (priority inversion through
    the GIL), so a process's real-time measures cover all of them."""
    return {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}


def set_fifo(tid: int, priority: int) -> str:
    """SCHED_FIFO at ``priority`` (1..99) for thread ``tid``; "" when granted, else why not."""
    if not hasattr(os, "sched_setscheduler"):
        return "this OS has no sched_setscheduler"
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        return exc.strerror or str(exc)
    return ""


def get_policy(tid: int) -> tuple[int, int]:
    """(scheduling policy, priority) of thread ``tid``."""
    return os.sched_getscheduler(tid), os.sched_getparam(tid).sched_priority


def restore_policy(tid: int, old: tuple[int, int]) -> None:
    """Put back what :func:`get_policy` returned (best effort)."""
    with contextlib.suppress(OSError):
        os.sched_setscheduler(tid, old[0], os.sched_param(old[1]))


def pin_cpu(tid: int, cpu: int) -> str:
    """Thread ``tid`` on CPU ``cpu`` only; "" when granted, else why not."""
    if not hasattr(os, "sched_setaffinity"):
        return "this OS has no sched_setaffinity"
    try:
        os.sched_setaffinity(tid, {cpu})
    except OSError as exc:
        return exc.strerror or str(exc)
    return ""


def lock_all_memory() -> tuple[ctypes.CDLL | None, str]:
    """mlockall(MCL_CURRENT | MCL_FUTURE): (libc to munlockall with, "") when granted, else
    (None, why not)."""
    name = ctypes.util.find_library("c")
    if not name:
        return None, "no C library found"
    libc = ctypes.CDLL(name, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
        return libc, ""
    return None, os.strerror(ctypes.get_errno())
