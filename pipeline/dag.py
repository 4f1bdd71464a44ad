"""The stage graph: input resolution, cycle detection, topological order, target selection."""

from __future__ import annotations

from .errors import MFMError
from .registry import Stage


def _match(pattern: str, names: list[str]) -> list[str]:
    """Stages a pattern names: an exact name, a declaration (all its variants), or a glob."""
    if pattern in names:
        return [pattern]
    variants = [n for n in names if n.startswith(pattern + "@")]
    if variants:
        return variants
    if any(c in pattern for c in "*?["):
        import fnmatch

        return [n for n in names if fnmatch.fnmatchcase(n, pattern)]
    return []


def _suggest(pattern: str, names: list[str]) -> str:
    import difflib

    m = difflib.get_close_matches(pattern, names, n=1, cutoff=0.5)
    return f"; closest stage: {m[0]}" if m else ""


class Graph:
    __slots__ = ("stages", "order")

    def __init__(self, stages: dict[str, Stage], order: list[str]):
        self.stages = stages
        self.order = order  # topological, ties broken by name: deterministic

    def downstream(self, names: set[str]) -> set[str]:
        out = set(names)
        changed = True
        while changed:
            changed = False
            for n in self.order:
                if n not in out and any(u in out for u in self.stages[n].upstream):
                    out.add(n)
                    changed = True
        return out

    def upstream_closure(self, names: set[str]) -> set[str]:
        out: set[str] = set()
        todo = list(names)
        while todo:
            n = todo.pop()
            if n in out:
                continue
            out.add(n)
            todo.extend(self.stages[n].upstream)
        return out

    def select(self, targets: list[str], downstream: bool = False) -> list[str]:
        """The stages to consider for ``targets`` (all when empty), in topological order.

        A target pulls in every stage it needs; with ``downstream`` also every stage that needs
        it (and what those need).
        """
        if not targets:
            return list(self.order)
        chosen = self.match_targets(targets)
        if downstream:
            chosen = self.downstream(chosen)
        closure = self.upstream_closure(chosen)
        return [n for n in self.order if n in closure]

    def match_targets(self, targets: list[str]) -> set[str]:
        names = list(self.stages)
        chosen: set[str] = set()
        for t in targets:
            hits = _match(t, names)
            if not hits:
                raise MFMError(f"no stage matches target {t!r}{_suggest(t, names)}")
            chosen.update(hits)
        return chosen


def build_graph(stages: dict[str, Stage]) -> Graph:
    """Resolve every stage's inputs and order the stages; errors name the stage at fault."""
    names = sorted(stages)
    for name in names:
        st = stages[name]
        ups: list[str] = []
        for pattern in st.inputs:
            hits = _match(pattern, names)
            if not hits:
                raise MFMError(
                    f"stage {name} declares input {pattern!r}, which is no stage"
                    f"{_suggest(pattern, names)}"
                )
            ups.extend(h for h in hits if h not in ups)
        if name in ups:
            raise MFMError(f"stage {name} declares itself as an input")
        st.upstream = ups
    # Kahn's algorithm with a sorted ready set gives one deterministic order.
    indeg = {n: len(stages[n].upstream) for n in names}
    children: dict[str, list[str]] = {n: [] for n in names}
    for n in names:
        for u in stages[n].upstream:
            children[u].append(n)
    ready = sorted(n for n in names if indeg[n] == 0)
    order: list[str] = []
    while ready:
        n = ready.pop(0)
        order.append(n)
        for c in children[n]:
            indeg[c] -= 1
            if indeg[c] == 0:
                ready.append(c)
        ready.sort()
    if len(order) != len(names):
        raise MFMError(f"the stage graph has a cycle: {' -> '.join(_find_cycle(stages))}")
    return Graph(stages=stages, order=order)


def _find_cycle(stages: dict[str, Stage]) -> list[str]:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for u in stages[n].upstream:
            if state.get(u) == 1:
                return stack[stack.index(u) :] + [u]
            if u not in state:
                found = visit(u)
                if found:
                    return found
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(stages):
        if n not in state:
            found = visit(n)
            if found:
                return list(reversed(found))
    return []


def render_text(graph: Graph, names: list[str] | None = None) -> str:
    lines = []
    for n in names or graph.order:
        st = graph.stages[n]
        tag = " [recording]" if st.recording else ""
        ups = ", ".join(st.upstream) if st.upstream else "-"
        lines.append(f"{n}{tag}  <-  {ups}")
    return "\n".join(lines)


def render_mermaid(graph: Graph, names: list[str] | None = None) -> str:
    names = names or graph.order
    ids = {n: f"s{i}" for i, n in enumerate(names)}
    lines = ["flowchart TD"]
    for n in names:
        shape = f'{ids[n]}[("{n}")]' if graph.stages[n].recording else f'{ids[n]}["{n}"]'
        lines.append(f"    {shape}")
    for n in names:
        for u in graph.stages[n].upstream:
            if u in ids:
                lines.append(f"    {ids[u]} --> {ids[n]}")
    return "\n".join(lines)
