"""How a campaign's trials run: in this process, in worker processes, or on a Dask cluster.

Every executor yields one :class:`TrialDone` per trial, as trials finish:

- :func:`iter_inline` (``--workers 1``): the trials one after the other in this process (no
  process is started; Ctrl-C/SIGTERM stop the running trial in a controlled way, as in
  ``seeker trial``).
- :func:`iter_pool` (``--workers N``): N worker processes that live as long as the campaign,
  so imports, the URDF and Pinocchio model, parsed EDS files and plans are reused from one
  trial to the next (each trial runs on an in-process twin by default: no process per
  trial). Workers cost nothing to start where the OS allows it (:func:`start_method`): they
  are forked from the campaign process, which has imported everything a trial needs, when
  it runs a single thread (a fork copies only the forking thread: a lock another thread
  held would stay locked in the child); otherwise they are spawned, a fresh interpreter
  each that imports pinocchio, canopen, ruckig and the stack again (1.2 s idle here, 2-3 s
  beside a busy core: longer than three twin trials). Workers ignore SIGINT (the terminal
  sends it to the whole process group: the campaign decides), die with the campaign (Linux
  ``PR_SET_PDEATHSIG``, so not even a SIGKILL of the campaign leaves one behind) and are
  killed when the campaign is interrupted. A worker that dies mid-trial breaks the pool:
  the trials it and the others were running are retried once in a fresh pool (reported as
  retried), and a trial that breaks it again is reported failed, so the campaign never
  hangs.
- :func:`iter_dask` (``--executor dask://HOST:PORT``): the trials as tasks of an existing
  Dask cluster, in the workers' threads. Dask reschedules the task of a worker that died;
  one that keeps killing workers comes back as ``KilledWorker`` and is reported failed.

The worker side is :func:`execute`: it never raises (the error text comes back instead) and
hands ``run_fn`` a local path to record to (tools.campaign.store.local_file_for), so that
only the trial's result row travels back to the client.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import ctypes.util
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from multiprocessing import get_all_start_methods, get_context
from typing import Any

from tools.campaign import store as campaign_store
from tools.campaign.spec import CampaignError, RunFn, TrialSpec

#: (spec, result or None, error text) as it comes back from a worker
Raw = tuple[TrialSpec, dict[str, Any] | None, str]


@dataclass(frozen=True)
class TrialDone:
    """One trial's end: its result (None when it failed, ``error`` then says why)."""

    spec: TrialSpec
    result: dict[str, Any] | None
    error: str = ""
    #: it ran again after a worker process died under it
    retried: bool = False


def execute(run_fn: RunFn, spec: TrialSpec) -> Raw:
    """Worker side: run one trial, recording where ``spec.out_path`` says; never raises."""
    try:
        with campaign_store.local_file_for(spec.out_path) as local:
            return spec, run_fn(replace(spec, out_path=local)), ""
    except Exception as exc:
        return spec, None, f"{type(exc).__name__}: {exc}"


def iter_inline(run_fn: RunFn, specs: list[TrialSpec]) -> Iterator[TrialDone]:
    for s in specs:
        spec, result, error = execute(run_fn, s)
        yield TrialDone(spec, result, error)


# --------------------------------------------------------------------------- worker processes

_PR_SET_PDEATHSIG = 1


def start_method() -> str:
    """How the pool's workers start: ``fork`` where the OS has it and this process runs a
    single thread (the child is a copy of the campaign process, its imports done), ``spawn``
    otherwise (a thread of the parent, e.g. a progress bar's monitor or a test runner's, may
    hold a lock at the fork that the child would then wait on forever)."""
    if "fork" in get_all_start_methods() and threading.active_count() == 1:
        return "fork"
    return "spawn"


