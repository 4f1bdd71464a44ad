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

import errno
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import MFMError
from .hashing import sha256_file
from .lockfile import write_json_atomic
from .runcache import OBJECTS, RunCache, adopt, link_or_copy, object_path, read_meta
from .states import State
from .workspace import Layout, alive, make_writable_and_remove


def lock_files(layout: Layout) -> list[Path]:
    """The workspace's lock and every sweep variant's (they share this cache)."""
    out = [layout.lock] if layout.lock.is_file() else []
    sweeps = layout.artifacts / "sweeps"
    if sweeps.is_dir():
        out += sorted(sweeps.rglob("mfm.lock"))
    return out


def view_keys(layout: Layout) -> set[str]:
    """Keys of the cache entries the views point at: artifacts/<stage> and every sweep
    variant's views are links ``cache/<key>``."""
    folders = [layout.artifacts]
    sweeps = layout.artifacts / "sweeps"
    if sweeps.is_dir():
        folders += sorted(p.parent for p in sweeps.rglob("cache") if p.is_symlink())
    keys = set()
    for folder in folders:
        for p in folder.iterdir() if folder.is_dir() else ():
            if p.is_symlink():
                target = os.readlink(p)
                if target.startswith("cache/"):
                    keys.add(target.split("/", 1)[1])
    return keys


def referenced(layout: Layout) -> tuple[set[str], dict[str, dict]]:
    """Keys of cache entries the locks reference, and the recorded raw outputs by key. Every
    lock is read and validated in full (lockfile.read_lock): gc and push need all of them."""
    from .lockfile import read_lock

    keys: set[str] = set()
    raw: dict[str, dict] = {}
    for lf in lock_files(layout):
        try:
            stages = read_lock(lf)["stages"]
        except MFMError as e:
            raise MFMError(f"{e} (gc and push need every lock)") from None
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
    healed: int = 0             # push: remote objects found corrupt and sent again
    adopted: int = 0            # gc: kept entries linked into the object store
    saved: int = 0              # gc: bytes those links freed (duplicates across entries)
    notes: list[str] = field(default_factory=list)


