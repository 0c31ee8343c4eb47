"""tools.recording.recorder + tools.recording.mcap_read: a trial's MCAP file, read back with
the mcap reader."""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from foxglove_published import published_schema

from control.telemetry import CycleRecord, LogLevel
from drivers.config import SeekerConfig
from drivers.errors import ConfigError, SeekerError
from drivers.robot import load_robot
from planner.paths import fillet_polyline
from tools.foxglove import schemas as fx
from tools.foxglove.arm_frames import ArmFrames
from tools.recording.mcap_read import McapReadError, read_mcap
from tools.recording.recorder import RecorderState, open_recorder

ROOT = Path(__file__).resolve().parents[1]
CFG = SeekerConfig()
META: dict[str, Any] = {
    "policy": "optimal",
    "coin_s_m": 0.2,
    "coin_xy_m": [-0.3, 0.45],
    "path_points_m": [[-0.5, 0.45], [0.5, 0.45]],
    "sensing_radius_m": 0.015,
}

#: Conformance data: the "required" lists of Foxglove's published JSON schemas
#: (foxglove-sdk schemas/jsonschema/{FrameTransforms,SceneUpdate,Log}.json), transcribed here
#: independently of tools.foxglove.schemas.
OFFICIAL_REQUIRED: dict[str, dict[str, list[str]]] = {
    "foxglove.FrameTransforms": {
        "$": ["transforms"],
        "$.transforms[]": [
            "timestamp",
            "parent_frame_id",
            "child_frame_id",
            "translation",
            "rotation",
        ],
        "$.transforms[].translation": ["x", "y", "z"],
        "$.transforms[].rotation": ["x", "y", "z", "w"],
    },
    "foxglove.SceneUpdate": {
        "$": ["deletions", "entities"],
        "$.entities[]": [
            "timestamp",
            "frame_id",
            "id",
            "lifetime",
            "frame_locked",
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models",
        ],
        "$.entities[].lines[]": [
            "type",
            "pose",
            "thickness",
            "scale_invariant",
            "points",
            "color",
            "colors",
            "indices",
        ],
        "$.entities[].cylinders[]": ["pose", "size", "bottom_scale", "top_scale", "color"],
        "$.entities[].lines[].points[]": ["x", "y", "z"],
        "$.entities[].cylinders[].color": ["r", "g", "b", "a"],
        "$.entities[].cylinders[].pose": ["position", "orientation"],
    },
    "foxglove.Log": {"$": ["timestamp", "level", "message", "name", "file", "line"]},
}


def _objects_at(data: Any, path: str) -> list[Any]:
    """All values at a simple path like $.entities[].lines[] (arrays flattened)."""
    values = [data]
    for part in path.split(".")[1:]:
        name, is_array = (part[:-2], True) if part.endswith("[]") else (part, False)
        nxt: list[Any] = []
        for v in values:
            if isinstance(v, dict) and name in v:
                nxt.extend(v[name] if is_array else [v[name]])
        values = nxt
    return values


_FRAMES = ArmFrames.from_config(CFG)


def _kin() -> ArmFrames:
    return _FRAMES


def record(
    ts_ns: int,
    q: tuple[float, float] = (0.0, 0.0),
    x: tuple[float, float] = (0.0, 0.45),
    v: tuple[float, float] = (0.0, 0.0),
    s_m: float = 0.0,
    phase: str = "search",
) -> CycleRecord:
    """A cycle record with these joint angles, positions (ref = act), velocities (ref = act)."""
    return CycleRecord(ts_ns, *q, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *x, *x, *v, *v, s_m, phase)


def _cycle(rec: Any, k: int, q: tuple[float, float] = (0.1, 0.2), phase: str = "search") -> None:
    ts = k * CFG.control.period_ns
    rec.cycle(
        CycleRecord(
            ts,
            *q,
            0.01,
            -0.02,
            1.0,
            -0.5,
            0.9,
            -0.4,
            0.001 * k - 0.5,
            0.45,
            0.001 * k - 0.5,
            0.4501,
            0.5,
            0.0,
            0.49,
            0.001,
            0.001 * k,
            phase,
        )
    )


