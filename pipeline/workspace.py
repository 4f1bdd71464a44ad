"""Where things live in a workspace, and the one-run-at-a-time lock."""

from __future__ import annotations

import fcntl
import os
import sys
import time
from pathlib import Path

from .errors import MFMError


def find_root(start: Path | None = None) -> Path:
    """The nearest folder at or above ``start`` (default: cwd) that holds params.toml."""
    here = (start or Path.cwd()).resolve()
    for d in (here, *here.parents):
        if (d / "params.toml").is_file():
            return d
    raise MFMError(f"no params.toml in {here} or any folder above it (not an mfm workspace)")


class Layout:
    """The folders of a workspace: code and params at ``root``, derived data in ``artifacts``,
    raw inputs in ``raw``."""

    __slots__ = ("root", "artifacts", "raw")

    def __init__(self, root: Path, artifacts: Path, raw: Path):
        self.root, self.artifacts, self.raw = root, artifacts, raw

    @classmethod
    def at(cls, root: Path, artifacts: Path | None = None, raw: Path | None = None) -> Layout:
        root = root.resolve()
        return cls(
            root=root,
            artifacts=(artifacts or root / "artifacts").resolve(),
            raw=(raw or root / "data_raw").resolve(),
        )

    @property
    def cache(self) -> Path:
        return self.artifacts / "cache"

    @property
    def logs(self) -> Path:
        return self.artifacts / "logs"

    @property
    def tmp(self) -> Path:
        return self.artifacts / "tmp"

    @property
    def internal(self) -> Path:
        return self.artifacts / ".mfm"

    @property
    def lock(self) -> Path:
        return self.artifacts / "mfm.lock"

    @property
    def stat_cache(self) -> Path:
        return self.internal / "stat-cache.json"

    def view(self, stage: str) -> Path:
        return self.artifacts / stage

    def log(self, stage: str) -> Path:
        return self.logs / f"{stage}.log"


class RunLock:
    """An exclusive ``flock`` on artifacts/.mfm/run.lock; the kernel drops it if we die."""

    def __init__(self, layout: Layout):
        self.path = layout.internal / "run.lock"
        self.fd: int | None = None

    def __enter__(self) -> RunLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 512, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise MFMError(
                f"another mfm run holds {self.path} ({holder}); wait for it to finish or stop it"
            ) from None
        os.ftruncate(fd, 0)
        info = f"pid {os.getpid()}, started {time.strftime('%Y-%m-%d %H:%M:%S')}, " + " ".join(
            ["mfm", *sys.argv[1:]]
        )
        os.pwrite(fd, info.encode(), 0)
        self.fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            os.ftruncate(self.fd, 0)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


def make_writable_and_remove(path: Path) -> None:
    """Remove a file or folder tree, first restoring write bits the cache took away."""
    if path.is_symlink() or path.is_file():
        path.unlink()
        return
    if not path.exists():
        return
    for dirpath, _dirs, files in os.walk(path):
        os.chmod(dirpath, 0o755)
        for f in files:
            fp = os.path.join(dirpath, f)
            if not os.path.islink(fp):
                os.chmod(fp, 0o644)
    import shutil

    shutil.rmtree(path)
