"""Campaigns: many trials of several policies, in parallel, summarised against the model.

A campaign places N coins over the search interval [0, L] (uniform random with a seed, or a
midpoint grid), runs every policy K times at each coin (the same coins for every policy, so
the policies are compared pairwise), each trial on its own simulator (an in-process twin
by default, ``wire=True`` for a ``seeker sim`` subprocess over socketcand), and writes::

    DIR/campaign.json              what was asked (policies, targets, repeats, seed, config file)
    DIR/<policy>/tNNN_rKK.mcap     one recording per trial
    DIR/<policy>/tNNN_rKK.json     the trial's result (``TrialResult.to_json_dict()``)
    DIR/summary.csv                one row per finished trial
    DIR/summary.json               per policy: mean ± standard error of the total time, the
                                   model's expected time, ratios to optimal (see summarise)

DIR is a local directory or an fsspec URL (``file://``, ``s3://``, ``memory://`` ...:
tools.campaign.store); each worker writes its trial's MCAP there itself and only the result
row travels back. A trial is finished when its result JSON exists; re-running the same
command skips finished trials (resume after an interruption). Trials run in this process
(one worker), in long-lived local worker processes, or on an existing Dask cluster
(``executor="dask://HOST:PORT"``, needs the ``distributed`` extra): tools.campaign.executors.

The function that runs one trial is injectable (``run_fn``); the default,
:func:`run_real_trial`, calls ``tools.trial.runner.run_trial``.
"""

from __future__ import annotations

import contextlib
import functools
import json
import os
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tqdm import tqdm

from control.loop import Pacing
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.validation import load_config
from tools.campaign import store
from tools.campaign.executors import TrialDone, dask_client, iter_dask, iter_inline, iter_pool
from tools.campaign.spec import (
    CampaignError,
    CampaignPlan,
    RunFn,
    TrialSpec,
    is_finished,
    load_results,
)
from tools.campaign.summary import write_summaries
from tools.foxglove.live import LiveServer
from tools.recording.recorder import Publisher
from tools.trial.runner import TrialRequest, run_trial

#: the stop_reason of a trial stopped by Ctrl-C/SIGTERM (control.safety.StopReason.INTERRUPTED)
INTERRUPTED = "interrupted"


@functools.lru_cache(maxsize=16)
def _config(path: str | None, mtime_ns: int, path_kind: str) -> SeekerConfig:
    """The configuration of a campaign's trials, read once per worker (and file version).

    Campaign trials are lockstep and do not lock memory (``control.lock_memory`` off):
    lockstep has no deadline to protect, and mlockall of a long-lived worker process takes
    0.1-0.6 s per trial on this machine, longer than some drives' communication-loss
    timeout in a worker that runs two trials in threads (Dask)."""
    cfg = load_config(path)
    if path_kind:
        cfg = replace(cfg, path=replace(cfg.path, kind=path_kind))
    return replace(cfg, control=replace(cfg.control, lock_memory=False))


def _config_of(spec: TrialSpec) -> SeekerConfig:
    mtime = os.stat(spec.config_path).st_mtime_ns if spec.config_path else 0
    return _config(spec.config_path, mtime, spec.path_kind)


def run_real_trial(spec: TrialSpec, live: Publisher | None = None) -> dict[str, Any]:
    """Run one lockstep trial (on the twin, or over the wire with ``spec.wire``; shown on the
    live view ``live`` when given) and return its JSON result."""
    cfg = _config_of(spec)
    req = TrialRequest(
        policy=spec.policy,
        coin=spec.coin,
        pace=Pacing.LOCKSTEP,
        config=cfg,
        bus=None,
        out_path=spec.out_path,
        dry_run=False,
        seed=spec.seed,
        twin=not spec.wire,
    )
    return dict(run_trial(req, config_path=spec.config_path, live=live).to_json_dict())


#: the live view of this worker process (``seeker campaign --live``) by address: started by
#: its first trial, kept for the next ones
_WORKER_LIVE: dict[str, LiveServer] = {}


