"""Read a trial's MCAP file back into decoded JSON messages.

Two modes:

* strict (default): the file must be complete (footer, summary section); every channel must
  have a schema and every message must decode as JSON. Anything else raises
  :class:`McapReadError` naming the file and the problem.
* recover (``recover=True``): read records sequentially and stop quietly at the first damaged
  or truncated record, returning every message before it (the way to read the file of a
  process killed with SIGKILL). ``McapContents.complete`` says whether the footer was reached.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk

from drivers.errors import SeekerError

#: the first bytes of every MCAP file
MCAP_MAGIC = b"\x89MCAP0\r\n"


class McapReadError(SeekerError):
    """An MCAP file is missing, truncated or corrupt, or a message does not decode."""

    def __init__(self, path: str, problem: str, fix: str = "") -> None:
        self.path = path
        self.problem = problem
        hint = f"; {fix}" if fix else ""
        super().__init__(f"{path}: {problem}{hint}")


@dataclass(frozen=True)
class ChannelInfo:
    """One MCAP channel and its schema (name, encoding, text)."""

    channel_id: int
    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    schema: dict[str, Any] | None


@dataclass(frozen=True)
class DecodedMessage:
    """One message: its topic, integer-nanosecond log/publish times and decoded JSON."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: dict[str, Any]


@dataclass
class McapContents:
    """Everything read from one file."""

    path: str
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    messages: list[DecodedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: True when the footer was reached (the file was finalised)
    complete: bool = False
    #: why reading stopped early (recover mode), else None
    stopped_because: str | None = None
    #: message counts per channel id from the summary's statistics record (strict mode)
    statistics_counts: dict[int, int] | None = None

    def topic(self, name: str) -> list[DecodedMessage]:
        """The messages of one topic in file order."""
        return [m for m in self.messages if m.topic == name]

    def topics(self) -> set[str]:
        return {c.topic for c in self.channels.values()}

    def trial_meta(self) -> dict[str, Any]:
        """The recorder's "seeker.trial" metadata record, values decoded from JSON."""
        raw = self.metadata.get("seeker.trial", {})
        return {k: json.loads(v) for k, v in raw.items()}


def _channel_info(channel: Any, schema: Any, path: str) -> ChannelInfo:
    if schema is None:
        raise McapReadError(
            path, f"channel {channel.topic!r} has no schema", "every channel needs one"
        )
    parsed: dict[str, Any] | None = None
    if schema.encoding == "jsonschema":
        try:
            parsed = json.loads(bytes(schema.data).decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise McapReadError(path, f"schema {schema.name!r} is not valid JSON ({exc})") from None
    return ChannelInfo(
        channel.id, channel.topic, channel.message_encoding, schema.name, schema.encoding, parsed
    )


def _decode(info: ChannelInfo, message: Any, path: str) -> DecodedMessage:
    if info.message_encoding != "json":
        raise McapReadError(
            path,
            f"channel {info.topic!r} has message encoding {info.message_encoding!r}",
            "only json is supported",
        )
    try:
        data = json.loads(bytes(message.data).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise McapReadError(
            path,
            f"a message on {info.topic!r} at log time {message.log_time} ns "
            f"does not decode as JSON ({exc})",
        ) from None
    if not isinstance(data, dict):
        raise McapReadError(path, f"a message on {info.topic!r} is not a JSON object")
    return DecodedMessage(
        info.topic, int(message.log_time), int(message.publish_time), int(message.sequence), data
    )


def _read_strict(path: str, out: McapContents) -> None:
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                raise McapReadError(
                    path,
                    "has no summary section (not finalised)",
                    f"the recording was interrupted; `seeker report {path}` reports what is left",
                )
            for cid, ch in summary.channels.items():
                out.channels[cid] = _channel_info(ch, summary.schemas.get(ch.schema_id), path)
            if summary.statistics is not None:
                out.statistics_counts = dict(summary.statistics.channel_message_counts)
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                info = out.channels.get(channel.id) or _channel_info(channel, _schema, path)
                out.messages.append(_decode(info, message, path))
            for md in reader.iter_metadata():
                out.metadata[md.name] = dict(md.metadata)
        out.complete = True
    except McapReadError:
        raise
    except (McapError, struct.error, ValueError, EOFError, OSError, KeyError) as exc:
        raise McapReadError(
            path,
            f"is truncated or corrupt ({type(exc).__name__}: {exc})",
            f"if the recording was killed, `seeker report {path}` reports what is left",
        ) from None


def _iter_records_recovering(path: str, out: McapContents) -> Iterator[Any]:
    with open(path, "rb") as f:
        records = StreamReader(f, emit_chunks=True).records
        while True:
            try:
                record = next(records)
                inner = (
                    breakup_chunk(record, validate_crc=True)
                    if isinstance(record, Chunk)
                    else [record]
                )
            except StopIteration:
                return
            except Exception as exc:  # any damage ends the readable part of the file
                out.stopped_because = (
                    f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
                )
                return
            yield from inner
            if isinstance(record, Footer):
                out.complete = True


def _read_recovering(path: str, out: McapContents) -> None:
    schemas: dict[int, Any] = {}
    for record in _iter_records_recovering(path, out):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            if record.id not in out.channels:
                out.channels[record.id] = _channel_info(record, schemas.get(record.schema_id), path)
        elif isinstance(record, Message):
            info = out.channels.get(record.channel_id)
            if info is None:
                out.stopped_because = f"message for unknown channel {record.channel_id}"
                return
            try:
                out.messages.append(_decode(info, record, path))
            except McapReadError as exc:
                out.stopped_because = exc.problem
                return
        elif isinstance(record, Metadata):
            out.metadata[record.name] = dict(record.metadata)


def read_mcap(path: str | Path, *, recover: bool = False) -> McapContents:
    """Read and decode every message of an MCAP file (see the module docstring for modes)."""
    p = str(path)
    if not Path(p).is_file():
        raise McapReadError(p, "no such file")
    with open(p, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
    if not recover and head != MCAP_MAGIC:
        raise McapReadError(
            p,
            "is not an MCAP file (it does not start with the MCAP magic)",
            "give a trial's file (seeker trial --out FILE.mcap) or a campaign directory",
        )
    out = McapContents(path=p)
    try:
        if recover:
            _read_recovering(p, out)
        else:
            _read_strict(p, out)
    except McapReadError:
        raise
    except Exception as exc:  # the mcap package raises assorted errors on bad input
        raise McapReadError(p, f"cannot be read ({type(exc).__name__}: {exc})") from None
    return out
