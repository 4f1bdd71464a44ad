"""Real press recordings with the warts real lab data have (issue 30): no PDC, no rest before the
first contact, one long contact, dropout rows and spikes, a stated rate instead of stamps, a
wrong no-contact file, an unpressed finger, a missing sign, a numeric header. The recordings are
made here (tests/ingest_fixtures.py: ``warty_presses``) from a known rotation, sign and network
force; the references are that truth and the library's own ideal (the same evaluation on the
true tare). Most tests use a fixed linear map for the network, so they run on a bare clone; the
end-to-end test through ``mfm run tactile.presses`` uses the ICRA 2019 checkpoint."""

from __future__ import annotations

import json
from pathlib import Path

import ingest_fixtures as fx
import numpy as np
import pytest
from conftest import CHECKPOINT, FEW_SIM_PRESSES, project_workspace

from stages.ingest.cli import ingest
from stages.ingest.mapping import IngestError
from stages.tactile.presses import evaluate, evaluate_finger, read_presses, split_halves

CKPT = CHECKPOINT
NET = fx.linear_net()
STAGE = dict(min_force_n=0.3, pdc_gate=10.0, min_contacts=4, sign_margin_deg=5.0)


@pytest.fixture(scope="module")
def warty():
    return fx.warty_presses(NET)


def run_ingest(tmp: Path, src: Path, mapping: str, **kw) -> tuple[dict, Path]:
    tmp.mkdir(parents=True, exist_ok=True)
    (tmp / "map.toml").write_text(mapping)
    msgs: list[str] = []
    (res,) = ingest([src], tmp / "map.toml", tmp / "ws" / "data_raw", tmp / "ws" / "tmp",
                    say=msgs.append, **kw)
    res["said"] = msgs
    return res, tmp / "ws" / "data_raw" / "tactile" / "presses" / f"{Path(res['output']).name}"


def ideal(p: fx.WartyPresses, sign_stated: float) -> float:
    """The library's median on the true tare: the network's force on the frames tared by the
    true baseline against the reference as the stated sign writes it, split in time."""
    ref = sign_stated * p.force
    return evaluate(p.net_force, ref, np.zeros(len(ref), np.int64))["median_deg"]


def mapping(sign: str = "reaction", name: str = "ff", **edits: str) -> str:
    m = fx.WARTY_MAPPING.format(name=name, sign=sign)
    for old, new in edits.items():
        assert old in m, old
        m = m.replace(old, new)
    return m


def test_a_recording_with_every_wart_is_recovered(warty, tmp_path):
    """No PDC, never at rest (one long contact), a stated rate, dropouts in the no-contact file
    and in the recording (dropped, counted), one spike (flagged): the rotation comes back to
    1e-2 and the median within 1 deg of the ideal, and the result says how."""
    src = fx.write_warty(warty, tmp_path / "src", no_contact_spike=300)
    res, out = run_ingest(tmp_path, src, mapping())
    assert res["contacts"] == 1 and res["tared"] == 0
    said = "\n".join(res["said"])
    assert "src/electrodes.txt: 1 isolated spike row (row 701: electrode 7" in said
    assert "src/no_contact.txt: 1 isolated spike row (row 301: electrode 12" in said
    assert "never comes back to the sensor zero" in said
    log = read_presses(out)
    assert log.absent == {"pdc", "tdc", "tac", "pac"}
    cleaning = {c["stream"]: c for c in json.loads(
        read_meta(out)["ingest"]["cleaning"])}
    assert cleaning["src/no_contact.txt"]["dropout_rows_dropped"] == 63
    assert cleaning["src/electrodes.txt"]["dropout_rows_dropped"] == 5
    assert cleaning["src/electrodes.txt"]["spike_rows_flagged"] == 1
    assert cleaning["src/no_contact.txt"]["spike_rows_flagged"] == 1
    r = evaluate_finger(log, "ff", NET, **STAGE)
    assert r["gate"] == "reference |F|_1 >= 0.3 N (the recording has no PDC)"
    assert [t["tare"] for t in r["tares"]] == ["no-contact recording + sensor zero"]
    assert r["split"].startswith("in time")
    assert r["sign_used"] == "reaction" and r["used"] == "as_recorded"
    np.testing.assert_allclose(r["conventions"]["as_recorded"]["rotation"], warty.rotation,
                               atol=1e-2)
    assert abs(r["median_deg"] - ideal(warty, -1.0)) < 1.0
    assert r["median_deg"] < r["baseline_mean_direction_median_deg"]
    assert r["frames"] == len(warty.force) - 5      # the dropout rows are gone, nothing else