@pytest.fixture(scope="module")
def recorded(
    tmp_path_factory: pytest.TempPathFactory,
) -> tuple[Path, list[tuple[int, int, bytes, bool]]]:
    """A recording of 400 cycles with CAN traffic, events, segments, an edge and a summary."""
    path = tmp_path_factory.mktemp("rec") / "trial.mcap"
    rng = random.Random(7)
    frames: list[tuple[int, int, bytes, bool]] = []
    with open_recorder(str(path), CFG, META, frames=_kin()) as rec:
        rec.event(0, LogLevel.INFO, "bring-up: drives enabled")
        rec.segments(
            0,
            "search",
            [
                {
                    "t_start_s": 0.0,
                    "duration_s": 0.4,
                    "s_start_m": 0.0,
                    "v_start_mps": 0.0,
                    "accel_mps2": 2.0,
                }
            ],
        )
        for k in range(400):
            ts = k * CFG.control.period_ns
            for can_id, rx in (
                (0x80, False),
                (0x201, False),
                (0x202, False),
                (0x181, True),
                (0x182, True),
            ):
                data = bytes(
                    rng.randrange(256) for _ in range(0 if can_id == 0x80 else rng.randrange(1, 9))
                )
                frames.append((ts, can_id, data, rx))
                rec.can_frame(ts, can_id, data, rx)
            q = (0.3 * math.sin(k / 50), -0.8 + 0.2 * math.cos(k / 40))
            _cycle(rec, k, q, "search" if k < 300 else "return")
            if k == 300:
                rec.sensor_edge(ts, True, 299_500, 0.3)
                rec.segments(
                    ts,
                    "return",
                    [
                        {
                            "t_start_s": 0.3,
                            "duration_s": 0.2,
                            "s_start_m": 0.3,
                            "v_start_mps": 0.5,
                            "accel_mps2": -2.5,
                        }
                    ],
                )
        rec.event(400 * CFG.control.period_ns, LogLevel.WARNING, "stopped: at rest over the coin")
        rec.summary(
            400 * CFG.control.period_ns, {"policy": "optimal", "found": True, "total_time_s": 0.4}
        )
    return path, frames


def test_every_channel_has_a_jsonschema_and_every_message_conforms(recorded: Any) -> None:
    path, _ = recorded
    contents = read_mcap(path)
    assert contents.complete
    assert contents.topics() == set(fx.TOPICS)
    schemas = {c.topic: c for c in contents.channels.values()}
    for info in schemas.values():
        assert info.schema_encoding == "jsonschema" and info.message_encoding == "json"
        assert info.schema is not None and info.schema_name == info.schema["title"]
    assert schemas["/tf"].schema_name == "foxglove.FrameTransforms"
    assert schemas["/scene"].schema_name == "foxglove.SceneUpdate"
    assert schemas["/log"].schema_name == "foxglove.Log"
    validators = {
        t: jsonschema.Draft202012Validator(c.schema) for t, c in schemas.items() if c.schema
    }
    for v in validators.values():
        jsonschema.Draft202012Validator.check_schema(v.schema)
    for m in contents.messages:
        errors = [e.message for e in validators[m.topic].iter_errors(m.data)]
        assert errors == [], (m.topic, m.data)
    # the summary section's statistics agree with what we decoded, channel by channel
    counts: dict[int, int] = {}
    by_topic = {c.topic: cid for cid, c in contents.channels.items()}
    for m in contents.messages:
        counts[by_topic[m.topic]] = counts.get(by_topic[m.topic], 0) + 1
    assert contents.statistics_counts == counts


def test_raw_can_channel_holds_every_frame_given_in_order(recorded: Any) -> None:
    path, frames = recorded
    got = [
        (m.log_time_ns, m.data["id"], bytes.fromhex(m.data["data"]), m.data["direction"] == "rx")
        for m in read_mcap(path).topic("/can/raw")
    ]
    assert got == frames
    for m in read_mcap(path).topic("/can/raw"):
        assert m.data["dlc"] == len(m.data["data"]) // 2
        assert m.publish_time_ns == m.log_time_ns
        assert m.data["timestamp"]["sec"] * 10**9 + m.data["timestamp"]["nsec"] == m.log_time_ns


