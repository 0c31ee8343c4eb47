"""One trial's MCAP file: header, metadata, the channels of :data:`tools.foxglove.schemas.TOPICS`,
messages in small chunks, and the summary section at the end.

Written with ``mcap.writer.Writer`` (its messages through
:class:`tools.recording.mcap_fast.MessageAppender`,
the same bytes at a seventh of the calls). :meth:`McapTrialFile.flush` ends the current chunk and
pushes it to the OS, so that a file whose writer is killed keeps everything up to the last
flush (:func:`tools.recording.mcap_read.read_mcap` with ``recover=True``).
"""

from __future__ import annotations

import contextlib
import json
import os
from dataclasses import asdict
from typing import IO, Any

from mcap.writer import CompressionType, Writer

from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from tools.foxglove import schemas as fx
from tools.recording.mcap_fast import MessageAppender


class McapTrialFile:
    """Opening raises ConfigError naming ``--out`` when the file cannot be created, and the
    OSError of the first write when its header cannot be written (a full disk)."""

    def __init__(
        self,
        path: str,
        cfg: SeekerConfig,
        meta: dict[str, Any],
        chunk_size_bytes: int,
        compress: bool,
    ) -> None:
        self.path = path
        self.written = 0
        try:
            self._stream: IO[bytes] = open(path, "wb")  # noqa: SIM115 (closed in finish/abort)
        except (OSError, ValueError) as exc:
            reason = getattr(exc, "strerror", None) or str(exc)
            raise ConfigError("--out", path, f"a writable file path ({reason})") from None
        try:
            self._start(cfg, meta, chunk_size_bytes, compress)
        except Exception:  # a full disk at the first write: the caller records the error
            self.abort()
            raise
        except BaseException:  # Ctrl-C/SIGTERM mid-header: nothing was recorded, no file
            self.discard()
            raise

    def _start(
        self, cfg: SeekerConfig, meta: dict[str, Any], chunk_size_bytes: int, compress: bool
    ) -> None:
        """Header, metadata and channels, pushed to the OS at once (a full disk shows here)."""
        compression = CompressionType.NONE
        if compress:
            with contextlib.suppress(ImportError):
                import zstandard  # noqa: F401

                compression = CompressionType.ZSTD
        self._writer = Writer(self._stream, chunk_size=chunk_size_bytes, compression=compression)
        self._writer.start(profile="", library="seeker recorder")
        self._writer.add_metadata(
            "seeker.trial", {k: json.dumps(v, default=str) for k, v in meta.items()}
        )
        self._writer.add_metadata(
            "seeker.config",
            {
                section: json.dumps(asdict(getattr(cfg, section)), default=str)
                for section in ("path", "ret", "sensor", "control")
            },
        )
        self._channels: dict[str, int] = {}
        for topic, schema in fx.TOPICS.items():
            sid = self._writer.register_schema(
                schema["title"], fx.SCHEMA_ENCODING, fx.schema_bytes(schema)
            )
            self._channels[topic] = self._writer.register_channel(topic, fx.MESSAGE_ENCODING, sid)
        self._stream.flush()
        self._append = MessageAppender(self._writer).append

    def write(self, topic: str, ts_ns: int, data: bytes) -> None:
        """One JSON message; log and publish time ts_ns (bus time, clamped at 0)."""
        ts = max(int(ts_ns), 0)
        self._append(self._channels[topic], ts, data, self.written)
        self.written += 1

    def flush(self) -> None:
        """Finish the current chunk and push everything to the OS (survives a SIGKILL)."""
        self._writer.flush()

    def finish(self) -> None:
        """Write the summary section and the footer; close the file."""
        try:
            self._writer.finish()
        finally:
            self.abort()

    def abort(self) -> None:
        """Close the file as it is (readable in recover mode)."""
        with contextlib.suppress(OSError, ValueError):
            self._stream.close()

    def discard(self) -> None:
        """Close and remove the file: a recording interrupted before it started."""
        self.abort()
        with contextlib.suppress(OSError):
            os.unlink(self.path)
