"""A write error while recording (a full disk) never stops the arm and is always reported:
the recorder's error, the trial's JSON ``recording_error``, one stderr line, exit 3, and a
campaign marks that trial failed (issue 13 item 11)."""

from __future__ import annotations

import contextlib
import errno
import io
import json
import os
import subprocess
import sys
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from test_log_campaign import POLICIES, fake_trial
from test_log_recorder import CFG, META, _cycle, _kin

import tools.recording.mcap_file
from control.telemetry import LogLevel
from tools.campaign.run import run_campaign
from tools.campaign.spec import TrialSpec, plan_campaign
from tools.recording.mcap_read import read_mcap
from tools.recording.recorder import open_recorder

ROOT = Path(__file__).resolve().parents[1]
SEEKER = str(Path(sys.executable).with_name("seeker"))
NO_SPACE = os.strerror(errno.ENOSPC)


class _FullDisk(io.RawIOBase):
    """A file on a disk with room for limit bytes: then every write fails with ENOSPC."""

    def __init__(self, path: str, limit: int) -> None:
        self._f = open(path, "wb")  # noqa: SIM115 (closed in close)
        self._left = limit

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._f.tell()

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._f.seek(offset, whence)

    def write(self, b: Any) -> int:
        data = bytes(b)
        if len(data) > self._left:
            raise OSError(errno.ENOSPC, NO_SPACE)
        self._left -= len(data)
        return self._f.write(data)

    def close(self) -> None:
        self._f.close()
        super().close()


def _full_disk_open(limit: int) -> Callable[..., Any]:
    def fake_open(path: str, mode: str = "r", *args: Any, **kw: Any) -> Any:
        assert mode == "wb"
        return io.BufferedWriter(_FullDisk(path, limit), buffer_size=8192)

    return fake_open


@contextlib.contextmanager
def full_disk(limit: int) -> Iterator[None]:
    tools.recording.mcap_file.open = _full_disk_open(limit)  # type: ignore[attr-defined]
    try:
        yield
    finally:
        del tools.recording.mcap_file.open  # type: ignore[attr-defined]


def test_enospc_in_the_writer_is_kept_named_and_never_raised(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    with full_disk(10_000):
        rec = open_recorder(str(path), CFG, META, frames=_kin(), flush_interval_s=0.05)
    for k in range(3000):  # the cycle side keeps going: nothing raises, nothing blocks
        rec.can_frame(k, 0x181, bytes(8), True)
        _cycle(rec, k)
    rec.event(3000, LogLevel.INFO, "done")
    stats = rec.close()
    assert stats.error is not None
    assert str(path) in stats.error and NO_SPACE in stats.error and "Errno 28" in stats.error
    assert rec.error_text == stats.error
    assert 0 < stats.written < 6000  # of 9302: it stopped writing at the full disk
    kept = read_mcap(path, recover=True)
    assert not kept.complete and 0 < len(kept.topic("/joint_states")) < 3000


def test_a_complete_file_has_no_error(tmp_path: Path) -> None:
    with open_recorder(str(tmp_path / "ok.mcap"), CFG, META, frames=_kin()) as rec:
        _cycle(rec, 0)
    assert rec.close().error is None and rec.error is None


def full_disk_trial(spec: TrialSpec) -> dict[str, Any]:
    """fake_trial, except that target 0 records onto a disk that is full after 20 kB."""
    if spec.target_index != 0:
        return fake_trial(spec)
    with full_disk(20_000):
        return fake_trial(spec)


def test_a_campaign_marks_the_trial_whose_recording_failed(tmp_path: Path) -> None:
    plan = plan_campaign(POLICIES, 2, 1, 3, True, CFG)
    out = run_campaign(plan, tmp_path / "c", cfg=CFG, run_fn=full_disk_trial, progress=False)
    failed = dict(out.failed)
    assert len(failed) == len(POLICIES) and out.ran == len(POLICIES)
    for error in failed.values():
        assert error.startswith("recording failed: ") and NO_SPACE in error
    assert all("/t000_" in trial_id for trial_id in failed)
    # not finished: a resume runs them again
    assert not any((tmp_path / "c" / f"{t}.json").exists() for t in failed)


@pytest.fixture
def tiny_filesystem() -> Iterator[Path]:
    """A real 150 KiB tmpfs (needs root and mount permission; skipped otherwise)."""
    mnt = Path("/tmp") / f"seeker-tiny-{uuid.uuid4().hex[:8]}"
    mnt.mkdir()
    try:
        r = subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=150k", "tmpfs", str(mnt)],
            capture_output=True,
            text=True,
        )
    except OSError as exc:
        mnt.rmdir()
        pytest.skip(f"no mount command here ({exc})")
    if r.returncode != 0:
        mnt.rmdir()
        pytest.skip(f"cannot mount a small tmpfs here: {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=False)
        mnt.rmdir()


@pytest.mark.slow
def test_trial_on_a_full_filesystem_completes_and_reports(tiny_filesystem: Path) -> None:
    out = tiny_filesystem / "trial.mcap"
    r = subprocess.run(
        [SEEKER, "trial", "--policy", "optimal", "--coin", "0.4", "--out", str(out), "--json"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 3, r.stderr
    result = json.loads(r.stdout)
    assert result["found"] and result["stop_reason"] == "completed_found"  # the arm went on
    assert str(out) in result["recording_error"] and NO_SPACE in result["recording_error"]
    lines = [ln for ln in r.stderr.splitlines() if "recording failed" in ln]
    assert len(lines) == 1 and str(out) in lines[0] and NO_SPACE in lines[0], r.stderr
    assert "Traceback" not in r.stderr
