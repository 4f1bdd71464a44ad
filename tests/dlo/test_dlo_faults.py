"""Fault injection on the DLO logs: a damaged, cut, lying or missing controller run is a named
error, nothing current is replaced, status tells the truth, and putting it back recovers."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from conftest import (
    SMOKE_ARGS,
    Workspace,
    copy_workspace,
    outputs_of,
    replace_raw,
    rewrite_mcap,
    stretch_time,
)


@pytest.fixture(scope="module")
def dlo_ws(smoke, tmp_path_factory):
    """A copy of the smoke workspace; each test restores what it damages."""
    return copy_workspace(smoke, tmp_path_factory.mktemp("faults") / "ws")


# -- DLO logs ------------------------------------------------------------------------------------


def _dlo_fault(ws: Workspace, rel: str, damage, expect: str, tmp_path: Path):
    """Damage one DLO log; the run must fail naming it, keep every current output, tell the
    truth in status, and recover once the file is put back."""
    path = ws.root / "data_raw" / rel
    before = {s: outputs_of(ws, s) for s in ("dlo.analysis", "report")}
    lock_before = ws.lock()["stages"]["dlo.analysis"]["key"]
    original = path.read_bytes()
    damaged = tmp_path / "damaged.mcap"
    damage(path, damaged)
    replace_raw(path, damaged.read_bytes())
    try:
        r = ws.mfm("run", *SMOKE_ARGS, check=False, timeout=600)
        assert r.returncode == 1, r.stderr
        assert path.name in r.stderr and expect in r.stderr, r.stderr
        assert "Traceback" not in r.stderr
        assert {s: outputs_of(ws, s) for s in before} == before       # nothing good replaced
        assert ws.lock()["stages"]["dlo.analysis"]["key"] == lock_before
        st = ws.mfm("status", check=False)
        assert st.returncode == 1
        assert f"{rel} changed" in st.stdout and "dlo.analysis: input dlo.record@" in st.stdout
    finally:
        replace_raw(path, original)
    assert ws.mfm("status").returncode == 0                           # put back: all current
    r = ws.mfm("run", *SMOKE_ARGS)
    assert " ran" not in r.stdout.splitlines()[-1], r.stdout           # nothing recomputed
    assert ws.lock()["stages"][f"dlo.record@{rel.split('/')[1]}"]["key"] is not None


def test_dlo_truncated_log(dlo_ws, tmp_path):
    def cut(src, dst):
        dst.write_bytes(src.read_bytes()[: src.stat().st_size // 2])

    _dlo_fault(dlo_ws, "dlo/post/ft-rope.mcap", cut, "file truncated at byte", tmp_path)


def test_dlo_flipped_byte_in_a_chunk(dlo_ws, tmp_path):
    from mcap.reader import make_reader

    def flip(src, dst):
        data = bytearray(src.read_bytes())
        with open(src, "rb") as f:
            c = make_reader(f).get_summary().chunk_indexes[1]
        data[c.chunk_start_offset + c.chunk_length // 2] ^= 0xFF
        dst.write_bytes(bytes(data))

    _dlo_fault(dlo_ws, "dlo/post/fvt-fishing_line.mcap", flip, "corrupt chunk", tmp_path)


def test_dlo_cleat_run_without_its_phase_markers(dlo_ws, tmp_path):
    def drop(src, dst):
        rewrite_mcap(src, dst, lambda topic, t, p: p, drop_topics=("/dlo/phase",))

    _dlo_fault(dlo_ws, "dlo/cleat/fvt-rope.mcap", drop, "no /dlo/phase markers", tmp_path)


def test_dlo_nan_force_and_time_going_backwards(dlo_ws, tmp_path):
    import struct

    from stages.logs.reader import _aligned, _header_end

    def nan(src, dst):
        seen = []

        def edit(topic, t, p):
            if topic == "/dlo/control":
                seen.append(t)
                if len(seen) == 700:  # TensionControl: header, 2 flag bytes, then force.x
                    off = _aligned(_header_end(p) + 2, 8)
                    return p[:off] + struct.pack("<d", float("nan")) + p[off + 8:]
            return p
        rewrite_mcap(src, dst, edit)

    _dlo_fault(dlo_ws, "dlo/post/fvt-rope.mcap", nan, "non-finite force", tmp_path)

    def backwards(src, dst):
        n = [0]

        def edit(topic, t, p):
            if topic == "/dlo/control":
                n[0] += 1
                if n[0] == 900:
                    return (t - 10_000_000, p)   # this step logged 10 ms too early
            return p
        rewrite_mcap(src, dst, edit)

    _dlo_fault(dlo_ws, "dlo/post/ft-fishing_line.mcap", backwards, "out of order", tmp_path)


def test_dlo_quarantine_leaves_the_bad_run_out_and_says_so(dlo_ws, tmp_path):
    ws = copy_workspace(dlo_ws, tmp_path / "q")
    path = ws.root / "data_raw" / "dlo" / "post" / "ft-fishing_line.mcap"
    replace_raw(path, path.read_bytes()[:-5000])
    ws.mfm("run", *SMOKE_ARGS, "--set", 'dlo.analysis.on_bad_run="quarantine"', timeout=600)
    view = ws.root / "artifacts" / "dlo.analysis"
    table = json.loads((view / "table41.json").read_text())
    q = json.loads((view / "quarantined.json").read_text())
    assert "ft-fishing_line" not in table and len(table) == 3
    assert [x["run"] for x in q] == ["ft-fishing_line"] and "truncated" in q[0]["reason"]
    assert str(ws.root) not in (view / "quarantined.json").read_text()
    md = (ws.root / "artifacts" / "report" / "index.md").read_text()
    assert "quarantined: file truncated" in md
    # dlo.stability needs the FT rope run's gains: damaged, it fails by name (no quarantine)
    rope = ws.root / "data_raw" / "dlo" / "post" / "ft-rope.mcap"
    replace_raw(rope, rope.read_bytes()[:-5000])
    r = ws.mfm("run", *SMOKE_ARGS, "--set", 'dlo.analysis.on_bad_run="quarantine"',
               check=False, timeout=600)
    assert r.returncode == 1 and "stage dlo.stability failed: LogError:" in r.stderr
    assert "ft-rope.mcap: file truncated" in r.stderr and "Traceback" not in r.stderr


def test_dlo_stability_names_a_log_without_joint_states(dlo_ws, tmp_path):
    """4.4.3's Jacobians come from the logged joint angles: a run without them fails by name."""
    ws = copy_workspace(dlo_ws, tmp_path / "j")
    path = ws.root / "data_raw" / "dlo" / "post" / "ft-rope.mcap"
    stripped = tmp_path / "stripped.mcap"
    rewrite_mcap(path, stripped, lambda topic, t, p: p, drop_topics=("/wam/joint_states",))
    replace_raw(path, stripped.read_bytes())
    r = ws.mfm("run", *SMOKE_ARGS, check=False, timeout=600)
    # dlo.analysis reads them for its joint-limit diagnostics and fails first, by name
    assert r.returncode == 1 and "stage dlo.analysis failed" in r.stderr, r.stderr
    assert "ft-rope.mcap" in r.stderr and "no /wam/joint_states topic" in r.stderr
    assert "Traceback" not in r.stderr
    # quarantined there, the run is still refused by dlo.stability: the rope is 4.4.3's case
    r = ws.mfm("run", *SMOKE_ARGS, "--set", 'dlo.analysis.on_bad_run="quarantine"',
               check=False, timeout=600)
    assert r.returncode == 1 and "stage dlo.stability failed: LogError:" in r.stderr, r.stderr
    assert "ft-rope.mcap" in r.stderr and "no /wam/joint_states topic" in r.stderr
    assert "Traceback" not in r.stderr


