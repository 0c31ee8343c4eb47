"""The schema refuses every violating value of every field, naming that field's full key.

The fields and their constraints are read from the schema itself (so a new field is
covered the day it is added); hypothesis generates values outside each constraint (below
the lower bound, above the upper one, not finite, the wrong type, not one of the choices)
and the error must name the key, e.g. ``nodes.elbow.tpdo_motion.cob_id`` or
``arm.max_joint_speed_rad_s[0]``.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import annotated_types as at
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pydantic.fields import FieldInfo

from drivers.config.schema import (
    DRIVE_NAMES,
    DRIVE_PDO_KEYS,
    SECTIONS,
    DriveConfig,
    Identity,
    PdoConfig,
    SensorConfig,
    SimControlConfig,
)
from drivers.errors import ConfigError
from drivers.validation import config_from_dict


@dataclass(frozen=True)
class Leaf:
    """One checked value: its TOML key path (table keys + element indices) and constraints."""

    table: tuple[str, ...]
    name: str
    index: tuple[int, ...]
    kind: type
    lo: float | None = None
    lo_open: bool = False
    hi: float | None = None
    hi_open: bool = False
    choices: tuple[Any, ...] = ()
    validator: str = ""

    @property
    def key(self) -> str:
        return ".".join((*self.table, self.name)) + "".join(f"[{i}]" for i in self.index)


def _bounds(meta: list[Any], leaf: dict[str, Any]) -> None:
    for m in meta:
        if isinstance(m, FieldInfo):
            _bounds(list(m.metadata), leaf)
            extra = m.json_schema_extra
            if isinstance(extra, dict) and "choices" in extra:
                leaf["choices"] = tuple(extra["choices"])  # type: ignore[arg-type]
        # the tighter of several bounds (an alias's and the field's own)
        elif isinstance(m, at.Ge) and m.ge > leaf.get("lo", -math.inf):
            leaf["lo"], leaf["lo_open"] = m.ge, False
        elif isinstance(m, at.Gt) and m.gt >= leaf.get("lo", -math.inf):
            leaf["lo"], leaf["lo_open"] = m.gt, True
        elif isinstance(m, at.Le) and m.le < leaf.get("hi", math.inf):
            leaf["hi"], leaf["hi_open"] = m.le, False
        elif isinstance(m, at.Lt) and m.lt <= leaf.get("hi", math.inf):
            leaf["hi"], leaf["hi_open"] = m.lt, True
        elif type(m).__name__ == "AfterValidator":
            leaf["validator"] = m.func.__name__


def _leaves(
    tp: Any, meta: list[Any], table: tuple[str, ...], name: str, index: tuple[int, ...]
) -> Iterator[Leaf]:
    if typing.get_origin(tp) is typing.Annotated:
        base, *extra = typing.get_args(tp)
        yield from _leaves(base, [*meta, *extra], table, name, index)
        return
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        for i, arg in enumerate(args[:1] if args[-1] is Ellipsis else args):
            yield from _leaves(arg, [], table, name, (*index, i))
        return
    if typing.get_origin(tp) is typing.Literal:
        yield Leaf(table, name, index, type(typing.get_args(tp)[0]), choices=typing.get_args(tp))
        return
    if tp in (int, float, bool, str):
        leaf: dict[str, Any] = {}
        _bounds(meta, leaf)
        yield Leaf(table, name, index, tp, **leaf)


def _model_leaves(model: Any, table: tuple[str, ...]) -> Iterator[Leaf]:
    for f in dataclasses.fields(model):
        finfo: FieldInfo = model.__pydantic_fields__[f.name]
        tp = finfo.annotation
        if (
            f.name == "name"
            or dataclasses.is_dataclass(tp)
            or (
                typing.get_args(tp)
                and any(dataclasses.is_dataclass(a) for a in typing.get_args(tp))
            )
        ):
            continue
        yield from _leaves(tp, [finfo], table, f.name, ())


def all_leaves() -> list[Leaf]:
    out: list[Leaf] = []
    for name in DRIVE_NAMES:
        t = ("nodes", name)
        out += _model_leaves(DriveConfig, t)
        out += _model_leaves(Identity, (*t, "identity"))
        for pk in DRIVE_PDO_KEYS:
            out += _model_leaves(PdoConfig, (*t, pk))
    for toml, (_, model) in SECTIONS.items():
        out += _model_leaves(model, (toml,))
    out += _model_leaves(Identity, ("sensor", "identity"))
    out += _model_leaves(PdoConfig, ("sensor", "tpdo_input"))
    out += _model_leaves(Identity, ("sim_control", "identity"))
    return out


LEAVES = all_leaves()
_FINITE = {"allow_nan": False, "allow_infinity": False}


def violating(leaf: Leaf) -> st.SearchStrategy[Any]:
    """Values the leaf must refuse."""
    wrong_type: st.SearchStrategy[Any] = (
        st.integers()
        if leaf.kind is str
        else st.text(max_size=5) | st.lists(st.integers(), max_size=2)
    )
    options = [wrong_type]
    if leaf.kind is int:
        options.append(st.booleans() | st.floats(**_FINITE).filter(lambda x: x != int(x)))
    if leaf.kind is bool:
        options.append(st.integers())
    if leaf.kind is float:
        options.append(st.sampled_from([math.nan, math.inf, -math.inf]) | st.booleans())
    if leaf.choices:
        choices = leaf.choices
        base = st.text(max_size=8) if leaf.kind is str else st.integers()
        options.append(base.filter(lambda v: v not in choices))
    if leaf.lo is not None:
        if leaf.kind is int:
            top = int(leaf.lo) if leaf.lo_open else math.ceil(leaf.lo) - 1
            options.append(st.integers(max_value=top))
        else:
            options.append(st.floats(max_value=leaf.lo, exclude_max=not leaf.lo_open, **_FINITE))
    if leaf.hi is not None:
        if leaf.kind is int:
            bottom = int(leaf.hi) if leaf.hi_open else math.floor(leaf.hi) + 1
            options.append(st.integers(min_value=bottom))
        else:
            options.append(st.floats(min_value=leaf.hi, exclude_min=not leaf.hi_open, **_FINITE))
    if leaf.validator == "_transmission_type":
        options.append(
            st.integers(241, 253) | st.integers(max_value=0) | st.integers(min_value=256)
        )
    if leaf.validator == "_latency":
        options.append(
            st.floats(max_value=-1.0, exclude_max=True, **_FINITE)
            | st.floats(min_value=0.1, **_FINITE)
        )
    if leaf.validator == "_bits":
        options.append(st.integers().filter(lambda b: b not in (8, 16, 32)))
    return st.one_of(options)


def _default_value(leaf: Leaf) -> Any:
    """The valid value around the leaf (a list for a tuple), from the defaults."""
    from drivers.config import SeekerConfig

    cfg: Any = SeekerConfig()
    t = leaf.table
    if t[0] == "nodes":
        obj: Any = cfg.drive(t[1])
        rest = t[2:]
    else:
        obj = getattr(cfg, SECTIONS[t[0]][0])
        rest = t[1:]
    for part in rest:
        obj = getattr(obj, part)
    return getattr(obj, leaf.name)


def _with(leaf: Leaf, value: Any) -> dict[str, Any]:
    """A TOML document that sets only this leaf to value."""
    if leaf.index:

        def listify(v: Any) -> Any:
            return [listify(x) for x in v] if isinstance(v, tuple) else v

        whole = listify(_default_value(leaf))
        target = whole
        for i in leaf.index[:-1]:
            target = target[i]
        target[leaf.index[-1]] = value
        value = whole
    doc: dict[str, Any] = {}
    table = doc
    for part in leaf.table:
        table = table.setdefault(part, {})
    table[leaf.name] = value
    return doc


def test_every_field_of_every_table_is_covered() -> None:
    keys = {leaf.key for leaf in LEAVES}
    # a sample of what must be there, one per table kind
    for key in (
        "nodes.elbow.tpdo_motion.cob_id",
        "nodes.shoulder.identity.vendor_id",
        "nodes.shoulder.tpdo_status.mapping[0][2]",
        "arm.max_joint_speed_rad_s[1]",
        "arm.joint_limits_rad[1][0]",
        "path.start_m[0]",
        "path.polyline_m[0][1]",
        "return.jerk_mps3",
        "control.watchdog_cycles",
        "sensor.tpdo_input.transmission_type",
        "sim_control.identity.revision",
        "bus.bitrate",
    ):
        assert key in keys, key
    assert len(LEAVES) > 150
    # every scalar field of the drive, sensor and simulation-control models is reached
    for model, prefix in (
        (DriveConfig, "nodes.shoulder."),
        (SensorConfig, "sensor."),
        (SimControlConfig, "sim_control."),
    ):
        for f in dataclasses.fields(model):
            tp = (
                f.type
                if not isinstance(f.type, str)
                else model.__pydantic_fields__[f.name].annotation
            )
            if f.name in ("name", "identity", "tpdo_input", *DRIVE_PDO_KEYS):
                continue
            assert any(k.startswith(prefix + f.name) for k in keys), (prefix, f.name, tp)


@pytest.mark.parametrize("leaf", LEAVES, ids=lambda leaf: leaf.key)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_violating_value_is_refused_naming_its_key(leaf: Leaf, data: st.DataObject) -> None:
    value = data.draw(violating(leaf))
    with pytest.raises(ConfigError) as info:
        config_from_dict(_with(leaf, value))
    field_key = ".".join((*leaf.table, leaf.name))
    # a wrong-length or wrong-type container names the field, an element its index
    assert info.value.key.startswith(field_key), (info.value.key, leaf.key, value)
    assert info.value.key in (field_key, leaf.key) or info.value.key.startswith(field_key + "["), (
        info.value.key
    )
    text = str(info.value)
    assert "\n" not in text and text.startswith(info.value.key + " = ")


_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(min_value=-(2**63), max_value=2**63 - 1),
    st.floats(),
    st.text(max_size=6),
)
_VALUES = st.recursive(
    _SCALARS.filter(lambda v: v is not None),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=12,
)


def _known_keys() -> list[tuple[str, ...]]:
    return [(*leaf.table, leaf.name) for leaf in LEAVES] + [
        ("nodes",),
        ("nodes", "shoulder"),
        ("nodes", "elbow", "identity"),
        ("nodes", "elbow", "tpdo_status"),
        ("sensor", "tpdo_input"),
        ("bus",),
        ("path",),
        ("arm", "joint_limits_rad"),
    ]


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(_known_keys()), _VALUES), min_size=1, max_size=4))
def test_any_document_is_accepted_or_refused_with_one_config_error(
    edits: list[tuple[tuple[str, ...], Any]],
) -> None:
    """Hostile documents: any value (tables, lists, text, huge integers, nan) at any key,
    several at once. Loading either succeeds or raises one ConfigError of one line, never
    another exception."""
    doc: dict[str, Any] = {}
    for path, value in edits:
        table = doc
        for part in path[:-1]:
            nxt = table.get(part)
            if not isinstance(nxt, dict):
                nxt = table[part] = {}
            table = nxt
        table[path[-1]] = value
    try:
        config_from_dict(doc)
    except ConfigError as exc:
        text = str(exc)
        assert "\n" not in text and text.startswith(exc.key), text
