"""The whole pipeline in the smoke profile, end to end, then `mfm verify` on it."""

from conftest import project_workspace


def test_smoke_pipeline_runs_and_verifies(tmp_path):
    ws = project_workspace(tmp_path / "smoke")
    ws.mfm("run", "--profile", "smoke", "--jobs", "1", timeout=900)
    assert ws.mfm("status").returncode == 0
    r = ws.mfm("verify", timeout=900)
    assert "verify: all outputs identical" in r.stdout
    lock = ws.lock()
    assert {"tactile.record@ch2", "tactile.record@ch3"} <= set(lock["stages"])
