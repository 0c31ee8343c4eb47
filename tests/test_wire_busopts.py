"""Choosing a bus: command line > config file > python-can's configuration > the simulator."""

from __future__ import annotations

import argparse
import socket

import can
import pytest

from drivers.bus import BusSpec, bus_spec_from_config, open_bus
from drivers.config import BusConfig, SeekerConfig
from drivers.errors import BusError, ConfigError
from tools.busopts import add_bus_arguments, bus_spec_from_args, parse_bus_kwargs


@pytest.fixture(autouse=True)
def _no_python_can_config(monkeypatch: pytest.MonkeyPatch, tmp_path: object) -> None:
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can.util, "CONFIG_FILES", [])
    monkeypatch.setattr(can, "rc", {})


def _parse(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_bus_arguments(p)
    return p.parse_args(argv)


def test_default_is_the_embedded_simulator() -> None:
    spec = bus_spec_from_args(_parse([]), SeekerConfig())
    assert spec.interface == "socketcand" and spec.embedded
    assert spec.channel == "vcan0"
    assert spec.kwargs == {"host": "127.0.0.1", "port": 29536, "tcp_tune": True}
    assert "embedded simulator" in spec.describe()


def test_command_line_overrides() -> None:
    spec = bus_spec_from_args(
        _parse(["-i", "virtual", "-c", "x", "--bus-kwargs", "receive_own_messages=true"]),
        SeekerConfig(),
    )
    assert (spec.interface, spec.channel, spec.embedded) == ("virtual", "x", False)
    assert spec.kwargs == {"receive_own_messages": True}
    spec = bus_spec_from_args(_parse(["--port", "30000", "--host", "::1"]), SeekerConfig())
    assert spec.kwargs["port"] == 30000 and spec.kwargs["host"] == "::1"
    spec = bus_spec_from_args(_parse(["-i", "socketcand", "--port", "1234"]), SeekerConfig())
    assert spec.kwargs == {"host": "127.0.0.1", "port": 1234, "tcp_tune": True}


def test_config_file_interface() -> None:
    cfg = SeekerConfig(bus=BusConfig(interface="socketcan", channel="can0"))
    spec = bus_spec_from_args(_parse([]), cfg)
    assert (spec.interface, spec.channel) == ("socketcan", "can0")


def test_python_can_environment_is_honoured(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "envchan")
    spec = bus_spec_from_config(BusConfig())
    assert (spec.interface, spec.channel, spec.source) == (
        "virtual",
        "envchan",
        "python-can config",
    )
    # an explicit interface still wins
    assert (
        bus_spec_from_args(_parse(["-i", "socketcand"]), SeekerConfig()).interface == "socketcand"
    )


def test_python_can_config_file_is_honoured(
    monkeypatch: pytest.MonkeyPatch, tmp_path: object
) -> None:
    from pathlib import Path

    f = Path(str(tmp_path)) / "can.conf"
    f.write_text("[default]\ninterface = virtual\nchannel = filechan\n")
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(f)])
    spec = bus_spec_from_config(BusConfig())
    assert (spec.interface, spec.channel) == ("virtual", "filechan")


@pytest.mark.parametrize(
    ("argv", "key"),
    [
        (["--bus-kwargs", "{not json"], "--bus-kwargs"),
        (["--bus-kwargs", "[1, 2]"], "--bus-kwargs"),
        (["--bus-kwargs", "novalue"], "--bus-kwargs"),
        (["--port", "70000"], "--port"),
        (["--bitrate", "0"], "--bitrate"),
        (["-i", "virtual", "--host", "x"], "--host/--port"),
        (["-i", " "], "--interface"),
    ],
)
def test_bad_options_name_the_option(argv: list[str], key: str) -> None:
    with pytest.raises(ConfigError) as err:
        bus_spec_from_args(_parse(argv), SeekerConfig())
    assert err.value.key == key


def test_parse_bus_kwargs_forms() -> None:
    assert parse_bus_kwargs('{"a": 1, "b": "x"}') == {"a": 1, "b": "x"}
    assert parse_bus_kwargs("a=1,b=2.5,c=false,d=x") == {"a": 1, "b": 2.5, "c": False, "d": "x"}
    assert parse_bus_kwargs(None) == {}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_open_bus_without_server_says_what_to_do() -> None:
    spec = bus_spec_from_args(_parse(["--port", str(_free_port())]), SeekerConfig())
    spec = BusSpec(spec.interface, spec.channel, spec.kwargs, embedded=True)
    with pytest.raises(BusError, match=r"no socketcand server at 127\.0\.0\.1:\d+.*seeker sim"):
        open_bus(spec)


def test_open_bus_unknown_interface() -> None:
    with pytest.raises(BusError, match=r"unknown python-can interface 'nosuchbus': use one of"):
        open_bus(BusSpec("nosuchbus", "x"))


def test_open_virtual_bus_back_to_back() -> None:
    a = open_bus(BusSpec("virtual", "test_wire_busopts"))
    b = open_bus(BusSpec("virtual", "test_wire_busopts"))
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        msg = b.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x123 and bytes(msg.data) == b"\x01\x02"
    finally:
        a.shutdown()
        b.shutdown()


def test_socketcan_failure_is_a_bus_error_or_opens() -> None:
    try:
        bus = open_bus(BusSpec("socketcan", "seekernope0"))
    except BusError as exc:
        assert "seekernope0" in str(exc)
    else:  # pragma: no cover - a kernel with such an interface
        bus.shutdown()
        pytest.skip("an interface named seekernope0 exists here")