def gc(layout: Layout, dry_run: bool = False) -> Summary:
    """Remove unreferenced entries, then unlinked objects (see the module docstring). Nothing a
    lock, a view or a sweep variant references is removed, and without a workspace lock that
    references any entry gc refuses: the lock is what says which entries are current."""
    cache = layout.cache
    keys, _raw = referenced(layout)
    entries = RunCache(cache, None).keys()
    if entries and (not layout.lock.is_file() or not keys & set(entries)):
        why = ("there is no lock (artifacts/mfm.lock)" if not layout.lock.is_file() else
               "the lock references none of them")
        raise MFMError(f"gc: {why}, so it cannot tell current run-cache entries from old ones "
                       f"and would remove all {len(entries)}; nothing removed. Rebuild the "
                       f"lock first: `mfm run` restores every stage from the run-cache in "
                       f"seconds, then `mfm gc`")
    keys |= view_keys(layout)
    out = Summary()
    for name in entries:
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
        meta, problem = read_meta(cache / f"{k}.json")
        if meta is None:
            if problem != "missing":
                out.notes.append(f"entry {k}: its metadata {problem}: kept, and its objects "
                                 f"with it (a run reruns its stage)")
            continue
        outputs = meta["outputs"]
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
    """Copy a file to the remote under a temporary name, renamed when complete; a failure
    (a full or read-only remote) names the remote file and leaves no part behind."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.part")
    try:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, tmp)
        os.replace(tmp, dst)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise MFMError(f"push: cannot write {dst} on the remote: {e.strerror or e}"
                       + (" (the remote is full)" if e.errno == errno.ENOSPC else "")
                       + "; what was sent before is complete, nothing half-written was left"
                       ) from None


def _put_json(dst: Path, doc: Any) -> None:
    try:
        write_json_atomic(dst, doc)
    except OSError as e:
        raise MFMError(f"push: cannot write {dst} on the remote: {e.strerror or e}"
                       + (" (the remote is full)" if e.errno == errno.ENOSPC else "")) from None


def push(layout: Layout, remote: str | Path) -> Summary:
    """Copy the referenced entries, the raw logs they came from, and the missing objects."""
    rem = _remote(remote)
    if rem.exists() and not rem.is_dir():
        raise MFMError(f"push: {rem} is a file, not a folder (a remote is a directory: a lab's "
                       f"share, a CI cache folder)")
    try:
        rem.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise MFMError(f"push: cannot create the remote {rem}: {e.strerror}") from None
    keys, raw = referenced(layout)
    out = Summary()
    checked: set[str] = set()           # objects whose remote copy was hashed in this push
    todo: list[tuple[str, dict, Path, dict]] = []
    _remove_stale_parts(rem)
    for k in sorted(keys):
        meta, problem = read_meta(layout.cache / f"{k}.json")
        if meta is None:
            out.notes.append(f"{k}: referenced by a lock but "
                             + ("not in the run-cache" if problem == "missing" else
                                f"its metadata {problem}") + " (skipped)")
            continue
        todo.append((k, meta, layout.cache / k, meta["outputs"]))
    for k, outputs in sorted(raw.items()):
        todo.append((k, {"raw": True, "outputs": outputs}, layout.raw, outputs))
    for k, meta, base, outputs in todo:
        for rel, info in sorted(outputs.items()):
            obj = object_path(rem, info["hash"])
            if obj.exists() and obj.stat().st_size == info["size"]:
                if info["hash"] in checked:
                    out.skipped += 1
                    continue
                if sha256_file(obj) == info["hash"]:   # the same size is not the same bytes
                    checked.add(info["hash"])
                    out.skipped += 1
                    continue
                out.healed += 1
                out.notes.append(f"{obj}: corrupt on the remote (its content does not hash to "
                                 f"its name): sent again")
            src = base / rel
            if not src.is_file() or src.stat().st_size != info["size"]:
                raise MFMError(f"push: {src} does not match the lock ({info['size']} bytes "
                               f"expected); run `mfm status` first")
            _put(src, obj)
            checked.add(info["hash"])
            out.objects += 1
            out.bytes += info["size"]
        dst = rem / "keys" / f"{k}.json"
        if read_meta(dst)[0] != meta:
            _put_json(dst, meta)
        out.entries += 1
    return out


def _remove_stale_parts(rem: Path) -> None:
    """Temporary files an interrupted push left on the remote (``.<name>.<pid>.part``): removed
    when their process is gone (a live one may be another push still writing)."""
    for part in rem.rglob(".*.part"):
        try:
            pid = int(part.name.rsplit(".", 2)[-2])
        except ValueError:
            continue
        if pid != os.getpid() and alive(pid):
            continue
        part.unlink(missing_ok=True)
    return True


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
    rem = _remote(remote)
    if not (rem / "keys").is_dir():
        raise MFMError(f"pull: {rem} holds no pushed entries (no keys/ folder)")
    layout: Layout = engine.layout
    cache = layout.cache
    out = Summary()
    for name in engine.graph.select([]):
        st = engine.graph.stages[name]
        d = engine.decide(st)
        engine.record(d)
        if d.state == State.BLOCKED:
            out.notes.append(f"{name}: not on the remote (nor its inputs)")
            continue
        meta = None
        if d.state == State.RUN and d.key and (rem / "keys" / f"{d.key}.json").is_file():
            meta, problem = read_meta(rem / "keys" / f"{d.key}.json")
            if meta is None:
                out.notes.append(f"{name}: the remote's entry {d.key} {problem}: not used (it "
                                 f"will run; push it again from a good copy)")
        if meta is not None:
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
                            link_or_copy(local, staging / rel)
                            continue
                        _fetch(rem, info["hash"], info["size"], staging / rel, d.key)
                        out.objects += 1
                        out.bytes += info["size"]
                    engine.runcache.install(d.key, staging, sorted(meta["outputs"]),
                                            {k: v for k, v in meta.items() if k != "outputs"})
                finally:
                    make_writable_and_remove(staging)
            out.entries += 1
            d = engine.decide(st)
            engine.record(d)
        if d.state == State.RUN:
            out.notes.append(f"{name}: not on the remote (it will run)")
    engine.cache.save()
    return out