def run_live_trial(address: str, spec: TrialSpec) -> dict[str, Any]:
    """A campaign's run_fn with the live view: the worker process serves address (from its
    first trial on) and hands it to each trial it runs, as a new session."""
    live = _WORKER_LIVE.get(address)
    if live is None:
        live = _WORKER_LIVE[address] = LiveServer(address)
    live.new_session()
    return run_real_trial(spec, live)


def _check_existing_plan(out_dir: str, plan: CampaignPlan) -> None:
    """Refuse to resume into DIR when it holds a different campaign."""
    f = store.join(out_dir, "campaign.json")
    try:
        old = json.loads(store.read_text(f))
    except FileNotFoundError:
        return
    except (OSError, ValueError) as exc:
        raise CampaignError(
            f"{f} is unreadable ({exc}); remove it or choose another --out"
        ) from None
    new = plan.to_json()
    keys = ("targets_m", "repeats", "seed", "grid", "config_path", "coins_xy_m", "path_kind")
    absent = {"coins_xy_m": [], "path_kind": ""}  # campaign.json written before issue 7
    diff = [k for k in keys if old.get(k, absent.get(k)) != new[k]]
    if diff:
        raise CampaignError(
            f"{out_dir} holds a different campaign (differs in {', '.join(diff)}); "
            "repeat the original options to resume, or choose another --out"
        )


# --------------------------------------------------------------------------- execution


def parse_executor(text: str) -> tuple[str, str]:
    """("local", "") or ("dask", "tcp://HOST:PORT")."""
    if text == "local":
        return "local", ""
    if text.startswith("dask://"):
        rest = text[len("dask://") :]
        host, _, port = rest.rpartition(":")
        if host and port.isdigit():
            return "dask", f"tcp://{rest}"
    raise ConfigError("--executor", text, "local or dask://HOST:PORT (an existing Dask scheduler)")


