"""TOML to a validated :class:`~drivers.config.schema.SeekerConfig`, with one-line errors.

A table may give only some keys: the others take the simulator's defaults (a drive's
PDOs follow its node id unless given; a PDO or identity table given in part takes the rest
from the default). The schema validates every field at once; the first error becomes a
:class:`~drivers.errors.ConfigError` with the full TOML key (``nodes.elbow.tpdo_motion.cob_id``,
``arm.max_joint_speed_rad_s[0]``), the value, what is allowed and, for an unknown key, the
closest known one. Then :mod:`drivers.config.relations` checks what involves several keys
(:mod:`drivers.validation` adds the devices' dictionaries and the arm).
"""

from __future__ import annotations

import dataclasses
import difflib
import tomllib
import typing
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter, ValidationError

import drivers.config.relations as relations
from drivers.config.allowed import allowed_text
from drivers.config.schema import (
    DRIVE_NAMES,
    DRIVE_PDO_KEYS,
    SECTIONS,
    DriveConfig,
    SeekerConfig,
    default_drives,
    drive_pdos,
)
from drivers.errors import ConfigError

_ADAPTER: TypeAdapter[SeekerConfig] = TypeAdapter(SeekerConfig)


def _plain(obj: Any) -> Any:
    """A model instance as nested dicts (tuples kept), for merging with a TOML table."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    return obj


def _merge(default: Any, given: Any) -> Any:
    """given over default, table by table (a non-table value replaces)."""
    if isinstance(default, dict) and isinstance(given, dict):
        out = dict(default)
        for k, v in given.items():
            out[k] = _merge(default[k], v) if k in default else v
        return out
    return given


def _drive_doc(default: DriveConfig, table: Any, key: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(key, table, "a table of drive keys (node_id, identity, ...)")
    if "name" in table:
        raise ConfigError(
            f"{key}.name", table["name"], "no such key: the table's name is the drive's"
        )
    base = _plain(default)
    node_id = table.get("node_id", default.node_id)
    valid_id = type(node_id) is int and 1 <= node_id <= 127  # else the schema names node_id
    pdo_defaults = drive_pdos(node_id if valid_id else default.node_id)
    for pk in DRIVE_PDO_KEYS:
        base[pk] = _plain(pdo_defaults[pk]) if pk in pdo_defaults else None
        if pk not in table:
            del base[pk]  # derived from the node id after validation
    return _merge(base, table)


def _document(data: dict[str, Any], base_dir: str) -> dict[str, Any]:
    """The TOML document as the schema's input, defaults filled in."""
    defaults = SeekerConfig()
    doc: dict[str, Any] = {"base_dir": base_dir}
    known = ["nodes", *SECTIONS]
    for key, value in data.items():
        if key == "nodes":
            if not isinstance(value, dict):
                raise ConfigError("nodes", value, "tables [nodes.shoulder] and [nodes.elbow]")
            for name in value:
                if name not in DRIVE_NAMES:
                    raise ConfigError(
                        f"nodes.{name}", "(table)", _unknown(name, list(DRIVE_NAMES), "drive")
                    )
            doc["drives"] = [
                _drive_doc(d, value.get(name, {}), f"nodes.{name}")
                for name, d in zip(DRIVE_NAMES, default_drives(), strict=True)
            ]
        elif key in SECTIONS:
            attr, _ = SECTIONS[key]
            doc[attr] = _merge(_plain(getattr(defaults, attr)), value)
        else:
            raise ConfigError(
                key,
                "(table)" if isinstance(value, dict) else value,
                _unknown(key, known, "section"),
            )
    return doc


def _unknown(key: str, known: list[str], what: str) -> str:
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.5)
    hint = f"did you mean {close[0]!r}? " if close else ""
    return f"unknown {what}; {hint}known: {', '.join(known)}"


# --------------------------------------------------------------------------- error messages

_TOML_OF_ATTR = {attr: toml for toml, (attr, _) in SECTIONS.items()}


def _unwrap(tp: Any) -> Any:
    """The dataclass inside X | None, or tp."""
    for arg in typing.get_args(tp) or (tp,):
        if dataclasses.is_dataclass(arg):
            return arg
    return tp


