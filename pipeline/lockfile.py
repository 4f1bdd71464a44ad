"""artifacts/mfm.lock: what produced every current artifact (JSON, sorted keys, atomic writes)."""

from __future__ import annotations

import json
import os
from functools import lru_cache
from pathlib import Path
from typing import Any

LOCK_VERSION = 1
SIMD_FLAGS = (
    "sse4_1", "sse4_2", "avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512cd",
    "avx512dq", "avx512vl", "avx512_vnni", "avx512_bf16", "amx_tile", "sha_ni",
)
# The distributions whose version can change a stage's output bytes: the networks and arrays,
# Parquet files (pyarrow 27 writes other bytes than 26 for the same table), MCAP recordings and
# their compression, the simulators, the HMMs' and labels' numerics, figures, model files, bags.
# constraints.txt pins all of them for `make`; the lock records what a stage actually ran with.
OUTPUT_PACKAGES = ("torch", "numpy", "scipy", "pyarrow", "pybullet", "mcap", "mcap-ros2-support",
                   "zstandard", "matplotlib", "safetensors", "rosbags")


def read_lock(path: Path) -> dict[str, Any]:
    """The lock file's content; a damaged one is an MFMError that says what was expected."""
    from .errors import MFMError

    hint = ("move it away to start a new lock (the run-cache keeps every output, so a rerun "
            "restores instead of recomputing)")
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        return {"version": LOCK_VERSION, "stages": {}}
    except (ValueError, UnicodeDecodeError) as e:
        raise MFMError(f"{path}: not valid JSON ({e}); {hint}") from None
    except OSError as e:
        raise MFMError(f"{path}: cannot be read ({e.strerror})") from None
    if not isinstance(doc, dict):
        raise MFMError(f"{path}: expected a JSON object with a \"stages\" table, found "
                       f"{type(doc).__name__}; {hint}")
    doc.setdefault("stages", {})
    stages = doc["stages"]
    if not isinstance(stages, dict) or not all(
            isinstance(e, dict) and isinstance(e.get("outputs", {}), dict)
            for e in stages.values()):
        raise MFMError(f"{path}: \"stages\" must map stage names to entries with an "
                       f"\"outputs\" table; {hint}")
    if doc.get("version", LOCK_VERSION) != LOCK_VERSION:
        raise MFMError(f"{path}: lock version {doc.get('version')!r}, this mfm reads version "
                       f"{LOCK_VERSION}; {hint}")
    for name, entry in stages.items():
        problem = entry_problem(entry)
        if problem:
            raise MFMError(f"{path}: stage {name!r}: {problem}; {hint}")
    return doc


def _hex(v: Any, lengths: tuple[int, ...]) -> bool:
    return (isinstance(v, str) and len(v) in lengths
            and all(c in "0123456789abcdef" for c in v))


#: Every field of a lock entry: its type (None allowed where a frozen raw output has none).
_FIELDS: dict[str, tuple[type | tuple[type, ...], bool]] = {
    "params": (dict, False), "inputs": (dict, False), "deps": (dict, False),
    "code": (dict, False), "metrics": (dict, False), "outputs_declared": (list, False),
    "recording": (bool, False), "restored": (bool, False), "profile": (str, True),
    "ran_at": (str, True), "env": (dict, True), "recorded": (dict, True),
    "wall_time_s": ((int, float), True), "peak_memory_mb": ((int, float), True),
    "work_s": ((int, float), True), "map_items": (int, True),
}


def entry_problem(entry: dict[str, Any]) -> str | None:
    """What is wrong with one stage's lock entry, in full (None when nothing is): the key a
    32-digit hex string (None for raw data this pipeline did not record), every output a
    SHA-256 and a size, the outputs hash a SHA-256, every other field of its type. A lock that
    passed this is safe to plan, gc and push with."""
    if "key" not in entry:
        return "no \"key\""
    if entry["key"] is not None and not _hex(entry["key"], (32,)):
        return (f"key = {entry['key']!r}: expected 32 hex digits (or null for raw data kept as "
                f"given)")
    for rel, info in entry.get("outputs", {}).items():
        if not (isinstance(info, dict) and _hex(info.get("hash"), (64,))
                and isinstance(info.get("size"), int) and not isinstance(info.get("size"), bool)
                and info["size"] >= 0):
            return (f"output {rel!r} = {info!r}: expected {{\"hash\": 64 hex digits, "
                    f"\"size\": bytes}}")
    if "outputs_hash" in entry and not _hex(entry["outputs_hash"], (64,)):
        return f"outputs_hash = {entry['outputs_hash']!r}: expected 64 hex digits"
    for key, (typ, nullable) in _FIELDS.items():
        if key in entry and not (isinstance(entry[key], typ) or (nullable and entry[key] is None)):
            want = typ.__name__ if isinstance(typ, type) else " or ".join(t.__name__ for t in typ)
            return f"{key} = {entry[key]!r}: expected {want}{' or null' if nullable else ''}"
    return None


def write_json_atomic(path: Path, doc: Any) -> None:
    """Write beside and rename: the file is the old one or the new one, never half of either.
    A failed write (a full disk) leaves no temporary file and names ``path``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    text = json.dumps(doc, sort_keys=True, indent=1) + "\n"
    try:
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise OSError(e.errno, e.strerror, str(path)) from None


def _version(dist: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


@lru_cache(maxsize=1)
def cpu_flags() -> list[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return [fl for fl in SIMD_FLAGS if fl in have]
    except OSError:
        pass
    return []


@lru_cache(maxsize=1)
def _cpu_model() -> str:
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


@lru_cache(maxsize=8)
def _environment(threads: int, isa: str) -> tuple[tuple[str, Any], ...]:
    import platform

    return (
        ("python", platform.python_version()),
        *((dist, _version(dist)) for dist in OUTPUT_PACKAGES),
        ("platform", f"{platform.system()}-{platform.machine()}"),
        ("cpu", _cpu_model()),
        ("cpu_flags", cpu_flags()),
        ("threads", threads),
        ("isa", isa),
    )


def environment(threads: int, isa: str = "portable") -> dict[str, Any]:
    """The software and hardware facts that can change a stage's output bytes, with the
    instruction-set pin the stage ran under (process.pin_isa).

    Versions come from package metadata, so nothing heavy is imported.
    """
    return dict(_environment(threads, isa))


def cpu_kind(env: dict[str, Any] | None) -> tuple[str, tuple[str, ...]] | None:
    """What makes two machines "the same CPU kind" for byte identity: the model name and the
    vector instruction sets it has (None when a record has no environment)."""
    if not env or "cpu" not in env:
        return None
    return str(env["cpu"]), tuple(env.get("cpu_flags") or ())
