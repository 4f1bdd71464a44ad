"""``report``: every table and figure of the dissertation, ours next to the published value.

Reads the outputs of the science stages and writes (in its output folder; ``mfm publish``
copies a paper-profile report to the repository's reports/):
  index.md, index.html   the tables (ours, published, difference, a one-line reading), the
                         figures and the provenance; the HTML is self-contained (figures inline)
  figures/*.png          Figures 2.2b, the HMM curves, 3.2/3.3, 3.4, 3.5a/b, 4.6, 4.8-4.12 and
                         the simulator's own checks
  tables/*.tex           booktabs tables, ready to paste
  numbers.json           every number in the report
A cell without a value says "not run" and why. A report from the smoke profile says so in its
title. Nothing here depends on the clock: the same inputs give the same bytes.
"""

from __future__ import annotations

from pathlib import Path

from pipeline import stage
from pipeline.hashing import CODE_VERSION
from stages.report.chapter2 import chapter2
from stages.report.chapter3 import chapter3
from stages.report.chapter4 import chapter4
from stages.report.comparison import FOLDER, STAGES, comparisons
from stages.report.extras import presses, simulator_checks
from stages.report.model import BENCH, Report
from stages.report.provenance import provenance

INPUTS = ["tactile.record@ch2", "tactile.record@ch3", "tactile.trials@ch3", "tactile.labels@ch3",
          "tactile.undersample@ch3", "tactile.images@ch3", "tactile.hmm@ch2", "tactile.cnn@ch3",
          "tactile.evaluate@ch3", "tactile.force_benchmark@ch3", "dlo.record@post",
          "dlo.record@cleat", "dlo.analysis", "dlo.stability", "tactile.presses"]
PUBLISHED = Path(__file__).with_name("dissertation.toml")


@stage("report", inputs=INPUTS, params=["report"],
       deps=[CODE_VERSION, *BENCH.values(), FOLDER],
       outputs=["index.md", "index.html", "numbers.json", "figures/", "tables/"])
def report(ctx) -> None:
    """Regenerate the dissertation's tables and figures next to the published numbers."""
    from stages.report import figures

    with figures.resolution(int(ctx.params["report.figure_dpi"])):
        _build(ctx)


def _build(ctx) -> None:
    import tomllib

    from stages.report import render

    with open(PUBLISHED, "rb") as f:
        pub = tomllib.load(f)
    out = ctx.out
    (out / "figures").mkdir()
    (out / "tables").mkdir()
    rep = Report()
    smoke = ctx.profile != "paper"
    chapter2(ctx, rep, pub, out)
    chapter3(ctx, rep, pub, out)
    chapter4(ctx, rep, pub, out)
    presses(ctx, rep)
    comparisons(ctx, rep, pub, {s: _metrics(ctx, s) for s in STAGES})
    simulator_checks(ctx, rep, out)
    prov = provenance(ctx, INPUTS)
    rep.numbers["provenance"] = prov
    title = ("Model-free manipulation: regenerated results" +
             (f" - {ctx.profile.upper()} PROFILE (a small test run, not the paper's scale)"
              if smoke else ""))
    render.write_all(out, title, rep, prov)
    ctx.metrics({"tables": sum(1 for _, b in rep.sections for k, *_ in b if k == "table"),
                 "figures": len(list((out / "figures").glob("*.png"))),
                 "profile": ctx.profile})


def _metrics(ctx, stage: str) -> dict:
    import json

    p = ctx.input(stage, "metrics.json")
    return json.loads(p.read_text()) if p.is_file() else {}