@pytest.mark.parametrize("type_name", ["FrameTransforms", "SceneUpdate", "Log"])
def test_foxglove_channels_conform_to_the_schemas_foxglove_sdk_publishes(
    recorded: Any, type_name: str
) -> None:
    """Every message on a foxglove.* channel validates (jsonschema) against the definition
    foxglove-sdk ships for that type, and our schema declares exactly its fields."""
    published = published_schema(type_name)
    validator = jsonschema.Draft202012Validator(published)
    contents = read_mcap(recorded[0])
    channel = next(c for c in contents.channels.values() if c.schema_name == published["title"])
    messages = contents.topic(channel.topic)
    assert messages
    for m in messages:
        errors = [f"{list(e.path)}: {e.message}" for e in validator.iter_errors(m.data)]
        assert errors == [], (channel.topic, errors)

    def same_fields(ours: dict[str, Any], theirs: dict[str, Any], where: str) -> None:
        if theirs.get("type") == "array":
            same_fields(ours["items"], theirs["items"], where + "[]")
        elif "properties" in theirs and "sec" not in theirs["properties"]:
            assert set(ours["properties"]) == set(theirs["properties"]), where
            for key, sub in theirs["properties"].items():
                same_fields(ours["properties"][key], sub, f"{where}.{key}")

    ours = next(s for s in fx.TOPICS.values() if s["title"] == published["title"])
    same_fields(ours, published, "$")


def test_foxglove_channels_carry_the_official_required_fields(recorded: Any) -> None:
    path, _ = recorded
    contents = read_mcap(path)
    schema_of = {c.topic: c.schema_name for c in contents.channels.values()}
    checked = 0
    for m in contents.messages:
        required = OFFICIAL_REQUIRED.get(schema_of[m.topic])
        if required is None:
            continue
        for where, fields in required.items():
            for obj in _objects_at(m.data, where):
                missing = [f for f in fields if f not in obj]
                assert not missing, (m.topic, where, missing)
                checked += 1
    assert checked > 100
    # and our schema texts declare the same required fields
    for name, required in OFFICIAL_REQUIRED.items():
        schema = next(s for s in fx.TOPICS.values() if s["title"] == name)
        assert schema["required"] == required["$"]


def test_transforms_reproduce_the_arm_forward_kinematics(recorded: Any) -> None:
    path, _ = recorded
    contents = read_mcap(path)
    robot = load_robot(CFG)
    joints = {m.log_time_ns: m.data["position_rad"] for m in contents.topic("/joint_states")}
    tfs = contents.topic("/tf")
    assert 30 <= len(tfs) <= 50  # 400 ms of cycles at one /tf per 10 ms
    for m in tfs:
        x, y, heading = 0.0, 0.0, 0.0
        chain = [t["child_frame_id"] for t in m.data["transforms"]]
        assert chain == ["link1", "link2", "sensor"]
        for t in m.data["transforms"]:
            tx, ty = t["translation"]["x"], t["translation"]["y"]
            x += tx * math.cos(heading) - ty * math.sin(heading)
            y += tx * math.sin(heading) + ty * math.cos(heading)
            r = t["rotation"]
            assert math.isclose(r["x"] ** 2 + r["y"] ** 2 + r["z"] ** 2 + r["w"] ** 2, 1.0)
            heading += 2 * math.atan2(r["z"], r["w"])
        ex, ey = robot.tool_position(tuple(joints[m.log_time_ns]))
        assert x == pytest.approx(ex, abs=1e-9) and y == pytest.approx(ey, abs=1e-9)


def test_scene_shows_path_coin_and_sensing_disc(recorded: Any) -> None:
    path, _ = recorded
    (scene,) = read_mcap(path).topic("/scene")
    ents = {e["id"]: e for e in scene.data["entities"]}
    assert {"path", "coin", "sensing_disc"} <= set(ents)
    pts = [(p["x"], p["y"]) for p in ents["path"]["lines"][0]["points"]]
    assert pts == [tuple(p) for p in META["path_points_m"]]
    coin = ents["coin"]["cylinders"][0]
    assert (coin["pose"]["position"]["x"], coin["pose"]["position"]["y"]) == tuple(
        META["coin_xy_m"]
    )
    assert coin["size"]["x"] == pytest.approx(CFG.sensor.target_diameter_m)
    disc = ents["sensing_disc"]
    assert disc["frame_id"] == "sensor" and disc["frame_locked"] is True
    assert disc["cylinders"][0]["size"]["x"] == pytest.approx(2 * META["sensing_radius_m"])