def read_meta(path: Path) -> dict:
    from stages.logs.reader import scan_mcap

    return scan_mcap(path).metadata


def test_contacts_do_not_depend_on_the_stated_rate(warty, tmp_path):
    """The contact level is the sensor's zero, not the first seconds: one contact whatever the
    rate (the old rest window gave 9, 3 and 1 contacts at 50, 100 and 200 Hz)."""
    src = fx.write_warty(warty, tmp_path / "src")
    for rate in ("50.0", "200.0"):
        res, _ = run_ingest(tmp_path / rate, src, mapping(**{"rate_hz = 100.0":
                                                             f"rate_hz = {rate}"}))
        assert res["contacts"] == 1


def test_a_dropout_is_named_as_one_with_its_path(warty, tmp_path):
    src = fx.write_warty(warty, tmp_path / "src", recording_dropout=None)
    with pytest.raises(IngestError) as e:
        run_ingest(tmp_path, src, mapping(**{'dropouts = "drop"\n': ""}))
    msg = str(e.value)
    assert "src/no_contact.txt, row 101: a dropout" in msg and "63 rows like it: rows 101-163" \
        in msg
    assert 'dropouts = "drop"' in msg and "saturated" not in msg
    assert not (tmp_path / "ws" / "data_raw").exists()
    # a clean no-contact file: the recording's own dropout is named in its file
    src2 = fx.write_warty(warty, tmp_path / "src2", dropout_rows=None)
    with pytest.raises(IngestError, match=r"src2/electrodes.txt, row 401: a dropout: 19 of 19 "
                                          r"electrodes read 0 \(5 rows like it"):
        run_ingest(tmp_path, src2, mapping(**{'dropouts = "drop"\n': ""}))


def test_spikes_can_be_dropped(warty, tmp_path):
    src = fx.write_warty(warty, tmp_path / "src")
    res, out = run_ingest(tmp_path, src, mapping(**{'dropouts = "drop"\n':
                                                    'dropouts = "drop"\nspikes = "drop"\n'}))
    assert not any("spike" in s for s in res["said"])
    cleaning = {c["stream"]: c for c in json.loads(read_meta(out)["ingest"]["cleaning"])}
    assert cleaning["src/electrodes.txt"]["spike_rows_dropped"] == 1
    assert cleaning["src/electrodes.txt"]["spike_rows_flagged"] == 0


def test_the_spike_detector_leaves_a_press_alone():
    from stages.ingest.write import spikes

    x = np.full((50, 19), 2500.0)
    x[20:, 3] -= 900.0          # a press's onset: a step that stays
    x[35, 5] += 1200.0          # a one-sample spike
    assert np.nonzero(spikes(x, 500.0))[0].tolist() == [35]


def test_sign_is_required(warty, tmp_path):
    src = fx.write_warty(warty, tmp_path / "src")
    with pytest.raises(IngestError, match=r"\[wrench\]: missing key 'sign'.*never guesses"):
        run_ingest(tmp_path, src, mapping(**{'sign = "reaction"\n': ""}))


def test_a_numeric_header_row_suggests_header_false(warty, tmp_path):
    src = fx.write_warty(warty, tmp_path / "src")
    with pytest.raises(IngestError, match=r"electrodes.txt: row 1 holds numbers \(\d+, .*not "
                                          r"column names.*header = false"):
        run_ingest(tmp_path, src, mapping(**{"header = false\n": ""}))


def test_a_wrong_stated_sign_is_said_and_the_better_fit_used(warty, tmp_path):
    src = fx.write_warty(warty, tmp_path / "src")
    _, out = run_ingest(tmp_path, src, mapping(sign="applied"))
    r = evaluate_finger(read_presses(out), "ff", NET, **STAGE)
    assert r["used"] == "flipped" and r["sign_used"] == "reaction"
    assert any("states wrench.sign = 'applied', but the reverse (reaction)" in n
               for n in r["notes"])
    assert r["sign_margin_deg"] > 5.0
    assert abs(r["median_deg"] - ideal(warty, -1.0)) < 1.0


