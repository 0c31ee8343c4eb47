"""Every command the documents print runs as written (issue 13).

The commands are extracted from README.md, docs/*.md and the comments of configs/*.toml and
examples/*.toml, so a document and the CLI cannot drift apart: a renamed option, a changed
default or a command that hangs fails here.

What "runs as written" means for each kind of command:

- a fenced code block is one terminal session: a server command in it (`seeker sim`,
  `seeker bus`, a `seeker dump` that reads until Ctrl-C, `dask scheduler`, `dask worker`)
  keeps running in the background for the lines after it, as "terminal 1" of the block;
  `A & B` starts A in the background, where it stays for the rest of the block too;
- an ordinary command must exit with the code its comment states (`# exit 1`, on the
  line or on the comment line right under it), else 0, with no traceback;
- a command for real hardware (`-i socketcan`, `can0`, a configuration file the user writes
  such as `my-arm.toml`) must fail with exactly one line on stderr and no traceback;
- a server run on its own must come up, keep running and stop cleanly on Ctrl-C (SIGINT);
- `make` targets run in the repository; `make test` (this suite) and `make bench` (two
  minutes of benchmarks, run by `seeker bench` in CI's place) are checked with `make -n`.

Templates with placeholders (`...`, `…`, `<your repository>`, `--port N`) are not commands
and are not extracted. Commands run in a fresh directory holding links to `configs/`,
`examples/` and the virtual environment `.venv`.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
DEFAULT_PORT = 29536
SUBCOMMANDS = {
    "plan", "sim", "bus", "dump", "probe", "identify", "trial", "campaign", "report", "bench"
}
HARDWARE = re.compile(
    r"(-i|--interface)[ =]socketcan\b|\bcan0\b|\bmy-arm(\.identified)?\.toml\b|\byour\.toml\b"
)
TEMPLATE = re.compile(r"\.\.\.|…|<[^>]*>|\b(N|PORT|HOST|FILE|DIR)\b")
EXIT_HINT = re.compile(r"\bexit (\d+)\b")
# make targets that are checked with `make -n`: the suite itself, its soak, the full benchmark
# run, and the two that run elsewhere anyway: `make demo` (examples/demo.py, run by
# tests/test_examples.py) and `make lint` (run by .ci/run after `make test`)
MAKE_DRY = {"test", "bench", "soak", "demo", "lint"}
#: a documented campaign runs here with at most this many targets (the same options and
#: flow: `--targets 20` proves nothing `--targets 4` does not, at a fifth of the time; the
#: Dask example's fixed `--out file:///tmp/seeker-dask` keeps its 4, so it resumes, as written)
MAX_TARGETS = 4


def shortened(command: str) -> str:
    """The command as the suite runs it: ``--targets N`` capped at MAX_TARGETS."""
    return re.sub(
        r"(--targets[ =])(\d+)",
        lambda m: f"{m.group(1)}{min(int(m.group(2)), MAX_TARGETS)}",
        command,
    )


#: the udp_multicast group the documents print (python-can's default IPv4 group); each test
#: runs its commands on a group and UDP port of its own instead, since a socket bound to a
#: UDP port receives every group joined on the host, and other runs share this machine
DOC_GROUP = "-c 239.74.163.2"
#: a simulator that joins a python-can bus (-i other than socketcand): ready when attached
JOINS_BUS = re.compile(r"(-i|--interface)[ =](?!socketcand\b)\S+")


@dataclass(frozen=True)
class DocCommand:
    source: str
    command: str
    background: tuple[str, ...] = ()
    expect_exit: int | None = None

    @property
    def words(self) -> list[str]:
        return shlex.split(self.command)


@dataclass
class _Block:
    servers: list[str] = field(default_factory=list)


def _strip_comment(line: str) -> tuple[str, str]:
    """Split a shell line into the command and its trailing `# comment`."""
    cut = line.find(" #")
    if cut < 0:
        return line.strip(), ""
    return line[:cut].strip(), line[cut + 2 :].strip()


def _is_command(text: str) -> bool:
    words = text.split()
    if not words:
        return False
    head = words[0]
    if head in ("seeker", ".venv/bin/seeker"):
        return len(words) >= 2 and (words[1] in SUBCOMMANDS or words[1].startswith("-"))
    if head == "dask":
        return len(words) >= 2 and words[1] in ("scheduler", "worker")
    return head == "make" and len(words) == 2


def _subcommand(cmd: str) -> str:
    words = cmd.split()
    return words[1] if len(words) > 1 and words[0].endswith("seeker") else ""


def is_server(cmd: str) -> bool:
    if cmd.startswith("dask "):
        return True
    sub = _subcommand(cmd)
    return sub in ("sim", "bus") or (sub == "dump" and "--budget" not in cmd)


def _exit_hint(comment: str) -> int | None:
    m = EXIT_HINT.search(comment)
    return int(m.group(1)) if m else None


def _fenced_commands(rel: str, text: str) -> Iterator[DocCommand]:
    in_block = False
    block = _Block()
    pending: list[DocCommand] = []
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if line.startswith("```"):
            in_block = not in_block
            block = _Block()
            yield from pending
            pending = []
            continue
        if not in_block:
            continue
        if line.startswith("#") and pending:
            hint = _exit_hint(line)
            if hint is not None and pending[-1].expect_exit is None:
                last = pending.pop()
                pending.append(DocCommand(last.source, last.command, last.background, hint))
            continue
        line = line.removeprefix("$ ")
        cmd, comment = _strip_comment(line)
        if not _is_command(cmd) or TEMPLATE.search(cmd):
            continue
        yield from pending
        pending = []
        parts = [p.strip() for p in re.split(r"(?<!&)&(?!&)", cmd)]
        fg = parts[-1]
        bg = tuple(block.servers) + tuple(parts[:-1])
        block.servers += parts[:-1]  # `A & B`: A stays in the background
        terminal_one = len(parts) == 1 and is_server(fg) and not HARDWARE.search(fg)
        if terminal_one and lineno_has_followers(text, lineno):
            block.servers.append(fg)
            continue
        pending.append(DocCommand(f"{rel}:{lineno}", fg, bg, _exit_hint(comment)))
    yield from pending


def lineno_has_followers(text: str, lineno: int) -> bool:
    """True when a command follows `lineno` in the same fenced block (terminal 1 + 2)."""
    for raw in text.splitlines()[lineno:]:
        line = raw.strip()
        if line.startswith("```"):
            return False
        if _is_command(_strip_comment(line.removeprefix("$ "))[0]):
            return True
    return False


def _inline_commands(rel: str, text: str) -> Iterator[DocCommand]:
    """Commands written in prose as `seeker ... --option` (with at least one option)."""
    prose = re.sub(r"```.*?```", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    for m in re.finditer(r"`((?:seeker|make) [^`]+)`", prose):
        cmd = " ".join(m.group(1).split())
        if not _is_command(cmd) or TEMPLATE.search(cmd) or ":" in cmd.split()[1]:
            continue
        if cmd.startswith("seeker") and " -" not in cmd:
            continue  # a reference to a command by name, not an invocation
        lineno = prose[: m.start()].count("\n") + 1
        yield DocCommand(f"{rel}:{lineno}", cmd)


def _toml_commands(rel: str, text: str) -> Iterator[DocCommand]:
    for lineno, raw in enumerate(text.splitlines(), 1):
        if not raw.lstrip().startswith("#"):
            continue
        body = raw.lstrip().lstrip("#").strip()
        spans = re.findall(r"`([^`]+)`", body) or [body]
        for span in spans:
            cmd, comment = _strip_comment(span)
            if _is_command(cmd) and not TEMPLATE.search(cmd):
                yield DocCommand(f"{rel}:{lineno}", cmd, (), _exit_hint(comment))


def documented_commands() -> list[DocCommand]:
    found: list[DocCommand] = []
    for path in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        rel = str(path.relative_to(ROOT))
        text = path.read_text(encoding="utf-8")
        found += _fenced_commands(rel, text)
        found += _inline_commands(rel, text)
    for path in sorted([*(ROOT / "configs").glob("*.toml"), *(ROOT / "examples").glob("*.toml")]):
        found += _toml_commands(str(path.relative_to(ROOT)), path.read_text(encoding="utf-8"))
    unique: dict[tuple[str, tuple[str, ...]], DocCommand] = {}
    for c in found:
        unique.setdefault((c.command, c.background), c)
    return list(unique.values())


COMMANDS = documented_commands()


# ------------------------------------------------------------------------------ running them


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env.pop("CAN_INTERFACE", None)
    env.pop("CAN_CHANNEL", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _workdir(tmp_path: Path) -> Path:
    for name in ("configs", "examples"):
        (tmp_path / name).symlink_to(ROOT / name)
    (tmp_path / ".venv").symlink_to(BIN.parent)  # DEPLOY's `.venv/bin/seeker` after `make venv`
    return tmp_path


def _port_of(cmd: str) -> int:
    m = re.search(r"--port[ =](\d+)", cmd)
    return int(m.group(1)) if m else DEFAULT_PORT


def _port_open(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def _start(cmd: str, cwd: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        ["bash", "-c", f"exec {cmd}"],
        cwd=cwd,
        env=_env(),
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )


def _stop(proc: subprocess.Popen[str], timeout_s: float = 15.0) -> tuple[int, str, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"did not stop within {timeout_s} s of Ctrl-C; stderr: {err[-1500:]}")
    return proc.returncode, out, err


def _wait_listening(proc: subprocess.Popen[str], cmd: str, timeout_s: float = 30.0) -> None:
    port = _port_of(cmd)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            _, err = proc.communicate()
            pytest.fail(f"`{cmd}` exited with {proc.returncode} before serving: {err[-1500:]}")
        if _port_open(port):
            return
        time.sleep(0.1)
    pytest.fail(f"`{cmd}` is not listening on port {port} after {timeout_s} s")


def _isolated(doc: DocCommand) -> DocCommand:
    """``doc`` with the documents' udp_multicast group replaced by one of this test's own."""
    if not any(DOC_GROUP in c for c in (doc.command, *doc.background)):
        return doc
    import random

    mine = f"-c 239.74.{random.randint(20, 250)}.{random.randint(20, 250)} --bus-kwargs "
    mine += f"port={random.randint(40000, 60000)}"
    return replace(
        doc,
        command=doc.command.replace(DOC_GROUP, mine),
        background=tuple(c.replace(DOC_GROUP, mine) for c in doc.background),
    )


def _wait_attached(proc: subprocess.Popen[str], cmd: str, timeout_s: float = 60.0) -> None:
    from tools.trial.runner import wait_for_line

    if wait_for_line(proc, ("attached to",), timeout_s) is None:
        _, err = proc.communicate() if proc.poll() is not None else ("", "")
        pytest.fail(f"`{cmd}` did not attach to its bus within {timeout_s} s: {err[-1500:]}")


def _wait_ready(proc: subprocess.Popen[str], cmd: str) -> None:
    """Until a background server serves: its port (seeker sim/bus, dask scheduler), the bus
    it joins (seeker sim -i ...) or, for a dask worker, its registration with the scheduler
    it names."""
    if _subcommand(cmd) == "sim" and JOINS_BUS.search(cmd):
        _wait_attached(proc, cmd)
    elif _subcommand(cmd) in ("sim", "bus") or cmd.startswith("dask scheduler"):
        _wait_listening(proc, cmd)
    elif cmd.startswith("dask worker"):
        from distributed import Client

        address = next(w for w in cmd.split() if w.startswith("tcp://"))
        with Client(address, timeout=30) as client:
            client.wait_for_workers(1, timeout=60)


# Dask's scheduler reports a worker that closed its connection in the middle of a batched
# send at INFO level, with the exception attached (distributed/batched.py:
# `logger.info("Batched Comm Closed %r", self.comm, exc_info=True)`): a normal shutdown
# when the worker is stopped first, not an error. That one record, ending in that one
# exception, is the only traceback a server may print.
_DASK_CLOSED_COMM = re.compile(
    r"^[^\n]* - distributed\.batched - INFO - Batched Comm Closed [^\n]*\n"
    r"Traceback \(most recent call last\):\n"
    r"(?:[ \t][^\n]*\n)*"
    r"distributed\.comm\.core\.CommClosedError\n",
    re.MULTILINE,
)


def _no_traceback(err: str, cmd: str) -> None:
    rest = _DASK_CLOSED_COMM.sub("", err)
    assert "Traceback" not in rest, f"`{cmd}` printed a traceback:\n{rest[-3000:]}"


def _run_make(doc: DocCommand) -> None:
    target = doc.words[1]
    argv = ["make", "-n", target] if target in MAKE_DRY else ["make", target]
    proc = subprocess.run(
        argv, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=540, check=False
    )
    assert proc.returncode == 0, f"{' '.join(argv)}:\n{proc.stdout[-2000:]}{proc.stderr[-2000:]}"
    _no_traceback(proc.stderr, doc.command)


def _run_server_alone(doc: DocCommand, cwd: Path) -> None:
    proc = _start(doc.command, cwd)
    if _subcommand(doc.command) in ("sim", "bus"):
        _wait_ready(proc, doc.command)
    # not an assertion: the server must still run after it (a slow host only helps)
    time.sleep(2.0)
    assert proc.poll() is None, f"`{doc.command}` stopped by itself: {proc.communicate()[1]}"
    code, _, err = _stop(proc)
    assert code in (0, 130, -signal.SIGINT), f"`{doc.command}` exit {code} on Ctrl-C: {err}"
    _no_traceback(err, doc.command)


def _dump_listening(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> str:
    """Wait until `seeker dump` reads its bus (its "# listening on" line on stderr), so that
    the Ctrl-C that ends it never lands in its imports on a loaded machine; returns what it
    printed on stderr until then."""
    import selectors

    assert proc.stderr is not None
    seen = ""
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stderr, selectors.EVENT_READ)
        end = time.monotonic() + timeout_s
        while "# listening on" not in seen and time.monotonic() < end and proc.poll() is None:
            if sel.select(timeout=0.2):
                seen += proc.stderr.readline()
    return seen


def _run_foreground(doc: DocCommand, cwd: Path) -> tuple[int, str, str]:
    if is_server(doc.command) and not HARDWARE.search(doc.command):
        # e.g. `seeker sim ... & seeker dump ...`: the reader runs until Ctrl-C
        server = _start(doc.command, cwd)
        first = _dump_listening(server) if _subcommand(doc.command) == "dump" else ""
        # not an assertion: the reader must still run after it (a slow host only helps)
        time.sleep(3.0)
        assert server.poll() is None, (
            f"`{doc.command}` stopped by itself: {server.communicate()[1]}"
        )
        code, out, err = _stop(server)
        err = first + err
        assert code in (0, 130, -signal.SIGINT), f"exit {code} on Ctrl-C: {err[-1500:]}"
        return 0, first + out, err
    proc = subprocess.run(
        ["bash", "-c", shortened(doc.command)],
        cwd=cwd,
        env=_env(),
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=540,
        check=False,
    )
    return proc.returncode, proc.stdout, proc.stderr


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("doc", COMMANDS, ids=[f"{c.source} {c.command}" for c in COMMANDS])
def test_documented_command_runs_as_written(doc: DocCommand, tmp_path: Path) -> None:
    if doc.words[0] == "make":
        _run_make(doc)
        return
    doc = _isolated(doc)
    cwd = _workdir(tmp_path)
    servers = [(c, _start(c, cwd)) for c in doc.background]
    try:
        for cmd, proc in servers:
            _wait_ready(proc, cmd)
        if is_server(doc.command) and not doc.background and not HARDWARE.search(doc.command):
            _run_server_alone(doc, cwd)
            return
        code, out, err = _run_foreground(doc, cwd)
    finally:
        for cmd, proc in reversed(servers):
            _, _, serr = _stop(proc)
            _no_traceback(serr, cmd)
    _no_traceback(err, doc.command)
    if HARDWARE.search(doc.command):
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert code != 0, f"`{doc.command}` needs real hardware but exited 0"
        assert len(lines) == 1, f"`{doc.command}` must fail with one line, got:\n{err}"
        return
    expected = 0 if doc.expect_exit is None else doc.expect_exit
    assert code == expected, (
        f"`{doc.command}` ({doc.source}) exited {code}, the document says {expected}:\n"
        f"stdout: {out[-2000:]}\nstderr: {err[-2000:]}"
    )


def test_the_documents_do_show_commands() -> None:
    """The extraction itself: the README's examples and DEPLOY's walkthrough are found."""
    cmds = {c.command for c in COMMANDS}
    assert "make demo" in cmds and "make test" in cmds
    assert any(c.startswith("seeker trial") for c in cmds)
    assert any(c.startswith("seeker probe") for c in cmds)
    assert any(c.background for c in COMMANDS), "a sim-then-client pair is in the docs"
    assert len(COMMANDS) >= 15


_SCHEDULER_LOG = """\
2026-12-18 17:58:41,029 - distributed.scheduler - INFO - Lost all workers
2026-12-18 17:58:41,029 - distributed.batched - INFO - Batched Comm Closed <TCP (closed) \
Scheduler connection to worker local=tcp://127.0.0.1:8786 remote=tcp://127.0.0.1:46714>
Traceback (most recent call last):
  File "/x/distributed/batched.py", line 115, in _background_send
    nbytes = yield coro
             ^^^^^^^^^^
  File "/x/distributed/comm/tcp.py", line 263, in write
    raise CommClosedError()
distributed.comm.core.CommClosedError
2026-12-18 17:58:41,772 - distributed._signals - INFO - Received signal SIGINT (2)
"""


def test_a_server_traceback_fails_except_dasks_closed_comm_report() -> None:
    """The one INFO record dask prints with a traceback when a worker stops first (seen in
    CI) passes; any other traceback, before or after it, still fails the command."""
    _no_traceback(_SCHEDULER_LOG, "dask scheduler")
    real = 'Traceback (most recent call last):\n  File "x", line 1\nValueError: bad\n'
    for err in (
        _SCHEDULER_LOG + real,
        real + _SCHEDULER_LOG,
        _SCHEDULER_LOG.replace("CommClosedError\n", "KeyError\n"),
    ):
        with pytest.raises(AssertionError, match="printed a traceback"):
            _no_traceback(err, "dask scheduler")
