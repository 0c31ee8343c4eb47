"""Trial recorder: the controller's telemetry to one MCAP file (and to the live view), without
ever blocking the cycle.

:class:`McapRecorder` implements :class:`control.telemetry.TelemetrySink`. Each sink method
runs in the 1 kHz cycle and does O(1) work: it appends one item to a deque (or counts a drop
when ``queue_capacity`` items are waiting). A writer thread pops the items, builds the
messages (:class:`tools.recording.messages.TrialEncoder`), encodes each once as JSON and hands the
bytes to the MCAP file (:class:`tools.recording.mcap_file.McapTrialFile`) and, with ``live``, to the
Foxglove WebSocket server (:class:`tools.foxglove.live.LiveServer`). The file is flushed at least
every ``flush_interval_s`` of wall time, so a process killed with SIGKILL leaves a file whose every
chunk but the last fraction of a second can be recovered
(:func:`tools.recording.mcap_read.read_mcap` with ``recover=True``).

A write error (a full disk: ENOSPC) does not stop the trial: the writer closes the file as it
is, keeps serving the live view, and :attr:`McapRecorder.error` says what happened
("<file>: [Errno 28] No space left on device").

``close()`` drains and finalises the file (summary section and footer); it is idempotent
and is what :func:`install_signal_finaliser` runs when a signal ends the process.

(An earlier writer in a child process fed through a shared-memory ring was dropped: on this
project's machines it measured no better than the thread, see BENCHMARKS.md, and its
unfenced write index was not safe on weakly ordered CPUs.)
"""

from __future__ import annotations

import atexit
import json
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from types import FrameType
from typing import Any, Protocol, Self

from control.path_setup import path_from_config
from control.telemetry import CycleRecord, LocateRecord, LogLevel
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from planner.paths import Path as PlanPath
from tools.foxglove.arm_frames import ArmFrames
from tools.foxglove.scene import Message
from tools.recording.mcap_file import McapTrialFile
from tools.recording.messages import (
    Event,
    Item,
    Locate,
    Segments,
    SensorEdge,
    Summary,
    TrialEncoder,
    log_message,
)

#: json.dumps(msg, separators=(",", ":"), default=str) without a new encoder per message
_JSON = json.JSONEncoder(separators=(",", ":"), default=str)


class RecorderState(Enum):
    OPEN = 1
    CLOSING = 2
    CLOSED = 3


@dataclass(frozen=True)
class RecorderStats:
    """What the recorder did: messages written, dropped (queue full), the file size, and the
    write error that stopped the file (None when it is complete)."""

    written: int
    dropped: int
    queue_high_water: int
    bytes: int
    path: str
    error: str | None = None


class Publisher(Protocol):
    """Where the writer thread also sends each encoded message (the live view)."""

    def publish(self, topic: str, ts_ns: int, data: bytes) -> None: ...


class SwitchInterval:
    """Lowers the interpreter's thread switch interval while a recorder is open, so the cycle
    waits at most about this long for the GIL when the writer thread holds it (CPython's
    5 ms default would make a 1 kHz loop miss deadlines). Per recorder, no global state:
    close() restores the value found at open() unless someone changed it since (nested
    recorders close in reverse order, as context managers do)."""

    def __init__(self, interval_s: float | None) -> None:
        self._saved_s = sys.getswitchinterval()
        self._set_s: float | None = None
        if interval_s is not None and self._saved_s > interval_s:
            sys.setswitchinterval(interval_s)
            self._set_s = sys.getswitchinterval()

    def restore(self) -> None:
        if self._set_s is not None and sys.getswitchinterval() == self._set_s:
            sys.setswitchinterval(self._saved_s)
        self._set_s = None


def _check_options(
    meta: dict[str, Any], queue_capacity: int, chunk_size_bytes: int, flush_interval_s: float
) -> None:
    if queue_capacity < 16:
        raise ConfigError("queue_capacity", queue_capacity, "at least 16 items")
    if chunk_size_bytes < 1024:
        raise ConfigError("chunk_size_bytes", chunk_size_bytes, "at least 1024 bytes")
    if not 0 < flush_interval_s <= 10:
        raise ConfigError("flush_interval_s", flush_interval_s, "0 < interval <= 10 s")
    for key in ("path_points_m", "coin_xy_m"):
        if key not in meta:
            raise ConfigError(
                f"meta[{key!r}]", None, "required: the trial's path polyline and coin position"
            )


