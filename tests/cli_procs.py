"""`seeker` subprocesses for end-to-end tests: start, wait for a line, stop (by pid only).

Not a test module (no ``test_`` prefix): tests/test_two_masters.py and
tests/test_udp_multicast.py import it.
"""

from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SEEKER = (sys.executable, "-m", "tools.cli")
#: how long a `seeker` process may take to start on a loaded machine [s]
START_TIMEOUT_S = 90.0


def seeker(*args: str) -> subprocess.Popen[str]:
    """``seeker ARGS`` with stdout and stderr piped (text)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen(
        [*SEEKER, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def ready_line(proc: subprocess.Popen[str], word: str) -> str:
    """The first stdout line of ``proc`` containing ``word`` (AssertionError with its
    stderr when it exits first)."""
    from tools.trial.runner import wait_for_line

    line = wait_for_line(proc, (word,), START_TIMEOUT_S)
    if line is None:
        stop(proc)
        assert proc.stderr is not None
        raise AssertionError(f"no {word!r} line from {proc.args!r}: {proc.stderr.read()[-2000:]}")
    return line


def stop(proc: subprocess.Popen[str]) -> None:
    """SIGINT, then SIGKILL if it does not exit; this process only."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(15.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)


@contextmanager
def running(*args: str, ready: str) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """``seeker ARGS`` until the block ends, once it printed a line containing ``ready``."""
    proc = seeker(*args)
    try:
        yield proc, ready_line(proc, ready)
    finally:
        stop(proc)


def udp_group() -> tuple[str, int]:
    """A multicast group and UDP port of this test's own (other runs on this machine use
    theirs: python-can's udp_multicast sockets bind the port on every address)."""
    return f"239.74.{random.randint(20, 250)}.{random.randint(20, 250)}", random.randint(
        40000, 60000
    )
