"""The bus options of the commands that open a bus: python-can's own, plus seeker's.

:func:`tools.cli.args.bus_options.add_bus_arguments` adds python-can's options exactly as
``can.cli`` defines them (``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--fd``,
``--data-bitrate``, ``--timing``, ``--bus-kwargs key=value ...``) and seeker's
``--host/--port`` (the socketcand server) and ``--config FILE``.
``bus_spec_from_args(args, cfg)`` resolves them against the
configuration (command line > ``--config`` file > python-can's configuration > seeker's
default bus, see :mod:`drivers.bus`); :func:`drivers.bus.open_bus` opens the result with
``can.cli.create_bus_from_namespace``.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from typing import Any

from pydantic import ValidationError

from drivers.bus import SOCKETCAND, BusSpec, bus_spec_from_config
from drivers.config import BusConfig, SeekerConfig, option_error
from drivers.errors import ConfigError
from drivers.validation import load_config

#: python-can's option destinations that go into can.Bus(...) as keyword arguments
_BUS_KEYWORDS = ("fd", "data_bitrate", "timing")

#: BusConfig field -> the option that sets it
_OPTIONS = {
    "interface": "--interface",
    "channel": "--channel",
    "host": "--host",
    "port": "--port",
    "bitrate": "--bitrate",
    "kwargs": "--bus-kwargs",
}


def config_from_args(args: argparse.Namespace) -> SeekerConfig:
    """The seeker configuration named by --config (the simulator's defaults without it)."""
    return load_config(getattr(args, "config", None))


def _server(args: argparse.Namespace, kwargs: dict[str, Any], any_port: bool) -> tuple[Any, Any]:
    """(host, port) from --host/--port or --bus-kwargs host=/port= (None: not given);
    port 0 (any free port) only when ``any_port``."""
    host, port = getattr(args, "host", None), getattr(args, "port", None)
    for name, flag in (("host", host), ("port", port)):
        if flag is not None and name in kwargs and kwargs[name] != flag:
            raise ConfigError(
                f"--{name}", flag, f"one {name}: --bus-kwargs {name}={kwargs[name]} differs"
            )
    host = kwargs.pop("host", host)
    port = kwargs.pop("port", port)
    if port is not None and (isinstance(port, bool) or not isinstance(port, int)):
        raise ConfigError("--bus-kwargs port", port, "a TCP port 1..65535")
    low = 0 if any_port else 1
    if port is not None and not low <= port < 65536:
        what = "0..65535 (0 = any free port)" if any_port else "1..65535"
        raise ConfigError("--port", port, f"a TCP port {what}")
    return host, port


def checked_bitrate(cfg: SeekerConfig, bitrate: int | None) -> int:
    """The -b/--bitrate of any command (``cfg.bus.bitrate`` when not given), refused in one
    line naming --bitrate unless the configuration schema allows it (bus.bitrate)."""
    if bitrate is None:
        return cfg.bus.bitrate
    try:
        return replace(cfg.bus, bitrate=bitrate).bitrate
    except ValidationError as exc:
        raise option_error(exc, BusConfig, _OPTIONS) from None


def bus_spec_from_args(
    args: argparse.Namespace, cfg: SeekerConfig, *, any_port: bool = False
) -> BusSpec:
    """The bus the command line asks for, on top of ``cfg.bus``. ``any_port``: port 0 is
    allowed (``seeker sim`` serving the default bus on any free port)."""
    bus = cfg.bus
    extra: dict[str, Any] = dict(getattr(args, "bus_kwargs", {}))
    extra.update({k: getattr(args, k) for k in _BUS_KEYWORDS if hasattr(args, k)})
    interface: str | None = getattr(args, "interface", None)
    channel: str | None = getattr(args, "channel", None)
    bitrate: int | None = getattr(args, "bitrate", None)
    effective_interface = interface if interface is not None else bus.interface
    # --bus-kwargs host=/port= name the socketcand server; for another interface they are
    # its own keyword arguments (udp_multicast's port)
    server_kwargs = extra if effective_interface in ("", SOCKETCAND) else {}
    host, port = _server(args, server_kwargs, any_port)
    if bitrate is not None:
        bitrate = checked_bitrate(cfg, bitrate)
    if (host is not None or port is not None) and effective_interface not in ("", SOCKETCAND):
        raise ConfigError(
            "--host/--port",
            (host, port),
            f"only for socketcand or seeker's default bus, not -i {effective_interface}",
        )
    try:
        bus = replace(
            bus,
            interface=bus.interface if interface is None else interface,
            channel=bus.channel if channel is None else channel,
            host=bus.host if host is None else str(host),
            port=bus.port if port is None or port == 0 else port,  # 0: checked by _server
            bitrate=bus.bitrate if bitrate is None else bitrate,
            kwargs={**bus.kwargs, **extra},
        )
    except ValidationError as exc:  # the schema's check of a command-line value
        raise option_error(exc, BusConfig, _OPTIONS) from None
    # explicit socket options on the command line mean "this server", not python-can's config
    explicit = host is not None or port is not None
    spec = bus_spec_from_config(bus, use_python_can_config=not explicit)
    if port == 0:  # a server on any free port (any_port): the schema holds client ports
        spec = replace(spec, kwargs={**spec.kwargs, "port": 0})
    return replace(spec, source="command line") if interface is not None else spec


def trial_bus(args: argparse.Namespace, cfg: SeekerConfig) -> BusSpec | None:
    """The bus a trial joins, or None: no bus named, the trial starts its own simulator.
    A server named by --host/--port or --bus-kwargs host=/port= is one already running."""
    spec = bus_spec_from_args(args, cfg)
    if not spec.embedded:
        return spec
    kwargs = getattr(args, "bus_kwargs", {})
    named = getattr(args, "host", None) is not None or getattr(args, "port", None) is not None
    if named or "host" in kwargs or "port" in kwargs:
        return replace(spec, embedded=False)
    return None
