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
    return doc


def write_json_atomic(path: Path, doc: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(doc, f, sort_keys=True, indent=1)
        f.write("\n")
    os.replace(tmp, path)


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
def _environment(threads: int) -> tuple[tuple[str, Any], ...]:
    import platform

    return (
        ("python", platform.python_version()),
        ("torch", _version("torch")),
        ("numpy", _version("numpy")),
        ("platform", f"{platform.system()}-{platform.machine()}"),
        ("cpu", _cpu_model()),
        ("cpu_flags", cpu_flags()),
        ("threads", threads),
    )


def environment(threads: int) -> dict[str, Any]:
    """The software and hardware facts that can change a stage's output bytes.

    Versions come from package metadata, so nothing heavy is imported.
    """
    return dict(_environment(threads))