def _config_path(cfg: SeekerConfig) -> PlanPath:
    return path_from_config(cfg)


class McapRecorder:
    """A TelemetrySink that writes one MCAP file per trial (see the module docstring).

    Args:
        path: the MCAP file to create (its directory must exist); None: no file (the live
            view only). A file that cannot be opened raises ConfigError naming ``--out``; one
            whose first write fails (a full disk) is recorded as :attr:`error`, as any later
            write error.
        cfg: the setup (joint names, the arm model for the transforms, sensing radius).
        meta: trial description: "policy", "coin_s_m", "coin_xy_m" [x, y], "path_points_m"
            (polyline [[x, y], ...] drawn in the scene), "sensing_radius_m"; optional
            "coin_diameter_m"; any other JSON-serialisable keys are stored in the file's
            metadata record "seeker.trial".
        frames: the arm's frame tree; None builds it from cfg's arm model.
        plan_path: the path whose tangent at each cycle's s_ref_m signs the speeds; None: the
            configuration's path.
        live: a publisher that also receives every message (tools.foxglove.live.LiveServer).
        queue_capacity: bounded queue length (items); beyond it telemetry is dropped and counted.
        chunk_size_bytes: MCAP chunk size (uncompressed bytes).
        flush_interval_s: the writer finishes the chunk and flushes the file at least this often
            (wall time) while data arrives.
        tf_period_ns: bus-time interval between /tf messages (0 = every cycle).
        compress: zstd chunk compression (when the zstandard module is present).
        switch_interval_s: see :class:`SwitchInterval`; None leaves it alone.
        yield_every: the writer releases the GIL (``time.sleep(0)``) after every this many
            items (a power of two; 0 = never), so that the cycle rarely waits for it.
        opened: the recorder appends itself once it runs, as the last step of its
            constructor: an owner that registered their closing before (the trial's exit
            stack) closes it even when a signal interrupts the constructor's return.
    """

    def __init__(
        self,
        path: str | None,
        cfg: SeekerConfig,
        meta: dict[str, Any],
        *,
        frames: ArmFrames | None = None,
        plan_path: PlanPath | None = None,
        live: Publisher | None = None,
        queue_capacity: int = 1 << 18,
        chunk_size_bytes: int = 64 * 1024,
        flush_interval_s: float = 0.2,
        tf_period_ns: int = 10_000_000,
        compress: bool = True,
        switch_interval_s: float | None = 2e-4,
        yield_every: int = 0,
        opened: list[McapRecorder] | None = None,
    ) -> None:
        _check_options(meta, queue_capacity, chunk_size_bytes, flush_interval_s)
        if yield_every < 0 or (yield_every & (yield_every - 1)) != 0:
            raise ConfigError("yield_every", yield_every, "0 or a power of two (1, 2, 4, 8, ...)")
        self.path = str(path) if path is not None else ""
        self._capacity = queue_capacity
        self._queue: deque[Item] = deque()
        self._flush_interval_s = flush_interval_s
        self.dropped = 0
        self.high_water = 0
        self._state = RecorderState.OPEN
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._live = live
        self._written = 0
        self._last_ts_ns = 0
        self._file: McapTrialFile | None = None
        # everything slow before the file exists (the arm's frames load its model): a
        # Ctrl-C in the middle of this constructor leaves no file or, past it, a recorder
        # in ``opened`` that its owner closes
        self._enc = TrialEncoder(
            cfg,
            dict(meta),
            frames if frames is not None else ArmFrames.from_config(cfg),
            plan_path if plan_path is not None else _config_path(cfg),
            tf_period_ns,
            self._emit,
            self._emit_bytes,
        )
        self._thread = threading.Thread(target=self._run, name="mcap-recorder", daemon=True)
        self._yield_mask = yield_every - 1 if yield_every > 0 else -1
        if path is not None:
            try:
                self._file = McapTrialFile(self.path, cfg, dict(meta), chunk_size_bytes, compress)
            except ConfigError:
                raise
            except Exception as exc:  # the header could not be written: as any write error
                self._error = exc
        try:
            self._switch = SwitchInterval(switch_interval_s)
            self._thread.start()
        except BaseException:  # interrupted before the writer runs: no recording, no file
            self._state = RecorderState.CLOSED
            if self._file is not None:
                self._file.discard()
            raise
        if opened is not None:
            opened.append(self)

    # ----------------------------------------------------------------- TelemetrySink (cycle side)

    def _put(self, item: Item) -> None:
        q = self._queue
        n = len(q)
        if n >= self._capacity or self._state is not RecorderState.OPEN:
            self.dropped += 1
            return
        q.append(item)
        if n >= self.high_water:
            self.high_water = n + 1

    def can_frame(self, ts_ns: int, arbitration_id: int, data: bytes, is_rx: bool) -> None:
        self._put((ts_ns, arbitration_id, data, is_rx))

    def cycle(self, rec: CycleRecord) -> None:
        self._put(rec)

    def segments(self, ts_ns: int, phase: str, segments: list[dict[str, float]]) -> None:
        self._put(Segments(ts_ns, phase, segments))

    def sensor_edge(self, ts_ns: int, active: bool, device_time_us: int, s_ref_m: float) -> None:
        self._put(SensorEdge(ts_ns, active, device_time_us, s_ref_m))

    def locate(self, ts_ns: int, rec: LocateRecord) -> None:
        self._put(Locate(ts_ns, rec))

    def event(self, ts_ns: int, level: LogLevel, text: str) -> None:
        self._put(Event(ts_ns, level, text))

    def summary(self, ts_ns: int, result: dict[str, object]) -> None:
        self._put(Summary(ts_ns, result))

    # ----------------------------------------------------------------- state

    @property
    def state(self) -> RecorderState:
        return self._state

    @property
    def error(self) -> BaseException | None:
        """The write error that stopped the file (e.g. disk full), else None."""
        return self._error

    @property
    def error_text(self) -> str | None:
        """One line naming the file and the error, or None."""
        exc = self._error
        if exc is None:
            return None
        if isinstance(exc, OSError) and exc.strerror:
            return f"{self.path}: [Errno {exc.errno}] {exc.strerror}"
        return f"{self.path}: {type(exc).__name__}: {exc}"

    @property
    def written(self) -> int:
        """Messages written to the file so far."""
        return self._file.written if self._file is not None else self._written

    def close(self, timeout_s: float = 30.0) -> RecorderStats:
        """Drain the queue, write the summary section and close the file. Idempotent.

        Safe to call while another close() is in progress (it then waits for the same writer
        thread). Never from a signal handler: it joins the writer thread (issue 23).
        """
        if self._state is RecorderState.OPEN:
            self._state = RecorderState.CLOSING
            self._stop.set()
        if self._thread.is_alive() and threading.current_thread() is not self._thread:
            self._thread.join(timeout_s)
        if self._state is not RecorderState.CLOSED:
            self._switch.restore()
        self._state = RecorderState.CLOSED
        size = Path(self.path).stat().st_size if self.path and Path(self.path).exists() else 0
        return RecorderStats(
            self.written, self.dropped, self.high_water, size, self.path, self.error_text
        )

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----------------------------------------------------------------- writer thread

    def _emit(self, topic: str, ts_ns: int, msg: Message) -> None:
        self._emit_bytes(topic, ts_ns, _JSON.encode(msg).encode("utf-8"))

    def _emit_bytes(self, topic: str, ts_ns: int, data: bytes) -> None:
        """One message already encoded as JSON: to the file and the live view."""
        self._last_ts_ns = max(self._last_ts_ns, ts_ns)
        if self._file is not None:
            try:
                self._file.write(topic, ts_ns, data)
            except Exception as exc:  # disk full, closed file: stop the file, keep going
                self._file_failed(exc)
        elif self._error is None:  # no file at all (the live view only): count what went out
            self._written += 1
        if self._live is not None:
            self._live.publish(topic, ts_ns, data)

    def _file_failed(self, exc: BaseException) -> None:
        if self._error is None:
            self._error = exc
        if self._file is not None:
            self._file.abort()
            self._written = self._file.written
            self._file = None

    def _flush(self) -> None:
        if self._file is not None:
            try:
                self._file.flush()
            except Exception as exc:
                self._file_failed(exc)

    def _run(self) -> None:
        q = self._queue
        enc = self._enc
        last_flush = time.monotonic()
        pending = False
        handled = 0
        while True:
            try:
                item = q.popleft()
            except IndexError:
                if self._stop.is_set():
                    break
                if pending and time.monotonic() - last_flush >= self._flush_interval_s:
                    self._flush()
                    pending = False
                    last_flush = time.monotonic()
                time.sleep(0.002)
                continue
            enc.dropped = self.dropped
            try:
                enc.handle(item)
            except Exception as exc:  # bad data from a caller: keep it, keep recording
                self._file_failed(exc)
            pending = True
            handled += 1
            if (handled & self._yield_mask) == 0:
                time.sleep(0)  # a switch point: lets a waiting cycle take the GIL now
            if (handled & 0x3F) == 0 and time.monotonic() - last_flush >= self._flush_interval_s:
                self._flush()
                pending = False
                last_flush = time.monotonic()
        self._finish()

    def _finish(self) -> None:
        """The closing /log message, then the file's summary section and footer."""
        text = f"recorder closed: {self.written} messages written, {self.dropped} dropped"
        self._emit(
            "/log",
            self._last_ts_ns,
            log_message(self._last_ts_ns, LogLevel.INFO, text, "seeker.recorder"),
        )
        if self._file is not None:
            try:
                self._file.finish()
            except Exception as exc:
                self._file_failed(exc)