def test_task_segments_edges_log_and_summary_are_decoded(recorded: Any) -> None:
    path, _ = recorded
    c = read_mcap(path)
    task = c.topic("/task")
    assert len(task) == 400
    assert [m.data["phase"] for m in task].count("return") == 100
    # the path runs along +x: the signed speed along the path is the x velocity
    assert task[5].data["speed_act_mps"] == pytest.approx(0.49)
    assert task[5].data["error_m"] == pytest.approx(1e-4)
    assert [m.data["phase"] for m in c.topic("/planner/segments")] == ["search", "return"]
    (edge,) = c.topic("/sensor/edges")
    assert edge.data["active"] is True and edge.log_time_ns == 300 * CFG.control.period_ns
    levels = [m.data["level"] for m in c.topic("/log")]
    assert levels[:2] == [LogLevel.INFO.value, LogLevel.WARNING.value]
    (summary,) = c.topic("/trial/summary")
    assert summary.data["result"]["found"] is True and summary.data["recorder_dropped"] == 0
    meta = c.trial_meta()
    assert meta["policy"] == "optimal" and meta["coin_xy_m"] == META["coin_xy_m"]


def test_a_full_queue_drops_and_counts_never_blocks(tmp_path: Path) -> None:
    path = tmp_path / "drops.mcap"
    rec = open_recorder(str(path), CFG, META, frames=_kin(), queue_capacity=16)
    n = 20_000
    for k in range(n):
        rec.can_frame(k, 0x181, b"\x00\x01", True)
    stats = rec.close()
    got = len(read_mcap(path).topic("/can/raw"))
    assert stats.dropped > 0
    assert got + stats.dropped == n
    assert stats.queue_high_water <= 16


def test_switch_interval_is_lowered_while_open_and_restored(tmp_path: Path) -> None:
    before = sys.getswitchinterval()
    rec = open_recorder(str(tmp_path / "s.mcap"), CFG, META, frames=_kin(), switch_interval_s=1e-4)
    assert sys.getswitchinterval() == pytest.approx(1e-4)
    rec.close()
    rec.close()
    assert sys.getswitchinterval() == pytest.approx(before)


def test_close_is_idempotent_and_late_calls_are_counted_not_raised(tmp_path: Path) -> None:
    rec = open_recorder(str(tmp_path / "c.mcap"), CFG, META, frames=_kin())
    _cycle(rec, 0)
    first = rec.close()
    assert rec.state is RecorderState.CLOSED
    rec.can_frame(1, 0x80, b"", False)
    rec.event(1, LogLevel.ERROR, "late")
    second = rec.close()
    assert second.dropped == first.dropped + 2
    assert second.written == first.written
    assert read_mcap(tmp_path / "c.mcap").complete


def test_bad_options_are_refused_with_the_key_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="queue_capacity"):
        open_recorder(str(tmp_path / "x.mcap"), CFG, META, frames=_kin(), queue_capacity=1)
    with pytest.raises(ConfigError, match="yield_every"):
        open_recorder(str(tmp_path / "z.mcap"), CFG, META, frames=_kin(), yield_every=3)
    with pytest.raises(ConfigError, match="path_points_m"):
        open_recorder(str(tmp_path / "y.mcap"), CFG, {"coin_xy_m": [0, 0]}, frames=_kin())
    with pytest.raises(ConfigError, match="--out"):
        open_recorder(str(tmp_path), CFG, META, frames=_kin())


# --------------------------------------------------------------------------- damaged files


