"""Choosing a bus: command line > config file > python-can's configuration > the simulator."""

from __future__ import annotations

import argparse
import socket
from dataclasses import replace

import can
import pytest

from drivers.bus import BusSpec, bus_spec_from_config, open_bus
from drivers.config import BusConfig, SeekerConfig
from drivers.errors import BusError, ConfigError
from tools.cli.busopts import add_bus_arguments, bus_spec_from_args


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
    assert "default bus: the socketcand server of `seeker sim` or `seeker bus`" in spec.describe()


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
        (["--port", "70000"], "--port"),
        (["--bus-kwargs", "port=70000"], "--port"),
        (["--bus-kwargs", "port=x"], "--bus-kwargs port"),
        (["--port", "1", "--bus-kwargs", "port=2"], "--port"),
        (["--bitrate", "0"], "--bitrate"),
        (["-b", "-5"], "--bitrate"),
        (["-i", "virtual", "--host", "x"], "--host/--port"),
    ],
)
def test_bad_options_name_the_option(argv: list[str], key: str) -> None:
    with pytest.raises(ConfigError) as err:
        bus_spec_from_args(_parse(argv), SeekerConfig())
    assert err.value.key == key


@pytest.mark.parametrize(
    "argv",
    [["--bus-kwargs", "{not json"], ["--bus-kwargs", "1a=2"], ["-i", " "], ["-i", "nosuchbus"]],
)
def test_python_can_rejects_what_it_cannot_parse(argv: list[str]) -> None:
    """python-can's own parser: one value per key=value word, interfaces from its list."""
    with pytest.raises(SystemExit) as err:
        _parse(argv)
    assert err.value.code == 2


def test_python_can_syntax_exactly() -> None:
    """`-i socketcand -c vcan0 --bus-kwargs host=... port=... tcp_tune=True`, -b, --fd,
    --data-bitrate, --timing: python-can's spelling and value types."""
    args = _parse(
        [
            "-i",
            "socketcand",
            "-c",
            "vcan1",
            "--bus-kwargs",
            "host=10.0.0.2",
            "port=30001",
            "tcp_tune=False",
            "-b",
            "500000",
        ]
    )
    spec = bus_spec_from_args(args, SeekerConfig())
    assert (spec.interface, spec.channel, spec.bitrate) == ("socketcand", "vcan1", 500000)
    assert spec.kwargs == {"host": "10.0.0.2", "port": 30001, "tcp_tune": False}
    assert spec.source == "command line" and not spec.embedded
    args = _parse(
        [
            "-i",
            "virtual",
            "-c",
            "fd0",
            "--fd",
            "--data-bitrate",
            "2000000",
            "--timing",
            "f_clock=8000000",
            "tseg1=5",
            "tseg2=2",
            "sjw=2",
            "brp=2",
            "nof_samples=1",
        ]
    )
    spec = bus_spec_from_args(args, SeekerConfig())
    assert spec.kwargs["fd"] is True and spec.kwargs["data_bitrate"] == 2_000_000
    assert isinstance(spec.kwargs["timing"], can.BitTiming)
    bus = open_bus(spec)  # python-can's virtual bus takes (and ignores) them
    bus.shutdown()
    # --port is the same as --bus-kwargs port=...
    a = bus_spec_from_args(_parse(["--port", "30002"]), SeekerConfig())
    b = bus_spec_from_args(_parse(["--bus-kwargs", "port=30002"]), SeekerConfig())
    assert a == b and a.kwargs["port"] == 30002 and a.embedded


def test_can_interface_socketcand_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """python-can's environment cannot name a socketcand server: seeker's host/port fill in."""
    monkeypatch.setenv("CAN_INTERFACE", "socketcand")
    spec = bus_spec_from_args(_parse([]), SeekerConfig())
    assert (spec.interface, spec.channel, spec.source) == (
        "socketcand",
        "vcan0",
        "python-can config",
    )
    assert spec.kwargs["host"] == "127.0.0.1" and spec.kwargs["port"] == 29536
    monkeypatch.setenv("CAN_CHANNEL", "vcan3")
    cfg = SeekerConfig(bus=BusConfig(port=30003))
    spec = bus_spec_from_args(_parse([]), cfg)
    assert (spec.channel, spec.kwargs["port"]) == ("vcan3", 30003)
    with pytest.raises(BusError, match=r"no socketcand server at 127\.0\.0\.1:\d+"):
        open_bus(replace(spec, kwargs={**spec.kwargs, "port": _free_port()}))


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


def test_port_zero_only_for_a_server() -> None:
    """`seeker sim --port 0` serves on any free port (as `seeker bus --port 0`); a client
    cannot connect to port 0."""
    spec = bus_spec_from_args(_parse(["--port", "0"]), SeekerConfig(), any_port=True)
    assert spec.kwargs["port"] == 0 and spec.embedded
    with pytest.raises(ConfigError, match=r"1\.\.65535"):
        bus_spec_from_args(_parse(["--port", "0"]), SeekerConfig())
