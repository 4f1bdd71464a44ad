"""What both testbeds' recording stages write into a raw log's metadata: the simulation clock
(times passed explicitly, never the wall clock) and the versions of the tools that made it."""

from __future__ import annotations

from datetime import datetime


def start_ns(start_iso: str, offset_s: int = 0) -> int:
    """An ISO 8601 time (``...Z`` for UTC) plus ``offset_s`` seconds, in whole seconds as ns."""
    start = datetime.fromisoformat(start_iso.replace("Z", "+00:00"))
    return (int(start.timestamp()) + int(offset_s)) * 1_000_000_000


def package_version(dist: str) -> str:
    """An installed distribution's version from its metadata, "unknown" when it is not there."""
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "unknown"
