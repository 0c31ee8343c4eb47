"""Bus traffic before the probe writes anything, and the load budget of the configured PDOs.

A CANopen bus has one SYNC producer and one producer per PDO COB-ID: the COB-IDs this master
produces (SYNC, the drives' RPDOs, NMT commands, :func:`master_cob_ids`) must be quiet while
seeker is not running. :func:`listen_for_producers` counts the frames seen on them during a
short window (canopen's listener already drops error and remote frames);
:func:`foreign_findings` turns counts into findings. Any classifier of foreign frames with
the same interface (a set of COB-IDs in, counts per COB-ID out) can stand in for
:func:`listen_for_producers`.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import canopen

from drivers.budget import BusBudget
from drivers.config import SeekerConfig
from drivers.foreign import produced_cob_ids
from drivers.nmt import NMT_COB_ID
from drivers.probe.report import Finding, FindingKind

#: how long the probe listens before it sends anything [s]
LISTEN_FIRST_S = 0.3


def master_cob_ids(cfg: SeekerConfig) -> dict[int, str]:
    """COB-ID -> what it is, for every COB-ID the seeker controller produces (the same set the
    controller's foreign-frame detector watches, :func:`drivers.foreign.produced_cob_ids`)."""
    return {
        cob: what.text(cfg.drives[i].name if i >= 0 else "")
        for cob, (what, i) in produced_cob_ids(cfg).items()
    }


def listen_for_producers(
    network: canopen.Network, cob_ids: Iterable[int], window_s: float = LISTEN_FIRST_S
) -> dict[int, int]:
    """Frames seen on each of ``cob_ids`` during ``window_s`` (the network's notifier runs)."""
    ids = sorted(set(cob_ids))
    counts = dict.fromkeys(ids, 0)
    lock = threading.Lock()

    def seen(can_id: int, data: bytearray, timestamp: float) -> None:
        with lock:
            counts[can_id] += 1

    for cob in ids:
        network.subscribe(cob, seen)
    try:
        time.sleep(window_s)
    finally:
        for cob in ids:
            network.unsubscribe(cob, seen)
    with lock:
        return dict(counts)


def foreign_findings(
    cfg: SeekerConfig, counts: dict[int, int], window_s: float = LISTEN_FIRST_S
) -> list[Finding]:
    """One finding per COB-ID of this master that carried frames before the probe spoke."""
    names = master_cob_ids(cfg)
    out: list[Finding] = []
    for cob, n in sorted(counts.items()):
        if n == 0:
            continue
        what = names.get(cob, "a PDO")
        seen = f"{n} frame(s) on 0x{cob:03X} in {window_s * 1000:.0f} ms"
        if cob == cfg.control.sync_cob_id:
            kind = FindingKind.FOREIGN_SYNC_PRODUCER
            text = f"another node sends SYNC (0x{cob:03X}) on this bus ({seen})"
        elif cob == NMT_COB_ID:
            kind = FindingKind.FOREIGN_NMT_MASTER
            text = f"another NMT master sends NMT commands (0x000) on this bus ({seen})"
        else:
            kind = FindingKind.FOREIGN_PDO_TRAFFIC
            text = f"another node sends on {what} (0x{cob:03X}) on this bus ({seen})"
        out.append(
            Finding(
                kind,
                None,
                "silent until seeker runs",
                seen,
                f"{text}: a second master, a leftover tool or a running trial; stop it first",
            )
        )
    return out


def budget_findings(budget: BusBudget) -> list[Finding]:
    if budget.fits:
        return []
    return [
        Finding(
            FindingKind.BUS_LOAD_EXCEEDED,
            None,
            f"<= {budget.limit_percent:g} %",
            f"{budget.cyclic_percent:.1f} %",
            f"SYNC + cyclic PDOs need {budget.cyclic_percent:.1f} % worst-case bus load at "
            f"{budget.bitrate} bit/s, above the {budget.limit_percent:g} % limit; raise the "
            "transmission type (send less often) of status PDOs or shorten their mapping",
        )
    ]
