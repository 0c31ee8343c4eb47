"""A faster ``mcap.writer.Writer.add_message`` for chunked files: the same bytes, one
``struct.pack`` per message instead of seven.

``Writer.add_message`` builds a ``Message`` record object and writes it field by field
(``RecordBuilder.write2/4/8``, a placeholder length patched with two seeks): about 100 µs of
the recorder's writer thread per 1 kHz cycle, where it competes with the control loop for
the GIL. :class:`MessageAppender` does exactly what ``add_message`` does to the writer's state
(file statistics, the chunk's time range and message index, the record bytes, the chunk
size check) on the writer's own objects, so the file is byte-identical
(tests/test_log_mcap_fast.py writes the same messages both ways and compares the files).

It reaches into the writer's private attributes, so it is used only with the mcap version
it was written against (:data:`SUPPORTED_VERSIONS`) and when every attribute it needs is
there; otherwise it calls ``Writer.add_message``.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any

from mcap.records import MessageIndex
from mcap.writer import Writer

#: mcap package versions whose Writer internals this module mirrors
SUPPORTED_VERSIONS = ("1.6.0",)
#: Message record header: opcode, record length, channel id, sequence, log time, publish time
_HEADER = struct.Struct("<BQHIQQ")
_OPCODE_MESSAGE = 0x05
_FIXED_LEN = 2 + 4 + 8 + 8


def _mcap_version() -> str:
    try:
        from importlib.metadata import version

        return version("mcap")
    except Exception:  # not installed as a distribution: do not guess
        return ""


class MessageAppender:
    """``append(channel_id, ts_ns, data, sequence)`` = ``writer.add_message(channel_id,
    log_time=ts_ns, data=data, publish_time=ts_ns, sequence=sequence)`` (ts_ns >= 0)."""

    def __init__(self, writer: Writer) -> None:
        self._writer = writer
        self._stats: Any = getattr(writer, "_Writer__statistics", None)
        self._chunk: Any = getattr(writer, "_Writer__chunk_builder", None)
        self._chunk_size: Any = getattr(writer, "_Writer__chunk_size", None)
        self._finalize: Callable[[], None] | None = getattr(writer, "_Writer__finalize_chunk", None)
        self.fast = (
            _mcap_version() in SUPPORTED_VERSIONS
            and self._stats is not None
            and self._chunk is not None
            and isinstance(self._chunk_size, int)
            and self._finalize is not None
            and hasattr(self._chunk, "record_writer")
            and hasattr(self._chunk.record_writer, "_buffer")
        )
        self.append = self._fast if self.fast else self._slow

    def _slow(self, channel_id: int, ts_ns: int, data: bytes, sequence: int) -> None:
        self._writer.add_message(
            channel_id, log_time=ts_ns, data=data, publish_time=ts_ns, sequence=sequence
        )

    def _fast(self, channel_id: int, ts_ns: int, data: bytes, sequence: int) -> None:
        st = self._stats
        if st.message_count == 0 or ts_ns < st.message_start_time:
            st.message_start_time = ts_ns
        if ts_ns > st.message_end_time:
            st.message_end_time = ts_ns
        st.channel_message_counts[channel_id] += 1
        st.message_count += 1
        cb = self._chunk
        if cb.num_messages == 0 or ts_ns < cb.message_start_time:
            cb.message_start_time = ts_ns
        if ts_ns > cb.message_end_time:
            cb.message_end_time = ts_ns
        buf = cb.record_writer._buffer  # replaced by a new BytesIO at every chunk's end
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = MessageIndex(channel_id=channel_id, records=[])
        index.records.append((ts_ns, buf.tell()))
        cb.num_messages += 1
        buf.write(
            _HEADER.pack(
                _OPCODE_MESSAGE, _FIXED_LEN + len(data), channel_id, sequence, ts_ns, ts_ns
            )
        )
        buf.write(data)
        if buf.tell() > self._chunk_size:
            self._finalize()  # type: ignore[misc]