def test_sign_conventions_too_close_keep_the_stated_one():
    rng = np.random.default_rng(0)
    ref = rng.normal(size=(200, 3))
    force = rng.normal(size=(200, 3))       # no relation: both conventions fit alike
    r = evaluate(force, ref, np.zeros(200, np.int64), sign_margin_deg=30.0,
                 sign_stated="applied")
    assert r["used"] == "as_recorded" and r["sign_used"] == "applied"
    assert any("the stated sign (applied) is used" in n for n in r["notes"])


def test_another_fingers_no_contact_file_is_named(warty, tmp_path):
    rng = np.random.default_rng(9)       # another sensor's baselines (docs/sources.md, BioTac 3)
    other = rng.uniform(2200, 3200, 19).round() + fx.ar1_noise(rng, warty.no_contact.shape)
    src = fx.write_warty(warty, tmp_path / "src", no_contact=np.rint(other), dropout_rows=None)
    res, out = run_ingest(tmp_path, src, mapping())
    assert any("src/no_contact.txt: its electrodes and src/electrodes.txt's lowest-force "
               "frames differ by" in s and "is it ff's no-contact recording?" in s
               for s in res["said"])
    r = evaluate_finger(read_presses(out), "ff", NET, **STAGE)
    assert any("is it this finger's no-contact recording?" in w for w in r["warnings"])
    # the same finger's file after a common drift of 300 counts is no mix-up
    src2 = fx.write_warty(warty, tmp_path / "src2", no_contact=warty.no_contact + 300.0,
                          dropout_rows=None)
    res2, _ = run_ingest(tmp_path / "b", src2, mapping())
    assert not any("no-contact recording?" in s for s in res2["said"])


def test_an_unpressed_finger_is_not_evaluated(warty, tmp_path):
    rng = np.random.default_rng(4)
    idle = np.rint(warty.baseline + fx.ar1_noise(rng, warty.electrodes.shape))
    src = fx.write_warty(warty, tmp_path / "src", electrodes=idle, recording_dropout=None,
                         spike_row=None)
    res, out = run_ingest(tmp_path, src, mapping())
    assert any("ff's electrodes do not respond to the force" in s for s in res["said"])
    r = evaluate_finger(read_presses(out), "ff", NET, **STAGE)
    assert r["note"].startswith("not evaluated: its electrodes do not respond to the force")
    assert "median_deg" not in r


def two_fingers_without_pdc(p: fx.Presses) -> str:
    m = fx.table_mapping(p.fingers)
    m = "\n".join(ln for ln in m.splitlines() if not ln.startswith("pdc = "))
    return m.replace('from = "pdc"', 'from = "force"').replace("threshold = 30.0",
                                                               "threshold = 0.3")


def test_two_fingers_without_pdc_get_their_contacts(tmp_path):
    """Without PDC each contact's finger comes from the electrodes (it used to be "" and both
    fingers got 0 frames); a contact no finger responds to is refused by name."""
    # 16 contacts: a linear map gives one direction per contact, and the rotation and its sign
    # need more than two directions on the fitting half
    p = fx.presses(["ff", "th"], 16, seed=1, checkpoint=None, estimate=NET)
    fx.table_presses(p, tmp_path / "tables")
    res, out = run_ingest(tmp_path, tmp_path / "tables", two_fingers_without_pdc(p))
    log = read_presses(out)
    assert [c["finger"] for c in log.contacts] == [f for *_, f in p.contacts]
    for f in p.fingers:
        r = evaluate_finger(log, f, NET, **STAGE)
        assert r["median_deg"] < 1.0 and r["frames"] > 0
        assert r["gate"].endswith("(the recording has no PDC)")
        assert {t["tare"] for t in r["tares"]} == {"no-contact window"}
    a, b, f = p.contacts[2]
    p.electrodes[f][a:b + 1] = p.rest[f]          # nobody's electrodes move in contact 2
    fx.table_presses(p, tmp_path / "flat")
    with pytest.raises(IngestError, match=r"contact 2 \(.*\): no finger's electrodes respond "
                                          r"to it .*belongs to no \[\[biotac\]\]"):
        run_ingest(tmp_path / "x", tmp_path / "flat", two_fingers_without_pdc(p))


