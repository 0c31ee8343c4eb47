"""tools.foxglove.live.LiveServer on its own: the SDK's server with our channels, a viewer
that stops reading cannot block the publisher (the recorder's writer thread)."""

from __future__ import annotations

import json
import threading
import time

from websockets.sync.client import connect

from tools.foxglove import schemas as fx
from tools.foxglove.live import LiveServer


def _subscribe_all(ws: object) -> int:
    channels: list[dict[str, object]] = []
    while not channels:
        msg = json.loads(ws.recv(timeout=10))  # type: ignore[attr-defined]
        if msg.get("op") == "advertise":
            channels = msg["channels"]
    subs = [{"id": c["id"], "channelId": c["id"]} for c in channels]
    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))  # type: ignore[attr-defined]
    return len(channels)


def test_every_topic_is_advertised_with_its_json_schema() -> None:
    with LiveServer("127.0.0.1:0") as server:
        with connect(f"ws://{server.address}", subprotocols=["foxglove.sdk.v1"]) as ws:  # type: ignore[list-item]
            channels: list[dict[str, object]] = []
            while not channels:
                msg = json.loads(ws.recv(timeout=10))
                if msg.get("op") == "advertise":
                    channels = msg["channels"]
        by_topic = {c["topic"]: c for c in channels}
        assert set(by_topic) == set(fx.TOPICS)
        for topic, schema in fx.TOPICS.items():
            c = by_topic[topic]
            assert c["schemaName"] == schema["title"] and c["schemaEncoding"] == "jsonschema"
            assert json.loads(str(c["schema"])) == schema


def test_a_viewer_that_stops_reading_never_blocks_the_publisher() -> None:
    payload = json.dumps({"x": "y" * 2000}).encode()
    with LiveServer("127.0.0.1:0") as server:
        # a viewer that reads nothing does not read the server's answer to its close either:
        # it leaves at once instead of waiting the client's default 10 s for it
        url = f"ws://{server.address}"
        with connect(url, subprotocols=["foxglove.sdk.v1"], close_timeout=0.1) as ws:  # type: ignore[list-item]
            assert _subscribe_all(ws) == len(fx.TOPICS)
            time.sleep(0.3)  # not an assertion: subscribed; from now on the viewer reads nothing
            n = 100_000  # 200 MB: far beyond any socket buffer and the SDK's backlog
            done = threading.Event()

            def publish() -> None:
                for k in range(n):
                    server.publish("/can/raw", k, payload)
                done.set()

            t = threading.Thread(target=publish, daemon=True)
            t.start()
            assert done.wait(120), "publish blocked on a viewer that does not read"
        assert server.published == n and server.failed == 0