def test_truncated_file_is_a_clear_error_strictly_and_a_prefix_when_recovering(
    recorded: Any, tmp_path: Path
) -> None:
    path, frames = recorded
    whole = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole[: len(whole) * 2 // 3])
    with pytest.raises(McapReadError, match="truncated or corrupt") as info:
        read_mcap(cut)
    assert isinstance(info.value, SeekerError) and str(cut) in str(info.value)
    rec = read_mcap(cut, recover=True)
    assert not rec.complete and rec.stopped_because
    can = [
        (m.log_time_ns, m.data["id"], bytes.fromhex(m.data["data"])) for m in rec.topic("/can/raw")
    ]
    assert 0 < len(can) < len(frames)
    assert can == [(t, i, d) for t, i, d, _ in frames[: len(can)]]


def test_garbage_and_missing_files_are_clear_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(McapReadError, match=r"bad\.mcap"):
        read_mcap(bad)
    assert read_mcap(bad, recover=True).messages == []
    with pytest.raises(McapReadError, match="no such file"):
        read_mcap(tmp_path / "missing.mcap")


def test_schemas_reject_missing_and_mistyped_fields() -> None:
    msg = {"timestamp": {"sec": 0, "nsec": 5}, "level": 9, "message": "x", "name": "n", "file": ""}
    problems = list(jsonschema.Draft202012Validator(fx.LOG).iter_errors(msg))
    assert any("line" in p.message for p in problems)
    assert any(list(p.path) == ["level"] for p in problems)
    bad_tf = {"transforms": [{"timestamp": {"sec": -1, "nsec": 0}}]}
    assert list(jsonschema.Draft202012Validator(fx.FRAME_TRANSFORMS).iter_errors(bad_tf))
    published = jsonschema.Draft202012Validator(published_schema("Log"))
    assert list(published.iter_errors({**msg, "level": 2, "line": 0, "lines": 1}))  # misspelt
    assert not list(published.iter_errors({**msg, "level": 2, "line": 0}))


# --------------------------------------------------------------------------- killed processes

_CHILD = r"""
import sys, time
from drivers.config import SeekerConfig
from control.telemetry import CycleRecord
from tools.recording.recorder import install_signal_finaliser, open_recorder
meta = {"policy": "optimal", "coin_xy_m": [0.0, 0.45],
                    "path_points_m": [[-0.5, 0.45], [0.5, 0.45]], "sensing_radius_m": 0.015}
rec = open_recorder(sys.argv[1], SeekerConfig(), meta)
if sys.argv[2] == "finalise":
    install_signal_finaliser(rec)
t0 = time.monotonic()
k = 0
while True:  # a 1 kHz loop on the wall clock: bus time == wall time since start
    delay = t0 + k * 0.001 - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    ts = k * 1_000_000
    rec.can_frame(ts, 0x80, b"", False)
    rec.cycle(CycleRecord(ts, 0.1, 0.2, *(0.0,) * 6, 0.0, 0.45, 0.0, 0.45, *(0.0,) * 5, "search"))
    if k % 50 == 0:
        print(k, flush=True)
    k += 1
"""


def _run_child(path: Path, mode: str, until_cycle: int, sig: int) -> tuple[int, int]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), mode],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    last = -1
    try:
        for line in proc.stdout:
            last = int(line)
            if last >= until_cycle:
                break
        proc.send_signal(sig)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert last >= until_cycle, proc.stderr.read() if proc.stderr else ""
    return last, proc.returncode


