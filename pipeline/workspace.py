"""Where things live in a workspace, and the one-run-at-a-time lock."""

from __future__ import annotations

import fcntl
import os
import signal
import sys
import threading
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


_HELD: list[int] = []  # fds of the run locks this process holds (a forked child drops them)


class RunLock:
    """An exclusive ``flock`` on artifacts/.mfm/run.lock; the kernel drops it if we die.

    The file holds the holder's pid and command while it runs and is emptied on a clean exit,
    so a lock file that still names a holder when the lock is free was left by a run that was
    killed: it is taken over, with a message saying so. Stage processes drop their inherited
    copy of the lock (:func:`drop_inherited_locks`), so only the engine process holds it.
    """

    def __init__(self, layout: Layout, echo=None):
        self.path = layout.internal / "run.lock"
        self.fd: int | None = None
        self.echo = echo or (lambda msg: print(msg, file=sys.stderr, flush=True))

    def __enter__(self) -> RunLock:
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise MFMError(f"cannot take the run lock {self.path}: {e.strerror} (is the "
                           f"artifacts folder read-only?)") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 512, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise MFMError(
                f"another mfm run holds {self.path} ({holder}); wait for it to finish or stop it"
            ) from None
        left = os.pread(fd, 512, 0).decode(errors="replace").strip()
        if left:
            pid = left.split(",")[0].removeprefix("pid ").strip()
            living = pid.isdigit() and alive(int(pid))
            self.echo(f"mfm: taking over the run lock left by a run that did not finish "
                      f"({left}{'' if living else '; that process is gone'}); its unfinished "
                      f"stages were not kept")
        os.ftruncate(fd, 0)
        info = f"pid {os.getpid()}, started {time.strftime('%Y-%m-%d %H:%M:%S')}, " + " ".join(
            ["mfm", *sys.argv[1:]]
        )
        try:
            os.pwrite(fd, info.encode(), 0)
        except OSError:     # a full disk: the lock is held all the same, only unlabelled
            pass
        self.fd = fd
        _HELD.append(fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            if self.fd in _HELD:
                _HELD.remove(self.fd)
            os.ftruncate(self.fd, 0)
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists (another user's counts)."""
    try:
        os.kill(pid, 0)  # PermissionError: alive, another user's
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    return True


def drop_inherited_locks() -> None:
    """In a forked child: close its copies of the parent's run-lock fds. The lock stays held by
    the parent (flock belongs to the open file, which the parent still has open) and is freed
    the moment the parent dies, even if this child lives on."""
    while _HELD:
        fd = _HELD.pop()
        try:
            os.close(fd)
        except OSError:
            pass


class Interrupted(KeyboardInterrupt):
    """SIGTERM or SIGHUP received by the engine: handled like Ctrl-C, exit 128 + signal."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class stop_on_signals:
    """While active, SIGTERM and SIGHUP raise :class:`Interrupted` in the main thread, so a
    run stops its stage processes, removes their partial outputs and releases the lock."""

    SIGNALS = (signal.SIGTERM, signal.SIGHUP)

    def __enter__(self) -> stop_on_signals:
        self.old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                if signal.getsignal(sig) is signal.SIG_IGN:
                    continue  # `nohup mfm run ...` ignores SIGHUP: keep it so
                self.old[sig] = signal.signal(sig, self._raise)
        return self

    @staticmethod
    def _raise(signum: int, _frame: object) -> None:
        raise Interrupted(signum)

    def __exit__(self, *exc: object) -> None:
        for sig, h in self.old.items():
            signal.signal(sig, h)


def swap_in(new: Path, dest: Path) -> None:
    """Make the finished folder ``new`` (a sibling of ``dest``) the folder ``dest``: the old
    one is renamed away, the new one renamed in, the old one removed. The two renames run
    with SIGINT, SIGTERM and SIGHUP held back, so a signal sees either the old folder or the
    new one, whole; a signal that came meanwhile is delivered once the swap is done."""
    old = dest.with_name(f".{dest.name}.old-{os.getpid()}")
    make_writable_and_remove(old)
    held = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        if dest.exists() or dest.is_symlink():
            os.rename(dest, old)
        try:
            os.rename(new, dest)
        except OSError:
            if old.exists():
                os.rename(old, dest)
            raise
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
    make_writable_and_remove(old)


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
