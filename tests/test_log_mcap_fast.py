"""The recorder's fast paths write the same bytes as the straightforward ones: CAN frames
encoded as JSON text directly (tools.recording.messages.TrialEncoder with emit_raw) and MCAP
messages appended with one struct.pack (tools.recording.mcap_fast.MessageAppender)."""

from __future__ import annotations

import io
import json
import random
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from drivers.can_errors import CAN_EFF_FLAG, CAN_ERR_FLAG, CAN_RTR_FLAG
from drivers.config import SeekerConfig
from planner.paths import fillet_polyline
from tools.foxglove.arm_frames import ArmFrames
from tools.recording.mcap_fast import MessageAppender
from tools.recording.messages import TrialEncoder

CFG = SeekerConfig()
META: dict[str, Any] = {
    "coin_xy_m": [-0.3, 0.45],
    "path_points_m": [[-0.5, 0.45], [0.5, 0.45]],
}


def _encoder(raw: list[tuple[str, int, bytes]] | None, out: list[tuple[str, int, bytes]]) -> Any:
    def emit(topic: str, ts_ns: int, msg: dict[str, Any]) -> None:
        out.append((topic, ts_ns, json.dumps(msg, separators=(",", ":"), default=str).encode()))

    def emit_raw(topic: str, ts_ns: int, data: bytes) -> None:
        assert raw is not None
        raw.append((topic, ts_ns, data))

    path = fillet_polyline([(-0.5, 0.45), (0.5, 0.45)], 0.03)
    frames = ArmFrames.from_config(CFG)
    return TrialEncoder(CFG, META, frames, path, 0, emit, emit_raw if raw is not None else None)


def test_can_frames_as_json_text_equal_json_dumps() -> None:
    rng = random.Random(3)
    items: list[tuple[int, int, Any, bool]] = [
        (0, 0x80, b"", False),  # SYNC
        (-5, 0x701, b"\x05", True),  # a negative time is clamped to 0 in the stamp
        (1_999_999_999, 0x12345678 | CAN_EFF_FLAG, bytearray(b"\x00\xff\x10"), True),
        (3_000_000_001, 0x1ABCDE, b"\x01\x02", False),  # unflagged id > 0x7FF: extended
        (7, 0x601 | CAN_RTR_FLAG, b"", True),
        (8, 0x24 | CAN_ERR_FLAG, bytes(8), True),
    ]
    for _ in range(300):
        flagged = rng.choice([rng.randrange(0x800), rng.randrange(1 << 29) | CAN_EFF_FLAG])
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(9)))
        items.append((rng.randrange(1 << 40), flagged, data, rng.random() < 0.5))
    slow: list[tuple[str, int, bytes]] = []
    fast: list[tuple[str, int, bytes]] = []
    slow_enc = _encoder(None, slow)
    fast_enc = _encoder(fast, [])
    for item in items:
        slow_enc._can(item)
        fast_enc._can(item)
    assert len(fast) == len(items)
    assert fast == slow
    assert json.loads(fast[2][2])["timestamp"] == {"sec": 1, "nsec": 999_999_999}
    assert json.loads(fast[5][2])["error_frame"] is True


def _write(fast: bool, messages: list[tuple[int, int, bytes]]) -> bytes:
    stream = io.BytesIO()
    w = Writer(stream, chunk_size=2048, compression=CompressionType.NONE)
    w.start(profile="", library="test")
    channels = []
    for name in ("/a", "/b", "/c"):
        sid = w.register_schema(name, "jsonschema", b"{}")
        channels.append(w.register_channel(name, "json", sid))
    appender = MessageAppender(w)
    assert appender.fast is True, (
        "pyproject pins the mcap that tools/recording/mcap_fast.py mirrors"
    )
    for seq, (ch, ts, data) in enumerate(messages):
        if fast:
            appender.append(channels[ch], ts, data, seq)
        else:
            w.add_message(channels[ch], log_time=ts, data=data, publish_time=ts, sequence=seq)
        if seq == 500:
            w.flush()  # an early chunk end, as the recorder's periodic flush
    w.finish()
    return stream.getvalue()


def test_message_appender_writes_the_bytes_add_message_writes() -> None:
    rng = random.Random(5)
    messages = [
        (
            rng.randrange(3),
            rng.randrange(10**9) + (i // 10) * 10**6,
            rng.randbytes(rng.randrange(90)),
        )
        for i in range(2000)
    ]
    slow = _write(False, messages)
    fast = _write(True, messages)
    assert fast == slow
    read = [
        (ch.topic, m.log_time, m.data, m.sequence)
        for _, ch, m in make_reader(io.BytesIO(fast)).iter_messages(log_time_order=False)
    ]
    assert len(read) == len(messages)
    assert [r[2] for r in read] == [m[2] for m in messages]
    summary = make_reader(io.BytesIO(fast)).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == len(messages)
    assert summary.statistics.chunk_count > 3
