"""``mfm ingest``: a lab's ROS 1 bags, ROS 2 bags and tables into the raw layout, and the press
stage on them. The recordings are written here (tests/ingest_fixtures.py); the references are
independent: our own simulated session (a re-recorded bag must give back its trials byte for
byte), a known rotation and sign (the press stage must recover them), scipy's rotation fit."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import ingest_fixtures as fx
import numpy as np
import pytest
from conftest import CHECKPOINT, FEW_SIM_PRESSES, TINY_CH3, copy_workspace, project_workspace

from stages.ingest.cli import ingest
from stages.ingest.mapping import IngestError, load_mapping
from stages.tactile.steps.io import read_table

CKPT = CHECKPOINT
CKPT_SET = ("--set", f'tactile.force_benchmark.checkpoint="{CKPT}"')


def raw_files(root: Path) -> list[Path]:
    raw = root / "data_raw"
    return sorted(p for p in raw.rglob("*") if p.is_file()) if raw.exists() else []


@pytest.fixture(scope="module")
def press_data(checkpoint):
    return fx.presses(["ff", "th"], 8, seed=1, checkpoint=CKPT)


@pytest.fixture(scope="module")
def three_fingers(checkpoint):
    return fx.presses(["ff", "mf", "th"], 9, seed=2, checkpoint=CKPT)


# --- item 4: a lab's perturbation sessions go through the stages unchanged ---------------------


TRIAL_FILES = ("trials.parquet", "electrodes.npy", "pdc.npy", "wrench.npy", "time_ns.npy",
               "trial_row.npy")


def ingest_sessions(tiny_ch3, tmp_path: Path, write, mapping: str, target: str,
                    suffix: str = ""):
    """tiny_ch3's two sessions written by ``write(session, dest)`` as a lab would have them,
    ingested into a fresh workspace; ``target`` run there and in a copy of the simulated one."""
    sim = copy_workspace(tiny_ch3, tmp_path / "sim")
    ws = project_workspace(tmp_path / "lab")
    srcs = []
    for s in (1, 2):
        src = tmp_path / f"src-{s}{suffix}"
        write(tiny_ch3.root / f"data_raw/tactile/ch3/session-0{s}.mcap", src)
        srcs.append(str(src))
    (tmp_path / "map.toml").write_text(mapping)
    r = ws.mfm("ingest", *srcs, "--map", str(tmp_path / "map.toml"))
    args = ("--profile", "paper", *TINY_CH3)
    ws.mfm("run", target, *args, timeout=600)
    sim.mfm("run", target, *args, timeout=600)
    for f in TRIAL_FILES[1:]:
        assert ws.out("tactile.trials@ch3", f).read_bytes() == \
            sim.out("tactile.trials@ch3", f).read_bytes(), f
    # the trials table too, but for the fields the lab's recording lacks (written as 0)
    ours, theirs = (read_table(w.out("tactile.trials@ch3", "trials.parquet")) for w in (ws, sim))
    assert set(theirs["absent_fields"]) == {""}
    for k in theirs:
        if k != "absent_fields":
            assert np.array_equal(ours[k], theirs[k]), k
    return ws, sim, r


def test_ros1_sessions_give_back_the_same_trials(tiny_ch3, tmp_path):
    ws, sim, r = ingest_sessions(tiny_ch3, tmp_path, fx.ros1_from_session, fx.ROS1_MAPPING,
                                 "tactile.labels@ch3", suffix=".bag")
    # every field mapped: the same bytes, so the same keys downstream
    assert ws.out("tactile.trials@ch3", "trials.parquet").read_bytes() == \
        sim.out("tactile.trials@ch3", "trials.parquet").read_bytes()
    assert "session-01.mcap: " in r.stdout and "3 trials" in r.stdout
    ours, theirs = ws.lock()["stages"], sim.lock()["stages"]
    # the same trials make the same keys downstream: every later stage is the same computation
    for st in ("tactile.baseline@ch3", "tactile.labels@ch3"):
        assert ours[st]["key"] == theirs[st]["key"], st
    args = ("--profile", "paper", *TINY_CH3)
    assert "not recorded by this pipeline" in ws.mfm("status", *args, check=False).stdout


def test_ros2_sessions_give_back_the_same_trials(tiny_ch3, tmp_path):
    ingest_sessions(tiny_ch3, tmp_path, fx.ros2_from_session, fx.ROS2_SESSION_MAPPING,
                    "tactile.trials@ch3")


def test_table_sessions_give_back_the_same_trials(tiny_ch3, tmp_path):
    ingest_sessions(tiny_ch3, tmp_path, fx.tables_from_session, fx.TABLE_SESSION_MAPPING,
                    "tactile.trials@ch3")


def test_joint_states_carried_over(tiny_ch3, lab_bags, tmp_path):
    from stages.logs.reader import decode_generic, scan_mcap

    raw = tmp_path / "data_raw"
    ingest([lab_bags / "lab-1.bag"], lab_bags / "ros1.toml", raw, tmp_path / "tmp")

    def joints(path: Path):
        td = scan_mcap(path).topics["/wam/joint_states"]
        msgs = decode_generic(td.schema, scan_mcap(path).schemas[td.schema], td.payloads)
        return td.log_time, [m.name for m in msgs], np.array([m.position for m in msgs])

    t0, n0, q0 = joints(tiny_ch3.root / "data_raw/tactile/ch3/session-01.mcap")
    t1, n1, q1 = joints(raw / "tactile/ch3/session-01.mcap")
    assert np.array_equal(t0, t1) and n0 == n1 and np.array_equal(q0, q1)


def test_provenance_and_no_machine_paths(lab_bags, tmp_path):
    from stages.logs.reader import scan_mcap

    raw = tmp_path / "ws" / "data_raw"
    ingest([lab_bags / "lab-1.bag"], lab_bags / "ros1.toml", raw, tmp_path / "ws/tmp")
    scan = scan_mcap(raw / "tactile/ch3/session-01.mcap")
    prov = scan.metadata["ingest"]
    (src,) = json.loads(prov["sources"])
    assert src == {"file": "lab-1.bag", "bytes": (lab_bags / "lab-1.bag").stat().st_size,
                   "sha256": hashlib.sha256((lab_bags / "lab-1.bag").read_bytes()).hexdigest()}
    assert prov["mapping"] == fx.ROS1_MAPPING
    assert scan.metadata["session"]["source"].startswith("test lab")
    text = json.dumps(scan.metadata)
    assert str(tmp_path) not in text and str(lab_bags) not in text
    # the same sources and mapping from elsewhere give the same bytes
    raw2 = tmp_path / "elsewhere" / "data_raw"
    ingest([lab_bags / "lab-1.bag"], lab_bags / "ros1.toml", raw2, tmp_path / "elsewhere/tmp")
    assert (raw / "tactile/ch3/session-01.mcap").read_bytes() == \
        (raw2 / "tactile/ch3/session-01.mcap").read_bytes()


# --- presses: ROS 2 bags and tables through tactile.presses ------------------------------------


def check_presses(result: dict, p: fx.Presses, name: str) -> None:
    (rec,) = [r for r in result["recordings"] if r["file"] == name]
    for finger in p.fingers:
        res = rec["fingers"][finger]
        assert res["better_fit"] == ("flipped" if p.sign < 0 else "as_recorded")
        c = res["conventions"][res["better_fit"]]
        np.testing.assert_allclose(c["rotation"], p.rotation, atol=2e-3)
        assert c["median_deg"] < 0.2 and c["p90_deg"] < 0.5
        assert abs(c["magnitude_ratio_median"] - 1) < 1e-3
        assert c["baseline_mean_direction_median_deg"] > c["median_deg"]
        assert res["contacts"] == sum(f == finger for *_, f in p.contacts)
        assert {t["tare"] for t in res["tares"]} == {"no-contact window"}


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_ros2_presses_through_the_press_stage(press_data, tmp_path, storage):
    bag = tmp_path / f"presses_{storage}"
    fx.ros2_presses(press_data, bag, storage=storage)
    (tmp_path / "ros2.toml").write_text(fx.ros2_mapping(press_data.fingers))
    ws = project_workspace(tmp_path / "ws")
    r = ws.mfm("ingest", str(bag), "--map", str(tmp_path / "ros2.toml"))
    assert "8 contacts (8 with a no-contact window)" in r.stdout
    ws.mfm("run", "tactile.presses", *CKPT_SET, *FEW_SIM_PRESSES, timeout=600)
    check_presses(json.loads(ws.out("tactile.presses", "results.json").read_text()),
                  press_data, f"presses_{storage}.mcap")
    # the report's section: one row per finger and sign convention, the better one marked
    rep = report_of(ws.out("tactile.presses", "results.json"))
    ((title, body),) = rep.sections
    assert title.startswith("Presses against a force/torque reference")
    tables = {x[1].key: x[1] for x in body if x[0] == "table"}
    assert "presses_sensor" in tables                # the simulated presses are always there
    t = tables[f"presses_presses_{storage}"]
    used = "flipped (used, better fit)"    # the mapping states "applied", the data say reaction
    assert [(r[0], r[1]) for r in t.rows] == [("ff", "as recorded"), ("ff", used),
                                              ("th", "as recorded"), ("th", used)]


def report_of(results: Path):
    from stages.report.extras import presses
    from stages.report.model import Report

    class Ctx:
        def input(self, stage: str, rel: str) -> Path:
            assert (stage, rel) == ("tactile.presses", "results.json")
            return results

    rep = Report()
    presses(Ctx(), rep)
    return rep


def test_table_presses_segmented_from_pdc(three_fingers, tmp_path):
    from stages.tactile.presses import read_presses

    fx.table_presses(three_fingers, tmp_path / "tables")
    (tmp_path / "tables.toml").write_text(fx.table_mapping(three_fingers.fingers))
    raw = tmp_path / "ws" / "data_raw"
    (res,) = ingest([tmp_path / "tables"], tmp_path / "tables.toml", raw, tmp_path / "tmp")
    assert res["contacts"] == 9 and res["tared"] == 9
    log = read_presses(raw / "tactile/presses/three_fingers.mcap")
    # each contact found where it was pressed, by the finger that pressed it
    for c, (a, b, finger) in zip(log.contacts, three_fingers.contacts, strict=True):
        assert c["finger"] == finger
        assert abs(c["start"] - three_fingers.t_ns[a]) <= 30_000_000
        assert abs(c["end"] - three_fingers.t_ns[b]) <= 30_000_000
    assert sorted(log.no_contact) == ["ff", "mf", "th"]   # the baseline file, per finger
    ws = project_workspace(tmp_path / "ws2")
    (ws.root / "data_raw").symlink_to(raw)
    ws.mfm("run", "tactile.presses", *CKPT_SET, *FEW_SIM_PRESSES, timeout=600)
    check_presses(json.loads(ws.out("tactile.presses", "results.json").read_text()),
                  three_fingers, "three_fingers.mcap")


def test_ros1_shadow_hand_presses(press_data, tmp_path):
    """sr_robot_msgs/BiotacAll: five fingertips per message, two of them mapped."""
    from stages.tactile.presses import read_presses

    fx.ros1_shadow_presses(press_data, tmp_path / "shadow.bag")
    (tmp_path / "m.toml").write_text(fx.shadow_mapping(press_data.fingers))
    raw = tmp_path / "data_raw"
    (res,) = ingest([tmp_path / "shadow.bag"], tmp_path / "m.toml", raw, tmp_path / "tmp",
                    say=lambda s: None)
    assert res["contacts"] == 8
    log = read_presses(raw / "tactile/presses/shadow.mcap")
    for f in press_data.fingers:
        assert np.array_equal(log.frames[f]["electrodes"], press_data.electrodes[f])
        assert np.array_equal(log.frames[f]["time"], press_data.t_ns)
    assert [c["finger"] for c in log.contacts] == [f for *_, f in press_data.contacts]
    ws = project_workspace(tmp_path / "ws")
    (ws.root / "data_raw").symlink_to(raw)
    ws.mfm("run", "tactile.presses", *CKPT_SET, *FEW_SIM_PRESSES, timeout=600)
    check_presses(json.loads(ws.out("tactile.presses", "results.json").read_text()),
                  press_data, "shadow.mcap")


def test_dry_run_writes_nothing(small_bag, press_data, tmp_path):
    ws = project_workspace(tmp_path / "ws")
    (tmp_path / "m.toml").write_text(fx.ros2_mapping(press_data.fingers))
    r = ws.mfm("ingest", str(small_bag), "--map", str(tmp_path / "m.toml"), "--dry-run")
    assert "8 contacts" in r.stdout and "dry run: nothing written" in r.stdout
    assert raw_files(ws.root) == []


def test_fit_rotation_against_scipy():
    from scipy.spatial.transform import Rotation

    from stages.tactile.presses import angle_deg, fit_rotation

    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 3))
    r_true = Rotation.random(random_state=4).as_matrix()
    b = a @ r_true.T + rng.normal(scale=0.05, size=a.shape)
    ours = fit_rotation(a, b)
    theirs, _ = Rotation.align_vectors(b, a)
    np.testing.assert_allclose(ours, theirs.as_matrix(), atol=1e-9)
    assert np.linalg.det(ours) == pytest.approx(1.0)
    u = np.array([[1.0, 0, 0], [0, 1.0, 0]])
    np.testing.assert_allclose(angle_deg(u, np.array([[0, 1.0, 0], [0, -1.0, 0]])), [90, 180])


def test_segment_analytic():
    from stages.ingest.segment import segment

    t = np.arange(1000) * 10_000_000
    x = np.zeros(1000)
    x[100:200] = 1.0            # one press
    x[300:305] = 1.0            # too short
    x[500:600] = 1.0            # two halves of one press, 50 ms apart: merged
    x[605:700] = 1.0
    x[250:260] = 0.4            # under the threshold, above the release: not a contact
    cs = segment(t, x, threshold=0.5, release=0.25, min_contact_s=0.2, min_gap_s=0.1,
                 tare_s=0.2, guard_s=0.05)
    assert [(c.start_ns, c.end_ns) for c in cs] == [(t[100], t[199]), (t[500], t[699])]
    assert cs[0].tare == (t[100] - 250_000_000, t[100] - 50_000_000)


def test_press_stage_without_recordings(tmp_path):
    ws = project_workspace(tmp_path / "ws")
    ws.mfm("run", "tactile.presses", "--set", "tactile.protocol.presses.presses=2", timeout=300)
    assert json.loads(ws.out("tactile.presses", "results.json").read_text())[
        "recordings"] == []
    # the simulated presses only: no lab table, no lab numbers
    rep = report_of(ws.out("tactile.presses", "results.json"))
    ((title, body),) = rep.sections
    assert [x[1].key for x in body if x[0] == "table"] == ["presses_sensor"]
    assert "presses" not in rep.numbers and set(rep.numbers["presses_sensor"]) == {
        "sim index", "sim middle", "sim thumb"}


# --- item 2: bad input, a clear error, nothing half written ------------------------------------


def ingest_fails(tmp_path: Path, srcs: list[Path], mapping: str, match: str) -> IngestError:
    mp = tmp_path / "bad.toml"
    mp.write_text(mapping)
    raw = tmp_path / "ws" / "data_raw"
    before = raw_files(tmp_path / "ws")
    with pytest.raises(IngestError, match=match) as e:
        ingest(srcs, mp, raw, tmp_path / "ws" / "tmp")
    assert raw_files(tmp_path / "ws") == before
    assert not list((tmp_path / "ws" / "tmp").glob("*")) if (tmp_path / "ws/tmp").exists() \
        else True
    return e.value


@pytest.fixture(scope="module")
def small_bag(press_data, tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    fx.ros2_presses(press_data, d / "bag")
    return d / "bag"


def test_missing_topic(small_bag, press_data, tmp_path):
    m = fx.ros2_mapping(press_data.fingers).replace("/nano17/wrench", "/ati/wrench")
    e = ingest_fails(tmp_path, [small_bag], m, r"topic /ati/wrench: missing")
    assert "/nano17/wrench" in str(e)       # says what the bag has


def test_missing_field(small_bag, press_data, tmp_path):
    m = fx.ros2_mapping(press_data.fingers).replace('pdc = "pressure"', 'pdc = "pdc_data"', 1)
    ingest_fails(tmp_path, [small_bag], m, r"/hand/ff/tactile: no field 'pdc_data'")


def test_wrong_electrode_count(press_data, tmp_path):
    import dataclasses

    p = dataclasses.replace(press_data, electrodes={
        f: v[:, :18] for f, v in press_data.electrodes.items()})
    fx.ros2_presses(p, tmp_path / "bag18")
    ingest_fails(tmp_path, [tmp_path / "bag18"], fx.ros2_mapping(p.fingers),
                 r"'electrode_values': expected 19 values per message, got 18 values")


def test_type_without_definition(press_data, tmp_path):
    fx.ros2_presses(press_data, tmp_path / "v8", storage="sqlite3")
    fx.drop_definition(tmp_path / "v8", "lab_msgs/msg/Fingertip")
    ingest_fails(tmp_path, [tmp_path / "v8"], fx.ros2_mapping(press_data.fingers),
                 r"lab_msgs/msg/Fingertip has no definition.*\[types\]")
    (tmp_path / "Fingertip.msg").write_text(fx.FINGERTIP)
    m = fx.ros2_mapping(press_data.fingers).replace(
        'kind = "bag"', 'kind = "bag"\ntypes = { "lab_msgs/msg/Fingertip" = "Fingertip.msg" }')
    (tmp_path / "ok.toml").write_text(m)
    (res,) = ingest([tmp_path / "v8"], tmp_path / "ok.toml", tmp_path / "ok/data_raw",
                    tmp_path / "ok/tmp")
    assert res["contacts"] == 8


def tables(tmp_path: Path, p: fx.Presses, edit=None) -> Path:
    d = tmp_path / "tables"
    fx.table_presses(p, d)
    if edit:
        edit(d)
    return d


def _edit_line(path: Path, row: int, col: int, value: str, sep: str = ",") -> None:
    lines = path.read_text().splitlines()
    cells = lines[row].split(sep)
    cells[col] = value
    lines[row] = sep.join(cells)
    path.write_text("\n".join(lines) + "\n")


def test_table_faults(three_fingers, tmp_path):
    m = fx.table_mapping(three_fingers.fingers)
    ok = tables(tmp_path, three_fingers)
    ingest_fails(tmp_path, [ok], m.replace('"Fx", "Fy", "Fz"', '"Fx", "Fy", "F_z"'),
                 r"force.txt: wrench.force: missing column 'F_z' \(the table has Fx, Fy, Fz\)")
    ingest_fails(tmp_path, [ok], m.replace('electrodes = "mf_e{k}"', 'electrodes = "1:18"'),
                 r"biotac mf: electrodes: expected 19 columns, got 18")


@pytest.mark.parametrize("fault,match", [
    ("nan", r"biotac.csv, row 41: electrodes ff_e3 is NaN or missing"),
    ("saturated", r"biotac.csv, row 41: electrodes ff_e3 is saturated \(at the rail 0 or 4095\)"),
    ("out_of_range", r"biotac.csv, row 41: electrodes ff_e3 is outside the 12-bit counts"),
    ("force_nan", r"force.txt, row 11: NaN or missing force/torque"),
    ("rows", r"force.txt: 1229 rows, but biotac.csv has 1230: the rows do not match"),
    ("text", r"biotac.csv: row 41: 'x' is not a number"),
])
def test_bad_table_values(three_fingers, tmp_path, fault, match):
    def edit(d: Path) -> None:
        if fault in ("nan", "saturated", "out_of_range", "text"):
            _edit_line(d / "biotac.csv", 40, 2, {"nan": "", "saturated": "4095",
                                                   "out_of_range": "5000", "text": "x"}[fault])
        elif fault == "force_nan":
            _edit_line(d / "force.txt", 10, 1, "nan", sep=" ")
        else:
            lines = (d / "force.txt").read_text().splitlines()
            (d / "force.txt").write_text("\n".join(lines[:-1]) + "\n")

    d = tables(tmp_path, three_fingers, edit)
    ingest_fails(tmp_path, [d], fx.table_mapping(three_fingers.fingers), match)


@pytest.mark.parametrize("fault,match", [
    ("backwards", r"biotac.csv, row 6: time does not increase \(2.030000 s, then 2.020000 s"),
    ("missing", r"biotac.csv: row 6: missing time \(column 't'\)"),
    ("no_column", r"missing time column 't'"),
])
def test_bad_table_times(three_fingers, tmp_path, fault, match):
    def edit(d: Path) -> None:
        for name in ("biotac.csv", "force.txt"):
            sep = "," if name.endswith(".csv") else " "
            lines = (d / name).read_text().splitlines()
            if fault == "no_column" and name == "biotac.csv":
                continue
            out = [lines[0] + sep + "t"]
            for i, ln in enumerate(lines[1:]):
                t = 2.0 + 0.01 * i
                cell = f"{t:.2f}"
                if name == "biotac.csv" and i == 4:
                    cell = {"backwards": "2.02", "missing": ""}.get(fault, cell)
                out.append(ln + sep + cell)
            (d / name).write_text("\n".join(out) + "\n")

    d = tables(tmp_path, three_fingers, edit)
    m = fx.table_mapping(three_fingers.fingers).replace(
        "rate_hz = 100.0\nstart_s = 2.0", 'column = "t"')
    ingest_fails(tmp_path, [d], m, match)


def test_nothing_half_written(press_data, small_bag, tmp_path):
    """Two sources, the second bad: neither is kept; an existing raw log is never replaced."""
    import dataclasses

    bad = dataclasses.replace(press_data, pdc={f: np.where(np.arange(len(v)) == 77, 4095, v)
                                               for f, v in press_data.pdc.items()})
    fx.ros2_presses(bad, tmp_path / "bad")
    e = ingest_fails(tmp_path, [small_bag, tmp_path / "bad"], fx.ros2_mapping(
        press_data.fingers), r"topic /hand/ff/tactile, t=2.770 s: pdc is saturated")
    assert "bad" in str(e)
    mp = tmp_path / "ok.toml"
    mp.write_text(fx.ros2_mapping(press_data.fingers))
    raw = tmp_path / "ws" / "data_raw"
    ingest([small_bag], mp, raw, tmp_path / "ws/tmp")
    out = raw / "tactile/presses/bag.mcap"
    before = out.read_bytes()
    with pytest.raises(IngestError, match="exists already"):
        ingest([small_bag], mp, raw, tmp_path / "ws/tmp")
    assert out.read_bytes() == before


@pytest.mark.parametrize("edit,match", [
    (lambda m: m.replace('sign = "applied"', 'sign = "pushing"'),
     r"wrench.sign = 'pushing': expected one of 'applied', 'reaction'"),
    (lambda m: m.replace("threshold = 0.3", "treshold = 0.3"),
     r"\[trials\]: unknown key\(s\) treshold"),
    (lambda m: m.replace('from = "force"', 'from = "events"'),
     r"a press recording is segmented from its signal"),
    (lambda m: m + '\n[wrench2]\nx = 1\n', r"top level\]: unknown key\(s\) wrench2"),
    (lambda m: "kind = [", r"not valid TOML"),
])
def test_mapping_faults(press_data, tmp_path, edit, match):
    p = tmp_path / "m.toml"
    p.write_text(edit(fx.ros2_mapping(press_data.fingers)))
    with pytest.raises(IngestError, match=match) as e:
        load_mapping(p)
    assert str(p) in str(e.value)


def test_rotation_must_be_proper(tmp_path):
    m = fx.ROS1_MAPPING.replace("[0.0, 0.0, 1.0]]", "[0.0, 0.0, -1.0]]")
    p = tmp_path / "m.toml"
    p.write_text(m)
    with pytest.raises(IngestError, match="a proper rotation"):
        load_mapping(p)


def test_cli_error_is_named_and_writes_nothing(small_bag, press_data, tmp_path):
    ws = project_workspace(tmp_path / "ws")
    mp = tmp_path / "m.toml"
    mp.write_text(fx.ros2_mapping(press_data.fingers).replace("/nano17/wrench", "/nope"))
    r = ws.mfm("ingest", str(small_bag), "--map", str(mp), check=False)
    assert r.returncode == 2
    assert "topic /nope: missing" in r.stderr and "nothing was written" in r.stderr
    assert "Traceback" not in r.stderr
    assert raw_files(ws.root) == []
