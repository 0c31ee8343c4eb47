"""The simulator over the wire as a real-time citizen: ``[sim_control] rt_priority``,
``lock_memory`` and ``cpu``, the controller's rule (drivers.realtime; ``[control]``'s keys
of the same names) applied to the threads that answer the bus.

The simulator is paced by the bus, not by a clock of its own: it answers each SYNC as it
arrives (the bus server's dispatch thread steps the physics and sends the TPDOs) and keeps
its wall-clock duties (heartbeats, the drives' communication watchdog) in a ticker thread.
Both threads get SCHED_FIFO at ``rt_priority`` when it is above 0, and so does every other
Python thread running at the set-up (the main thread waiting for Ctrl-C): a thread at
normal priority preempted while it holds the GIL would hold up the dispatch thread until
the OS runs it again (drivers.realtime.python_threads). The interpreter's switch interval
is then lowered to drivers.realtime.SWITCH_INTERVAL_S (a running holder hands the GIL
over within 0.2 ms, not CPython's 5 ms). Both threads are pinned to ``cpu`` when it is 0
or more, and ``lock_memory`` locks the process's pages. The ``--live`` view, started
after, keeps the normal policy. After the set-up the heap is frozen (``gc.freeze``: the
collector no longer walks the model, the object dictionaries and the server's tables), so
that a collection in the dispatch thread is as short as the garbage of the last cycles.
:class:`SimRealtime` says what is in effect and what the OS refused, with its reason.
"""

from __future__ import annotations

import gc
import sys
from dataclasses import dataclass, field

import drivers.realtime as rt
from drivers.config import SeekerConfig
from sim.simulator import Simulator


@dataclass
class SimRealtime:
    """What :func:`apply_realtime` obtained (``features``) and what was refused, and why."""

    features: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)

    def describe(self) -> str:
        """One line: what is in effect, then what the OS refused."""
        got = ", ".join(self.features) or "normal scheduling"
        return got + "".join(f"; refused: {r}" for r in self.refused)


def apply_realtime(cfg: SeekerConfig, threads: dict[str, int]) -> SimRealtime:
    """Apply ``cfg.sim_control``'s measures to ``threads`` (name -> native thread id)."""
    sc = cfg.sim_control
    out = SimRealtime()
    names = "+".join(threads)
    if sc.rt_priority > 0:
        others = {tid: "main" if n == "MainThread" else n for tid, n in rt.python_threads().items()}
        everyone = {
            **{n: tid for tid, n in others.items() if tid not in threads.values()},
            **threads,
        }
        why = {n: rt.set_fifo(tid, sc.rt_priority) for n, tid in everyone.items()}
        got = [n for n, w in why.items() if not w]
        if got:
            out.features.append(f"SCHED_FIFO {sc.rt_priority} ({'+'.join(got)})")
            sys.setswitchinterval(min(sys.getswitchinterval(), rt.SWITCH_INTERVAL_S))
            out.features.append(f"GIL switch {sys.getswitchinterval() * 1e3:.1f} ms")
        for n, w in why.items():
            if w:
                out.refused.append(f"SCHED_FIFO {sc.rt_priority} for {n} ({w})")
    if sc.cpu >= 0:
        why_cpu = [rt.pin_cpu(tid, sc.cpu) for tid in threads.values()]
        if not any(why_cpu):
            out.features.append(f"cpu {sc.cpu} ({names})")
        else:
            out.refused.append(f"cpu {sc.cpu} ({next(w for w in why_cpu if w)})")
    if sc.lock_memory:
        libc, why_lock = rt.lock_all_memory()
        if libc is not None:
            out.features.append("mlockall")
        else:
            out.refused.append(f"mlockall ({why_lock})")
    gc.collect()
    gc.freeze()
    out.features.append("heap frozen")
    return out


def attached_threads(sim: Simulator) -> dict[str, int]:
    """The native ids of the threads of a simulator attached to a foreign bus
    (``Simulator.attach``): its receive thread (it runs handle for every frame) and its
    ticker."""
    out = {}
    for name, t in (("rx", sim._rx), ("ticker", sim._ticker)):
        if t is not None and t.native_id is not None:
            out[name] = t.native_id
    return out
