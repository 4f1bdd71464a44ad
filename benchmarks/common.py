"""What every benchmark script shares: where results go, and how to call mfm."""

from __future__ import annotations

import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from pipeline.lockfile import _cpu_model as cpu_model  # noqa: E402 - the lock's own reading


def write_result(name: str, doc: dict) -> None:
    """Print ``doc`` as JSON and keep it in benchmarks/results/<name>.json (with the CPU)."""
    doc = {"cpu": cpu_model(), **doc}
    text = json.dumps(doc, indent=1, sort_keys=True) + "\n"
    path = REPO / "benchmarks" / "results" / f"{name}.json"
    path.parent.mkdir(exist_ok=True)
    path.write_text(text)
    print(text, end="")


def mfm_command() -> list[str]:
    """The installed console script (as a user runs it), else ``python -m pipeline``."""
    script = Path(sys.executable).with_name("mfm")
    return [str(script)] if script.exists() else [sys.executable, "-m", "pipeline"]
