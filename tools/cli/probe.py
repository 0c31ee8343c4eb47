"""``seeker probe``: scan the bus and compare the nodes with the configuration.

Exit codes: 0 everything matches, 1 mismatches (findings of severity error or setting),
2 bad input or a bus that cannot be opened.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from typing import TYPE_CHECKING

from drivers.bus import open_bus
from drivers.errors import BusError, ConfigError
from drivers.link import bus_failures, link_failure
from drivers.probe import NodeRole, Severity, probe
from tools.cli.busopts import bus_spec_from_args, config_from_args

if TYPE_CHECKING:
    from drivers.probe import ProbeReport



def format_report(report: ProbeReport) -> str:
    """The human-readable report: nodes, settings read back, findings, budget, verdict."""
    lines = [f"{'node':>4}  {'name':<12} {'expected':<9} {'found':<6} {'NMT':<16} identity"]
    for n in report.nodes:
        expected = "no" if n.role is NodeRole.UNEXPECTED else "yes"
        state = "-" if n.nmt_state is None else n.nmt_state.name.lower()
        lines.append(
            f"{n.node_id:>4}  {n.name:<12} {expected:<9} {'yes' if n.found else 'NO':<6} "
            f"{state:<16} {n.readings.get('identity', '-')}"
        )
    for n in report.nodes:
        shown = {k: v for k, v in n.readings.items() if k != "identity"}
        if not shown:
            continue
        lines.append("")
        lines.append(f"node {n.node_id} ({n.name}) read back:")
        width = max(len(k) for k in shown)
        lines.extend(f"  {k:<{width}}  {v}" for k, v in shown.items())
    lines.append("")
    heard = sum(report.traffic.values())
    lines.append(
        "before sending anything: "
        + (f"{heard} frame(s)" if heard else "no frames")
        + " from another master on this master's COB-IDs (SYNC, NMT, RPDOs, SDO requests)"
    )
    lines.append("")
    if report.wrote:
        lines.append(f"wrote ({len(report.wrote)} SDO/NMT actions):")
        lines.extend(f"  {w}" for w in report.wrote)
        lines.append("")
    if report.findings:
        lines.append("findings:")
        for f in report.findings:
            lines.append(f"  [{f.severity.value:<7}] {f.kind.value}: {f.message}")
        if any(f.severity is Severity.SETTING for f in report.findings):
            lines.append("  (settings: `seeker probe --write` configures them from the file)")
    else:
        lines.append("findings: none")
    lines.append("")
    lines.append(report.budget.table())
    lines.append("")
    errors = sum(f.severity is Severity.ERROR for f in report.findings)
    settings = sum(f.severity is Severity.SETTING for f in report.findings)
    verdict = (
        "OK: the bus matches the configuration"
        if report.ok
        else (f"MISMATCH: {errors} error(s), {settings} setting(s) differ from the configuration")
    )
    lines.append(verdict)
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.sdo_timeout) and 0 < args.sdo_timeout <= 10):
        raise ConfigError("--sdo-timeout", args.sdo_timeout, "a time 0 < t <= 10 s, e.g. 0.3")
    if args.listen is not None and not (math.isfinite(args.listen) and 0 <= args.listen <= 60):
        raise ConfigError("--listen", args.listen, "a time 0..60 s, e.g. 0.5")
    cfg = config_from_args(args)
    spec = bus_spec_from_args(args, cfg)
    bus = open_bus(spec)
    try:
        with bus_failures(bus, "the probe"):
            report = probe(
                bus, cfg, write=args.write, timeout_s=args.sdo_timeout, listen_s=args.listen
            )
        failure = link_failure(bus)
    finally:
        bus.shutdown()
    if failure is not None:  # the bus went away mid-probe (seen by the notifier thread only)
        raise BusError(f"the bus failed during the probe: {failure}")
    if args.json:
        text = json.dumps({"bus": spec.describe(), **report.to_dict()}, indent=2)
    else:
        text = f"bus: {spec.describe()}\n{format_report(report)}"
    try:
        print(text, flush=True)
    except BrokenPipeError:  # `seeker probe | head`: the reader left; the verdict still counts
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - replaces the closed stdout
    return 0 if report.ok else 1
