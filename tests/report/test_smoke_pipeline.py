"""The whole pipeline in the smoke profile, end to end, then `mfm verify` on it, and the report
it produces checked as a reader would: every cell filled, every figure there and decodable, the
HTML self-contained and loading in headless Chromium without console errors."""

import base64
import json
import re
import shutil
import subprocess

import pytest
from conftest import CHECKPOINT, copy_workspace

PNG = b"\x89PNG\r\n\x1a\n"


def _files_naming(root, needle: str) -> list[str]:
    """Files under ``root`` whose bytes contain ``needle`` (an absolute path)."""
    hits = []
    for p in sorted(root.rglob("*")):
        if p.is_file() and not p.is_symlink() and needle.encode() in p.read_bytes():
            hits.append(str(p.relative_to(root)))
    return hits


def test_smoke_pipeline_runs_and_verifies_in_a_copy_elsewhere(smoke, tmp_path):
    """No output may depend on where the workspace lies: none names its folder, and a copy in
    another folder is up to date there and recomputes byte for byte (`mfm verify`)."""
    ws = smoke
    assert ws.mfm("status").returncode == 0
    where = str(ws.root)
    assert _files_naming(ws.root / "artifacts" / "cache", where) == []
    assert where not in json.dumps({n: e["metrics"] for n, e in ws.lock()["stages"].items()})
    moved = copy_workspace(ws, tmp_path / "elsewhere" / "ws")
    st = moved.mfm("status")
    assert f"all {len(ws.lock()['stages'])} stages up to date" in st.stdout
    r = moved.mfm("verify", "--jobs", "2", timeout=1800)
    assert "verify: all outputs identical" in r.stdout, r.stdout + r.stderr
    lock = ws.lock()
    expected = {"tactile.record@ch2", "tactile.record@ch3", "tactile.hmm@ch2",
                "tactile.evaluate@ch3", "tactile.linear@ch3", "tactile.force_benchmark@ch3",
                "dlo.record@post",
                "dlo.record@cleat", "dlo.analysis", "dlo.stability", "tactile.record_presses",
                "tactile.presses", "report"}
    assert expected <= set(lock["stages"])
    bench = lock["stages"]["tactile.force_benchmark@ch3"]["metrics"]
    assert bench["pretrained"] == ("used" if (CHECKPOINT / "model.ckpt.index").exists()
                                   else "missing")


def test_report_every_cell_has_a_value_and_every_figure_decodes(smoke):
    import matplotlib.image as mpimg

    rep = smoke.root / "artifacts" / "report"
    md = (rep / "index.md").read_text()
    assert md.startswith("# ") and "SMOKE PROFILE" in md.splitlines()[0]
    for line in md.splitlines():
        if line.startswith("|") and not line.startswith("|---"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]]
            assert all(cells[:-1]) or line.startswith("| provenance"), line
            assert "nan" not in cells and "None" not in cells, line
    figures = re.findall(r"\]\((figures/[^)]+\.png)\)", md)
    assert len(figures) >= 15
    for rel in figures:
        img = mpimg.imread(rep / rel)
        assert img.ndim == 3 and img.shape[0] > 100
    for tex in (rep / "tables").glob("*.tex"):
        t = tex.read_text()
        assert "\\toprule" in t and "\\bottomrule" in t
    html = (rep / "index.html").read_text()
    srcs = re.findall(r'src="([^"]+)"', html)
    assert len(srcs) == len(figures)
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        assert base64.b64decode(s.split(",", 1)[1]).startswith(PNG)
    import json

    numbers = json.loads((rep / "numbers.json").read_text())
    assert {"ch2", "ch3", "table_3_1", "table_3_2", "table_4_1", "stability",
            "provenance"} <= set(numbers)
    # no lab press recordings in the smoke workspace, the simulated presses always: the
    # sensor's figures beside the real fingers', and the network where the checkpoint is
    assert "presses" not in numbers and "A lab's presses" not in md
    assert "Presses against a force/torque reference" in md and "| rest noise, std (counts) |" \
        in md
    assert set(numbers["presses_sensor"]) == {"sim index", "sim middle", "sim thumb"}
    if (CHECKPOINT / "model.ckpt.index").exists():
        assert set(numbers["presses_simulated"]) == {"index", "middle", "thumb"}


