"""Twin trials in long-lived processes: nothing spawned, nothing leaking from one to the next.

- a twin trial starts no process (the simulator is stepped in the controller's thread);
- the caches a worker keeps (plans per configuration and policy, parsed EDS files, the
  configuration) give the same plan and the same result as a fresh start;
- a campaign's worker processes live as long as the campaign: a few processes run all its
  trials, none of them the campaign's own;
- a campaign writes to an fsspec URL (``memory://``, the trials in this process).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

import pytest
from procs import children_of

from control.coins import CoinOnPath
from control.loop import Pacing
from control.telemetry import CycleRecord, NullSink
from control.trial import forget_plans, plan_trial
from drivers.config import SeekerConfig
from drivers.robot import load_robot
from tools.campaign.run import run_campaign, run_real_trial
from tools.campaign.spec import TrialSpec, plan_campaign
from tools.trial.runner import TrialRequest, run_trial

CFG = SeekerConfig()
FIELDS = ("found", "detect_time_s", "total_time_s", "final_error_m", "cycles", "stop_reason")


class ChildWatch(NullSink):
    """Samples this process's children every 100 cycles of the trial."""

    def __init__(self) -> None:
        self.seen: set[int] = set()
        self.samples = 0

    def cycle(self, rec: CycleRecord) -> None:
        if (rec.ts_ns // 1_000_000) % 100 == 0:
            self.samples += 1
            self.seen |= set(children_of(os.getpid()))


def test_a_twin_trial_starts_no_process() -> None:
    before = set(children_of(os.getpid()))
    watch = ChildWatch()
    req = TrialRequest(policy="optimal", coin=CoinOnPath(0.25), pace=Pacing.LOCKSTEP, twin=True)
    r = run_trial(req, sink=watch)
    assert r.found
    assert watch.samples >= 5
    new = watch.seen - before
    assert not new, [_cmdline(p) for p in new]  # no child appeared while the trial ran


def test_a_reused_plan_equals_a_fresh_one() -> None:
    robot = load_robot(CFG)
    for policy in ("optimal", "bang-bang", "certainty-equivalence"):
        plan_trial(CFG, robot, policy, CoinOnPath(0.2))  # the cached part
        for coin in (0.0, 0.05, 0.31, CFG.path.search_length_m):
            a = plan_trial(CFG, robot, policy, CoinOnPath(coin))  # placed on the cached plan
            forget_plans()
            b = plan_trial(CFG, robot, policy, CoinOnPath(coin))  # planned afresh
            assert a.search is not b.search
            for f in (
                "policy",
                "coin_s_m",
                "coin_xy_m",
                "predicted_total_time_s",
                "predicted_detect_time_s",
                "runout_m",
                "start_q_rad",
                "envelope",
            ):
                assert getattr(a, f) == getattr(b, f), (policy, coin, f)
    from drivers.errors import TrialError

    with pytest.raises(TrialError, match="outside the search interval"):
        plan_trial(CFG, robot, "optimal", CoinOnPath(7.0))  # a bad coin is still refused


@pytest.mark.slow
def test_trials_in_one_process_do_not_leak_into_each_other() -> None:
    """The same trial before and after others in this process (caches warm) gives the same
    result, and a different coin a different one."""

    def fields(coin: float, policy: str = "bang-bang") -> dict[str, Any]:
        req = TrialRequest(
            policy=policy, coin=CoinOnPath(coin), pace=Pacing.LOCKSTEP, twin=True, seed=5
        )
        d = run_trial(req).to_json_dict()
        return {k: d[k] for k in FIELDS}

    first = fields(0.33)
    other = fields(0.08, "optimal")
    again = fields(0.33)
    assert first == again
    assert other != first


def pid_trial(spec: TrialSpec) -> dict[str, Any]:
    """run_real_trial, with the worker's process id in the result."""
    return {**run_real_trial(spec), "worker_pid": os.getpid()}


@pytest.mark.slow
def test_campaign_workers_keep_their_process(tmp_path: Path) -> None:
    plan = plan_campaign(("optimal", "bang-bang"), 3, 1, 4, True, CFG)
    out = run_campaign(plan, tmp_path, cfg=CFG, workers=2, run_fn=pid_trial, progress=False)
    assert out.ran == 6 and not out.failed
    import json

    pids = {
        json.loads(p.read_text())["worker_pid"]
        for p in tmp_path.glob("*/*.json")
        if p.name != "campaign.json"
    }
    assert 1 <= len(pids) <= 2 and os.getpid() not in pids
    assert set(children_of(os.getpid())) & pids == set()  # and they are gone afterwards


@pytest.mark.slow
def test_a_campaign_into_a_memory_url() -> None:
    fsspec = pytest.importorskip("fsspec", reason="fsspec is not installed")
    plan = plan_campaign(("optimal",), 2, 1, 6, True, CFG)
    url = "memory://seeker-test/campaign"
    out = run_campaign(plan, url, cfg=CFG, workers=1, progress=False)
    assert out.ran == 2 and not out.failed
    fs = fsspec.filesystem("memory")
    names = {p.rsplit("/", 1)[-1] for p in fs.find("/seeker-test/campaign")}
    assert {"campaign.json", "summary.csv", "summary.json"} <= names
    assert {"t000_r00.mcap", "t001_r00.mcap", "t000_r00.json", "t001_r00.json"} <= names
    from tools.recording.mcap_read import read_mcap

    local = Path(os.environ.get("TMPDIR", "/tmp")) / f"seeker-mem-{os.getpid()}.mcap"
    local.write_bytes(fs.cat_file("/seeker-test/campaign/optimal/t001_r00.mcap"))
    try:
        assert read_mcap(local).topic("/trial/summary")  # a whole recording, finalised
    finally:
        local.unlink()
    # resume: nothing to do
    again = run_campaign(plan, url, cfg=CFG, workers=1, progress=False)
    assert (again.ran, again.skipped) == (0, 2)
    fs.rm("/seeker-test", recursive=True)


def dying_trial(spec: TrialSpec) -> dict[str, Any]:
    """Kills its worker process, every time."""
    os._exit(3)


def test_workers_that_keep_dying_end_the_campaign_with_a_clear_error(tmp_path: Path) -> None:
    from tools.campaign.spec import CampaignError

    plan = plan_campaign(("optimal",), 6, 1, 1, True, CFG)
    with pytest.raises(CampaignError, match="keep dying"):
        run_campaign(plan, tmp_path, cfg=CFG, workers=2, run_fn=dying_trial, progress=False)
    assert not _workers_of(os.getpid())  # no worker left behind


def _cmdline(pid: int) -> str:
    with contextlib.suppress(OSError):
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    return f"{pid} (gone)"


def _workers_of(pid: int) -> list[int]:
    out = []
    for child in children_of(pid):
        with contextlib.suppress(OSError):
            if b"spawn_main" in Path(f"/proc/{child}/cmdline").read_bytes():
                out.append(child)
    return out
