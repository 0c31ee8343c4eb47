"""Link health of a socketcand bus, and python-can's log records routed into ours.

python-can's socketcand client does not notice a server that went away: on a closed
connection ``recv`` returns no data, which the client takes for "no frame yet", so a reader
spins at full CPU forever; on a reset connection it logs "Failed to receive" with a whole
traceback (on stderr, through Python's last-resort handler) and raises a bare ``CanError``.

:class:`CheckedSocketcandBus` is that client with the link watched: a closed or reset
connection raises :class:`LinkLost` (a ``can.CanOperationError``, so every handler of bus
errors catches it) whose text says what failed, e.g. "connection to the socketcand server
127.0.0.1:29536 reset", and :func:`link_failure` gives the same text afterwards (the
controller's stop reason uses it). :func:`route_python_can_logs` sends the records of the
``can`` loggers to our logger ``drivers.link`` as one line each, the client's per-read chatter
and its failure tracebacks at DEBUG, and keeps a ``LinkLost`` that ends a ``can.Notifier``
thread from printing a traceback: the command that owns the bus reports it in one line.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
import time
from collections.abc import Iterator
from typing import Any

import can
from can.interfaces.socketcand.socketcand import SocketCanDaemonBus

from drivers.errors import BusError, DeviceError

log = logging.getLogger(__name__)

#: python-can's own loggers (``can.interfaces.socketcand.socketcand`` is a child of "can")
PYTHON_CAN_LOGGERS = ("can",)
#: python-can messages that are a normal part of the socketcand client's work, or a failure
#: the link check reports on its own: logged at DEBUG
_ROUTINE = ("Got incomplete message", "Incomplete message", "Failed to receive")


class LinkLost(can.CanOperationError):
    """The connection to the bus server is gone (closed or reset)."""


def link_failure(bus: object) -> str | None:
    """What failed on ``bus`` ("connection to the socketcand server HOST:PORT reset"), or
    None while its link is healthy (or the bus is not a socketcand link)."""
    failure = getattr(bus, "link_failure", None)
    return failure if isinstance(failure, str) else None


#: how often :func:`listen_alive` looks at the link [s]
_LISTEN_SLICE_S = 0.05


def listen_alive(bus: object, window_s: float) -> None:
    """Let ``window_s`` pass while another thread (a notifier) reads ``bus``, and raise
    :class:`LinkLost` as soon as its link fails meanwhile: a listening window never outlasts
    the server it listens to (``seeker probe --listen 20`` on a simulator that dies)."""
    end = time.monotonic() + window_s
    while True:
        failure = link_failure(bus)
        if failure is not None:
            raise LinkLost(failure)
        left = end - time.monotonic()
        if left <= 0:
            return
        time.sleep(min(left, _LISTEN_SLICE_S))


def check_link(bus: object) -> str | None:
    """:func:`link_failure`, after reading what is pending to see whether the server closed
    the connection since the last read (the frames read are dropped: call it outside the
    cycle, e.g. on a stop reason that may have a lost link behind it)."""
    link = bus
    while not isinstance(link, CheckedSocketcandBus) and hasattr(link, "inner"):
        link = link.inner  # a wrapper (drivers.foreign.GuardedBus): its socketcand link
    if isinstance(link, CheckedSocketcandBus) and link.link_failure is None:
        with contextlib.suppress(can.CanError):  # LinkLost: the failure is recorded
            for _ in range(_DRAIN_LIMIT):  # what arrived before a close hides the close
                if link.recv(0.0) is None:
                    break
    return link_failure(link)


#: frames check_link reads at most to reach a close behind them
_DRAIN_LIMIT = 100_000


@contextlib.contextmanager
def bus_failures(bus: object, during: str) -> Iterator[None]:
    """A bus that fails inside the block (python-can's ``CanError``, among them
    :class:`LinkLost`, or an ``OSError``; or a device gone silent because its link is lost)
    leaves it as one :class:`~drivers.errors.BusError` line naming what failed: "the bus
    failed during bring-up: connection to the socketcand server 127.0.0.1:29536 closed"."""
    try:
        yield
    except (can.CanError, OSError) as exc:
        raise BusError(f"the bus failed during {during}: {link_failure(bus) or exc}") from None
    except DeviceError:
        failure = link_failure(bus)
        if failure is None:
            raise
        raise BusError(f"the bus failed during {during}: {failure}") from None


