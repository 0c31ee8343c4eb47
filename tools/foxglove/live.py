"""The live view: the trial's channels (or the simulator's ground truth) over Foxglove's
WebSocket protocol, served by the ``foxglove-sdk`` package (``foxglove.start_server``,
one ``foxglove.Channel`` per topic with our JSON schemas, in a context of its own).

:class:`LiveServer` is a :class:`tools.recording.recorder.Publisher`: the recorder's writer
thread hands it every message it has encoded for the file (never the cycle), so the live
view carries exactly the MCAP's messages. The SDK queues per client and drops the oldest when
a client is slow (``message_backlog_size``: 16,384, about 2 s of a trial), so nothing here can
block the writer; what the cycle could not queue is counted by the recorder (``recorder_dropped``).
The scene is sent again every ``scene_every_s`` so a viewer that connects mid-trial still
sees the path and the coin.

:class:`SimLiveView` samples a running simulator (``seeker sim --live``) at ``rate_hz``:
arm pose, coin, sensor state, drive states and bus load, whatever controller is connected.
Both bind to loopback unless the user names another address (``--live HOST:PORT``).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from control.path_setup import path_from_config
from drivers.config import SeekerConfig
from drivers.errors import ConfigError
from tools.foxglove import schemas as fx
from tools.foxglove.arm_frames import ArmFrames
from tools.foxglove.scene import frame_transforms, scene_update, stamp

if TYPE_CHECKING:
    import foxglove
    import foxglove.websocket

    from sim.bus_server import BusServer
    from sim.simulator import Simulator

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
DEFAULT_ADDRESS = f"{DEFAULT_HOST}:{DEFAULT_PORT}"


def parse_address(text: str, option: str = "--live") -> tuple[str, int]:
    """``[HOST:]PORT`` → (host, port); the host defaults to loopback. ConfigError otherwise."""
    host, sep, port_text = text.rpartition(":")
    host = host.strip("[]") if sep else DEFAULT_HOST
    try:
        port = int(port_text)
    except ValueError:
        raise ConfigError(option, text, "[HOST:]PORT, e.g. 8765 or 127.0.0.1:8765") from None
    if not 0 <= port <= 65535 or not host:
        raise ConfigError(option, text, "[HOST:]PORT with a port 0..65535, e.g. 8765")
    return host, port


def _first_viewer(event: threading.Event) -> foxglove.websocket.ServerListener:
    """foxglove-sdk's server listener that sets ``event`` at a client's first subscription
    (the SDK's own protocol class, its other callbacks doing nothing)."""
    from foxglove.websocket import ServerListener

    class FirstViewer(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            event.set()

    return FirstViewer()


class LiveServer:
    """A Foxglove WebSocket server with one channel per topic (see the module docstring).

    Raises ConfigError naming ``option`` when the address cannot be bound.
    """

    def __init__(
        self,
        address: str,
        topics: dict[str, fx.Schema] | None = None,
        *,
        name: str = "seeker",
        option: str = "--live",
        scene_every_s: float = 1.0,
        backlog_messages: int = 16384,
    ) -> None:
        import foxglove

        host, port = parse_address(address, option)
        self._ctx = foxglove.Context()
        self._viewer = threading.Event()
        try:
            self._server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self._ctx,
                server_listener=_first_viewer(self._viewer),
                message_backlog_size=backlog_messages,  # about 2 s of a trial per viewer
            )
        except Exception as exc:  # the SDK raises RuntimeError for a taken port
            raise ConfigError(option, address, f"a free address to listen on ({exc})") from None
        self.host = host
        self.port = int(self._server.port)
        self._channels: dict[str, foxglove.Channel] = {}
        for topic, schema in (topics if topics is not None else fx.TOPICS).items():
            self._channels[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=schema["title"],
                    encoding=fx.SCHEMA_ENCODING,
                    data=fx.schema_bytes(schema),
                ),
                message_encoding=fx.MESSAGE_ENCODING,
                context=self._ctx,
            )
        self._scene: tuple[int, bytes] | None = None
        self._scene_every_s = scene_every_s
        self._scene_sent = 0.0
        self.published = 0
        #: messages the SDK refused (a closed channel, a stopped server)
        self.failed = 0
        self._stopped = False

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def publish(self, topic: str, ts_ns: int, data: bytes) -> None:
        """One JSON-encoded message; log time ts_ns (bus time). Never raises, never blocks."""
        channel = self._channels.get(topic)
        if channel is None or self._stopped:
            return
        try:
            channel.log(data, log_time=max(int(ts_ns), 0))
            self.published += 1
        except Exception:
            self.failed += 1
        now = time.monotonic()
        if topic == "/scene":
            self._scene = (ts_ns, data)
            self._scene_sent = now
        elif self._scene is not None and now - self._scene_sent >= self._scene_every_s:
            self._scene_sent = now
            try:
                self._channels["/scene"].log(self._scene[1], log_time=max(int(ts_ns), 0))
            except Exception:
                self.failed += 1

    def wait_for_viewer(self, timeout_s: float) -> bool:
        """Block until a client has subscribed to a channel (a viewer is watching), at most
        timeout_s [s]; True when one has."""
        return self._viewer.wait(timeout_s)

    def new_session(self) -> None:
        """A new trial starts (its bus time starts again at 0): viewers reset their state."""
        self._scene = None
        if not self._stopped:
            self._server.clear_session()

    def stop(self) -> None:
        """Close the channels and stop the server. Idempotent."""
        if self._stopped:
            return
        self._stopped = True
        for channel in self._channels.values():
            channel.close()
        self._server.stop()

    def __enter__(self) -> LiveServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class SimLiveView:
    """Publishes a running simulator's ground truth on a :class:`LiveServer` from a thread."""

    def __init__(
        self,
        simulator: Simulator,
        server: BusServer | None,
        cfg: SeekerConfig,
        address: str,
        rate_hz: float = 50.0,
    ) -> None:
        self._sim = simulator
        self._bus_server = server
        self._cfg = cfg
        self._frames = ArmFrames.from_config(cfg)
        path = path_from_config(cfg)
        self._path_points = [(float(x), float(y)) for x, y in path.points_m(201)]
        self.server = LiveServer(address, fx.SIM_TOPICS, name="seeker sim")
        self._period_s = 1.0 / rate_hz
        self._coin: tuple[float, float] | None = None
        self._scene_sent = False
        #: samples that raised (a simulator being reset or torn down)
        self.failed_samples = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="sim-live", daemon=True)
        self._thread.start()

    def _emit(self, topic: str, ts_ns: int, msg: dict[str, Any]) -> None:
        self.server.publish(topic, ts_ns, json.dumps(msg, separators=(",", ":")).encode())

    def _run(self) -> None:
        while not self._stop.wait(self._period_s):
            try:
                self.sample()
            except Exception:  # a simulator being torn down: try again next period
                self.failed_samples += 1

    def sample(self) -> None:
        """Publish one snapshot (scene when the coin moved, transforms, joints, state)."""
        sim = self._sim
        st = sim.true_state()
        coin = sim.coin()
        ts = st.time_ns
        if coin != self._coin or not self._scene_sent:
            self._coin, self._scene_sent = coin, True
            sensor = self._cfg.sensor
            xy = (float(coin[0]), float(coin[1])) if coin is not None else None
            msg = scene_update(
                ts,
                self._path_points,
                xy,
                sensor.target_diameter_m,
                sensor.sensing_radius_m,
                self._frames,
            )
            self._emit("/scene", ts, msg)
        self._emit("/tf", ts, frame_transforms(ts, self._frames.transforms(st.q_rad)))
        tau = sim.arm.tau_applied_nm
        applied = [float(tau[0]), float(tau[1])]
        joints = {
            "timestamp": stamp(ts),
            "name": [d.name for d in self._cfg.drives],
            "position_rad": list(st.q_rad),
            "velocity_rad_s": list(st.dq_rad_s),
            "torque_cmd_nm": applied,  # the simulator knows the torque it applies
            "torque_meas_nm": applied,
        }
        self._emit("/joint_states", ts, joints)
        bus = self._bus_server.stats() if self._bus_server is not None else None
        state = {
            "timestamp": stamp(ts),
            "sync_count": st.sync_count,
            "coin_xy_m": list(coin) if coin is not None else None,
            "sensor_output": bool(st.sensor_on),
            "sensor_distance_m": st.coin_distance_m if st.coin_distance_m >= 0 else None,
            "drive_states": [d.state.name for d in sim.drives],
            "bus_load_percent": float(bus.load_percent) if bus else None,
            "bus_frames_per_s": float(bus.frames_per_s) if bus else None,
            "bus_clients": int(bus.clients) if bus else None,
        }
        self._emit("/sim/state", ts, state)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.server.stop()


@contextlib.contextmanager
def serving(address: str) -> Iterator[LiveServer]:
    """Serve the live view at address while the block runs (``seeker trial --live`` hands it
    to the trial it runs)."""
    server = LiveServer(address)
    try:
        yield server
    finally:
        server.stop()