def test_dlo_missing_expected_run(dlo_ws, tmp_path):
    ws = copy_workspace(dlo_ws, tmp_path / "m")
    (ws.root / "data_raw" / "dlo" / "post" / "fvt-rope.mcap").unlink()
    r = ws.mfm("run", "dlo.analysis", "--profile", "smoke", "--set",
               'dlo.record.source="files"', check=False)
    assert r.returncode == 1 and "fvt-rope.mcap: missing" in r.stderr


def test_dlo_stamps_at_another_rate_than_the_metadata_says(dlo_ws, tmp_path):
    """Stamps spaced for 250 Hz under control_hz = 500: every rise time would double."""
    def slow(src, dst):
        rewrite_mcap(src, dst, stretch_time(2.0))

    _dlo_fault(dlo_ws, "dlo/post/ft-rope.mcap", slow, "the control steps are 4.000 ms apart "
               "(250.0 Hz), but the run's metadata says control_hz = 500", tmp_path)


@pytest.mark.parametrize("meta, expect", [
    ({"control_hz": 250}, "(500.0 Hz), but the run's metadata says control_hz = 250"),
    ({"duration_s": 20.0}, "but the run's metadata says duration_s = 20.0"),
    ({"task": "cleat"}, "the run's metadata says task = 'cleat', but it lies in "
                        "data_raw/dlo/post/"),
    ({"controller": "FVT"}, "the run's metadata says controller = 'FVT', but the file is "
                            "named for 'ft'"),
])
def test_dlo_metadata_that_contradicts_the_run(dlo_ws, tmp_path, meta, expect):
    def lie(src, dst):
        rewrite_mcap(src, dst, lambda topic, t, p: p, metadata={"run": meta})

    _dlo_fault(dlo_ws, "dlo/post/ft-rope.mcap", lie, expect, tmp_path)


def test_cleat_metadata_at_another_rate(dlo_ws, tmp_path):
    """The cleat's "FVT active 9.0 of 10.4 s" counts steps at the stated rate."""
    def lie(src, dst):
        rewrite_mcap(src, dst, lambda topic, t, p: p, metadata={"run": {"control_hz": 1000}})

    _dlo_fault(dlo_ws, "dlo/cleat/fvt-rope.mcap", lie, "but the run's metadata says "
               "control_hz = 1000", tmp_path)
