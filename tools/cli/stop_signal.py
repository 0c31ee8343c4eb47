"""SIGINT/SIGTERM as a stop request that a server's main loop waits for.

A Python signal handler runs in the main thread between two bytecodes, possibly while that
thread holds a lock (a ``threading.Event``'s condition, a queue's mutex, the recorder's
join). A handler that takes a lock can therefore deadlock its own thread: ``Event.set()``
from a handler that interrupted another ``Event.set()`` or ``Event.wait()`` blocks for good
(issue 23: a ``seeker sim`` sent two SIGTERMs 0-0.5 ms apart hung in 1 of 40 tries). So the
handler here only stores the signal number in an attribute; ``signal.set_wakeup_fd`` makes
the interpreter's C-level handler write one byte to a socket the loop ``select()``s on, so
the loop wakes at once instead of at its next timeout. Further signals while the server
stops change nothing: the shutdown in progress is never cut short (and once a stop was
requested the handler stays installed after the ``with`` block, so a late second signal
does not kill the process on its way out).
"""

from __future__ import annotations

import contextlib
import select
import signal
import socket
import threading
from collections.abc import Iterator
from types import FrameType, TracebackType
from typing import Any, Self

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)

#: stop signals this process received through the handlers below (list.append: atomic)
_RECEIVED: list[int] = []


def ignore_late_stop_signals() -> None:
    """Once a stop signal came, SIGINT and SIGTERM are ignored from here on: for a process
    about to exit (its own command line done). Python's finalisation puts back the default
    action of every signal it handled (not of an ignored one), so a second SIGTERM landing
    as the interpreter shuts down (a trial's own and the parent-death signal) would turn
    exit 0 into death by SIGTERM (-15, seen in a soak run of `seeker bus`)."""
    if _RECEIVED and threading.current_thread() is threading.main_thread():
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_IGN)


class StopSignal:
    """``with StopSignal() as stop: while not stop.wait(0.2): ...`` (main thread only).

    Outside the main thread it installs nothing (``wait`` is then a plain timeout)."""

    def __init__(self, signals: tuple[signal.Signals, ...] = STOP_SIGNALS) -> None:
        self.signals = signals
        self.received: int | None = None  # the first signal's number
        self.count = 0  # signals received (a second SIGTERM is counted, never acted on)
        self._previous: dict[signal.Signals, Any] = {}
        self._old_wakeup_fd = -1
        self._pair: tuple[socket.socket, socket.socket] | None = None
        self._installed = False

    def _handler(self, signum: int, frame: FrameType | None) -> None:
        # No lock, no I/O, no call into anything that may take one: attribute stores.
        _RECEIVED.append(signum)
        self.count += 1
        if self.received is None:
            self.received = signum

    @property
    def requested(self) -> bool:
        return self.received is not None

    def __enter__(self) -> Self:
        if threading.current_thread() is not threading.main_thread():
            return self
        r, w = socket.socketpair()
        r.setblocking(False)
        w.setblocking(False)
        self._pair = (r, w)
        self._old_wakeup_fd = signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)
        self._previous = {s: signal.signal(s, self._handler) for s in self.signals}
        self._installed = True
        return self

    def wait(self, timeout_s: float) -> bool:
        """Whether a stop was requested, waiting up to timeout_s for one."""
        if self.received is not None:
            return True
        if self._pair is None:
            threading.Event().wait(timeout_s)  # not the main thread: no handler of ours
            return self.received is not None
        r = self._pair[0]
        readable, _, _ = select.select([r], [], [], timeout_s)
        if readable:
            with contextlib.suppress(OSError):
                while r.recv(4096):
                    pass
        return self.received is not None

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if not self._installed:
            return
        signal.set_wakeup_fd(self._old_wakeup_fd)
        if self.received is None:  # no stop asked for: as before
            for s, handler in self._previous.items():
                signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        # else the process is stopping: this handler stays, so that a second SIGTERM arriving
        # as it exits (a parent's own and the parent-death signal) changes nothing
        self._installed = False
        if self._pair is not None:
            for sock in self._pair:
                sock.close()
            self._pair = None


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C."""


@contextlib.contextmanager
def interrupt_once() -> Iterator[list[int]]:
    """SIGINT and SIGTERM raise KeyboardInterrupt (:class:`Terminated` for SIGTERM) once, as
    Ctrl-C always did; every later one is only counted (in the list yielded), so that it
    cannot interrupt the interruption (a trial's shutdown, a campaign stopping its workers,
    the MCAP file's finalisation). The handler takes no lock. SIGINT is left alone when it is
    ignored (a command started in the background). Main thread only (elsewhere a no-op).
    Once a signal came, the handlers stay installed: a late one must not kill the process
    on its way out."""
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield received
        return

    def on_signal(signum: int, frame: FrameType | None) -> None:
        received.append(signum)  # list.append: atomic, no lock of ours
        _RECEIVED.append(signum)
        if len(received) == 1:
            raise Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    sigs = (signal.SIGTERM,) if ignored else (signal.SIGINT, signal.SIGTERM)
    previous = {s: signal.signal(s, on_signal) for s in sigs}
    try:
        yield received
    finally:
        if not received:
            for s, handler in previous.items():
                signal.signal(s, handler)
