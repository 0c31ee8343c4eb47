"""The schema explains itself: docs/CONFIG.md, every key with its unit, default, allowed
values (:func:`drivers.config.allowed.allowed_text`, the same words as the errors) and
meaning, then the relations. :func:`render` writes the whole reference;
``python -m drivers.config.explain --write`` regenerates docs/CONFIG.md, and a test fails
when the file is stale.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from drivers.config.allowed import allowed_text, unit_of
from drivers.config.schema import (
    DRIVE_NAMES,
    DRIVE_PDO_KEYS,
    SECTIONS,
    DriveConfig,
    Identity,
    PdoConfig,
    SeekerConfig,
    default_drives,
)

# --------------------------------------------------------------------------- docs/CONFIG.md

HEADER = """# Configuration reference

<!-- generated from drivers/config/schema.py by `python -m drivers.config.explain --write`;
tests/test_config_docs.py fails when this file is stale. Do not edit by hand. -->

One TOML file describes one setup (`--config FILE` of every command; without it the
simulator's setup, `configs/sim.toml`). Every table and every key is optional: a key left
out takes the default below (a drive's PDOs follow its `node_id`; a PDO or identity table
given in part takes the rest from the default). An unknown key, a value of the wrong type
or outside its range, or a broken relation (at the end) is refused before anything opens a
bus, with one line naming the full key, e.g.

    seeker trial: error: nodes.elbow.tpdo_motion.cob_id = 99999 is invalid: an 11-bit
    COB-ID 0x001..0x7FF

Units are in the key names (`_m`, `_s`, `_ms`, `_ns`, `_mps2`, `_rad_s`, `_nm`, ...).
"""


def _fmt_default(value: Any) -> str:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return "(table)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(_fmt_default(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}" if abs(value) != math.pi else ("3.14159" if value > 0 else "-3.14159")
    if isinstance(value, dict):
        return "{}"
    return str(value)


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _table(model: Any, instances: Sequence[Any], skip: Sequence[str] = ()) -> list[str]:
    lines = ["| key | unit | default | allowed | meaning |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(model):
        if f.name in skip:
            continue
        finfo = model.__pydantic_fields__[f.name]
        defaults = []
        for inst in instances:
            value = getattr(inst, f.name)
            hexa = f.name.endswith("cob_id") and isinstance(value, int)
            defaults.append(f"0x{value:03X}" if hexa else _fmt_default(value))
        default = " / ".join(dict.fromkeys(defaults)) if instances else "see above"
        lines.append(
            f"| `{f.name}` | {unit_of(f.name)} | {_cell(default)} | "
            f"{_cell(allowed_text(model, f.name))} | {_cell(finfo.description or '')} |"
        )
    return lines


def render() -> str:
    """docs/CONFIG.md from the schema."""
    from drivers.config.relations import RELATIONS

    cfg = SeekerConfig()
    out = [HEADER]
    for toml, (attr, model) in SECTIONS.items():
        if toml == "sensor":  # the drives come first, in the order of configs/sim.toml
            out += _drive_section()
        out += [f"## [{toml}]", "", (model.__doc__ or "").strip().split("\n")[0], ""]
        out += _table(model, [getattr(cfg, attr)], skip=("identity", "tpdo_input"))
        out.append("")
        if toml in ("sensor", "sim_control"):
            out += [f"`{toml}.identity`: an identity table as for the drives.", ""]
        if toml == "sensor":
            out += [
                "`sensor.tpdo_input`: a PDO table (below); default "
                "`{ cob_id = 0x183, transmission_type = 255, mapping = [[0x6000, 1, 8], "
                "[0x2100, 0, 32]] }`.",
                "",
            ]
    out += [
        "## Relations",
        "",
        "Checked after every key is valid on its own (drivers/config/relations.py; the PDO "
        "mappings against the devices' dictionaries and the arm's reach and joint limits "
        "in drivers/validation.py):",
        "",
    ]
    out += [f"- {r}" for r in RELATIONS]
    out.append("")
    return "\n".join(out)


def _drive_section() -> list[str]:
    drives = default_drives()
    names = " / ".join(DRIVE_NAMES)
    out = [
        "## [nodes.shoulder], [nodes.elbow]",
        "",
        (DriveConfig.__doc__ or "").strip().split("\n")[0],
        f"Where the two drives' defaults differ, the table shows {names}.",
        "",
    ]
    out += _table(DriveConfig, drives, skip=("name", "identity", *DRIVE_PDO_KEYS))
    out += ["", "### identity (of every node)", ""]
    out += _table(Identity, [d.identity for d in drives])
    out += ["", "### rpdo_torque, rpdo_control, tpdo_motion, tpdo_status, tpdo_input (PDOs)", ""]
    out += [
        "Default of a drive `d`: "
        + ", ".join(
            f"`{k}` = {_pdo_text(getattr(drives[0], k), drives[0].node_id)}" for k in DRIVE_PDO_KEYS
        )
        + ".",
        "",
    ]
    out += _table(PdoConfig, [])
    out.append("")
    return out


def _pdo_text(pdo: PdoConfig, node_id: int) -> str:
    base = pdo.cob_id - node_id
    mapping = ", ".join(f"[0x{i:04X}, {s}, {b}]" for i, s, b in pdo.mapping)
    return f"0x{base:03X} + node id, type {pdo.transmission_type}, [{mapping}]"


DOC_PATH = Path(__file__).resolve().parents[2] / "docs" / "CONFIG.md"


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="print or write docs/CONFIG.md from the schema")
    ap.add_argument("--write", action="store_true", help=f"write {DOC_PATH}")
    args = ap.parse_args(argv)
    text = render()
    if args.write:
        DOC_PATH.write_text(text, encoding="utf-8")
        print(f"wrote {DOC_PATH}")
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
