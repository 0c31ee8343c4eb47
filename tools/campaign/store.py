"""Where a campaign's files live: a local directory or any fsspec URL.

``seeker campaign --out`` takes a plain path (as before) or an fsspec URL, as Dask users
expect: ``file:///shared/c``, ``s3://bucket/c``, ``gcs://...``, ``memory://c`` (one process
only). Each worker writes its trial's MCAP to the address of that trial itself (recorded to a
local temporary file, then uploaded, for a remote filesystem), so recordings never travel
through the client; the client writes ``campaign.json``, the per-trial result JSON and the
summaries through the same functions. Local writes are atomic (a temporary file renamed).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def _fs(address: str) -> tuple[Any, str]:
    import fsspec

    fs, path = fsspec.core.url_to_fs(address)
    return fs, str(path)


def is_local(address: str) -> bool:
    """The address is on this machine's filesystem (a plain path or ``file://``)."""
    from fsspec.implementations.local import LocalFileSystem

    return isinstance(_fs(address)[0], LocalFileSystem)


def local_address(address: str) -> str:
    """The path of ``address`` on its filesystem (``file:///a/b`` → ``/a/b``)."""
    return _fs(address)[1]


def join(base: str, *parts: str) -> str:
    """``base/parts...``: a plain path stays a plain path, a URL stays a URL."""
    if "://" not in base:
        return str(Path(base, *parts))
    return "/".join([base.rstrip("/"), *parts])


def with_suffix(address: str, suffix: str) -> str:
    """The address with its file extension replaced."""
    head, sep, tail = address.rpartition("/")
    stem = tail.rsplit(".", 1)[0] if "." in tail else tail
    return f"{head}{sep}{stem}{suffix}"


def makedirs(address: str) -> None:
    """Create the directory (and its parents); OSError when that fails."""
    fs, path = _fs(address)
    fs.makedirs(path, exist_ok=True)


def exists(address: str) -> bool:
    fs, path = _fs(address)
    return bool(fs.exists(path))


def read_text(address: str) -> str:
    """The file's text; FileNotFoundError when absent, OSError when unreadable."""
    fs, path = _fs(address)
    with fs.open(path, "rb") as f:
        data: bytes = f.read()
    return data.decode()


def write_text(address: str, text: str) -> None:
    """Write the file whole (locally: a temporary file renamed over it, so a reader never
    sees half of it)."""
    fs, path = _fs(address)
    if is_local(address):
        tmp = path + ".tmp"
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
        return
    fs.pipe_file(path, text.encode())


@contextlib.contextmanager
def local_file_for(address: str) -> Iterator[str]:
    """A local path to write ``address``: the file itself when it is local (its directory
    created), else a temporary file uploaded to the address when the block ends without an
    exception (and removed either way)."""
    fs, path = _fs(address)
    if is_local(address):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        yield path
        return
    fd, tmp = tempfile.mkstemp(suffix=Path(path).suffix or ".tmp", prefix="seeker-")
    os.close(fd)
    try:
        yield tmp
        parent = path.rsplit("/", 1)[0]
        if parent and parent != path:
            fs.makedirs(parent, exist_ok=True)
        fs.put_file(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def _jsonable(x: Any) -> Any:
    """x with non-finite floats as None (strict JSON has no NaN)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    return x


def write_json(address: str | Path, data: Any) -> None:
    """data as strict JSON at address (non-finite floats as null), atomically when local."""
    text = json.dumps(_jsonable(data), indent=1, default=str, allow_nan=False)
    write_text(str(address), text)
