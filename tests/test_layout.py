"""The house's layering, checked on the source: the libraries a lab runs on its robot or its own
recordings import neither the simulator (the ``sim`` folders, PyBullet) nor the engine."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARIES = ["stages/tactile", "stages/dlo", "stages/logs", "stages/robot"]
FORBIDDEN = ("pybullet", "pipeline", "stages.tactile.sim", "stages.dlo.sim")


def _library_modules() -> list[Path]:
    out = []
    for lib in LIBRARIES:
        out += [p for p in sorted((ROOT / lib).glob("*.py"))]  # not sim/ or steps/
    return out


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            names.add("." * node.level + (node.module or ""))
    return names


def test_the_library_modules_are_found():
    names = {p.relative_to(ROOT).as_posix() for p in _library_modules()}
    assert {"stages/tactile/images.py", "stages/tactile/cnn.py", "stages/dlo/controllers.py",
            "stages/logs/reader.py", "stages/robot/wam.py"} <= names
    assert not any("/sim/" in n or "/steps/" in n for n in names)


@pytest.mark.parametrize("path", _library_modules(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_a_library_module_imports_neither_the_simulator_nor_the_engine(path):
    bad = sorted(n for n in _imports(path)
                 if n.startswith(".") or any(n == f or n.startswith(f + ".") for f in FORBIDDEN))
    assert not bad, f"{path.relative_to(ROOT)} imports {bad}: a robot-side module must not"


def test_the_simulator_modules_live_in_the_sim_folders():
    """No module outside a sim folder builds a PyBullet world."""
    for lib in ("stages/tactile", "stages/dlo", "stages/ingest", "stages/report"):
        for p in (ROOT / lib).rglob("*.py"):
            if "/sim/" not in p.as_posix():
                assert "pybullet" not in {n.split(".")[0] for n in _imports(p)}, p
