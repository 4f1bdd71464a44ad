"""Stage declarations and their expansion into concrete stages.

A stage is a plain function of a :class:`~pipeline.context.Context` plus a declaration::

    @stage("tactile.images", foreach=["ch3"], inputs=["tactile.undersample@{item}"],
           params=["tactile.images"], outputs=["images.npy", "labels.npy"])
    def images(ctx): ...

``foreach`` expands one declaration into variants ``tactile.images@ch3`` (like DVC's
``foreach``); ``{item}`` in inputs, params, deps and outputs is replaced by the variant's item.
``foreach`` may also be the name of a params key holding a list, or a count ``n`` (variants
``@1`` .. ``@n``: the folds of a cross-validation, one stage each, ``tactile.cnn_fold@3``).
A params entry ``KEY@ITEM`` (``"dlo.cleat@cleat"``) is declared by that variant only.
``inputs`` may be a dict ``{ITEM: [inputs]}`` for a ``foreach`` whose variants read different
stages: ``inputs={"cleat": ["dlo.record@post"]}`` (the cleat is tuned on the post's recording;
the post reads nothing). Its keys must be items of the ``foreach``.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .errors import MFMError


class StageDecl:
    """What a decorator call declared, before expansion."""

    __slots__ = ("name", "func", "inputs", "params", "outputs", "deps", "foreach", "recording",
                 "always_changed", "doc")

    def __init__(
        self,
        name: str,
        func: Callable[..., Any],
        inputs: tuple[str, ...] | dict[str, tuple[str, ...]] = (),
        params: tuple[str, ...] = (),
        outputs: tuple[str, ...] = (),
        deps: tuple[str, ...] = (),
        foreach: tuple[str, ...] | str | None = None,
        recording: bool = False,
        always_changed: bool = False,
        doc: str = "",
    ):
        self.name, self.func, self.inputs, self.params = name, func, inputs, params
        self.outputs, self.deps, self.foreach = outputs, deps, foreach
        self.recording, self.always_changed, self.doc = recording, always_changed, doc


class Stage:
    """One concrete stage of the graph (a variant of a declaration, or the declaration itself).

    ``outputs`` are paths relative to the stage's output folder; one ending in ``/`` is a folder
    whose whole content is the output. For a recording stage the output folder is the raw-data
    folder (data_raw/) and its outputs are raw files that are never overwritten.
    ``deps`` are files or folders under the workspace root that are not produced by any stage (a
    checkpoint, real logs); ``param:KEY`` names a params key whose value is such a path;
    ``code:version`` makes the checkout's ``git describe`` part of the key (a stage whose outputs
    state the code version, like the report, is stale after every commit, as its statement is).
    """

    __slots__ = ("name", "decl", "item", "inputs", "params", "outputs", "deps", "upstream")

    def __init__(self, name: str, decl: StageDecl, item: str | None, inputs: list[str],
                 params: list[str], outputs: list[str], deps: list[str]):
        self.name, self.decl, self.item = name, decl, item
        self.inputs, self.params, self.outputs, self.deps = inputs, params, outputs, deps
        self.upstream: list[str] = []  # resolved input stage names (set by build_graph)

    def __repr__(self) -> str:
        return f"Stage({self.name!r})"

    @property
    def func(self) -> Callable[..., Any]:
        return self.decl.func

    @property
    def module(self) -> str:
        return self.decl.func.__module__

    @property
    def recording(self) -> bool:
        return self.decl.recording

    @property
    def always_changed(self) -> bool:
        return self.decl.always_changed


_DECLS: dict[str, StageDecl] = {}


def stage(
    name: str,
    *,
    inputs: list[str] | tuple[str, ...] | dict[str, list[str] | tuple[str, ...]] = (),
    params: list[str] | tuple[str, ...] = (),
    outputs: list[str] | tuple[str, ...] = (),
    deps: list[str] | tuple[str, ...] = (),
    foreach: list[str] | tuple[str, ...] | str | None = None,
    recording: bool = False,
    always_changed: bool = False,
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Declare ``func(ctx)`` as a stage (see the module docstring)."""
    if not name or "@" in name or "/" in name or name.startswith("."):
        raise MFMError(f"stage name {name!r}: expected a dotted name without '@' or '/'")
    if not outputs:
        raise MFMError(f"stage {name}: declares no outputs (every stage writes something)")
    for out in outputs:
        if out.startswith("/") or ".." in Path(out).parts:
            raise MFMError(f"stage {name}: output {out!r} must be relative to its output folder")
    declared_inputs: tuple[str, ...] | dict[str, tuple[str, ...]]
    if isinstance(inputs, dict):
        if foreach is None:
            raise MFMError(f"stage {name}: inputs per item (a dict) need a foreach")
        if not all(isinstance(v, list | tuple) and all(isinstance(i, str) for i in v)
                   for v in inputs.values()):
            raise MFMError(f"stage {name}: inputs per item: expected {{ITEM: [stage, ...]}}, "
                           f"got {inputs!r}")
        declared_inputs = {str(k): tuple(v) for k, v in inputs.items()}
    else:
        declared_inputs = tuple(inputs)

    def register(func: Callable[..., Any]) -> Callable[..., Any]:
        old = _DECLS.get(name)
        if old is not None and (old.func.__module__, old.func.__qualname__) != (
            func.__module__,
            func.__qualname__,
        ):
            raise MFMError(
                f"stage {name} declared twice: {old.func.__module__}.{old.func.__qualname__} "
                f"and {func.__module__}.{func.__qualname__}"
            )
        _DECLS[name] = StageDecl(
            name=name,
            func=func,
            inputs=declared_inputs,
            params=tuple(params),
            outputs=tuple(outputs),
            deps=tuple(deps),
            foreach=foreach if isinstance(foreach, str) or foreach is None else tuple(foreach),
            recording=recording,
            always_changed=always_changed,
            doc=(func.__doc__ or "").strip().splitlines()[0] if func.__doc__ else "",
        )
        func.__mfm_stage__ = name  # type: ignore[attr-defined]
        return func

    return register


