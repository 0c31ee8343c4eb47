"""tools.campaign.run / seeker campaign: planning, parallel execution, resume, summaries.

The tests inject :func:`fake_trial` (the model plus seeded noise, with a small MCAP file
written by the real recorder) so they run in seconds; tests/test_log_campaign_real.py runs
real trials on the embedded simulator.
"""

from __future__ import annotations

import csv
import json
import math
import random
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from control.plans import line_plan
from control.telemetry import CycleRecord, LogLevel
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from planner.policies import plan
from tools.campaign.run import parse_executor, run_campaign
from tools.campaign.spec import (
    CampaignError,
    TrialSpec,
    load_plan,
    make_targets,
    parse_policies,
    plan_campaign,
)
from tools.campaign.summary import model_for
from tools.cli import main as cli_main
from tools.recording.recorder import open_recorder

CFG = SeekerConfig()
NOISE_S = 0.01
POLICIES = ("optimal", "bang-bang", "certainty-equivalence")


def fake_trial(spec: TrialSpec) -> dict[str, Any]:
    """The model's total time plus N(0, NOISE_S) noise; records the reference as MCAP."""
    L, A = CFG.path.search_length_m, CFG.path.accel_mps2
    _, radius = model_for(CFG)
    prof = plan(spec.policy, L, A)
    model_s = float(line_plan(CFG, spec.policy).predicted_total_times_s(spec.coin_s_m)[0])
    rng = random.Random(spec.seed * 7 + len(spec.policy))
    measured = model_s + rng.gauss(0.0, NOISE_S)
    detect_s = prof.time_at_position(max(spec.coin_s_m - radius, 0.0))
    (x0, y0), (x1, y1) = CFG.path.start_m, CFG.path.end_m
    length = math.hypot(x1 - x0, y1 - y0)
    ux, uy = (x1 - x0) / length, (y1 - y0) / length
    meta = {
        "policy": spec.policy,
        "coin_s_m": spec.coin_s_m,
        "coin_xy_m": [x0 + ux * spec.coin_s_m, y0 + uy * spec.coin_s_m],
        "path_points_m": [[x0, y0], [x1, y1]],
        "sensing_radius_m": radius,
    }
    period_ns = CFG.control.period_ns
    with open_recorder(spec.out_path, CFG, meta) as rec:
        rec.event(0, LogLevel.INFO, "fake trial")
        n = int(measured / (period_ns * 1e-9))
        for k in range(0, n, 5):
            t = k * period_ns * 1e-9
            s, v, _ = prof.state_at(min(t, detect_s))
            if t > detect_s:  # a crude return: decelerate linearly to zero at the end
                frac = (t - detect_s) / max(measured - detect_s, 1e-9)
                v = v * (1.0 - frac)
            x = (x0 + ux * s, y0 + uy * s)
            vv = (ux * v, uy * v)
            phase = "search" if t <= detect_s else "return"
            rec.cycle(CycleRecord(k * period_ns, *(0.0,) * 8, *x, *x, *vv, *vv, s, phase))
        rec.sensor_edge(
            int(detect_s * 1e9), True, int(detect_s * 1e6), max(spec.coin_s_m - radius, 0.0)
        )
        result = {
            "policy": spec.policy,
            "coin_s_m": spec.coin_s_m,
            "found": True,
            "detect_time_s": detect_s,
            "total_time_s": measured,
            "predicted_total_time_s": model_s,
            "final_error_m": 0.0001,
            "max_tracking_error_m": 0.001,
            "stop_reason": "COMPLETED",
            "cycles": n,
        }
        rec.summary(n * period_ns, result)
        result["recording_error"] = rec.close().error
    return result


def failing_trial(spec: TrialSpec) -> dict[str, Any]:
    """fake_trial, except that target 1 raises (a trial refused or crashed)."""
    if spec.target_index == 1:
        raise ConfigError("coin", spec.coin_s_m, "a refused trial (test)")
    return fake_trial(spec)


def interrupted_trial(spec: TrialSpec) -> dict[str, Any]:
    """fake_trial, except that target 0 ends as a trial stopped by Ctrl-C."""
    result = fake_trial(spec)
    if spec.target_index == 0:
        result.update(found=False, stop_reason="interrupted")
    return result


def _plan(n: int = 10, repeats: int = 1, seed: int = 3, grid: bool = False) -> Any:
    return plan_campaign(POLICIES, n, repeats, seed, grid, CFG)


# --------------------------------------------------------------------------- planning


def test_targets_are_in_the_interval_seeded_and_grid_is_midpoints() -> None:
    L = CFG.path.search_length_m
    a = make_targets(50, L, 5, grid=False)
    assert a == make_targets(50, L, 5, grid=False) != make_targets(50, L, 6, grid=False)
    assert all(0.0 <= z <= L for z in a)
    g = make_targets(4, L, 0, grid=True)
    assert g == pytest.approx([L / 8, 3 * L / 8, 5 * L / 8, 7 * L / 8])


