"""Suite-wide: the run's plan cache (at the end), and a guard: a test leaves the process's
signal state (and scheduling policy) as it found it.

A test that runs a command in-process (a campaign, a trial, ``seeker sim``) goes through the
commands' signal handling; one that left SIGINT ignored, a signal blocked or a wakeup fd set
would make every later test of the same worker wrong in a way that shows up elsewhere (the
children it starts inherit an ignored SIGINT or a blocked mask: Ctrl-C no longer stops them).
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator

import pytest

# A suite started in the background by a shell without job control (`make test &` in a
# script) inherits SIGINT ignored, and so would every process it starts: the tests of Ctrl-C
# (a trial, `seeker dump`, python-can's logger) would wait for a stop that never comes.
# A terminal's Ctrl-C is what they model: take SIGINT as Python does when it is not ignored
# (the children's exec resets a handled signal to its default, an ignored one stays ignored).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _signal_state() -> tuple[object, ...]:
    mask = frozenset(int(s) for s in signal.pthread_sigmask(signal.SIG_BLOCK, []))
    sched = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    return signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM), mask, sched


@pytest.fixture(autouse=True)
def _signals_restored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = _signal_state()
    wakeup = signal.set_wakeup_fd(-1)
    signal.set_wakeup_fd(wakeup)
    yield
    after = _signal_state()
    left = signal.set_wakeup_fd(wakeup)
    assert after == before, f"the test changed the signal state: {before} -> {after}"
    assert left == wakeup, f"the test left the signal wakeup fd {left} (was {wakeup})"


# --------------------------------------------------------------------------- plan cache

#: the plan files of this run (control.plan_store): one directory for the whole suite, its
#: workers and every process they start, made empty at the start and removed at the end,
#: so that a run plans each configuration once and never reads a plan of another run
_PLAN_CACHE: str | None = None


def pytest_configure(config: pytest.Config) -> None:
    global _PLAN_CACHE
    if hasattr(config, "workerinput"):  # an xdist worker: the controller's directory
        return
    import tempfile

    from control.plan_store import CACHE_ENV

    _PLAN_CACHE = tempfile.mkdtemp(prefix="seeker-test-plans-")
    os.environ[CACHE_ENV] = _PLAN_CACHE


def pytest_unconfigure(config: pytest.Config) -> None:
    if _PLAN_CACHE is not None:
        import shutil

        shutil.rmtree(_PLAN_CACHE, ignore_errors=True)
