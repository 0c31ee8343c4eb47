"""The one check of every output option (``--out``, ``--plot``) before a command runs.

A command that writes a file refuses, in one line naming the option
(:class:`drivers.errors.ConfigError`, exit 2) and before it opens a bus or plans anything,
a path whose parent directory does not exist (nothing is created on the way, e.g. at the
filesystem root) and a directory given where a file is written; a command that writes a
directory (a campaign) creates it and its parents, and refuses a file given for it. fsspec
URLs of a remote filesystem (``s3://``, ``memory://``) are left to the store; ``file://``
URLs are checked as the local paths they are.
"""

from __future__ import annotations

from pathlib import Path

from drivers.errors import ConfigError
from tools.campaign.store import is_local, local_address

__all__ = ["check_output_dir", "check_output_file", "local_path"]


def local_path(address: str) -> Path | None:
    """The local path of a plain path or a ``file://`` URL; None for another filesystem."""
    if "://" not in address:
        return Path(address)
    return Path(local_address(address)) if is_local(address) else None


def _check_parent(option: str, value: str, path: Path, what: str) -> None:
    parent = path.parent
    if not parent.is_dir():
        raise ConfigError(
            option,
            value,
            f"{what} in an existing directory ({str(parent)!r} is not one; create it first)",
        )


def check_output_file(option: str, value: str, suffixes: tuple[str, ...] = ()) -> str:
    """``value`` as a file the command may create or overwrite (ConfigError naming
    ``option`` otherwise): not a directory, in an existing directory, with one of
    ``suffixes`` when they are given."""
    path = local_path(value)
    if path is None:
        return value
    if path.is_dir() or value.endswith("/"):
        example = f"{value.rstrip('/') or 'DIR'}/name{suffixes[0] if suffixes else ''}"
        raise ConfigError(option, value, f"a file name, not a directory (e.g. {example})")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ConfigError(option, value, f"a file name ending in {' or '.join(suffixes)}")
    _check_parent(option, value, path, "a file")
    return value


def check_output_dir(option: str, value: str) -> str:
    """``value`` as a directory the command may create (with its parents, as ``mkdir -p``:
    a campaign's documented home is ``build/c`` on a fresh clone) or add to; ConfigError
    naming ``option`` when it, or a parent of it, is an existing file."""
    path = local_path(value)
    if path is None:
        return value
    for p in (path, *path.parents):
        if p.exists():
            if not p.is_dir():
                what = (
                    "a directory, not a file"
                    if p == path
                    else f"a directory ({str(p)!r} is a file)"
                )
                raise ConfigError(option, value, what)
            break
    return value
