"""docs/engine.md's example workspace (docs/example/) runs as the page says: declared, run, up
to date, stale after a params change and after its dep changed, shown by `mfm show`, and the
page shows the example's code as it is."""

from __future__ import annotations

import json
import shutil

from conftest import REPO, Workspace

EXAMPLE = REPO / "docs" / "example"


def example(tmp_path) -> Workspace:
    root = tmp_path / "ws"
    shutil.copytree(EXAMPLE, root, ignore=shutil.ignore_patterns("__pycache__"))
    ws = Workspace.__new__(Workspace)
    ws.root = root
    return ws


def test_the_page_shows_the_example_as_it_is():
    page = (REPO / "docs" / "engine.md").read_text()
    assert (EXAMPLE / "wordcount" / "stages.py").read_text() in page
    assert (EXAMPLE / "params.toml").read_text() in page


def test_the_example_workspace_runs_as_documented(tmp_path):
    ws = example(tmp_path)
    r = ws.mfm("run")
    assert "3 stages (3 ran)" in r.stdout
    top3 = ws.out("words.top@3", "top.txt").read_text().splitlines()
    assert top3 == ["the 5", "a 2", "key 2"]
    assert json.loads(ws.out("words.count", "counts.json").read_text())["stage"] == 2
    assert ws.mfm("status").stdout.strip().endswith("all 3 stages up to date")
    show = ws.mfm("show", "words.count").stdout
    assert "words.lowercase = true" in show and "words = 33" in show and "distinct = 25" in show
    ws.write("params.toml", (EXAMPLE / "params.toml").read_text().replace(
        "lowercase = true", "lowercase = false"))
    st = ws.mfm("status", check=False)
    assert st.returncode == 1
    assert "stale   words.count: params words.lowercase: True -> False" in st.stdout
    assert "stale   words.top@3: input words.count is stale" in st.stdout
    r = ws.mfm("run")
    assert "3 stages (3 ran)" in r.stdout
    assert ws.out("words.top@3", "top.txt").read_text().splitlines()[0] == "the 3"
    (ws.root / "text.txt").write_text("one two two\n")
    st = ws.mfm("status", check=False)
    assert "dep text.txt changed" in st.stdout
    ws.mfm("run")
    ws.write("params.toml", (EXAMPLE / "params.toml").read_text())
    (ws.root / "text.txt").write_text((EXAMPLE / "text.txt").read_text())
    r = ws.mfm("run")                   # back to the first inputs: restored, nothing runs
    assert "3 stages (3 restored)" in r.stdout