def load_declarations(root: Path, modules: list[str]) -> dict[str, StageDecl]:
    """Import the registry modules of the workspace at ``root`` and return what they declared.

    The workspace root goes first on ``sys.path`` so its packages shadow installed copies.
    """
    root_s = str(root)
    if root_s not in sys.path:
        sys.path.insert(0, root_s)
    for mod in modules:
        try:
            importlib.import_module(mod)  # declarations register once per process
        except ModuleNotFoundError as e:
            if e.name and mod.startswith(e.name):
                raise MFMError(
                    f"stage registry module {mod!r} not found under {root} "
                    f"(params.toml [mfm] registry)"
                ) from None
            raise
    # declarations live in one registry per process: keep those of this workspace's modules
    return {n: d for n, d in _DECLS.items() if _under(root, d.func)}


def _under(root: Path, func: Callable[..., Any]) -> bool:
    mod = sys.modules.get(func.__module__)
    f = getattr(mod, "__file__", None)
    if f is None:
        return True
    p = Path(f)
    for a, b in ((p, root), (p.resolve(), root.resolve())):
        try:
            a.relative_to(b)
            return True
        except ValueError:
            pass
    return False


def _subst(text: str, item: str | None) -> str:
    return text.replace("{item}", item) if item is not None else text


def _for_item(param: str, item: str | None) -> bool:
    """A params entry ``KEY@ITEM`` belongs to that variant only (the others do not read it,
    so changing it reruns only that one); a plain ``KEY`` to every variant."""
    _key, at, only = param.partition("@")
    return not at or only == item


def expand(decls: dict[str, StageDecl], values: dict[str, Any]) -> dict[str, Stage]:
    """Expand ``foreach`` declarations into concrete stages named ``name@item``."""
    stages: dict[str, Stage] = {}
    for decl in decls.values():
        items: list[str | None]
        if decl.foreach is None:
            items = [None]
        elif isinstance(decl.foreach, str):
            v = values.get(decl.foreach)
            if isinstance(v, int) and not isinstance(v, bool) and v >= 1:
                items = [str(k) for k in range(1, v + 1)]   # a count: items 1..n
            elif isinstance(v, list):
                items = [str(x) for x in v]
            else:
                raise MFMError(
                    f"stage {decl.name}: foreach names params key {decl.foreach!r}, "
                    f"which must hold a list or a count of at least 1 (it holds {v!r})"
                )
        else:
            items = list(decl.foreach)
        if isinstance(decl.inputs, dict):
            unknown = sorted(set(decl.inputs) - {str(i) for i in items})
            if unknown:
                raise MFMError(f"stage {decl.name}: inputs name item(s) {', '.join(unknown)} "
                               f"that its foreach does not have ({', '.join(map(str, items))})")
        for item in items:
            inputs = (decl.inputs.get(str(item), ()) if isinstance(decl.inputs, dict)
                      else decl.inputs)
            name = decl.name if item is None else f"{decl.name}@{item}"
            if name in stages:
                raise MFMError(f"stage {name} is declared twice (foreach items repeat?)")
            stages[name] = Stage(
                name=name,
                decl=decl,
                item=item,
                inputs=[_subst(i, item) for i in inputs],
                params=[_subst(p, item).partition("@")[0] for p in decl.params
                        if _for_item(p, item)],
                outputs=[_subst(o, item) for o in decl.outputs],
                deps=[_subst(d, item) for d in decl.deps],
            )
    return stages
