"""``seeker campaign --executor dask://...`` on a real Dask cluster, with real trials.

The cluster is started as a Dask user starts one: ``dask scheduler`` and ``dask worker
--nworkers 2 --nthreads 2`` as separate processes on free ports (killed afterwards), so the
trials run in the workers' threads, not in a main thread (the bug this guards against:
``ValueError: signal only works in main thread``). ``--out`` is an fsspec ``file://`` URL:
the workers write the MCAPs there, the client the results and summaries.

- the campaign's trials give the same results as the same campaign run in this process;
- a worker process killed (SIGKILL) mid-campaign: the campaign still ends, every trial
  finished or reported failed, and those that ran again are reported as retried.
"""

from __future__ import annotations

import contextlib
import csv
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from procs import children_of

from drivers.config import SeekerConfig
from tools.trial.runner import free_port

pytest.importorskip("distributed", reason="the dask extra is not installed")

ROOT = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).parent / "dask"
NO_UI = ("--no-dashboard",)
WORKERS = ("--nworkers", "2", "--nthreads", "2")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not DASK.exists(), reason="no `dask` command next to this Python"),
]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _listening(port: int) -> bool:
    with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.5):
        return True
    return False


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """Stop a process and its process group (its own session)."""
    for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(proc.pid, sig)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(wait_s)
            break


class Cluster:
    def __init__(self, workdir: Path) -> None:
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        log = open(workdir / "dask.log", "wb")  # noqa: SIM115 (closed in stop)
        self._log = log
        common = {"stdout": log, "stderr": subprocess.STDOUT, "env": _env(), "cwd": workdir}
        self.scheduler = subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(self.port), *NO_UI],
            start_new_session=True,
            **common,  # type: ignore[call-overload]
        )
        self.worker: subprocess.Popen[bytes] | None = None
        end = time.monotonic() + 60
        while not _listening(self.port):
            assert time.monotonic() < end and self.scheduler.poll() is None, "no scheduler"
            time.sleep(0.2)
        workers = [str(DASK), "worker", f"tcp://{self.address}", *WORKERS, *NO_UI]
        self.worker = subprocess.Popen(
            [*workers, "--local-directory", str(workdir)],
            start_new_session=True,
            **common,  # type: ignore[call-overload]
        )
        from distributed import Client

        with Client(f"tcp://{self.address}", timeout=30) as client:
            client.wait_for_workers(2, timeout=120)

    def worker_processes(self) -> list[int]:
        """The worker processes (the nannies' spawned children, not the resource tracker)."""
        assert self.worker is not None
        out = []
        for pid in children_of(self.worker.pid):
            with contextlib.suppress(OSError):
                if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():
                    out.append(pid)
        return out

    def stop(self) -> None:
        if self.worker is not None:
            _stop(self.worker)
        _stop(self.scheduler)
        self._log.close()


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    c = Cluster(tmp_path)
    try:
        yield c
    finally:
        c.stop()


def _campaign(address: str, out: str, *extra: str) -> list[str]:
    cmd = [sys.executable, "-m", "tools.cli", "campaign", "--executor", f"dask://{address}"]
    return [*cmd, "--policies", "optimal,bang-bang", "--seed", "5", "--out", out, *extra]


def _rows(path: Path) -> dict[str, dict[str, str]]:
    with open(path, newline="") as f:
        return {r["trial_id"]: r for r in csv.DictReader(f)}


def test_real_trials_on_a_real_cluster(cluster: Cluster, tmp_path: Path) -> None:
    out = tmp_path / "dask"
    run = subprocess.run(
        [*_campaign(cluster.address, f"file://{out}", "--targets", "2"), "--no-progress"],
        capture_output=True,
        text=True,
        env=_env(),
        cwd=ROOT,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    assert "4 trials: 4 run, 0 already finished, 0 failed" in run.stdout
    assert "signal only works in main thread" not in run.stdout + run.stderr
    mcaps = sorted(out.glob("*/*.mcap"))
    assert len(mcaps) == 4
    from tools.recording.mcap_read import read_mcap

    for m in mcaps:  # written by the workers, complete
        assert read_mcap(m).topic("/trial/summary")
    # the same campaign in this process gives the same results, trial for trial
    from tools.campaign.run import run_campaign
    from tools.campaign.spec import plan_campaign

    cfg = SeekerConfig()
    local = tmp_path / "local"
    plan = plan_campaign(("optimal", "bang-bang"), 2, 1, 5, False, cfg)
    assert run_campaign(plan, local, cfg=cfg, workers=1, progress=False).ran == 4
    a, b = _rows(out / "summary.csv"), _rows(local / "summary.csv")
    assert a.keys() == b.keys()
    for tid in a:
        for col in ("found", "detect_time_s", "total_time_s", "final_error_m", "stop_reason"):
            assert a[tid][col] == b[tid][col], (tid, col)
        assert a[tid]["found"] == "True"


def test_a_worker_killed_mid_campaign_never_hangs_it(cluster: Cluster, tmp_path: Path) -> None:
    """SIGKILL of a worker process in the middle of a trial: the campaign ends, every
    trial accounted for, the killed one retried (Dask ran it again) or marked failed. The
    victim is a worker that executes a task now (its own state, polled through one client
    opened beforehand): one between two trials, or with trials only queued for it, has
    nothing to retry."""
    from distributed import Client

    def executing(dask_worker: Any) -> int:  # a closure: cloudpickle sends it by value
        return len(dask_worker.state.executing)

    out = tmp_path / "c"
    with Client(f"tcp://{cluster.address}", timeout=30) as client:
        pids = client.run(os.getpid)  # worker address -> its process
        assert sorted(pids.values()) == sorted(cluster.worker_processes())
        proc = subprocess.Popen(
            [*_campaign(cluster.address, str(out), "--targets", "5"), "--no-progress"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=_env(),
            cwd=ROOT,
        )
        try:
            end = time.monotonic() + 120
            while not list(out.glob("*/*.json")):  # a trial finished: the workers are busy
                assert time.monotonic() < end and proc.poll() is None, "no trial finished"
                time.sleep(0.05)
            victim = None
            while victim is None:  # a worker in the middle of a trial (executing, not queued)
                assert time.monotonic() < end and proc.poll() is None, "no worker is busy"
                busy = [a for a, n in client.run(executing).items() if n]
                victim = pids.get(busy[0]) if busy else None
                if victim is None:
                    time.sleep(0.01)
            os.kill(victim, signal.SIGKILL)
            stdout, stderr = proc.communicate(timeout=300)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    assert proc.returncode in (0, 1), stdout + stderr
    finished = len(list(out.glob("*/t*.json")))
    failed = stdout.count("  failed ")
    assert finished + failed == 10, stdout
    assert "retried after a worker died" in stdout or failed > 0, stdout
