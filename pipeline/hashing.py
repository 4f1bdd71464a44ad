"""Content hashes of files, folders and stage code, with a stat cache.

File hashes are SHA-256 (hashlib, i.e. OpenSSL with the CPU's SHA extensions where present),
cached by (inode, mtime_ns, size) as DVC and git do, so an up-to-date ``mfm status`` reads no
file contents. An entry is trusted only if the file's mtime is older than the moment hashing
started (git's "racily clean" rule), so a write during or right after hashing is never missed.

Code hashes cover the module that defines a stage and every module under the workspace root it
imports (at any depth, including imports inside functions), found by parsing, not importing. A
module is hashed by its AST, so editing comments or formatting does not rerun a stage. Of the
engine package only the files that shape what a stage computes are part of its code
(``ENGINE_OUTPUT_FILES``: the seeds, the torch and thread set-up, the stage process that writes
metrics.json); the rest decides when things run, not what they compute.

The stat cache can be bypassed (``StatCache(..., trust=False)``, ``mfm status --checksum``):
every file is then read and hashed again, for edits that kept a file's size and mtime.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import time
from collections.abc import Iterable
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .errors import MFMError

if TYPE_CHECKING:
    import ast

ENGINE_DIR = Path(__file__).resolve().parent
#: Engine modules whose code shapes stage outputs: part of every stage's key.
ENGINE_OUTPUT_FILES = ("child.py", "context.py", "process.py")


def sha256_file(path: str | os.PathLike[str]) -> str:
    with open(path, "rb", buffering=0) as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def sha256_json(obj: Any) -> str:
    data = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str).encode()
    return hashlib.sha256(data).hexdigest()


class StatCache:
    """Hashes of files keyed by path, valid while (inode, mtime_ns, size) are unchanged.

    Persisted as one JSON file; ``save`` writes it atomically and only when it changed.
    """

    VERSION = 1

    def __init__(self, path: Path | None, trust: bool = True):
        self.path = path
        self.trust = trust  # False: rehash every file once (a full checksum pass)
        self.entries: dict[str, list[Any]] = {}
        self.dirty = False
        self.reads = 0  # files whose content was read (for tests and benchmarks)
        self.warned = False
        self._fresh: set[str] = set()  # hashed in this process (trusted even when trust=False)
        if path is not None:
            try:
                doc = json.loads(path.read_text())
                if doc.get("version") == self.VERSION:
                    self.entries = doc["entries"]
            except (OSError, ValueError, KeyError):
                self.entries = {}

    def save(self) -> None:
        """Write the cache; a folder that cannot be written (read-only artifacts/) only costs
        the next run the rehashing, so it is a warning, not an error."""
        if not self.dirty or self.path is None:
            return
        tmp = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps({"version": self.VERSION, "entries": self.entries}))
            os.replace(tmp, self.path)
        except OSError as e:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            if not self.warned:
                import sys

                print(f"mfm: warning: cannot save the hash cache {self.path} ({e.strerror}); "
                      f"the next command hashes the files again", file=sys.stderr)
                self.warned = True
            return
        self.dirty = False

    def entry(self, key: str, st: os.stat_result) -> list[Any] | None:
        """The cached row for ``key`` if it still describes the file (same inode, mtime and
        size, hashed after the last write) and may be trusted (always, except rows not
        rehashed in this process when ``trust`` is False); else None."""
        if not self.trust and key not in self._fresh:
            return None
        e = self.entries.get(key)
        if e and e[0] == st.st_ino and e[1] == st.st_mtime_ns and e[2] == st.st_size and (
                st.st_mtime_ns < e[3]):
            return e
        return None

    def put(self, key: str, st: os.stat_result, started_ns: int, *values: Any) -> None:
        """Cache ``values`` for the file ``key`` as hashed from ``started_ns`` on."""
        self.entries[key] = [st.st_ino, st.st_mtime_ns, st.st_size, started_ns, *values]
        self._fresh.add(key)
        self.dirty = True

    def _lookup(self, key: str, st: os.stat_result) -> str | None:
        e = self.entry(key, st)
        return e[4] if e else None

    def _store(self, key: str, st: os.stat_result, started_ns: int, digest: str) -> None:
        self.put(key, st, started_ns, digest)

    def file(self, path: str | os.PathLike[str]) -> tuple[str, int]:
        """(sha256, size) of one file."""
        key = os.path.abspath(path)
        st = os.stat(key)
        digest = self._lookup(key, st)
        if digest is None:
            started = time.time_ns()
            digest = sha256_file(key)
            self.reads += 1
            self._store(key, st, started, digest)
        return digest, st.st_size

    def files(self, paths: Iterable[str]) -> dict[str, tuple[str, int]]:
        """Hash many files: ``{path: (sha256, size)}``."""
        stats = {}
        for p in paths:
            key = os.path.abspath(p)
            stats[key] = os.stat(key)
        hashed = self.stats(stats)
        return {p: hashed[os.path.abspath(p)] for p in paths}

    def stats(self, stats: dict[str, os.stat_result]) -> dict[str, tuple[str, int]]:
        """Hash files given by absolute path and a fresh stat; the ones not in the cache are
        read by several threads at once (hashlib releases the GIL while it digests)."""
        out: dict[str, tuple[str, int]] = {}
        todo: list[tuple[str, os.stat_result]] = []
        for key, st in stats.items():
            digest = self._lookup(key, st)
            if digest is None:
                todo.append((key, st))
            else:
                out[key] = (digest, st.st_size)
        if todo:

            def work(item: tuple[str, os.stat_result]) -> tuple[str, os.stat_result, int, str]:
                started = time.time_ns()
                return item[0], item[1], started, sha256_file(item[0])

            if len(todo) == 1:
                results = [work(todo[0])]
            else:
                from concurrent.futures import ThreadPoolExecutor

                with ThreadPoolExecutor(max_workers=min(4, os.cpu_count() or 1)) as pool:
                    results = list(pool.map(work, todo))
            for key, st, started, digest in results:
                self.reads += 1
                self._store(key, st, started, digest)
                out[key] = (digest, st.st_size)
        return out


def scan(folder: str | os.PathLike[str]) -> dict[str, os.stat_result]:
    """``{relative path: stat}`` of every file below ``folder`` ('/'-separated, sorted).

    One ``stat`` per file and no path objects: this is the hot loop of an up-to-date status.
    """
    out: dict[str, os.stat_result] = {}
    stack = [("", os.fspath(folder))]
    seen = {os.path.realpath(folder)}
    while stack:
        prefix, path = stack.pop()
        with os.scandir(path) as it:
            for e in it:
                if e.is_dir(follow_symlinks=False):
                    stack.append((f"{prefix}{e.name}/", e.path))
                    continue
                if e.is_symlink() and e.is_dir():  # a linked folder: its files, once
                    real = os.path.realpath(e.path)
                    if real not in seen:
                        seen.add(real)
                        stack.append((f"{prefix}{e.name}/", e.path))
                    continue
                try:
                    out[prefix + e.name] = e.stat()
                except FileNotFoundError:
                    raise MFMError(
                        f"{e.path}: a symbolic link to {os.readlink(e.path)!r}, which does not "
                        f"exist (expected a file: restore its target or remove the link)"
                    ) from None
    return dict(sorted(out.items()))


def walk_files(folder: str | os.PathLike[str]) -> list[str]:
    """Every file below ``folder`` as a sorted list of '/'-separated relative paths."""
    return list(scan(folder))


def manifest(
    folder: str | os.PathLike[str], rels: list[str] | None, cache: StatCache
) -> dict[str, dict[str, Any]]:
    """{relpath: {"hash", "size"}} of files under ``folder`` (all of them when ``rels`` is None).

    ``folder`` must be absolute.
    """
    base = os.fspath(folder) + "/"
    if rels is None:
        stats = {base + r: st for r, st in scan(folder).items()}
    else:
        stats = {base + r: os.stat(base + r) for r in rels}
    hashed = cache.stats(stats)
    n = len(base)
    return {k[n:]: {"hash": d, "size": s} for k, (d, s) in hashed.items()}


def tree_hash(entries: dict[str, dict[str, Any]]) -> str:
    """The identity of a set of output files: their paths and content hashes."""
    return sha256_json({k: v["hash"] for k, v in sorted(entries.items())})


def path_hash(path: Path, cache: StatCache) -> dict[str, Any]:
    """Hash of a file or a folder (all files below it); ``{"missing": True}`` if absent."""
    if path.is_file():
        digest, size = cache.file(path)
        return {"hash": digest, "size": size}
    if path.is_dir():
        entries = manifest(os.path.abspath(path), None, cache)
        return {
            "hash": tree_hash(entries),
            "size": sum(e["size"] for e in entries.values()),
            "files": len(entries),
        }
    return {"missing": True, "hash": "missing"}


# --- code -------------------------------------------------------------------------------------


@lru_cache(maxsize=4096)
def _module_file(root: Path, modname: str) -> Path | None:
    parts = modname.split(".")
    base = root.joinpath(*parts)
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return cand
    return None


@lru_cache(maxsize=4096)
def _package_inits(root: Path, modname: str) -> list[Path]:
    parts = modname.split(".")
    out = []
    for i in range(1, len(parts)):
        init = root.joinpath(*parts[:i], "__init__.py")
        if init.is_file():
            out.append(init)
    return out


@lru_cache(maxsize=4096)
def _is_engine(path: Path) -> bool:
    try:
        path.resolve().relative_to(ENGINE_DIR)
        return True
    except ValueError:
        return False


def _imports(tree: ast.AST, modname: str, is_pkg: bool) -> list[str]:
    import ast

    """Absolute names of every module a module may import (candidates; resolved later)."""
    package = modname if is_pkg else modname.rpartition(".")[0]
    names: list[str] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.extend(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".") if package else []
                if node.level > 1:
                    base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts)
                mod = f"{base}.{node.module}" if node.module and base else (node.module or base)
            else:
                mod = node.module or ""
            if mod:
                names.append(mod)
            names.extend(f"{mod}.{a.name}" if mod else a.name for a in node.names)
    return names


CODE_VERSION = "code:version"   # a stage dep: the checkout's `git describe` is part of its key


def code_version(folder: Path) -> str:
    """``git describe --always --dirty --tags`` of the checkout holding ``folder``, or why not."""
    try:
        out = subprocess.run(["git", "describe", "--always", "--dirty", "--tags"], cwd=folder,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return "unknown (git not available)"
    return out.stdout.strip() if out.returncode == 0 and out.stdout.strip() else \
        "unknown (not a git checkout)"


class CodeHasher:
    """Per-file AST hashes and import lists, cached by stat like file contents."""

    def __init__(self, root: Path, cache: StatCache):
        self.root = root
        self.cache = cache
        self._memo: dict[str, tuple[str, list[str]]] = {}

    def _file_info(self, path: Path, modname: str) -> tuple[str, list[str]]:
        key = "code:" + str(path)
        if key in self._memo:
            return self._memo[key]
        st = os.stat(path)
        e = self.cache.entry(key, st)
        if e is not None:
            info = (e[4], e[5])
        else:
            started = time.time_ns()
            source = path.read_bytes()
            self.cache.reads += 1
            import ast  # only when a code file changed: an up-to-date status never needs it

            try:
                tree = ast.parse(source, filename=str(path))
                digest = hashlib.sha256(ast.dump(tree).encode()).hexdigest()
                imports = _imports(tree, modname, path.name == "__init__.py")
            except SyntaxError:
                digest, imports = hashlib.sha256(source).hexdigest(), []
            info = (digest, imports)
            self.cache.put(key, st, started, *info)
        self._memo[key] = info
        return info

    def module_dir(self, modname: str) -> Path:
        """The real folder of a module's file (symlinks resolved): where its checkout is."""
        path = _module_file(self.root, modname)
        return (path.resolve().parent if path is not None else self.root.resolve())

    def engine_files(self) -> dict[str, str]:
        """{"pipeline/<file>": AST hash} of the engine files that shape stage outputs."""
        out = {}
        for name in ENGINE_OUTPUT_FILES:
            path = ENGINE_DIR / name
            digest, _imports = self._file_info(path, f"pipeline.{path.stem}")
            out[f"pipeline/{name}"] = digest
        return out

    def module_closure(self, modname: str) -> dict[str, str]:
        """{relative file path: AST hash} of a module and the local modules it imports."""
        files: dict[str, str] = {}
        todo = [modname]
        seen: set[str] = set()
        while todo:
            mod = todo.pop()
            if mod in seen:
                continue
            seen.add(mod)
            path = _module_file(self.root, mod)
            if path is None or _is_engine(path):
                continue
            for init in _package_inits(self.root, mod):
                if not _is_engine(init):
                    pkg = ".".join(init.relative_to(self.root).parts[:-1])
                    todo.append(pkg)
            digest, imports = self._file_info(path, mod)
            files[path.relative_to(self.root).as_posix()] = digest
            todo.extend(imports)
        return dict(sorted(files.items()))