def _model_at(loc: tuple[int | str, ...]) -> Any:
    """The model (dataclass) of the table at a pydantic error loc, or None."""
    model: Any = SeekerConfig
    for item in loc:
        if isinstance(item, int) or model is None:
            continue
        fields = getattr(model, "__pydantic_fields__", {})
        if model is SeekerConfig and item == "drives":
            model = DriveConfig
        elif item in fields:
            tp = _unwrap(fields[item].annotation)
            model = tp if dataclasses.is_dataclass(tp) else None
        else:
            model = None
    return model


def _toml_key(loc: tuple[int | str, ...]) -> str:
    """The TOML key of a pydantic error loc: drives[i] -> nodes.<name>, ret -> return."""
    parts: list[str] = []
    i = 0
    while i < len(loc):
        item = loc[i]
        if i == 0 and item == "drives" and len(loc) > 1 and isinstance(loc[1], int):
            parts.append(f"nodes.{DRIVE_NAMES[loc[1]]}")
            i += 2
            continue
        if isinstance(item, int) and parts:
            parts[-1] += f"[{item}]"
        else:
            parts.append(_TOML_OF_ATTR.get(str(item), str(item)) if i == 0 else str(item))
        i += 1
    return ".".join(parts)


def _lookup(doc: Any, loc: tuple[int | str, ...]) -> Any:
    for item in loc:
        try:
            doc = doc[item]
        except (KeyError, IndexError, TypeError):
            return None
    return doc


_UNKNOWN = ("unexpected_keyword_argument", "extra_forbidden")
_LENGTH = ("missing", "missing_argument", "too_short", "too_long")


def _from_validation(exc: ValidationError, doc: dict[str, Any]) -> ConfigError:
    """The first schema error as a ConfigError with the TOML key."""
    err = exc.errors()[0]
    loc = tuple(err["loc"])
    if err["type"] in _UNKNOWN:
        model = _model_at(loc[:-1])
        known = [k for k in getattr(model, "__pydantic_fields__", {}) if k != "name"]
        return ConfigError(_toml_key(loc), err["input"], _unknown(str(loc[-1]), known, "key"))
    if err["type"] in _LENGTH:  # a pair of the wrong length: name the whole field
        while loc and isinstance(loc[-1], int):
            loc = loc[:-1]
        value = _lookup(doc, loc)
    else:
        value = err["input"]
    field_loc = loc
    while field_loc and isinstance(field_loc[-1], int):
        field_loc = field_loc[:-1]
    model = _model_at(field_loc[:-1])
    name = str(field_loc[-1]) if field_loc else ""
    allowed = allowed_text(model, name) if model is not None else err["msg"]
    if value is None and err["type"] in _LENGTH:
        return ConfigError(_toml_key(loc), "(missing)", f"required: {allowed}")
    return ConfigError(_toml_key(loc), value, allowed)


def option_error(exc: ValidationError, model: type, options: dict[str, str]) -> ConfigError:
    """A ConfigError naming the command-line option (``options``: field -> option) of the
    first error of ``exc``, raised by ``dataclasses.replace(<model instance>, ...)``."""
    err = exc.errors()[0]
    name = str(err["loc"][0]) if err["loc"] else ""
    return ConfigError(options.get(name, name), err["input"], allowed_text(model, name))


# --------------------------------------------------------------------------- entry points


def check_relations(cfg: SeekerConfig) -> SeekerConfig:
    """The relations of an already built configuration that the description checks by
    itself (fields are checked when it is built; :func:`drivers.validation.validate` adds
    the devices and the arm). Raises ConfigError naming the key; returns cfg."""
    return relations.check(cfg)


def config_from_toml(data: dict[str, Any], base_dir: str = ".") -> SeekerConfig:
    """A SeekerConfig from a parsed TOML document: every field, and the relations among
    them (:func:`check_relations`)."""
    doc = _document(data, base_dir)
    try:
        cfg = _ADAPTER.validate_python(doc)
    except ValidationError as exc:
        raise _from_validation(exc, doc) from None
    return check_relations(cfg)


def read_config(path: str | Path | None = None) -> SeekerConfig:
    """Read a TOML configuration (:func:`config_from_toml`); None gives the simulator's
    defaults. :func:`drivers.validation.load_config` also checks the devices and the arm."""
    if path is None:
        return check_relations(SeekerConfig())
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        why = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
        raise ConfigError("--config", str(p), f"cannot read the file ({why})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("--config", str(p), f"not valid TOML: {exc}") from None
    return config_from_toml(data, base_dir=str(p.resolve().parent))