def default_workers() -> int:
    """The CPUs this process may run on (``--workers``' default)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@dataclass
class CampaignOutcome:
    """What run_campaign did."""

    planned: int
    skipped: int
    ran: int
    failed: list[tuple[str, str]] = field(default_factory=list)
    #: trials stopped by Ctrl-C/SIGTERM: not recorded as finished, so a re-run redoes them
    interrupted: list[str] = field(default_factory=list)
    #: trials that ran again after a worker process died under them
    retried: list[str] = field(default_factory=list)
    #: Ctrl-C/SIGTERM stopped the campaign before every trial ran (resume by re-running)
    stopped: bool = False
    summary: dict[str, Any] = field(default_factory=dict)


def run_campaign(
    plan: CampaignPlan,
    out_dir: str | Path,
    *,
    cfg: SeekerConfig | None = None,
    workers: int | None = None,
    executor: str = "local",
    run_fn: RunFn = run_real_trial,
    progress: bool = True,
    wire: bool = False,
) -> CampaignOutcome:
    """Run every unfinished trial of plan, then (re)write summary.csv and summary.json.

    out_dir: a directory or an fsspec URL. workers: trials at once with the local executor
    (default: the CPU count; 1 runs them in this process). wire: each trial over the wire (a
    ``seeker sim`` subprocess) instead of the in-process twin. Ctrl-C or SIGTERM (as
    KeyboardInterrupt, see tools.cli.campaign) stop the campaign: the finished trials are
    kept and summarised, ``outcome.stopped`` is set, and a re-run resumes."""
    workers = default_workers() if workers is None else workers
    if workers < 1:
        raise ConfigError("--workers", workers, "at least 1 worker process")
    kind, address = parse_executor(executor)
    cfg = cfg if cfg is not None else load_config(plan.config_path)
    _check_existing_plan(str(out_dir), plan)
    # the scheduler is reached before anything is written: a refused campaign writes nothing
    client = dask_client(address) if kind == "dask" else None
    try:
        out = _prepare_dir(out_dir, plan)
    except BaseException:
        if client is not None:
            client.close()
        raise
    specs = plan.specs(out)
    if wire:
        specs = [replace(s, wire=True) for s in specs]
    todo = [s for s in specs if not is_finished(s)]
    outcome = CampaignOutcome(planned=len(specs), skipped=len(specs) - len(todo), ran=0)
    if client is not None and not todo:
        client.close()
    if todo:
        if client is not None:
            it = iter_dask(run_fn, todo, client)
        elif workers == 1:
            it = iter_inline(run_fn, todo)
        else:
            it = iter_pool(run_fn, todo, min(workers, len(todo)))
        try:
            _consume(it, outcome, len(specs), progress)
        except KeyboardInterrupt:
            outcome.stopped = True
    with _signals_deferred():  # a second Ctrl-C must not cut the summaries short
        outcome.summary = write_summaries(out, plan, cfg)
    _off_target_failed(out, plan, outcome)
    return outcome


#: a trial that came to rest off the coin: kept (it is finished) but counted failed
OFF_TARGET = "completed_off_target"


def _off_target_failed(out: str, plan: CampaignPlan, outcome: CampaignOutcome) -> None:
    """Every finished trial that ended off the coin (this run's and a resumed run's) is a
    failure of the campaign, as of the trial (exit 1), with its final error."""
    listed = {tid for tid, _ in outcome.failed}
    for spec, res in load_results(out, plan):
        if res.get("stop_reason") == OFF_TARGET and spec.trial_id not in listed:
            err = res.get("final_error_m")
            mm = f"{err * 1000:.2f} mm" if isinstance(err, int | float) else "an unknown distance"
            outcome.failed.append((spec.trial_id, f"completed off target, {mm} from the coin"))


def _prepare_dir(out_dir: str | Path, plan: CampaignPlan) -> str:
    """Refuse another campaign's DIR (a path or URL), create it, write campaign.json."""
    out = str(out_dir)
    _check_existing_plan(out, plan)
    try:
        store.makedirs(out)
        for p in plan.policies:
            store.makedirs(store.join(out, p))
    except (OSError, ValueError, ImportError) as exc:  # ImportError: s3fs etc. missing
        reason = getattr(exc, "strerror", None) or str(exc)
        raise ConfigError(
            "--out", out, f"a directory or fsspec URL we can create ({reason})"
        ) from None
    store.write_json(store.join(out, "campaign.json"), plan.to_json())
    return out


class _Bar(tqdm):
    """The campaign's progress bar, without tqdm's monitor thread (it refreshes bars that
    wait long between updates; this one is updated per trial): a thread in the campaign
    process makes its worker processes spawn instead of fork (executors.start_method)."""

    monitor_interval = 0


def _consume(it: Iterator[TrialDone], outcome: CampaignOutcome, total: int, progress: bool) -> None:
    """Record each finished trial (its result JSON) as it comes in."""
    bar = _Bar(
        total=total, initial=outcome.skipped, desc="campaign", unit="trial", disable=not progress
    )
    try:
        for done in it:
            bar.update(1)
            tid = done.spec.trial_id
            if done.retried:
                outcome.retried.append(tid)
                bar.write(f"trial {tid}: its worker process died; retried")
            if done.result is None:
                outcome.failed.append((tid, done.error))
                bar.write(f"trial {tid} failed: {done.error}")
                continue
            if done.result.get("stop_reason") == INTERRUPTED:
                outcome.interrupted.append(tid)  # not finished: redo on resume
                outcome.stopped = True  # Ctrl-C stopped a trial of this process: stop
                break
            if done.result.get("recording_error"):  # a full disk: failed, redone on resume
                error = f"recording failed: {done.result['recording_error']}"
                outcome.failed.append((tid, error))
                bar.write(f"trial {tid} failed: {error}")
                continue
            store.write_json(done.spec.result_path, done.result)
            outcome.ran += 1
    finally:
        close = getattr(it, "close", None)
        if close is not None:
            close()  # the executor stops its workers now
        bar.close()


@contextlib.contextmanager
def _signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM ignored meanwhile (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
