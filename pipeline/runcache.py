"""The run-cache: one owner for its layout, its entries' validity, installing and listing them.

Layout (under artifacts/cache/):
  objects/ab/abcdef...   every output file once, named by its SHA-256 (read-only)
  <key>/...              a stage run's outputs: hard links to the objects (the views point here)
  <key>.json             the entry's metadata: its manifest (path -> hash, size), metrics,
                         wall time, peak memory, environment

An entry is present when both its folder and its metadata are there, the metadata is a valid
manifest, and the folder's files are the manifest's. Anything else (a damaged or missing
metadata file, a file changed or lost in the folder) is named by :meth:`RunCache.check` and the
entry is treated as absent: the stage reruns (or ``mfm pull`` fetches it again); it is never
trusted. Entries are installed folder first, metadata last (os.replace), so a crash in between
leaves an entry without metadata: absent.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

from .hashing import StatCache, manifest, sha256_file, tree_hash
from .lockfile import entry_problem, write_json_atomic
from .workspace import make_writable_and_remove

OBJECTS = "objects"


def object_path(root: Path, digest: str) -> Path:
    return root / OBJECTS / digest[:2] / digest


def link_or_copy(src: Path, dst: Path) -> None:
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:            # another file system, or no hard links: a copy
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def adopt(cache_dir: Path, folder: Path, outputs: dict[str, dict[str, Any]], stat_cache=None,
          verify: bool = False) -> int:
    """Store each file of a finished entry once: link it into objects/, or replace it by a link
    to the object already there. Returns the bytes saved. ``verify``: hash a file before it
    becomes an object (an entry written before the object store; a file that no longer matches
    its manifest is left alone, and the engine reruns its stage)."""
    saved = 0
    for rel, info in outputs.items():
        path = folder / rel
        if not path.is_file():
            continue
        obj = object_path(cache_dir, info["hash"])
        if obj.exists() and obj.stat().st_size == info["size"]:
            if os.path.samefile(obj, path):
                continue
            link_or_copy(obj, path)
            saved += info["size"]
            if stat_cache is not None:
                stat_cache.put(os.path.abspath(path), os.stat(path), time.time_ns(), info["hash"])
        else:
            if verify and sha256_file(path) != info["hash"]:
                continue
            obj.parent.mkdir(parents=True, exist_ok=True)
            link_or_copy(path, obj)
        os.chmod(obj, 0o444)
    return saved


def read_meta(path: Path) -> tuple[dict[str, Any] | None, str | None]:
    """An entry's metadata file (here or on a remote), validated: a JSON object whose
    ``outputs`` table gives every file a SHA-256 and a size. Returns (meta, None), or (None,
    what is wrong); "missing" when there is no such file."""
    try:
        meta = json.loads(path.read_bytes())
    except FileNotFoundError:
        return None, "missing"
    except OSError as e:
        return None, f"cannot be read ({e.strerror})"
    except ValueError as e:            # JSON or UTF-8
        return None, f"is not valid JSON ({e})"
    if not isinstance(meta, dict) or not isinstance(meta.get("outputs"), dict):
        return None, "is not an entry's metadata (no \"outputs\" table)"
    problem = entry_problem({"key": None, "outputs": meta["outputs"]})
    if problem:
        return None, f"is damaged ({problem})"
    return meta, None


class RunCache:
    """The entries under ``root`` (artifacts/cache/), with ``stat`` to hash files once."""

    def __init__(self, root: Path, stat: StatCache):
        self.root, self.stat = root, stat

    def folder(self, key: str) -> Path:
        return self.root / key

    def meta_path(self, key: str) -> Path:
        return self.root / f"{key}.json"

    def keys(self) -> list[str]:
        """Every entry's key that has a folder or a metadata file (valid or not)."""
        if not self.root.is_dir():
            return []
        return sorted({p.name.removesuffix(".json") for p in self.root.iterdir()
                       if p.name != OBJECTS and not p.name.startswith(".")})

    def meta(self, key: str) -> tuple[dict[str, Any] | None, str | None]:
        return read_meta(self.meta_path(key))

    def compare(self, folder: Path, expected: dict[str, Any]) -> list[str]:
        """Differences between the files in ``folder`` and a recorded manifest."""
        if not folder.is_dir():
            return [f"outputs missing ({folder} is gone)"]
        now = manifest(folder, None, self.stat)
        problems = [f"output missing: {r}" for r in sorted(set(expected) - set(now))]
        problems += [f"unexpected file in output: {r}" for r in sorted(set(now) - set(expected))]
        problems += [f"output modified: {r}" for r, e in now.items()
                     if r in expected and e["hash"] != expected[r]["hash"]]
        return problems

    def check(self, key: str) -> tuple[dict[str, Any] | None, str | None]:
        """(the entry's metadata, None) when the entry is present and whole; else (None, what is
        wrong): "missing" when there is no entry, otherwise a sentence naming the damage."""
        folder = self.folder(key)
        meta, problem = self.meta(key)
        if problem == "missing" and not folder.exists():
            return None, "missing"
        if meta is None:
            return None, f"its metadata {self.meta_path(key).name} {problem}"
        if not folder.is_dir():
            return None, f"its folder {key}/ is gone"
        diffs = self.compare(folder, meta["outputs"])
        if diffs:
            shown = "; ".join(diffs[:3]) + (f" and {len(diffs) - 3} more" if len(diffs) > 3
                                            else "")
            return None, f"its files do not match its manifest ({shown})"
        return meta, None

    @staticmethod
    def outputs_hash(meta: dict[str, Any]) -> str:
        return tree_hash(meta["outputs"])

    def install(self, key: str, src: Path, files: list[str] | None,
                meta: dict[str, Any]) -> dict[str, dict[str, Any]]:
        """Make ``src`` (a finished folder on the same file system) the entry ``key``: moved
        into place over any old entry of that key, its files read-only and stored once in the
        object store, then its metadata (``meta`` plus the manifest) written. Returns the
        manifest."""
        dest = self.folder(key)
        self.meta_path(key).unlink(missing_ok=True)     # absent until complete
        if dest.exists():
            make_writable_and_remove(dest)
        dest.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dest)
        outputs = manifest(dest, files, self.stat)
        for rel in outputs:
            os.chmod(dest / rel, 0o444)
        adopt(self.root, dest, outputs, self.stat)
        write_json_atomic(self.meta_path(key), {**meta, "outputs": outputs})
        return outputs

    def remove(self, key: str) -> None:
        make_writable_and_remove(self.folder(key))
        self.meta_path(key).unlink(missing_ok=True)
