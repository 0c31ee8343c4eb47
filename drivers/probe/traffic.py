"""Bus traffic before the probe writes anything, and the load budget of the configured PDOs.

A CANopen bus has one SYNC producer, one NMT master and one producer per PDO COB-ID, and an
SDO server one client at a time: the COB-IDs only seeker's master may send on
(:func:`drivers.foreign.watched_cob_ids`: SYNC, NMT, the drives' RPDOs, SDO requests to the
configured nodes) must be quiet while seeker is not running. The probe opens the bus behind
the master's own-frame guard (:class:`drivers.foreign.GuardedBus`), which counts what another
producer sends there; :func:`listen_for_producers` reads those counts after a window in
which the probe sent nothing, and :func:`foreign_findings` turns them into findings.
"""

from __future__ import annotations

from drivers.budget import BusBudget
from drivers.config import SeekerConfig
from drivers.foreign import GuardedBus, watched_cob_ids
from drivers.frames import FunctionCode
from drivers.link import listen_alive
from drivers.nmt import NMT_COB_ID
from drivers.probe.report import Finding, FindingKind

#: how long the probe listens before it sends anything, by default [s] (bus.listen_first_ms)
LISTEN_FIRST_S = 0.3


def master_cob_ids(cfg: SeekerConfig) -> dict[int, str]:
    """COB-ID -> what it is, for every COB-ID only the seeker master may send on (the set the
    controller's own-frame guard watches, :func:`drivers.foreign.watched_cob_ids`)."""
    return watched_cob_ids(cfg)


def listen_for_producers(bus: GuardedBus, window_s: float = LISTEN_FIRST_S) -> dict[int, int]:
    """Foreign frames on each watched COB-ID after ``window_s`` in which nothing was sent
    (a canopen notifier reads ``bus`` meanwhile)."""
    listen_alive(bus, window_s)
    return dict.fromkeys(sorted(bus.guard.watched), 0) | bus.guard.foreign_counts()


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
        elif FunctionCode.SDO_RX.value < cob <= FunctionCode.SDO_RX.value + 0x7F:
            kind = FindingKind.FOREIGN_SDO_CLIENT
            text = f"another SDO client sends {what} (0x{cob:03X}) on this bus ({seen})"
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