class CheckedSocketcandBus(SocketCanDaemonBus):
    """python-can's socketcand client that raises :class:`LinkLost` once the server's
    connection is closed or reset (see the module docstring). Same arguments."""

    def __init__(self, channel: str | None, host: str, port: int, **kwargs: Any) -> None:
        self.link_failure: str | None = None
        self._endpoint = f"{host}:{port}"
        route_python_can_logs()
        super().__init__(channel, host, port, **kwargs)

    @property
    def _sock(self) -> socket.socket:
        sock: socket.socket = getattr(self, "_SocketCanDaemonBus__socket")  # noqa: B009 (mangled)
        return sock

    def _lost(self, what: str) -> can.CanOperationError:
        if getattr(self, "_is_shutdown", False):  # our own shutdown, not the server's
            return can.CanOperationError(f"the bus to {self._endpoint} is shut down")
        if self.link_failure is None:
            self.link_failure = f"connection to the socketcand server {self._endpoint} {what}"
            log.debug("%s", self.link_failure)
        return LinkLost(self.link_failure)

    def _what(self, exc: BaseException | None) -> str:
        if isinstance(exc, ConnectionResetError):
            return "reset"
        if isinstance(exc, BrokenPipeError):
            return "closed (broken pipe)"
        if isinstance(exc, OSError) and exc.strerror:
            return f"failed ({exc.strerror})"
        return f"failed ({exc})"

    def _closed_by_peer(self) -> bool:
        """True when the server closed the connection (a read would return no data)."""
        sock = self._sock
        if sock.fileno() < 0:
            return True
        try:
            ready, _, _ = select.select([sock], [], [], 0)
            if not ready:
                return False
            return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
        except (BlockingIOError, InterruptedError):
            return False
        except OSError as exc:
            raise self._lost(self._what(exc)) from None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.link_failure is not None:
            raise LinkLost(self.link_failure)
        try:
            msg, filtered = super()._recv_internal(timeout)
        except can.CanError as exc:
            raise self._lost(self._what(exc.__cause__)) from None
        if msg is None and self._closed_by_peer():
            raise self._lost("closed")
        return msg, filtered

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.link_failure is not None:
            raise LinkLost(self.link_failure)
        try:
            super().send(msg, timeout)
        except OSError as exc:
            raise self._lost(self._what(exc)) from None


class _Router(logging.Handler):
    """python-can's records as one line each in our logger (routine ones at DEBUG)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage().strip().splitlines()
        except Exception:  # a record whose arguments do not format: keep its template
            text = [str(record.msg)]
        first = text[0] if text else ""
        level = logging.DEBUG if first.startswith(_ROUTINE) else record.levelno
        log.log(level, "python-can %s: %s", record.name, first)


_router = _Router()
_installed = threading.Lock()
_previous_hook = threading.excepthook


def _thread_hook(args: threading.ExceptHookArgs) -> None:
    if isinstance(args.exc_value, LinkLost):  # a Notifier thread ended by a lost link
        log.debug("thread %s ended: %s", getattr(args.thread, "name", "?"), args.exc_value)
        return
    _previous_hook(args)


def route_python_can_logs() -> None:
    """Route the ``can`` loggers into ours (idempotent; see the module docstring)."""
    global _previous_hook
    with _installed:
        for name in PYTHON_CAN_LOGGERS:
            logger = logging.getLogger(name)
            if _router not in logger.handlers:
                logger.addHandler(_router)
                logger.propagate = False
        if threading.excepthook is not _thread_hook:
            _previous_hook = threading.excepthook
            threading.excepthook = _thread_hook