def test_a_stated_rest_far_from_zero_is_said(tmp_path):
    p = fx.presses(["ff"], 10, seed=3, checkpoint=None, estimate=NET)
    fx.table_presses(p, tmp_path / "t")
    m = two_fingers_without_pdc(p)
    res, out = run_ingest(tmp_path, tmp_path / "t", m)
    assert any("the stated rest (trials.rest_s = 0.3) reads |F| = 1.21 N" in s
               for s in res["said"])
    r = evaluate_finger(read_presses(out), "ff", NET, **STAGE)
    assert {t["tare"] for t in r["tares"]} == {"no-contact window"}   # the bias is tared
    assert r["median_deg"] < 1.0


def test_a_no_contact_window_in_contact_is_not_used(tmp_path):
    """A window the ingest marked, but the force there is far from the rest: the contact is
    tared from the no-contact recording instead, and the result says why."""
    p = fx.presses(["ff"], 10, seed=3, checkpoint=None, estimate=NET)
    fx.table_presses(p, tmp_path / "t")
    res, out = run_ingest(tmp_path, tmp_path / "t", two_fingers_without_pdc(p))
    log = read_presses(out)
    c = log.contacts[3]
    i = np.searchsorted(log.wrench_t, c["tare"])
    log.wrench[i[0]:i[1], 2] += 2.0               # a hand resting on the sensor there
    r = evaluate_finger(log, "ff", NET, **STAGE)
    assert r["tares"][3]["tare"] == "no-contact recording + stated rest (the first 0.3 s)"
    assert any(n.startswith("contact 3: its no-contact window reads 2.00 N (L1)") for n in
               r["notes"])


def test_split_by_contact_or_in_time():
    fit, how = split_halves(np.repeat([0, 1, 2, 3], 5), 4)
    assert fit.tolist() == [True] * 5 + [False] * 5 + [True] * 5 + [False] * 5
    assert how.startswith("by contact")
    fit, how = split_halves(np.repeat([0, 1, 2], 4), 4)
    assert fit.tolist() == [True] * 6 + [False] * 6 and how.startswith("in time")


def test_dry_run_after_an_ingest_reports_instead_of_refusing(warty, tmp_path):
    src = fx.write_warty(warty, tmp_path / "src")
    ws = project_workspace(tmp_path / "ws2")
    (tmp_path / "m.toml").write_text(mapping())
    ws.mfm("ingest", str(src), "--map", str(tmp_path / "m.toml"))
    r = ws.mfm("ingest", str(src), "--map", str(tmp_path / "m.toml"), "--dry-run")
    assert "1 contact (0 with a no-contact window)" in r.stdout
    assert "exists already: without --dry-run this output would be refused" in r.stdout
    r = ws.mfm("ingest", str(src), "--map", str(tmp_path / "m.toml"), check=False)
    assert r.returncode == 2 and "exists already" in r.stderr


def test_the_warty_recording_through_the_press_stage(checkpoint, tmp_path):
    """The whole path a user takes (docs/ingest.md), with the ICRA 2019 network itself."""
    net = fx.checkpoint_net(CKPT)
    p = fx.warty_presses(net, seed=6)
    src = fx.write_warty(p, tmp_path / "finger1")
    ws = project_workspace(tmp_path / "ws")
    (tmp_path / "m.toml").write_text(mapping(name="finger1"))
    ws.mfm("ingest", str(src), "--map", str(tmp_path / "m.toml"))
    ws.mfm("run", "tactile.presses", "--set",
           f'tactile.force_benchmark.checkpoint="{CKPT}"', *FEW_SIM_PRESSES, timeout=600)
    res = json.loads(ws.out("tactile.presses", "results.json").read_text())
    (rec,) = res["recordings"]
    assert rec["absent_fields"] == "pac, pdc, tac, tdc" and rec["force_level"] == "sensor zero"
    r = rec["fingers"]["finger1"]
    np.testing.assert_allclose(r["conventions"][r["used"]]["rotation"], p.rotation, atol=1e-2)
    assert abs(r["median_deg"] - ideal(p, -1.0)) < 1.0
    assert r["median_deg"] < r["baseline_mean_direction_median_deg"]
    assert r["gate"].endswith("(the recording has no PDC)") and r["split"].startswith("in time")
    assert r["sign_used"] == "reaction"
    assert [t["tare"] for t in r["tares"]] == ["no-contact recording + sensor zero"]
    show = ws.mfm("show", "tactile.presses", "--set",
                  f'tactile.force_benchmark.checkpoint="{CKPT}"').stdout
    line = next(ln for ln in show.splitlines() if "finger1.mcap finger1 =" in ln)
    for word in ('"median_deg"', '"baseline_median_deg"', '"sign_used": "reaction"',
                 '"split": "in time', '"gate": "reference', "no-contact recording + sensor zero"):
        assert word in line


