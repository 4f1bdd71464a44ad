"""Stage declarations, foreach expansion, cycle and missing-input detection, target selection."""

import pytest

from pipeline.dag import build_graph, render_mermaid
from pipeline.errors import MFMError
from pipeline.registry import StageDecl, expand, stage


def f(ctx):
    pass


def decls(*specs):
    return {s[0]: StageDecl(name=s[0], func=f, inputs=tuple(s[1]), outputs=("o",),
                            foreach=s[2] if len(s) > 2 else None) for s in specs}


def graph(*specs, values=None):
    return build_graph(expand(decls(*specs), values or {}))


def test_foreach_expands_with_item_templates():
    g = graph(("trials", [], ["ch2", "ch3"]), ("images", ["trials@{item}"], ["ch3"]))
    assert g.order == ["trials@ch2", "trials@ch3", "images@ch3"]
    assert g.stages["images@ch3"].upstream == ["trials@ch3"]


def test_foreach_from_a_params_list():
    g = graph(("fold", [], "folds"), values={"folds": [0, 1, 2]})
    assert g.order == ["fold@0", "fold@1", "fold@2"]
    with pytest.raises(MFMError, match="foreach names params key 'folds', which must hold a list"):
        graph(("fold", [], "folds"), values={"folds": "3"})


def test_foreach_from_a_params_count_and_per_item_inputs():
    """A count n gives variants 1..n (one stage per cross-validation fold); a fold's
    dependent names the same fold, and a gather stage all of them."""
    g = graph(("images", []), ("cnn_fold", ["images"], "n"), ("mve_fold", ["cnn_fold@{item}"], "n"),
              ("mve", ["mve_fold"]), values={"n": 3})
    assert [n for n in g.order if n.startswith("cnn_fold")] == ["cnn_fold@1", "cnn_fold@2",
                                                              "cnn_fold@3"]
    assert g.stages["mve_fold@2"].upstream == ["cnn_fold@2"]
    assert g.stages["mve"].upstream == ["mve_fold@1", "mve_fold@2", "mve_fold@3"]
    for bad in (0, True, 2.5, None):
        with pytest.raises(MFMError, match="a list or a count of at least 1"):
            graph(("fold", [], "n"), values={"n": bad})


def test_inputs_per_item_give_each_variant_its_own():
    """A dict of inputs: one variant reads a sibling (the cleat the post), the other nothing;
    an item the foreach does not have, or a dict without a foreach, is refused by name."""
    def declare(name, **kw):
        stage(name, outputs=["o"], **kw)(f)
        from pipeline.registry import _DECLS
        return {name: _DECLS.pop(name)}

    d = declare("t.record", foreach=["post", "cleat"], inputs={"cleat": ["t.record@post"]})
    g = build_graph(expand(d, {}))
    assert g.stages["t.record@cleat"].upstream == ["t.record@post"]
    assert g.stages["t.record@post"].upstream == []
    assert g.order == ["t.record@post", "t.record@cleat"]
    d = declare("t.rec2", foreach=["post", "cleat"], inputs={"cleet": ["t.rec2@post"]})
    with pytest.raises(MFMError, match="t.rec2: inputs name item.s. cleet that its foreach "
                                       "does not have .post, cleat."):
        expand(d, {})
    with pytest.raises(MFMError, match="t.rec3: inputs per item .a dict. need a foreach"):
        declare("t.rec3", inputs={"post": ["x"]})
    with pytest.raises(MFMError, match=r"t.rec4: inputs per item: expected \{ITEM"):
        declare("t.rec4", foreach=["a"], inputs={"a": "x"})


def test_declaration_name_as_input_means_all_variants():
    g = graph(("cnn", [], ["0", "1"]), ("evaluate", ["cnn"]))
    assert g.stages["evaluate"].upstream == ["cnn@0", "cnn@1"]


def test_missing_input_names_stage_and_closest():
    with pytest.raises(MFMError, match="stage b declares input 'tactile.imgs', which is no stage;"
                                       " closest stage: tactile.images"):
        graph(("tactile.images", []), ("b", ["tactile.imgs"]))


def test_cycle_is_reported_with_its_path():
    with pytest.raises(MFMError, match=r"cycle: (a -> b -> c -> a|b -> c -> a -> b|"
                                       r"c -> a -> b -> c)"):
        graph(("a", ["c"]), ("b", ["a"]), ("c", ["b"]), ("d", []))


def test_self_input_is_an_error():
    with pytest.raises(MFMError, match="declares itself as an input"):
        graph(("a", ["a"]))


def test_topological_order_is_deterministic():
    specs = [("z", []), ("a", ["z"]), ("m", []), ("b", ["m", "a"])]
    orders = {tuple(graph(*p).order) for p in (specs, specs[::-1])}
    assert orders == {("m", "z", "a", "b")}


def test_targets_pull_in_what_they_need_and_downstream():
    g = graph(("raw", []), ("feat", ["raw"]), ("model", ["feat"]), ("report", ["model"]),
              ("other", []))
    assert g.select(["model"]) == ["raw", "feat", "model"]
    assert g.select(["feat"], downstream=True) == ["raw", "feat", "model", "report"]
    assert g.select([]) == g.order
    assert g.select(["f*"]) == ["raw", "feat"]
    with pytest.raises(MFMError, match="no stage matches target 'modle'; closest stage: model"):
        g.select(["modle"])


def test_declaration_errors():
    with pytest.raises(MFMError, match="declares no outputs"):
        stage("x")(f)
    with pytest.raises(MFMError, match="must be relative"):
        stage("x", outputs=["../escape"])(f)
    with pytest.raises(MFMError, match="expected a dotted name"):
        stage("x@y", outputs=["o"])(f)


def test_mermaid_lists_edges():
    text = render_mermaid(graph(("a", []), ("b", ["a"])))
    assert text.splitlines()[0] == "flowchart TD" and "s0 --> s1" in text
