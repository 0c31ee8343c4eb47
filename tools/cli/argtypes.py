"""argparse types of every numeric ``seeker`` option: finite, in range, points with negatives.

Each factory returns a ``type=`` callable whose refusal argparse prints as one line
(``seeker plan: error: argument --accel: -1 is not a positive number in m/s²; pass e.g.
2.0``, exit 2). :func:`allow_negative_values` lets a parser take ``--coin-xy -0.04,0.40``:
argparse otherwise reads any token that starts with ``-`` and is not a plain number as an
option.
"""

from __future__ import annotations

import argparse
import math
import re
from collections.abc import Callable

_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:inf|nan|infinity)"
#: a token that is a value, not an option: a number or a list of numbers, negative included
_NEGATIVE_VALUE = re.compile(rf"^-(?:\d|\.\d|inf|nan)[^\s]*$|^(?:{_NUMBER})(?:,\s*(?:{_NUMBER}))+$")


def allow_negative_values(parser: argparse.ArgumentParser) -> None:
    """Let ``parser`` take values like ``-0.04,0.40`` or ``-1e-3`` after an option (none of
    seeker's option names starts with ``-`` followed by a digit)."""
    parser._negative_number_matcher = _NEGATIVE_VALUE


def _fail(text: str, what: str, example: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f"{text!r} is not {what}; pass e.g. {example}")


def _parse_float(text: str) -> float | None:
    try:
        return float(text)
    except ValueError:
        return None


def finite_float(unit: str = "", example: str = "1.0") -> Callable[[str], float]:
    """Any finite number."""
    what = f"a finite number{' in ' + unit if unit else ''}"

    def parse(text: str) -> float:
        x = _parse_float(text)
        if x is None or not math.isfinite(x):
            raise _fail(text, what, example)
        return x

    return parse


def float_in(
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    unit: str = "",
    example: str = "1.0",
) -> Callable[[str], float]:
    """A finite number in [lo, hi] (open ends with lo_open/hi_open; None: unbounded)."""
    parts = []
    if lo is not None:
        parts.append(f"{'>' if lo_open else '≥'} {lo:g}")
    if hi is not None:
        parts.append(f"{'<' if hi_open else '≤'} {hi:g}")
    what = "a finite number " + " and ".join(parts) + (f" in {unit}" if unit else "")

    def parse(text: str) -> float:
        x = _parse_float(text)
        ok = x is not None and math.isfinite(x)
        if ok and lo is not None:
            ok = x > lo if lo_open else x >= lo  # type: ignore[operator]
        if ok and hi is not None:
            ok = x < hi if hi_open else x <= hi  # type: ignore[operator]
        if not ok:
            raise _fail(text, what, example)
        assert x is not None
        return x

    return parse


def positive_float(unit: str = "", example: str = "1.0") -> Callable[[str], float]:
    """A finite number > 0."""
    return float_in(0.0, lo_open=True, unit=unit, example=example)


def non_negative_float(unit: str = "", example: str = "0.0") -> Callable[[str], float]:
    """A finite number >= 0."""
    return float_in(0.0, unit=unit, example=example)


def int_in(
    lo: int | None = None, hi: int | None = None, example: str = "1"
) -> Callable[[str], int]:
    """An integer in [lo, hi] (None: unbounded)."""
    if lo is not None and hi is not None:
        what = f"an integer {lo}..{hi}"
    elif lo is not None:
        what = f"an integer ≥ {lo}"
    elif hi is not None:
        what = f"an integer ≤ {hi}"
    else:
        what = "an integer"

    def parse(text: str) -> int:
        try:
            n = int(text, 10)
        except ValueError:
            raise _fail(text, what, example) from None
        if (lo is not None and n < lo) or (hi is not None and n > hi):
            raise _fail(text, what, example)
        return n

    return parse


def positive_int(example: str = "10") -> Callable[[str], int]:
    return int_in(1, example=example)


def point(
    what: str = "a point X,Y in m", example: str = "0.01,0.41", positive: bool = False
) -> Callable[[str], tuple[float, float]]:
    """Two finite numbers ``a,b`` (negatives allowed unless positive=True)."""
    if positive:
        what = what.replace("two numbers", "two positive numbers")

    def parse(text: str) -> tuple[float, float]:
        items = text.split(",")
        vals = [_parse_float(v.strip()) for v in items]
        if len(vals) != 2 or any(v is None or not math.isfinite(v) for v in vals):
            raise _fail(text, what, example)
        a, b = vals
        assert a is not None and b is not None
        if positive and not (a > 0 and b > 0):
            raise _fail(text, what, example)
        return a, b

    return parse


def non_empty(what: str, example: str) -> Callable[[str], str]:
    """A string with something in it (``--policies ""`` is refused)."""

    def parse(text: str) -> str:
        if not text.strip():
            raise _fail(text, what, example)
        return text

    return parse


#: where ``--live`` serves Foxglove's WebSocket protocol when no address is given
DEFAULT_LIVE = "127.0.0.1:8765"


def add_live_argument(parser: argparse.ArgumentParser, serves: str) -> None:
    """``--live [HOST:]PORT``: serve ``serves`` to Foxglove over its WebSocket protocol
    (loopback unless a host is given; the address is checked by ``tools.foxglove.live``)."""
    parser.add_argument(
        "--live",
        nargs="?",
        const=DEFAULT_LIVE,
        default=None,
        metavar="[HOST:]PORT",
        help=f"serve {serves} to Foxglove over its WebSocket protocol (default {DEFAULT_LIVE}; "
        "loopback unless a host is given)",
    )


def add_live_wait_argument(parser: argparse.ArgumentParser) -> None:
    """``--live-wait S``: with --live, wait up to S seconds for the first viewer."""
    parser.add_argument(
        "--live-wait",
        type=float_in(0, 3600, lo_open=True, unit="s", example="60"),
        default=None,
        metavar="S",
        help="with --live: wait up to S seconds for Foxglove to connect and subscribe before "
        "the trial starts (then it starts anyway, saying so)",
    )