def test_every_policy_gets_the_same_coins() -> None:
    specs = _plan(4, repeats=2).specs(Path("/x"))
    assert len(specs) == 4 * 2 * 3
    by_key: dict[tuple[int, int], set[float]] = {}
    for s in specs:
        by_key.setdefault((s.target_index, s.repeat), set()).add(s.coin_s_m)
    assert all(len(v) == 1 for v in by_key.values())
    assert len({s.out_path for s in specs}) == len(specs)


def test_bad_options_name_the_value_and_the_fix() -> None:
    with pytest.raises(ConfigError, match="--policies"):
        parse_policies("optimal,zigzag")
    with pytest.raises(ConfigError, match="each policy once"):
        parse_policies("optimal,optimal")
    with pytest.raises(ConfigError, match="dask://HOST:PORT"):
        parse_executor("ray://x")
    assert parse_executor("dask://10.0.0.1:8786") == ("dask", "tcp://10.0.0.1:8786")
    with pytest.raises(ConfigError, match="--targets"):
        make_targets(0, 0.5, 0, False)


# --------------------------------------------------------------------------- running


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("campaign")
    outcome = run_campaign(_plan(), out, cfg=CFG, workers=2, run_fn=fake_trial, progress=False)
    assert outcome.ran == 30 and not outcome.failed
    return out


