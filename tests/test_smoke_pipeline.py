"""The whole pipeline in the smoke profile, end to end, then `mfm verify` on it."""

from conftest import SHARED, project_workspace

CHECKPOINT = SHARED / "reference" / "icra19"


def test_smoke_pipeline_runs_and_verifies(tmp_path):
    ws = project_workspace(tmp_path / "smoke")
    ws.mfm("run", "--profile", "smoke", "--jobs", "1", "--set",
           f'tactile.force_benchmark.checkpoint="{CHECKPOINT}"', timeout=900)
    assert ws.mfm("status").returncode == 0
    r = ws.mfm("verify", timeout=900)
    assert "verify: all outputs identical" in r.stdout
    lock = ws.lock()
    expected = {"tactile.record@ch2", "tactile.record@ch3", "tactile.hmm@ch2",
                "tactile.evaluate@ch3", "tactile.force_benchmark@ch3"}
    assert expected <= set(lock["stages"])
    bench = lock["stages"]["tactile.force_benchmark@ch3"]["metrics"]
    assert bench["pretrained"] == ("used" if (CHECKPOINT / "model.ckpt.index").exists()
                                   else "missing")
