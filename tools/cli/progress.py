"""A command that computes for seconds before its first line says what it computes, on
stderr (stdout stays the result, e.g. ``--json``), as the campaign's progress bar does."""

from __future__ import annotations

import sys


def working(command: str, what: str) -> None:
    """One line ``seeker COMMAND: WHAT ...`` on stderr, at once."""
    print(f"seeker {command}: {what} ...", file=sys.stderr, flush=True)
