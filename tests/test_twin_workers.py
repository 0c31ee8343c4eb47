"""Twin trials in long-lived processes: nothing spawned, nothing leaking from one to the next.

- a twin trial starts no process (the simulator is stepped in the controller's thread);
- the caches a worker keeps (plans per configuration and policy, parsed EDS files, the
  configuration) give the same plan and the same result as a fresh start;
- a campaign's worker processes live as long as the campaign: a few processes run all its
  trials, none of them the campaign's own;
- a campaign writes to an fsspec URL (``memory://``, the trials in this process);
- the workers are forked from a single-threaded campaign process (they cost nothing to
  start) and spawned beside a thread, and forked workers give the results of one process,
  field for field.
"""

from __future__ import annotations

import contextlib
import csv
import multiprocessing
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from procs import children_of, pool_workers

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
    return pool_workers(pid)


ROOT = Path(__file__).resolve().parents[1]
#: summary.csv's fields measured on the wall clock (the rest is the simulation's)
WALL_FIELDS = {"compute_max_us", "compute_median_us", "compute_p99_us"}

_RULE = """
import threading
from tools.campaign.executors import start_method
alone = start_method()
stop = threading.Event()
t = threading.Thread(target=stop.wait)
t.start()
beside = start_method()
stop.set()
t.join()
print(alone, beside)
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.skipif(
    "fork" not in multiprocessing.get_all_start_methods(), reason="this OS has no fork"
)
def test_workers_fork_from_a_single_threaded_process_and_spawn_beside_a_thread() -> None:
    out = subprocess.run(
        [sys.executable, "-c", _RULE], capture_output=True, text=True, env=_env(), check=True
    )
    assert out.stdout.split() == ["fork", "spawn"]


def _summary(path: Path) -> dict[str, dict[str, str]]:
    with open(path / "summary.csv", newline="") as f:
        return {
            r["trial_id"]: {k: v for k, v in r.items() if k not in WALL_FIELDS}
            for r in csv.DictReader(f)
        }


@pytest.mark.slow
def test_forked_workers_give_the_results_of_one_process(tmp_path: Path) -> None:
    """``seeker campaign --workers 2`` (a single-threaded process: forked workers) and the
    same campaign in this process, one trial after the other: the same summary.csv."""
    cmd = [sys.executable, "-m", "tools.cli", "campaign", "--targets", "2", "--seed", "3"]
    cmd += ["--policies", "optimal,bang-bang", "--workers", "2", "--no-progress"]
    proc = subprocess.run(
        [*cmd, "--out", str(tmp_path / "two")],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=ROOT,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    plan = plan_campaign(("optimal", "bang-bang"), 2, 1, 3, False, CFG)
    out = run_campaign(plan, tmp_path / "one", cfg=CFG, workers=1, progress=False)
    assert out.ran == 4 and not out.failed
    one, two = _summary(tmp_path / "one"), _summary(tmp_path / "two")
    assert len(one) == 4 and one == two