Recorder = McapRecorder


def open_recorder(
    path: str | None, cfg: SeekerConfig, meta: dict[str, Any], **options: Any
) -> McapRecorder:
    """Create the MCAP file at path and start its writer (options: see McapRecorder)."""
    return McapRecorder(path, cfg, meta, **options)


SignalHandler = Callable[[int, FrameType | None], Any] | int | None


def install_signal_finaliser(
    recorder: McapRecorder,
    signals: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM),
) -> Callable[[], None]:
    """Make SIGINT/SIGTERM end the process's work with recorder's file finalised.

    The first signal behaves as before (the previous handler, or by default SIGINT raises
    KeyboardInterrupt and SIGTERM exits with status 128 + 15); the recorder is closed as that
    exception unwinds: by ``restore()`` (the trial runner's exit stack) or, when nothing
    catches it, at interpreter exit. The handler itself never closes the recorder: close()
    joins the writer thread and a handler must not block on a lock its own thread may hold
    (issue 23). A second signal while the first unwinds is only counted, so it cannot cut
    the finalisation short. Call from the main thread. Returns ``restore``, which closes the
    recorder (idempotent) and only then puts the old handlers back.
    """
    previous: dict[signal.Signals, SignalHandler] = {s: signal.getsignal(s) for s in signals}
    fired: list[int] = []

    def handler(signum: int, frame: FrameType | None) -> None:
        fired.append(signum)  # list.append: atomic, takes no lock of ours
        if len(fired) > 1:
            return  # already unwinding: let the finalisation finish
        prev = previous.get(signal.Signals(signum))
        if callable(prev):
            prev(signum, frame)
        elif signum == signal.SIGINT:
            raise KeyboardInterrupt
        else:
            raise SystemExit(128 + signum)

    for s in signals:
        signal.signal(s, handler)
    atexit.register(recorder.close)  # a signal nobody caught: finalised on the way out

    def restore() -> None:
        recorder.close()
        atexit.unregister(recorder.close)
        for s, prev in previous.items():
            signal.signal(s, prev if prev is not None else signal.SIG_DFL)

    return restore
