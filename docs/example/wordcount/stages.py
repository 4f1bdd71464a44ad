"""A two-stage example workspace (docs/engine.md, "Adding a stage"): count the words of a text
file, then keep the most frequent ones. tests/engine/test_docs_example.py runs it as written."""

from pipeline import stage


@stage("words.count", params=["words.lowercase"], deps=["param:words.text"],
       outputs=["counts.json"])
def count(ctx):
    """Count every word of the text file named by words.text."""
    import collections
    import json

    text = ctx.deps[ctx.params["words.text"]].read_text()
    if ctx.params["words.lowercase"]:
        text = text.lower()
    counts = collections.Counter(text.split())
    (ctx.out / "counts.json").write_text(json.dumps(counts, sort_keys=True) + "\n")
    ctx.metrics({"words": sum(counts.values()), "distinct": len(counts)})


@stage("words.top", foreach=["3", "10"], inputs=["words.count"], outputs=["top.txt"])
def top(ctx):
    """The ``item`` most frequent words (one variant per item: words.top@3, words.top@10)."""
    import json

    counts = json.loads(ctx.input("words.count", "counts.json").read_text())
    best = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))[: int(ctx.item)]
    (ctx.out / "top.txt").write_text("".join(f"{w} {n}\n" for w, n in best))
    ctx.log.info("top %s: %s", ctx.item, ", ".join(w for w, _ in best))
