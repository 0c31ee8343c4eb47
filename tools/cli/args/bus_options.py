"""The bus options of the commands that open a bus, as argparse arguments: python-can's own
(``can.cli.add_bus_arguments``) plus seeker's ``--host/--port`` and ``--config``.
:mod:`tools.cli.busopts` resolves them against the configuration when the command runs."""

from __future__ import annotations

import argparse

import can.cli


def add_bus_arguments(parser: argparse.ArgumentParser, *, with_config: bool = True) -> None:
    """python-can's bus options (``can.cli.add_bus_arguments``), then --host/--port (and
    --config FILE unless the command adds its own)."""
    can.cli.add_bus_arguments(
        parser,
        group_title="CAN bus, python-can's options (default: seeker's socketcand bus on "
        "127.0.0.1:29536, channel vcan0)",
    )
    g = parser.add_argument_group("socketcand server and configuration (seeker)")
    g.add_argument(
        "--host", default=None, help="socketcand server host (default 127.0.0.1; = host=...)"
    )
    g.add_argument(
        "--port",
        type=int,
        default=None,
        help="socketcand server TCP port (default 29536; = --bus-kwargs port=...; "
        "seeker sim serving: 0 = any free port)",
    )
    if with_config:
        g.add_argument("--config", default=None, metavar="FILE", help="seeker TOML configuration")