@pytest.mark.slow
def test_sigkill_leaves_all_but_the_last_second_recoverable(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    last_cycle, rc = _run_child(path, "plain", 2500, signal.SIGKILL)
    assert rc == -signal.SIGKILL
    with pytest.raises(McapReadError):
        read_mcap(path)
    contents = read_mcap(path, recover=True)
    assert not contents.complete
    cycles = [m.log_time_ns // 1_000_000 for m in contents.topic("/joint_states")]
    assert cycles == list(range(len(cycles)))  # nothing missing before the cut
    # the child had run at least last_cycle ms of bus (= wall) time when it was killed
    assert cycles[-1] >= last_cycle - 1000
    assert len(contents.topic("/can/raw")) >= len(cycles) - 1


@pytest.mark.slow
def test_sigint_with_the_finaliser_leaves_a_complete_file(tmp_path: Path) -> None:
    path = tmp_path / "interrupted.mcap"
    last_cycle, rc = _run_child(path, "finalise", 1000, signal.SIGINT)
    assert rc != 0
    contents = read_mcap(path)  # strict: footer and summary present
    assert contents.complete
    cycles = [m.log_time_ns // 1_000_000 for m in contents.topic("/joint_states")]
    assert cycles == list(range(len(cycles))) and cycles[-1] >= last_cycle
    assert contents.topic("/log")[-1].data["message"].startswith("recorder closed")
    assert sum((contents.statistics_counts or {}).values()) == len(contents.messages)


def test_sigterm_with_the_finaliser_leaves_a_complete_file(tmp_path: Path) -> None:
    path = tmp_path / "terminated.mcap"
    _, rc = _run_child(path, "finalise", 200, signal.SIGTERM)
    assert rc == 128 + signal.SIGTERM
    assert read_mcap(path).complete


def test_schema_texts_are_valid_json() -> None:
    for schema in fx.TOPICS.values():
        assert json.loads(fx.schema_bytes(schema)) == schema


def test_signed_speed_follows_the_tangent_of_the_path_at_s_ref(tmp_path: Path) -> None:
    corners = [[0.0, 0.3], [0.2, 0.3], [0.2, 0.5], [0.0, 0.5]]
    turn = fillet_polyline(corners, 0.02)
    meta = {**META, "path_points_m": corners}
    path = tmp_path / "turn.mcap"
    legs = turn.length_m / 3
    with open_recorder(str(path), CFG, meta, frames=_kin(), plan_path=turn) as rec:
        for k, (s_m, v) in enumerate(
            [
                (0.5 * legs, (0.3, 0.0)),  # first leg, along +x
                (1.5 * legs, (0.0, 0.3)),  # second leg, along +y
                (2.5 * legs, (-0.3, 0.0)),  # third leg, along -x
                (0.5 * legs, (-0.2, 0.0)),  # back on the first leg, moving backwards
            ]
        ):
            rec.cycle(record(k, x=turn.position_m(s_m), v=v, s_m=s_m))
    speeds = [m.data["speed_act_mps"] for m in read_mcap(path).topic("/task")]
    assert speeds == pytest.approx([0.3, 0.3, 0.3, -0.2])


# ------------------------------------------------------------------- interrupted while opening


@pytest.mark.parametrize("where", ["header", "writer start"])
def test_ctrl_c_while_the_recorder_opens_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, where: str
) -> None:
    """A signal that interrupts the constructor (Ctrl-C raises KeyboardInterrupt anywhere):
    nothing was recorded, so no file, rather than a header cut in the middle of its metadata
    (found by the random-signal test of a soak run: a 4.5 kB file that ended inside the
    configuration's JSON)."""
    import threading

    from tools.recording import mcap_file

    def interrupt(*args: Any, **kwargs: Any) -> None:
        raise KeyboardInterrupt

    if where == "header":
        monkeypatch.setattr(mcap_file.McapTrialFile, "_start", interrupt)
    else:
        monkeypatch.setattr(threading.Thread, "start", interrupt)
    path = tmp_path / "t.mcap"
    opened: list[Any] = []
    with pytest.raises(KeyboardInterrupt):
        open_recorder(str(path), CFG, META, opened=opened)
    assert not path.exists() and opened == []


def test_a_recorder_that_ran_is_its_owners_to_close_even_if_its_return_was_cut(
    tmp_path: Path,
) -> None:
    """The trial runner registers its closing before it opens the recorder; the recorder
    joins ``opened`` as the last step of its constructor, so a signal between that and the
    caller's next line still leaves a complete file when the owner unwinds."""
    import contextlib

    path = tmp_path / "t.mcap"
    with pytest.raises(KeyboardInterrupt), contextlib.ExitStack() as stack:
        opened: list[Any] = []
        stack.callback(lambda: [r.close() for r in opened])
        open_recorder(str(path), CFG, META, opened=opened)
        raise KeyboardInterrupt  # the caller never got to keep the recorder
    assert read_mcap(str(path)).complete
