"""The simulator over the wire as a real-time citizen (issue 27): ``[sim_control]
rt_priority``, ``lock_memory`` and ``cpu`` follow the controller's rule (drivers.realtime):
asked for when configured, what the OS grants is reported, a refusal is reported with its
reason and never raised; a bad value is refused when the file is loaded.
"""

from __future__ import annotations

import errno
import os
import threading
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from cli_procs import ready_line, running, seeker, stop

import drivers.realtime as rt
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from drivers.validation import load_config
from sim.realtime import apply_realtime

CFG = SeekerConfig()


def _cfg(**sim_control: object) -> SeekerConfig:
    return replace(CFG, sim_control=replace(CFG.sim_control, **sim_control))


@pytest.fixture
def idle_thread() -> Iterator[int]:
    """A thread that waits (its native id), stopped after the test."""
    stop_ev = threading.Event()
    t = threading.Thread(target=stop_ev.wait, daemon=True)
    t.start()
    assert t.native_id is not None
    try:
        yield t.native_id
    finally:
        stop_ev.set()
        t.join(5)


def _refuse(*args: object) -> None:
    raise PermissionError(errno.EPERM, "Operation not permitted")


def test_a_refused_priority_is_reported_with_its_reason_not_raised(
    idle_thread: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(os, "sched_setscheduler", _refuse)
    monkeypatch.setattr(os, "sched_setaffinity", _refuse)
    got = apply_realtime(_cfg(rt_priority=50, cpu=0), {"dispatch": idle_thread})
    assert not any(f.startswith("SCHED_FIFO") or f.startswith("cpu") for f in got.features)
    assert got.refused == [
        "SCHED_FIFO 50 for dispatch (Operation not permitted)",
        "cpu 0 (Operation not permitted)",
    ]
    assert "refused: SCHED_FIFO 50 for dispatch (Operation not permitted)" in got.describe()


def test_no_priority_asked_for_changes_no_thread(idle_thread: int) -> None:
    before = rt.get_policy(idle_thread)
    got = apply_realtime(CFG, {"dispatch": idle_thread})
    assert rt.get_policy(idle_thread) == before
    assert got.refused == [] and got.features == ["heap frozen"]
    assert got.describe() == "heap frozen"


def test_a_granted_priority_is_the_threads_and_is_reported(idle_thread: int) -> None:
    if rt.set_fifo(idle_thread, 10):
        pytest.skip("this machine does not grant SCHED_FIFO (no CAP_SYS_NICE / rtprio limit)")
    got = apply_realtime(_cfg(rt_priority=20), {"dispatch": idle_thread})
    assert rt.get_policy(idle_thread) == (os.SCHED_FIFO, 20)
    assert rt.get_policy(0)[0] != os.SCHED_FIFO  # only the named threads
    assert got.features[0] == "SCHED_FIFO 20 (dispatch)" and not got.refused


def test_bad_values_are_refused_at_load(tmp_path: Path) -> None:
    for key, value, allowed in (
        ("rt_priority", "100", "0..99"),
        ("rt_priority", "-1", "0..99"),
        ("cpu", "-2", "-1..4095"),
        ("lock_memory", '"yes"', ""),
    ):
        f = tmp_path / "bad.toml"
        f.write_text(f"[sim_control]\n{key} = {value}\n")
        with pytest.raises(ConfigError, match=f"sim_control.{key} = .*{allowed}"):
            load_config(str(f))


@pytest.mark.slow
def test_seeker_sim_says_what_is_in_effect(tmp_path: Path) -> None:
    f = tmp_path / "rt.toml"
    f.write_text("[sim_control]\nrt_priority = 30\n")
    with running("sim", "--port", "0", "--config", str(f), ready="listening on") as (_, line):
        assert "SCHED_FIFO 30 (dispatch+ticker)" in line or "refused: SCHED_FIFO 30" in line
        assert "heap frozen" in line
    proc = seeker("sim", "--port", "0")
    try:
        assert "; realtime: heap frozen; Ctrl-C to stop" in ready_line(proc, "listening on")
    finally:
        stop(proc)