def test_report_html_loads_in_headless_chromium(smoke):
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        pytest.skip("chromium is not installed (Debian's chromium package; .ci/run installs it)")
    page = smoke.root / "artifacts" / "report" / "index.html"
    r = subprocess.run([exe, "--headless", "--no-sandbox", "--disable-gpu",
                        "--enable-logging=stderr", "--v=0", "--dump-dom", page.as_uri()],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "<h1" in r.stdout and "Chapter 4" in r.stdout
    console = [ln for ln in r.stderr.splitlines() if "CONSOLE" in ln or "Uncaught" in ln]
    assert not console, console


def test_publish_copies_a_report_into_reports_and_refuses_a_smoke_one(smoke, tmp_path):
    from stages.report.publish import main as publish

    src = smoke.root / "artifacts" / "report"
    dest = tmp_path / "reports"
    dest.mkdir()
    (dest / "README.md").write_text("kept\n")
    (dest / "stale.png").write_text("old")
    assert publish(["--source", str(src), "--dest", str(dest)]) == 2      # smoke: refused
    assert (dest / "stale.png").exists()
    assert publish(["--source", str(src), "--dest", str(dest), "--allow-smoke"]) == 0
    assert (dest / "README.md").read_text() == "kept\n" and not (dest / "stale.png").exists()
    assert (dest / "index.html").read_bytes() == (src / "index.html").read_bytes()
    assert len(list((dest / "figures").glob("*.png"))) == len(list((src / "figures").glob("*.png")))
    # the stage times of the rebuild it came from, for a fresh clone's plan ([mfm] times)
    import json

    times = json.loads((dest / "stage-times.json").read_text())
    lock = smoke.lock()["stages"]
    assert times["profile"] == "smoke" and times["version"] == 1
    assert sorted(times["stages"]) == sorted(lock)
    assert all(times["stages"][n] == {k: lock[n][k] for k in ("wall_time_s", "work_s",
                                                               "map_items")} for n in lock)
    assert times["measured"]["cpu"] == lock["report"]["env"]["cpu"]


def test_cleat_run_ends_in_a_figure_eight_with_fvt_in_phases_1_and_4(smoke):
    """The simulated 4.5.2: the rope's logged centreline after phase 4 crosses the bar's face
    between passes behind the two horns (stages.dlo.analysis.cleat_passes), and FVT regulated in
    phases 1 and 4."""
    import json

    from stages.dlo.logs import read_run

    cleat = json.loads((smoke.root / "artifacts" / "dlo.analysis" / "cleat.json").read_text())
    passes = cleat["passes_after"]["phase4"]
    assert cleat["figure_eight"] and {"B", "T", "F"} <= {p[0] for p in passes}
    assert cleat["passes_after"]["phase1"][:2] == ["B+", "T-"]     # the turn round the base
    assert cleat["phase1_active_s"] > 0.5 and cleat["phase4_active_s"] > 0.5
    run = read_run(smoke.root / "data_raw" / "dlo" / "cleat" / "fvt-rope.mcap")
    assert len(run["shapes"]) > 10 and run["shapes"][0][1].shape[1] == 3
    assert json.loads(run["meta"]["figure_eight"]) is True


def test_without_the_checkpoint_outputs_still_name_no_folder(smoke, tmp_path):
    """A clone without ../shared: the benchmark runs its retrained variant only and says so,
    naming the checkpoint folder as the param gives it, never the workspace's location; the
    copy of that workspace verifies in another folder."""
    ws = copy_workspace(smoke, tmp_path / "a" / "ws")
    ws.mfm("run", "--profile", "smoke", timeout=900)   # the default, absent checkpoint
    m = ws.lock()["stages"]["tactile.force_benchmark@ch3"]["metrics"]
    assert m["pretrained"] == "missing" and "data_raw/benchmark/icra19" in m["note"]
    assert _files_naming(ws.root / "artifacts" / "cache", str(ws.root)) == []
    moved = copy_workspace(ws, tmp_path / "b" / "ws")
    r = moved.mfm("verify", "tactile.force_benchmark@ch3", "report", timeout=900)
    assert "ok    tactile.force_benchmark@ch3" in r.stdout and "ok    report" in r.stdout


def test_the_smoke_outputs_match_the_manifest_of_this_cpu_kind(smoke):
    """Byte for byte the outputs tests/smoke_manifest.json records for this CPU kind; on a kind
    it does not hold yet, which stages hold and which differ is said (and the run can be added:
    `python tests/smoke_manifest.py --write WORKSPACE`)."""
    import warnings

    import smoke_manifest as sm

    kind, diffs, must = sm.compare(smoke.lock(), (CHECKPOINT / "model.ckpt.index").exists())
    assert diffs, "tests/smoke_manifest.json holds no CPU kind"
    if must is not None:
        moved = sm.drift(smoke.lock(), must)
        assert diffs[must] == [], (
            f"on {kind} these stages' smoke outputs differ from tests/smoke_manifest.json: "
            f"{diffs[must]}; "
            + (f"the packages differ from those the manifest was made with ({'; '.join(moved)}): "
               "install constraints.txt's pins (make clean-venv test), or, moving on purpose, "
               "refresh constraints.txt and the manifest" if moved else
               "if the change is meant to change them, refresh the manifest")
            + " (python tests/smoke_manifest.py --write WORKSPACE)")
        return
    warnings.warn(f"a CPU kind tests/smoke_manifest.json does not hold yet: {kind}; against "
                  + "; ".join(f"{k}: {len(v)} stages differ ({', '.join(v) or 'none'})"
                              for k, v in diffs.items()), stacklevel=1)
