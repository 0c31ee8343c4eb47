"""Processes as /proc shows them, for the tests that check nothing is left running (Linux).

A zombie (state Z: exited, not yet reaped) counts as gone everywhere.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Proc:
    pid: int
    state: str  #: R, S, D, Z, ... (the third field of /proc/PID/stat)
    ppid: int
    sid: int


def _stat(entry: Path) -> Proc | None:
    try:
        fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None  # gone meanwhile
    return Proc(int(entry.name), fields[0], int(fields[1]), int(fields[3]))


def live_processes() -> Iterator[Proc]:
    """Every process that has not exited (zombies excluded)."""
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (p := _stat(entry)) is not None and p.state != "Z":
            yield p


def children_of(pid: int) -> list[int]:
    """Live child processes of ``pid``."""
    return [p.pid for p in live_processes() if p.ppid == pid]


def session_members(sid: int) -> list[int]:
    """Live processes of session ``sid``."""
    return [p.pid for p in live_processes() if p.sid == sid]


def alive(pid: int) -> bool:
    """The process exists and is not a zombie."""
    p = _stat(Path(f"/proc/{pid}"))
    return p is not None and p.state != "Z"


def argv_of(pid: int) -> list[str]:
    """The command line of ``pid`` ([] when it is gone)."""
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode().split("\0")
    except OSError:
        return []


def pool_workers(pid: int) -> list[int]:
    """The worker processes of the campaign process ``pid``: its live children other than
    multiprocessing's resource tracker (forked workers carry the campaign's command line,
    spawned ones ``spawn_main``)."""
    return [c for c in children_of(pid) if "resource_tracker" not in " ".join(argv_of(c))]
