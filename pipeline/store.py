"""The run-cache as a content-addressed store: objects stored once, gc, push and pull.

Layout (under artifacts/cache/):
  objects/ab/abcdef...   every output file once, named by its SHA-256 (read-only)
  <key>/...              a stage run's outputs: hard links to the objects (the views point here)
  <key>.json             the run's manifest (path -> hash, size), metrics and environment

A remote (a directory: a lab's network share, a CI cache folder) has the same objects/ and
keys/<key>.json; a recording stage's raw outputs are pushed too (keys/<key>.json with
``"raw": true``, paths relative to data_raw/), so a clone without the raw logs can pull them.

- ``mfm gc [--dry-run]`` removes every cache entry that no lock references (the workspace's
  artifacts/mfm.lock and the lock of every sweep variant), then every object no entry links.
- ``mfm push REMOTE`` copies the entries the locks reference (and the raw logs they were
  computed from) and the objects the remote lacks; every file lands under a temporary name and
  is renamed when complete.
- ``mfm pull REMOTE`` walks the stage graph in order, computes each stage's key as ``mfm run``
  would, and fetches the entries the remote has; every object is hash-checked before it is
  used, and a corrupt one is refused by name. Raw logs present locally are never replaced.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import MFMError
from .hashing import sha256_file, tree_hash
from .lockfile import write_json_atomic
from .workspace import Layout, make_writable_and_remove

OBJECTS = "objects"


def object_path(root: Path, digest: str) -> Path:
    return root / OBJECTS / digest[:2] / digest


def _link_or_copy(src: Path, dst: Path) -> None:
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
    import time

    saved = 0
    for rel, info in outputs.items():
        path = folder / rel
        if not path.is_file():
            continue
        obj = object_path(cache_dir, info["hash"])
        if obj.exists() and obj.stat().st_size == info["size"]:
            if os.path.samefile(obj, path):
                continue
            _link_or_copy(obj, path)
            saved += info["size"]
            if stat_cache is not None:
                stat_cache.put(os.path.abspath(path), os.stat(path), time.time_ns(), info["hash"])
        else:
            if verify and sha256_file(path) != info["hash"]:
                continue
            obj.parent.mkdir(parents=True, exist_ok=True)
            _link_or_copy(path, obj)
        os.chmod(obj, 0o444)
    return saved


def lock_files(layout: Layout) -> list[Path]:
    """The workspace's lock and every sweep variant's (they share this cache)."""
    out = [layout.lock] if layout.lock.is_file() else []
    sweeps = layout.artifacts / "sweeps"
    if sweeps.is_dir():
        out += sorted(sweeps.rglob("mfm.lock"))
    return out


def referenced(layout: Layout) -> tuple[set[str], dict[str, dict]]:
    """Keys of cache entries the locks reference, and the recorded raw outputs by key."""
    keys: set[str] = set()
    raw: dict[str, dict] = {}
    for lf in lock_files(layout):
        try:
            stages = json.loads(lf.read_text()).get("stages", {})
        except (OSError, ValueError) as e:
            raise MFMError(f"{lf}: cannot read the lock ({e}); gc and push need every lock"
                           ) from None
        for entry in stages.values():
            if entry.get("recording"):
                if entry.get("key") and entry.get("outputs"):
                    raw[entry["key"]] = entry["outputs"]
            elif entry.get("key"):
                keys.add(entry["key"])
    return keys, raw


@dataclass
class Summary:
    entries: int = 0
    objects: int = 0
    bytes: int = 0
    skipped: int = 0
    adopted: int = 0            # gc: kept entries linked into the object store
    saved: int = 0              # gc: bytes those links freed (duplicates across entries)
    notes: list[str] = field(default_factory=list)


def _entries(cache: Path) -> list[str]:
    if not cache.is_dir():
        return []
    names = set()
    for p in cache.iterdir():
        if p.name == OBJECTS or p.name.startswith("."):
            continue
        names.add(p.name.removesuffix(".json"))
    return sorted(names)


def gc(layout: Layout, dry_run: bool = False) -> Summary:
    """Remove unreferenced entries, then unlinked objects (see the module docstring)."""
    cache = layout.cache
    keys, _raw = referenced(layout)
    out = Summary()
    for name in _entries(cache):
        if name in keys:
            continue
        folder, meta = cache / name, cache / f"{name}.json"
        size = sum(p.stat().st_size for p in folder.rglob("*") if p.is_file()
                   and p.stat().st_nlink == 1) if folder.is_dir() else 0
        out.entries += 1
        out.bytes += size
        if not dry_run:
            make_writable_and_remove(folder)
            meta.unlink(missing_ok=True)
    # objects no entry links (after the removals; in a dry run: those only removed entries link)
    kept_hashes: set[str] = set()
    for k in keys:
        try:
            outputs = json.loads((cache / f"{k}.json").read_text())["outputs"]
        except (OSError, ValueError, KeyError):
            continue
        kept_hashes |= {v["hash"] for v in outputs.values()}
        if not dry_run and (cache / k).is_dir():   # entries from before the object store
            out.saved += adopt(cache, cache / k, outputs, verify=True)
            out.adopted += 1
    objdir = cache / OBJECTS
    if objdir.is_dir():
        for obj in sorted(objdir.glob("*/*")):
            if obj.name in kept_hashes:
                continue
            st = obj.stat()
            if not dry_run and st.st_nlink > 1:
                continue        # still linked from an entry whose manifest was unreadable
            out.objects += 1
            out.bytes += st.st_size
            if not dry_run:
                os.chmod(obj, 0o644)
                obj.unlink()
    return out


# --- remotes ----------------------------------------------------------------------------------


def _remote(url: str | Path) -> Path:
    s = str(url)
    if "://" in s and not s.startswith("file://"):
        raise MFMError(f"remote {s}: only a directory is supported as a remote (a lab's network "
                       f"share, a CI cache folder); mount it and give its path")
    return Path(s.removeprefix("file://"))


def _put(src: Path, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.part")
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def push(layout: Layout, remote: str | Path) -> Summary:
    """Copy the referenced entries, the raw logs they came from, and the missing objects."""
    rem = _remote(remote)
    rem.mkdir(parents=True, exist_ok=True)
    keys, raw = referenced(layout)
    out = Summary()
    todo: list[tuple[str, dict, Path, dict]] = []
    for k in sorted(keys):
        meta_path = layout.cache / f"{k}.json"
        if not meta_path.is_file():
            out.notes.append(f"{k}: referenced by a lock but not in the run-cache (skipped)")
            continue
        meta = json.loads(meta_path.read_text())
        todo.append((k, meta, layout.cache / k, meta["outputs"]))
    for k, outputs in sorted(raw.items()):
        todo.append((k, {"raw": True, "outputs": outputs}, layout.raw, outputs))
    for k, meta, base, outputs in todo:
        for rel, info in sorted(outputs.items()):
            obj = object_path(rem, info["hash"])
            if obj.exists() and obj.stat().st_size == info["size"]:
                out.skipped += 1
                continue
            src = base / rel
            if not src.is_file() or src.stat().st_size != info["size"]:
                raise MFMError(f"push: {src} does not match the lock ({info['size']} bytes "
                               f"expected); run `mfm status` first")
            _put(src, obj)
            out.objects += 1
            out.bytes += info["size"]
        dst = rem / "keys" / f"{k}.json"
        if not dst.exists():
            write_json_atomic(dst, meta)
        out.entries += 1
    return out


def _fetch(rem: Path, digest: str, size: int, dst: Path, key: str) -> None:
    """Copy a remote object to ``dst`` after checking its hash; refuse a corrupt one."""
    obj = object_path(rem, digest)
    if not obj.is_file():
        raise MFMError(f"pull: object {digest} of entry {key} is missing on {rem}")
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.part")
    shutil.copyfile(obj, tmp)
    got = sha256_file(tmp)
    if got != digest or tmp.stat().st_size != size:
        tmp.unlink()
        raise MFMError(f"pull: object {obj} of entry {key} is corrupt (its content hashes to "
                       f"{got[:12]}..., expected {digest[:12]}...); nothing of it was used")
    os.replace(tmp, dst)


def pull(engine, remote: str | Path) -> Summary:
    """Fetch what this workspace's stages need from the remote, in graph order."""
    from .runner import BLOCKED, RESTORE, RUN, UP_TO_DATE

    rem = _remote(remote)
    if not (rem / "keys").is_dir():
        raise MFMError(f"pull: {rem} holds no pushed entries (no keys/ folder)")
    layout: Layout = engine.layout
    cache = layout.cache
    out = Summary()
    for name in engine.graph.select([]):
        st = engine.graph.stages[name]
        d = engine.decide(st)
        if d.state == BLOCKED:
            out.notes.append(f"{name}: not on the remote (nor its inputs)")
            continue
        if d.state == RUN and d.key and (rem / "keys" / f"{d.key}.json").is_file():
            meta = json.loads((rem / "keys" / f"{d.key}.json").read_text())
            if st.recording:
                for rel, info in sorted(meta["outputs"].items()):
                    dst = layout.raw / rel
                    if dst.exists():
                        continue        # raw data are never replaced
                    _fetch(rem, info["hash"], info["size"], dst, d.key)
                    out.objects += 1
                    out.bytes += info["size"]
            else:
                staging = cache / f".pull-{d.key}-{os.getpid()}"
                make_writable_and_remove(staging)
                try:
                    for rel, info in sorted(meta["outputs"].items()):
                        local = object_path(cache, info["hash"])
                        if local.is_file() and local.stat().st_size == info["size"]:
                            (staging / rel).parent.mkdir(parents=True, exist_ok=True)
                            _link_or_copy(local, staging / rel)
                            continue
                        _fetch(rem, info["hash"], info["size"], staging / rel, d.key)
                        out.objects += 1
                        out.bytes += info["size"]
                    dest = cache / d.key
                    make_writable_and_remove(dest)
                    os.replace(staging, dest)
                finally:
                    make_writable_and_remove(staging)
                adopt(cache, dest, meta["outputs"], engine.cache)
                for rel in meta["outputs"]:
                    os.chmod(dest / rel, 0o444)
                write_json_atomic(cache / f"{d.key}.json", meta)
            out.entries += 1
            d = engine.decide(st)
        if d.state in (RESTORE, UP_TO_DATE) and name not in engine.outputs_hash and d.key:
            meta = json.loads((cache / f"{d.key}.json").read_text())
            engine.outputs_hash[name] = tree_hash(meta["outputs"])
        elif d.state == RUN:
            out.notes.append(f"{name}: not on the remote (it will run)")
    engine.cache.save()
    return out