def test_sessions_without_pdc_through_chapters_2_and_3(tiny_ch3, lab_bags, tmp_path):
    """A lab's perturbation sessions without PDC, TDC, TAC and PAC: the trials table says so,
    Chapter 3's images are built (they need only the electrodes), and Chapter 2's observations
    (eq. 2.1: electrodes and PDC) are refused by name before any training."""
    from conftest import TINY_CH3

    from stages.tactile.steps.io import read_table

    no_fields = "\n".join(ln for ln in fx.ROS1_MAPPING.splitlines()
                          if not ln.startswith(("pdc", "tdc", "tac", "pac")))
    ws = project_workspace(tmp_path / "ws")
    (tmp_path / "m.toml").write_text(no_fields)
    ws.mfm("ingest", str(lab_bags / "lab-1.bag"), str(lab_bags / "lab-2.bag"), "--map",
           str(tmp_path / "m.toml"))
    r = ws.mfm("run", "tactile.images@ch3", "--profile", "paper", *TINY_CH3, "--set",
               "tactile.undersample.n_bins=1", "--set", "tactile.undersample.n_folds=2",
               timeout=600)
    rows = read_table(ws.out("tactile.trials@ch3", "trials.parquet"))
    assert set(rows["absent_fields"]) == {"pac, pdc, tac, tdc"}
    assert "the recording has no pac, pdc, tac, tdc" in (
        ws.root / "artifacts/logs/tactile.trials@ch3.log").read_text()
    assert r.returncode == 0
    # the same sessions as Chapter 2's: refused at the observations, nothing trained
    (tmp_path / "m2.toml").write_text(no_fields.replace('protocol = "ch3"', 'protocol = "ch2"')
                                      .replace("contact_angle_deg = 30.0",
                                               "contact_angle_deg = 50.0"))
    ws.mfm("ingest", str(lab_bags / "lab-1.bag"), str(lab_bags / "lab-2.bag"), "--map",
           str(tmp_path / "m2.toml"))
    ch2 = [a.replace("ch3", "ch2") for a in TINY_CH3] + [
        "--set", "tactile.protocol.ch2.grip_levels=[\"range\"]"]
    r = ws.mfm("run", "tactile.hmm@ch2", "--profile", "paper", *ch2, check=False, timeout=600)
    assert r.returncode == 1
    assert ("tactile.hmm_features@ch2: session-01.mcap, session-02.mcap: the recording has no "
            "PDC") in r.stderr + r.stdout
    assert not (ws.root / "artifacts" / "tactile.hmm@ch2").exists()


def test_header_auto_reads_each_table_by_its_first_row(warty, tmp_path):
    """Exports mix files with and without a header row: header = "auto" decides per file."""
    src = fx.write_warty(warty, tmp_path / "src")
    force = src / "force.txt"
    force.write_text("Fx Fy Fz\n" + force.read_text())
    res, out = run_ingest(tmp_path, src, mapping(**{"header = false": 'header = "auto"',
                                                    "force = [1, 2, 3]":
                                                    'force = ["Fx", "Fy", "Fz"]'}))
    log = read_presses(out)
    np.testing.assert_allclose(log.wrench[:, :3], -warty.force, atol=1e-6)   # reaction
    assert res["frames"] == len(warty.force) - 5
