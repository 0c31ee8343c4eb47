"""Plans kept between processes (control.plan_store): the same plan, read instead of
computed, and never a plan of other code, another configuration or another user."""

from __future__ import annotations

import json
import logging
import os
import pickle
import subprocess
import sys
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from control import plan_store
from control.plan_store import CACHE_ENV, PlanStore, cache_dir
from drivers.config import SeekerConfig

ROOT = Path(__file__).resolve().parents[1]
CFG = SeekerConfig()


@dataclass(frozen=True)
class Result:
    value: float


class Builder:
    def __init__(self) -> None:
        self.calls = 0

    def __call__(self, cfg: SeekerConfig) -> Result:
        self.calls += 1
        return Result(cfg.path.accel_mps2 * 2.0)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "c"))
    return tmp_path / "c" / "plans"


def _store(build: Builder) -> PlanStore[Result]:
    return PlanStore("t", build, Result)


def test_a_new_process_reads_what_the_first_one_kept(cache: Path) -> None:
    first, again = Builder(), Builder()
    assert _store(first).get(CFG) == Result(CFG.path.accel_mps2 * 2.0)
    assert first.calls == 1 and len(list(cache.glob("t-*.pickle"))) == 1
    store = _store(again)  # a store of its own: what a new process has
    assert store.get(CFG) == Result(CFG.path.accel_mps2 * 2.0) and again.calls == 0
    assert (store.loaded, store.built) == (1, 0)
    assert store.get(CFG) is store.get(CFG)  # then kept in the process
    other = replace(CFG, path=replace(CFG.path, accel_mps2=3.0))
    assert store.get(other) == Result(6.0) and again.calls == 1  # another configuration
    assert oct(cache.stat().st_mode & 0o777) == "0o700"


def test_other_code_never_reads_the_file(cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    build = Builder()
    _store(build).get(CFG)
    monkeypatch.setattr(plan_store, "code_fingerprint", lambda: "other code")
    _store(build).get(CFG)
    assert build.calls == 2  # a new file name
    (path,) = [p for p in cache.glob("t-*.pickle") if p != _store(build).path_for(repr(CFG))]
    key, fingerprint, _ = pickle.loads(path.read_bytes())
    assert key == repr(CFG) and fingerprint != "other code"


@pytest.mark.parametrize(
    "content",
    [b"", b"not a pickle", pickle.dumps(("another key", "x", Result(1.0))), pickle.dumps(42)],
    ids=["empty", "garbage", "other-key", "other-shape"],
)
def test_a_bad_file_is_planned_again_and_replaced(cache: Path, content: bytes) -> None:
    build = Builder()
    path = _store(build).path_for(repr(CFG))
    assert path is not None
    path.parent.mkdir(mode=0o700, parents=True)
    path.write_bytes(content)
    assert _store(build).get(CFG) == Result(CFG.path.accel_mps2 * 2.0) and build.calls == 1
    assert pickle.loads(path.read_bytes())[0] == repr(CFG)  # rewritten whole


def test_a_file_of_the_wrong_type_is_not_taken(cache: Path) -> None:
    build = Builder()
    path = _store(build).path_for(repr(CFG))
    assert path is not None
    path.parent.mkdir(mode=0o700, parents=True)
    path.write_bytes(pickle.dumps((repr(CFG), plan_store.code_fingerprint(), {"value": 1})))
    assert _store(build).get(CFG) == Result(CFG.path.accel_mps2 * 2.0) and build.calls == 1


def test_a_directory_others_can_write_to_is_not_read(
    cache: Path, caplog: pytest.LogCaptureFixture
) -> None:
    build = Builder()
    _store(build).get(CFG)
    cache.chmod(0o777)
    try:
        with caplog.at_level(logging.WARNING, logger="control.plan_store"):
            assert _store(build).get(CFG) == Result(CFG.path.accel_mps2 * 2.0)
    finally:
        cache.chmod(0o700)
    assert build.calls == 2
    assert "can be written by other users" in caplog.text and "chmod 700" in caplog.text


def test_no_directory_or_an_unwritable_one_only_costs_the_computation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    for off in ("off", "", "0"):
        monkeypatch.setenv(CACHE_ENV, off)
        assert cache_dir() is None
    build = Builder()
    assert _store(build).get(CFG) == Result(CFG.path.accel_mps2 * 2.0)
    blocked = tmp_path / "file"
    blocked.write_text("a file where the directory would be")
    monkeypatch.setenv(CACHE_ENV, str(blocked))
    assert _store(build).get(CFG) == Result(CFG.path.accel_mps2 * 2.0)
    assert build.calls == 2
    monkeypatch.delenv(CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == tmp_path / "xdg" / "seeker" / "plans"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == tmp_path / "home" / ".cache" / "seeker" / "plans"


@pytest.mark.slow
def test_seeker_plan_reads_the_raster_plan_the_first_run_kept(tmp_path: Path) -> None:
    """`seeker plan --path raster` twice in a new cache: the first plans and keeps the plan
    (the area plan and its expected times), the second reads them (the files are not written
    again) and prints the same plan."""
    env = {**os.environ, CACHE_ENV: str(tmp_path / "c"), "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "tools.cli", "plan", "--path", "raster", "--json"]

    def run() -> dict[str, object]:
        proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr
        return json.loads(proc.stdout)  # type: ignore[no-any-return]

    first = run()
    files = sorted((tmp_path / "c" / "plans").glob("*.pickle"))
    assert [f.name.split("-")[0] for f in files] == ["area", "area"]  # area, area-expect
    stamps = [(f.stat().st_ino, f.stat().st_mtime_ns) for f in files]
    assert run() == first
    assert [(f.stat().st_ino, f.stat().st_mtime_ns) for f in files] == stamps
