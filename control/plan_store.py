"""Plans kept by configuration: once per process, and on disk between processes.

An area plan (a raster's density, profile, estimator tables and envelope) takes seconds of
CPU, and its expected time as many again; every `seeker plan`, `seeker trial` and campaign
worker of the same configuration computes the same bits. :class:`PlanStore` keeps each
result in the process (a dict) and in a cache file, so that the next process reads it in a
millisecond instead.

A file's name is a hash of the configuration (its ``repr``: every value) and of the code
that plans (every module of ``planner/``, ``control/`` and ``drivers/config/``, and the
versions of Python, numpy, Ruckig and Pinocchio): a change to any of them is a new file,
never a stale plan. The file repeats that key, and is read only when it matches.

Where: ``$SEEKER_CACHE_DIR`` when set (``off`` or empty: no files), else
``$XDG_CACHE_HOME/seeker`` or ``~/.cache/seeker``; plans go to its ``plans/``, made
``0700``. The files are pickles, so a directory another user can write to is not read
(it is skipped with a warning). Every failure to read or write a file (a full disk, a
corrupt or truncated file, a read-only home) costs only the computation: the plan is
computed as if there were no file.
"""

from __future__ import annotations

import hashlib
import logging
import os
import pickle
import stat
import sys
import tempfile
import threading
from collections.abc import Callable
from functools import cache
from importlib import metadata
from pathlib import Path
from typing import Generic, TypeVar, cast

from drivers.config import SeekerConfig

log = logging.getLogger(__name__)

T = TypeVar("T")

#: bumped when what a file holds changes shape without a code change of the hashed packages
FORMAT = 1
#: the environment variable that places (or, "off", switches off) the cache files
CACHE_ENV = "SEEKER_CACHE_DIR"
#: the packages whose code decides a plan
_PLANNING_PACKAGES = ("planner", "control", "drivers/config")
#: the libraries whose arithmetic does
_LIBRARIES = ("numpy", "ruckig", "pin")
_OFF = ("", "0", "off", "none", "no")
#: plans kept per kind in a process (a campaign plans one configuration; tests a few)
_IN_PROCESS_MAX = 8


def cache_dir() -> Path | None:
    """The directory of the plan files, None when switched off (see the module docstring)."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        return None if env.strip().lower() in _OFF else Path(env).expanduser() / "plans"
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "seeker" / "plans"
    home = os.environ.get("HOME")
    return Path(home) / ".cache" / "seeker" / "plans" if home else None


@cache
def code_fingerprint() -> str:
    """A hash of the planning code and libraries (read once per process)."""
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256(f"seeker plans {FORMAT} {sys.version}".encode())
    for lib in _LIBRARIES:
        try:
            h.update(f"{lib} {metadata.version(lib)}".encode())
        except metadata.PackageNotFoundError:
            h.update(f"{lib} -".encode())
    for pkg in _PLANNING_PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()


def _private(directory: Path) -> bool:
    """Whether ``directory`` (and so what is in it) can be written by this user only."""
    st = directory.stat()
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH) or st.st_uid != os.getuid():
        log.warning(
            "plan cache %s can be written by other users: not used (chmod 700 it, or set "
            "%s to a directory of your own)",
            directory,
            CACHE_ENV,
        )
        return False
    return True


class PlanStore(Generic[T]):
    """Results of ``build(cfg)`` kept per configuration, in this process and on disk.

    kind: the file name's prefix (one kind of plan per store). stored: what of a result
    goes to the file (e.g. without the parts that keep state while they run, which
    :meth:`get`'s caller makes anew). A result is built once per configuration in a process,
    under a lock (two threads asking for the same plan wait for one computation)."""

    def __init__(
        self,
        kind: str,
        build: Callable[[SeekerConfig], T],
        result_type: type,
        stored: Callable[[T], T] = lambda x: x,
    ) -> None:
        self.kind = kind
        self._build = build
        self._type = result_type
        self._stored = stored
        self._memo: dict[str, T] = {}
        self._lock = threading.Lock()
        #: results read from files / built in this process (counted for tests and benches)
        self.loaded = 0
        self.built = 0

    def get(self, cfg: SeekerConfig, build: Callable[[SeekerConfig], T] | None = None) -> T:
        """The result for ``cfg``: kept, read from its file, or built (and written); ``build``
        instead of the store's own builder (the caller has part of the work done already:
        it must give the same result)."""
        key = repr(cfg)
        with self._lock:
            found = self._memo.get(key)
            if found is None:
                found = self._load(key)
                if found is None:
                    found = (build or self._build)(cfg)
                    self.built += 1
                    self._save(key, found)
                else:
                    self.loaded += 1
                if len(self._memo) >= _IN_PROCESS_MAX:
                    self._memo.clear()
                self._memo[key] = found
            return found

    def path_for(self, key: str) -> Path | None:
        """The file of configuration ``key`` (its repr), None without a cache directory."""
        directory = cache_dir()
        if directory is None:
            return None
        digest = hashlib.sha256(f"{code_fingerprint()}\n{key}".encode()).hexdigest()[:40]
        return directory / f"{self.kind}-{digest}.pickle"

    def _load(self, key: str) -> T | None:
        path = self.path_for(key)
        if path is None or not path.is_file():
            return None
        try:
            if not _private(path.parent):
                return None
            with open(path, "rb") as f:
                stored_key, fingerprint, value = pickle.load(f)
        except Exception as exc:  # a corrupt, truncated or foreign file: plan afresh
            log.debug("plan cache %s not read: %s", path, exc)
            return None
        if stored_key != key or fingerprint != code_fingerprint():
            return None
        if not isinstance(value, self._type):
            return None
        return cast(T, value)

    def _save(self, key: str, value: T) -> None:
        path = self.path_for(key)
        if path is None:
            return
        try:
            path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            if not _private(path.parent):
                return
            data = pickle.dumps(
                (key, code_fingerprint(), self._stored(value)), protocol=pickle.HIGHEST_PROTOCOL
            )
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".pickle")
            try:
                with os.fdopen(fd, "wb") as f:
                    f.write(data)
                os.replace(tmp, path)  # whole or not at all, also with two writers at once
            except BaseException:
                Path(tmp).unlink(missing_ok=True)
                raise
        except Exception as exc:  # a read-only or full disk: the plan just is not kept
            log.debug("plan cache %s not written: %s", path, exc)
