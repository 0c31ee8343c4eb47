"""``seeker campaign`` under SIGTERM and SIGKILL (issue 13 item 2): nothing left running.

The campaign runs as a user starts it (``seeker campaign ... --workers 2``, real twin
trials) in a session of its own, so that every process it starts (worker processes,
multiprocessing's resource tracker) is found by its session id afterwards.

- SIGTERM behaves like Ctrl-C: exit 130, one line on stderr saying it was interrupted and
  how to resume, the finished trials kept; the same command then resumes and completes;
- SIGKILL: the workers die with the campaign (PR_SET_PDEATHSIG) and the resource tracker
  follows (its pipe closes), so no process of the session is left.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from procs import argv_of, pool_workers, session_members

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _start(out: Path, targets: int) -> subprocess.Popen[str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, "-m", "tools.cli", "campaign", "--targets", str(targets)]
    cmd += ["--policies", "optimal,bang-bang", "--workers", "2", "--out", str(out)]
    cmd += ["--no-progress"]
    return subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=ROOT,
        start_new_session=True,
    )


def _finished(out: Path) -> int:
    n = 0
    for p in out.glob("*/*.json"):
        with contextlib.suppress(OSError, ValueError):
            json.loads(p.read_text())
            n += 1
    return n


def _wait_for(cond: object, timeout_s: float) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if cond():  # type: ignore[operator]
            return True
        time.sleep(0.1)
    return False


def _workers_up(proc: subprocess.Popen[str]) -> bool:
    return len(session_members(proc.pid)) >= 3  # the campaign and two workers at least


def _reap(proc: subprocess.Popen[str]) -> None:
    """Kill whatever is left of the session (after the assertions: no orphans from tests)."""
    for pid in session_members(proc.pid):
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(Exception):
        proc.kill()
        proc.communicate(timeout=10)


def test_sigterm_is_ctrl_c_and_the_campaign_resumes(tmp_path: Path) -> None:
    out = tmp_path / "c"
    proc = _start(out, 4)  # 8 trials
    try:
        assert _wait_for(lambda: _finished(out) >= 1, 120), "no trial finished"
        assert _workers_up(proc)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 130, (stdout, stderr)
        lines = [ln for ln in stderr.splitlines() if ln.strip()]
        assert len(lines) == 1, stderr
        assert "interrupted" in lines[0] and "resume" in lines[0]
        assert "Traceback" not in stdout + stderr
        assert _wait_for(lambda: not session_members(proc.pid), 15), (
            f"left running: {session_members(proc.pid)}"
        )
        kept = _finished(out)
        assert 1 <= kept < 8
    finally:
        _reap(proc)
    again = _start(out, 4)
    try:
        stdout, stderr = again.communicate(timeout=300)
        assert again.returncode == 0, stderr
        assert f"{8 - kept} run, {kept} already finished, 0 failed" in stdout
        assert _finished(out) == 8
    finally:
        _reap(again)


def test_sigkill_leaves_no_worker_and_no_resource_tracker(tmp_path: Path) -> None:
    out = tmp_path / "c"
    proc = _start(out, 6)
    try:
        assert _wait_for(lambda: _workers_up(proc) and _finished(out) >= 1, 120)
        members = session_members(proc.pid)
        assert len(members) >= 3
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
        assert _wait_for(lambda: not session_members(proc.pid), 15), (
            f"left running after SIGKILL: {session_members(proc.pid)} (of {members})"
        )
    finally:
        _reap(proc)


def test_a_worker_killed_mid_trial_is_retried_and_reported(tmp_path: Path) -> None:
    """SIGKILL of one worker process: the pool breaks, the trials in flight run again in a
    fresh pool (reported), the campaign completes and leaves nothing behind."""
    out = tmp_path / "c"
    proc = _start(out, 4)  # 8 trials
    try:
        assert _wait_for(lambda: _workers_up(proc) and _finished(out) >= 1, 120)
        workers = pool_workers(proc.pid)
        assert len(workers) == 2, [argv_of(p) for p in workers]
        os.kill(workers[0], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=300)
        assert proc.returncode == 0, stdout + stderr
        assert "8 trials: 8 run, 0 already finished, 0 failed" in stdout
        assert "retried after a worker died" in stdout
        assert _finished(out) == 8
        assert _wait_for(lambda: not session_members(proc.pid), 15)
    finally:
        _reap(proc)