def _worker_init(parent_pid: int) -> None:
    """A pool worker: ignore SIGINT (the campaign decides when it stops), take SIGTERM's
    default action (a forked worker inherits the campaign's handlers and wakeup fd) and die
    with the campaign, even when it is SIGKILLed (Linux prctl PR_SET_PDEATHSIG; a campaign
    that died before the prctl is caught by the parent pid check)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    with contextlib.suppress(ValueError, OSError):
        signal.set_wakeup_fd(-1)
    name = ctypes.util.find_library("c")
    if name:
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(name).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent_pid:
        os._exit(1)


def _kill_workers(pool: ProcessPoolExecutor) -> None:
    """SIGKILL every worker of the pool (its running trials are abandoned: not finished, so
    a re-run redoes them)."""
    procs = getattr(pool, "_processes", None) or {}
    for p in list(procs.values()):
        with contextlib.suppress(Exception):
            p.kill()
    for p in list(procs.values()):
        with contextlib.suppress(Exception):
            p.join(5.0)


def iter_pool(
    run_fn: RunFn, specs: list[TrialSpec], workers: int, method: str | None = None
) -> Iterator[TrialDone]:
    """The trials on ``workers`` long-lived worker processes (see the module docstring).

    The first pool's workers start here, at the call, before the caller starts a thread of
    its own (a progress bar); ``method``: multiprocessing's start method (default
    :func:`start_method`, asked again for the pool that replaces a broken one)."""
    first = _Pool(workers, method or start_method())
    return _PoolTrials(_iter_pools(run_fn, collections.deque(specs), workers, method, first), first)


class _Pool:
    """A ProcessPoolExecutor whose workers are started at once (a first submit starts them
    all where children must not be started dynamically, i.e. with fork)."""

    def __init__(self, workers: int, method: str) -> None:
        self.method = method
        self.executor = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=get_context(method),
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        #: _run_pool has taken it over (and stops it)
        self.taken = False
        if method == "fork":
            self.executor.submit(os.getpid)  # forks every worker now, from this thread

    def take(self) -> ProcessPoolExecutor:
        self.taken = True
        return self.executor

    def stop_unused(self) -> None:
        if not self.taken:
            self.taken = True
            _kill_workers(self.executor)
            self.executor.shutdown(wait=True, cancel_futures=True)


class _PoolTrials(Iterator[TrialDone]):
    """iter_pool's iterator: its ``close()`` also stops the first pool when no trial was
    asked for (closing a generator that never started runs none of its code)."""

    def __init__(self, gen: Iterator[TrialDone], first: _Pool) -> None:
        self._gen = gen
        self._first = first

    def __next__(self) -> TrialDone:
        return next(self._gen)

    def close(self) -> None:
        close = getattr(self._gen, "close", None)
        if close is not None:
            close()
        self._first.stop_unused()


def _iter_pools(
    run_fn: RunFn,
    queue: collections.deque[TrialSpec],
    workers: int,
    method: str | None,
    first: _Pool,
) -> Iterator[TrialDone]:
    attempts: dict[str, int] = {}
    barren = 0  # pools in a row that broke before a single trial came back from a worker
    pool: _Pool | None = first
    while queue:
        came_back = 0
        executor = (pool or _Pool(workers, method or start_method())).take()
        pool = None
        for done in _run_pool(run_fn, queue, workers, attempts, executor):
            came_back += done.result is not None or not done.retried
            yield done
        barren = 0 if came_back else barren + 1
        if barren >= 3 and queue:
            raise CampaignError(
                "the worker processes keep dying before they finish a trial (out of "
                "memory? a broken installation?); finished trials are kept, try --workers 1"
            )
    first.stop_unused()  # an empty queue: never taken


def _run_pool(
    run_fn: RunFn,
    queue: collections.deque[TrialSpec],
    workers: int,
    attempts: dict[str, int],
    pool: ProcessPoolExecutor,
) -> Iterator[TrialDone]:
    """One pool until the queue is empty or the pool broke (then the trials in flight are
    queued again, or reported failed on their second breakage)."""
    inflight: dict[Future[Raw], TrialSpec] = {}
    clean = False
    try:
        broken = False
        while (queue or inflight) and not broken:
            while queue and len(inflight) < workers:  # in flight = running: known on a crash
                s = queue.popleft()
                try:
                    fut = pool.submit(execute, run_fn, s)
                except BrokenProcessPool:  # a worker died since the last wait: s never ran
                    queue.appendleft(s)
                    broken = True
                    break
                inflight[fut] = s
            if broken:
                break
            done, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in done:
                s = inflight.pop(fut)
                try:
                    spec, result, error = fut.result()
                except BrokenProcessPool:
                    broken = True
                    yield from _requeue(s, queue, attempts)
                    continue
                yield TrialDone(spec, result, error, retried=attempts.get(s.trial_id, 0) > 0)
        if broken:
            _kill_workers(pool)
            for s in inflight.values():
                yield from _requeue(s, queue, attempts)
            inflight.clear()
        clean = True
    finally:
        if not clean:  # interrupted (Ctrl-C, SIGTERM, the consumer stopped): stop at once
            _kill_workers(pool)
        pool.shutdown(wait=True, cancel_futures=True)


def _requeue(
    s: TrialSpec, queue: collections.deque[TrialSpec], attempts: dict[str, int]
) -> Iterator[TrialDone]:
    n = attempts.get(s.trial_id, 0) + 1
    attempts[s.trial_id] = n
    if n >= 2:
        yield TrialDone(s, None, "its worker process died twice while running it", retried=True)
    else:
        queue.appendleft(s)


# --------------------------------------------------------------------------- dask


#: how long a refused connection to the scheduler's port is tried again [s] (a scheduler
#: started just before the campaign may not listen yet); a port that does not answer at all
#: is left to the client's own timeout
DASK_REFUSED_GRACE_S = 2.0


def _refused(address: str, grace_s: float = DASK_REFUSED_GRACE_S) -> OSError | None:
    """The ConnectionRefusedError of ``address`` (tcp://HOST:PORT) when its host refused every
    connection for ``grace_s``: nothing listens there. None once one connects, or when the
    host does not answer (the client decides then)."""
    host, _, port = address.removeprefix("tcp://").rpartition(":")
    end = time.monotonic() + grace_s
    while True:
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=1.0).close()
            return None
        except ConnectionRefusedError as exc:
            if time.monotonic() >= end:
                return exc
            time.sleep(0.1)
        except (OSError, ValueError):
            return None


def dask_client(address: str) -> Any:
    """A ``distributed.Client`` of the Dask scheduler at ``address`` (tcp://HOST:PORT);
    CampaignError with the fix when the package is missing or nobody answers (at once when
    the port refuses connections: nothing listens there)."""
    try:
        from distributed import Client
    except ImportError:
        raise CampaignError(
            "the dask executor needs the 'distributed' package: pip install 'seeker[dask]'"
        ) from None
    refused = _refused(address)
    if refused is not None:
        raise CampaignError(
            f"cannot reach the Dask scheduler at {address} (nothing listens there: "
            f"{refused.strerror or refused}); "
            "start one with `dask scheduler` or use --executor local"
        )
    try:
        return Client(address, timeout=10)
    except OSError as exc:
        raise CampaignError(
            f"cannot reach the Dask scheduler at {address} ({exc}); "
            "start one with `dask scheduler` or use --executor local"
        ) from None


def iter_dask(run_fn: RunFn, specs: list[TrialSpec], client: Any) -> Iterator[TrialDone]:
    """The trials as tasks of the Dask cluster of ``client`` (:func:`dask_client`), which is
    closed when the iteration ends."""
    from distributed import as_completed as dask_completed

    run = uuid.uuid4().hex[:8]
    try:
        futures = {
            client.submit(execute, run_fn, s, pure=False, key=f"seeker-{run}-{s.trial_id}"): s
            for s in specs
        }
        try:
            for fut in dask_completed(list(futures)):
                s = futures[fut]
                retried = _worker_deaths(client, fut.key) > 0
                try:
                    spec, result, error = fut.result()
                except Exception as exc:  # KilledWorker, CancelledError, a lost scheduler
                    yield TrialDone(s, None, f"{type(exc).__name__}: {exc}", retried)
                    continue
                yield TrialDone(spec, result, error, retried)
        except BaseException:
            client.cancel(list(futures))
            raise
    finally:
        client.close()


def _worker_deaths(client: Any, key: str) -> int:
    """Workers that died under the task (Dask then ran it again elsewhere); 0 when the
    scheduler cannot say. The probe is a closure, so cloudpickle sends it by value: the
    scheduler needs no seeker code."""

    def suspicious(dask_scheduler: Any = None) -> int:
        ts = dask_scheduler.tasks.get(key) if dask_scheduler is not None else None
        return int(ts.suspicious) if ts is not None else 0

    try:
        return int(client.run_on_scheduler(suspicious))
    except Exception:
        return 0