def test_campaign_writes_mcaps_results_csv_and_json(campaign_dir: Path) -> None:
    for p in POLICIES:
        assert len(list((campaign_dir / p).glob("*.mcap"))) == 10
        assert len(list((campaign_dir / p).glob("*.json"))) == 10
    with open(campaign_dir / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 30
    assert {r["policy"] for r in rows} == set(POLICIES)
    for r in rows:
        assert (campaign_dir / r["mcap"]).is_file()
        assert float(r["total_time_s"]) > 0
    summary = json.loads((campaign_dir / "summary.json").read_text())
    assert set(summary["policies"]) == set(POLICIES)
    assert load_plan(campaign_dir).policies == POLICIES


def test_summary_statistics_match_a_direct_computation(campaign_dir: Path) -> None:
    with open(campaign_dir / "summary.csv") as f:
        rows = list(csv.DictReader(f))
    summary = json.loads((campaign_dir / "summary.json").read_text())["policies"]
    for p in POLICIES:
        xs = [float(r["total_time_s"]) for r in rows if r["policy"] == p]
        m = sum(xs) / len(xs)
        sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
        assert summary[p]["mean_total_time_s"] == pytest.approx(m)
        assert summary[p]["sem_total_time_s"] == pytest.approx(sd / math.sqrt(len(xs)))
    opt = summary["optimal"]["mean_total_time_s"]
    assert summary["bang-bang"]["ratio_to_optimal"] == pytest.approx(
        summary["bang-bang"]["mean_total_time_s"] / opt
    )


def test_ratios_agree_with_the_model_within_the_reported_standard_errors(
    campaign_dir: Path,
) -> None:
    summary = json.loads((campaign_dir / "summary.json").read_text())["policies"]
    for p in ("bang-bang", "certainty-equivalence"):
        e = summary[p]
        assert e["ratio_sem"] > 0
        assert abs(e["ratio_to_optimal"] - e["model_ratio_to_optimal"]) <= 3 * e["ratio_sem"] + 1e-3
        # at the same coins the model and the (noisy) fake agree to a few noise SEs
        assert abs(
            e["mean_total_time_s"] - e["model_mean_at_targets_s"]
        ) <= 4 * NOISE_S / math.sqrt(10)
        assert (
            abs(e["mean_total_time_s"] - e["model_expected_time_s"])
            <= 3 * e["sem_total_time_s"] + 1e-3
        )
    # the paper's ideal-return numbers are reported next to ours
    assert summary["bang-bang"]["ideal_ratio_to_optimal"] == pytest.approx(1.146447, abs=1e-5)
    assert summary["certainty-equivalence"]["ideal_ratio_to_optimal"] == pytest.approx(
        math.sqrt(2), abs=1e-5
    )


def test_resume_runs_only_unfinished_trials(tmp_path: Path) -> None:
    p = _plan(4)
    first = run_campaign(p, tmp_path, cfg=CFG, workers=1, run_fn=fake_trial, progress=False)
    assert (first.ran, first.skipped) == (12, 0)
    for spec in p.specs(tmp_path)[:2]:
        Path(spec.result_path).unlink()
    again = run_campaign(p, tmp_path, cfg=CFG, workers=1, run_fn=fake_trial, progress=False)
    assert (again.ran, again.skipped) == (2, 10)
    with pytest.raises(CampaignError, match="different campaign"):
        run_campaign(replace(p, seed=99), tmp_path, cfg=CFG, run_fn=fake_trial, progress=False)


def test_a_failing_trial_is_reported_and_retried_on_resume(tmp_path: Path) -> None:
    p = _plan(3)
    out = run_campaign(p, tmp_path, cfg=CFG, workers=2, run_fn=failing_trial, progress=False)
    assert len(out.failed) == 3 and all("refused trial" in e for _, e in out.failed)
    assert out.summary["policies"]["optimal"]["n_trials"] == 2
    again = run_campaign(p, tmp_path, cfg=CFG, workers=1, run_fn=fake_trial, progress=False)
    assert again.ran == 3 and not again.failed


def test_interrupted_trials_are_not_finished_and_rerun_on_resume(tmp_path: Path) -> None:
    """A trial stopped by Ctrl-C (in this process: one worker) stops the campaign; it is not
    finished, so the re-run does it again."""
    p = _plan(2)
    order = [s.trial_id for s in p.specs(tmp_path)]
    first_interrupted = order.index("optimal/t000_r00")
    out = run_campaign(p, tmp_path, cfg=CFG, workers=1, run_fn=interrupted_trial, progress=False)
    assert out.interrupted == ["optimal/t000_r00"] and out.stopped
    assert out.ran == first_interrupted
    again = run_campaign(p, tmp_path, cfg=CFG, workers=1, run_fn=fake_trial, progress=False)
    assert (again.ran, again.skipped) == (6 - first_interrupted, first_interrupted)


def test_dask_executor_on_a_local_cluster(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, protocol="tcp", dashboard_address=None
    ) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        out = run_campaign(
            _plan(2), tmp_path, cfg=CFG, executor=address, run_fn=fake_trial, progress=False
        )
    assert out.ran == 6 and not out.failed
    assert len(list(tmp_path.glob("*/*.mcap"))) == 6


def test_unreachable_dask_scheduler_is_a_clear_error(tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="the dask extra is not installed")
    with pytest.raises(CampaignError, match="cannot reach the Dask scheduler"):
        run_campaign(
            _plan(1),
            tmp_path,
            cfg=CFG,
            executor="dask://127.0.0.1:9",
            run_fn=fake_trial,
            progress=False,
        )


def test_a_scheduler_port_that_starts_listening_within_the_grace_is_reached(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A refused port is tried again for DASK_REFUSED_GRACE_S (a scheduler started just
    before the campaign); one that never listens gives its ConnectionRefusedError."""
    import socket
    import threading

    from tools.campaign.executors import _refused

    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()  # a port nobody listens on, until the thread below does
    tried = threading.Event()
    server = socket.socket()

    def listen_later() -> None:
        tried.wait(30)  # after the first refused attempt
        server.bind(("127.0.0.1", port))
        server.listen()

    t = threading.Thread(target=listen_later)
    t.start()
    real = socket.create_connection

    def connect(addr: Any, timeout: float) -> socket.socket:
        try:
            return real(addr, timeout=timeout)
        finally:
            tried.set()

    monkeypatch.setattr(socket, "create_connection", connect)
    try:
        assert _refused(f"tcp://127.0.0.1:{port}", grace_s=60.0) is None
    finally:
        t.join()
        server.close()
    assert isinstance(_refused(f"tcp://127.0.0.1:{port}", grace_s=0.0), ConnectionRefusedError)


def test_cli_bad_input_exits_2_with_a_message(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli_main(["campaign", "--policies", "optimal,zigzag", "--out", str(tmp_path)]) == 2
    assert "zigzag" in capsys.readouterr().err
    assert cli_main(["campaign", "--executor", "ray://x", "--out", str(tmp_path)]) == 2
    assert "dask://HOST:PORT" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["campaign", "--targets", "0", "--out", str(tmp_path)])


def test_a_pool_that_breaks_between_two_submits_loses_no_trial() -> None:
    """A worker that died after the last wait breaks the pool at the next ``submit``
    (BrokenProcessPool there, not at a result: seen once in a soak run, a traceback instead
    of a retry): the trial not yet submitted goes back to the queue as it was (it never
    ran), the ones in flight are queued again for a second attempt."""
    import collections
    from concurrent.futures import Future
    from concurrent.futures.process import BrokenProcessPool

    from tools.campaign.executors import _run_pool

    specs = list(_plan(2).specs("/tmp/unused"))[:3]

    class BreakingPool:
        """Runs the first submit (a trial in flight), breaks at the second."""

        def __init__(self) -> None:
            self.submitted: list[str] = []

        def submit(self, fn: Any, run_fn: Any, spec: TrialSpec) -> Future[Any]:
            if self.submitted:
                raise BrokenProcessPool("A child process terminated abruptly")
            self.submitted.append(spec.trial_id)
            return Future()  # running, never finished: its worker is the one that died

        def shutdown(self, wait: bool = True, cancel_futures: bool = False) -> None:
            pass

    queue = collections.deque(specs)
    attempts: dict[str, int] = {}
    pool = BreakingPool()
    done = list(_run_pool(fake_trial, queue, 2, attempts, pool))  # type: ignore[arg-type]
    assert done == []  # nothing finished, nothing failed: all of it goes round again
    assert pool.submitted == [specs[0].trial_id]
    assert [s.trial_id for s in queue] == [s.trial_id for s in specs]  # all three, in order
    assert attempts == {specs[0].trial_id: 1}  # only the one that was running
