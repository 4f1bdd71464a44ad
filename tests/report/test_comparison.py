"""Recorded comparison runs (stages/report/comparison.py): recorded from a workspace's lock,
checked when read, shown beside the report's own run and the published numbers."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from stages.report.comparison import (
    STAGES,
    ComparisonError,
    comparisons,
    load,
    record,
)
from stages.report.model import Report

METRICS = {
    "tactile.evaluate@ch3": {"median_error_deg": 2.0, "linear_median_error_deg": 2.5,
                             "table_3_1_average": {"u5": 0.14, "u10": 0.012, "u15": 0.001},
                             "linear_table_3_1_average": {"u5": 0.19},
                             "table_3_2_average": {"c80": 3.3, "c90": 4.3, "c95": 5.1,
                                                   "c99": 6.7, "coverage90": 0.87}},
    "tactile.hmm@ch2": {"error_rate_500ms": 0.099, "sector_error_rate_max": 0.161},
    "tactile.trials@ch3": {"trials": 2592},
}
PUB = {"ch2": {"sector8_error_500ms": 0.23}, "ch3_counts": {"trials_recorded": 2592},
       "table_3_1": {"average": [0.258, 0.043, 0.010]}, "ch3": {"median_error_deg": 3.0},
       "table_3_2": {"average": [6.8, 7.9, 8.9, 10.8]}}


def _workspace(tmp_path: Path, overrides: dict, stages=STAGES) -> Path:
    ws = tmp_path / "run"
    (ws / "artifacts").mkdir(parents=True)
    lock = {"profile": "paper", "overrides": overrides,
            "stages": {s: {"metrics": METRICS[s], "env": {"cpu": "AMD EPYC"},
                           "ran_at": "2026-12-24T09:00:30+0000"} for s in stages}}
    (ws / "artifacts" / "mfm.lock").write_text(json.dumps(lock))
    return ws


def test_a_recorded_run_keeps_its_params_and_metrics_but_no_machine_path(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ws = _workspace(tmp_path, {"tactile.sensor.drift_counts": 209.0,
                               "tactile.force_benchmark.checkpoint": "/work/shared/icra19"})
    out = record(ws, "drift", "Drift on", "a note")
    doc = load(tmp_path / out)
    assert doc["overrides"] == {"tactile.sensor.drift_counts": 209.0}
    assert "/work" not in (tmp_path / out).read_text()
    assert doc["date"] == "2026-12-24" and doc["cpu"] == "AMD EPYC"
    assert doc["metrics"] == METRICS
    assert doc["command"].endswith("--profile paper --set tactile.sensor.drift_counts=209.0")


def test_recording_a_workspace_without_the_stages_names_them(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    ws = _workspace(tmp_path, {}, stages=["tactile.trials@ch3"])
    with pytest.raises(ComparisonError, match="no record of tactile.evaluate@ch3, "
                                              "tactile.hmm@ch2"):
        record(ws, "x", "X", None)
    assert not (tmp_path / "comparisons" / "x.json").exists()


@pytest.mark.parametrize("text, match", [
    ("{not json", "not a readable JSON comparison record"),
    ("[1, 2]", "expected a JSON object"),
    (json.dumps({"title": "t"}), "key 'profile' is None: expected a str"),
    (json.dumps({"title": "t", "profile": "smoke", "overrides": {}, "cpu": "c", "date": "d",
                 "command": "c", "metrics": {}}), "a 'smoke' run; a comparison is a paper run"),
    (json.dumps({"title": "t", "profile": "paper", "overrides": {}, "cpu": "c", "date": "d",
                 "command": "c", "metrics": {"tactile.hmm@ch2": 3}}),
     "metrics of tactile.hmm@ch2 is 3: expected an object"),
])
def test_a_file_that_is_no_comparison_record_is_named(tmp_path, text, match):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(ComparisonError, match=match) as e:
        load(p)
    assert str(p) in str(e.value)


def test_the_table_puts_the_recorded_run_beside_this_one_and_the_dissertation(tmp_path,
                                                                             monkeypatch):
    monkeypatch.chdir(tmp_path)
    record(_workspace(tmp_path, {"tactile.sensor.drift_counts": 209.0}), "drift", "Drift on",
           None)
    ours = json.loads(json.dumps(METRICS))
    ours["tactile.evaluate@ch3"]["median_error_deg"] = 2.2
    ours["tactile.hmm@ch2"]["error_rate_500ms"] = 0.1
    rep = Report()
    ctx = SimpleNamespace(deps={"comparisons": tmp_path / "comparisons"}, root=tmp_path)
    comparisons(ctx, rep, PUB, ours)
    (title, body), = rep.sections
    table = body[0][1]
    rows = {r[0]: r[1:] for r in table.rows}
    assert rows["CNN median angular error"] == ["2.20 deg", "2.00 deg", "3.00 deg"]
    assert rows["HMM error rate at 500 ms (Chapter 2)"] == ["10.0%", "9.9%", "-"]
    assert rows["Table 3.2 average MVE uncertainty at 99 %"] == ["6.70 deg", "6.70 deg",
                                                                  "10.80 deg"]
    assert rows["ch3 trials kept"] == ["2,592", "2,592", "2,592"]
    assert rows["linear baseline's gap to the CNN's median"] == ["0.30 deg", "0.50 deg", "-"]
    assert "tactile.sensor.drift_counts = 209.0" in table.caption
    nums = rep.numbers["comparisons"]["drift"]
    assert nums["CNN median angular error"] == {"ours": 2.2, "recorded": 2.0, "published": 3.0}


def test_no_comparisons_folder_means_no_section(tmp_path):
    rep = Report()
    comparisons(SimpleNamespace(deps={}, root=tmp_path), rep, PUB, METRICS)
    assert rep.sections == []
