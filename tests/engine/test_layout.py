"""The house's layering, checked on the source: the libraries a lab runs on its robot or its own
recordings import neither the simulator (the ``sim`` folders, PyBullet) nor the engine."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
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


# -- the engine's layers, and function length ----------------------------------------------------

#: pipeline/'s layers, top to bottom: a module imports only from its own layer or below (imports
#: under ``if TYPE_CHECKING:`` are for types and do not count); nothing below imports runner.
PIPELINE_LAYERS = [
    {"cli", "__main__", "__init__"},
    {"verify", "sweep", "diff"},
    {"runner"},
    {"scheduler", "store"},
    {"child", "context", "runcache"},
    {"states", "hashing", "params", "registry", "dag", "lockfile", "workspace", "process",
     "jobserver", "plan",
     "errors"},
]


def _pipeline_imports(path: Path) -> set[str]:
    """The pipeline modules a module imports at run time (relative imports, at any depth)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip |= {id(n) for n in ast.walk(node)}
    out = set()
    for node in ast.walk(tree):
        if id(node) in skip or not isinstance(node, ast.ImportFrom) or node.level != 1:
            continue
        if node.module:
            out.add(node.module.split(".")[0])
        else:
            out |= {a.name for a in node.names}
    return out


def test_pipeline_layers_hold_and_there_is_no_import_circle():
    layer_of = {m: k for k, layer in enumerate(PIPELINE_LAYERS) for m in layer}
    mods = {p.stem: p for p in (ROOT / "pipeline").glob("*.py")}
    assert set(mods) == set(layer_of), f"modules without a layer: {set(mods) ^ set(layer_of)}"
    graph = {m: _pipeline_imports(p) & set(mods) for m, p in mods.items()}
    for m, deps in graph.items():
        for d in deps:
            assert layer_of[d] >= layer_of[m], f"pipeline/{m}.py (layer {layer_of[m]}) " \
                f"imports {d} (layer {layer_of[d]}), a layer above it"
    seen: dict[str, int] = {}

    def visit(m: str, stack: list[str]) -> None:
        if seen.get(m) == 1:
            raise AssertionError(f"import circle: {' -> '.join(stack + [m])}")
        if seen.get(m) == 2:
            return
        seen[m] = 1
        for d in sorted(graph[m] - {m}):
            visit(d, stack + [m])
        seen[m] = 2

    for m in sorted(graph):
        visit(m, [])


def test_no_call_into_another_modules_private_engine_methods():
    """The scheduler and the commands use the engine's public methods (``eng._x(`` across
    modules was how state leaked before)."""
    import re

    for p in (ROOT / "pipeline").glob("*.py"):
        if p.name == "runner.py":
            continue
        hits = re.findall(r"\b(?:eng|engine|sub)\._[a-z]\w*\(", p.read_text())
        assert not hits, f"{p.name}: {hits}"


def test_no_function_over_80_lines_outside_the_declared_list():
    import tomllib

    declared = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["mfm"][
        "long-functions"])
    found = set()
    for p in sorted((ROOT / "pipeline").rglob("*.py")) + sorted((ROOT / "stages").rglob("*.py")):
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and \
                    node.end_lineno - node.lineno + 1 > 80:
                found.add(f"{p.relative_to(ROOT).as_posix()}:{node.name}")
    assert found <= declared, f"over 80 lines and not declared: {sorted(found - declared)}"
    assert declared <= found, f"declared but no longer long: {sorted(declared - found)}"
