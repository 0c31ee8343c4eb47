"""A seeded lockstep trial is a pure function of its seed and configuration (issue 23).

The same campaign trials run one after the other in this process, two at once in two
threads of this process (what a Dask worker with ``--nthreads 2`` does), and over the wire,
with a CPU burner busy meanwhile: every summary field (but the wall-clock compute figures
``compute_*_us``) and the whole ``/can/raw`` sequence of the MCAP file (bus-clock time, id, data,
direction) must be bit-identical.

The cause found: a lockstep cycle waits up to ``control.lockstep_partial_timeout_ms`` of
wall time for the second drive once the first has answered, and gave up when that time had
run out *before looking at the queue*; a thread that lost the GIL to the other trial (or
the CPU to the burner) for 20 ms then extrapolated a drive whose answer was already
waiting, and the torques (hence ``final_error_m``) differed by a few micrometres. The
shutdown's rest wait had the same flaw (a different number of stopping SYNCs). Both now take
in what has arrived before giving up. The assertions are on equality only, never on time.
"""

from __future__ import annotations

import concurrent.futures as cf
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from drivers.config import SeekerConfig
from tools.campaign.run import run_real_trial
from tools.campaign.spec import TrialSpec, plan_campaign
from tools.recording.mcap_read import read_mcap

WALL_CLOCK_FIELDS = ("compute_median_us", "compute_p99_us", "compute_max_us")  # the host's

pytestmark = pytest.mark.slow


def _specs(out: Path, wire: bool = False) -> list[TrialSpec]:
    plan = plan_campaign(("optimal", "bang-bang"), 2, 1, 5, False, SeekerConfig())
    specs = list(plan.specs(str(out)))
    # optimal/t000 and bang-bang/t001: two policies, two coins
    return [replace(specs[0], wire=wire), replace(specs[3], wire=wire)]


def _frames(path: str) -> list[tuple[Any, ...]]:
    return [(m.log_time_ns, *sorted(m.data.items())) for m in read_mcap(path).topic("/can/raw")]


def _outcome(spec: TrialSpec, result: dict[str, Any]) -> tuple[dict[str, Any], list[Any]]:
    assert result["recorder_dropped"] == 0  # every frame is in the file
    fields = {k: v for k, v in result.items() if k not in WALL_CLOCK_FIELDS}
    return fields, _frames(spec.out_path)


def _run(spec: TrialSpec) -> tuple[dict[str, Any], list[Any]]:
    Path(spec.out_path).parent.mkdir(parents=True, exist_ok=True)
    return _outcome(spec, run_real_trial(spec))


class Burner:
    """One core kept busy by a child process (pure Python spin)."""

    def __enter__(self) -> Burner:
        self.proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.kill()
        self.proc.wait()


def _same(a: tuple[dict[str, Any], list[Any]], b: tuple[dict[str, Any], list[Any]]) -> None:
    fa, ra = a
    fb, rb = b
    assert fa == fb, {k: (fa[k], fb.get(k)) for k in fa if fa[k] != fb.get(k)}
    assert len(ra) == len(rb)
    first = next((i for i, (x, y) in enumerate(zip(ra, rb, strict=True)) if x != y), None)
    assert first is None, (first, ra[first - 2 : first + 2], rb[first - 2 : first + 2])


@pytest.fixture(scope="module")
def sequential(tmp_path_factory: pytest.TempPathFactory) -> list[Any]:
    """The reference: the trials one after the other in this thread, machine as it is."""
    out = tmp_path_factory.mktemp("seq")
    return [_run(s) for s in _specs(out)]


def test_two_trials_at_once_in_two_threads_equal_one_after_the_other(
    sequential: list[Any], tmp_path: Path
) -> None:
    with Burner():
        for rep in range(2):
            specs = _specs(tmp_path / f"threads{rep}")
            with cf.ThreadPoolExecutor(2) as pool:
                together = list(pool.map(_run, specs))
            for ref, got in zip(sequential, together, strict=True):
                _same(ref, got)


def test_the_wire_under_a_cpu_burner_equals_the_twin(sequential: list[Any], tmp_path: Path) -> None:
    with Burner():
        wire = _run(_specs(tmp_path / "wire", wire=True)[0])
    _same(sequential[0], wire)
