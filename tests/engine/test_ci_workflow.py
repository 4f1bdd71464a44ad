"""The CI check a lab can copy (issue 32, item 4): .github/workflows/reproduce.yml passes
actionlint, and its steps (.ci/reproduce) run against a smoke workspace pushed to a local
folder: a second clone pulls, the dry run plans restores only, the run restores everything,
status is green and verify passes."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO, SMOKE_ARGS, project_workspace

WORKFLOWS = sorted((REPO / ".github" / "workflows").glob("*.yml"))


def _actionlint() -> str:
    exe = shutil.which("actionlint") or str(Path(sys.executable).with_name("actionlint"))
    if not Path(exe).exists():
        if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
            pytest.fail("actionlint is not installed (the dev extras install it)")
        pytest.skip("actionlint is not installed (pip install -e '.[dev]')")
    return exe


def test_the_workflow_passes_actionlint():
    assert WORKFLOWS, "no workflow in .github/workflows"
    r = subprocess.run([_actionlint(), "-color=false", *map(str, WORKFLOWS)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_the_workflow_runs_the_reproduce_script():
    text = (REPO / ".github" / "workflows" / "reproduce.yml").read_text()
    for step in ("make setup", ".ci/reproduce", "mfm push", "actions/cache/restore",
                 "upload-artifact"):
        assert step in text, step


def test_the_reproduce_script_on_a_pushed_smoke_workspace(smoke, tmp_path):
    remote = tmp_path / "share"
    smoke.mfm("push", str(remote), timeout=600)
    clone = project_workspace(tmp_path / "clone")   # a fresh checkout: no data_raw, no cache
    env = {**os.environ, "PYTHONPATH": str(REPO), "WORKSPACE": str(clone.root),
           "REMOTE": str(remote), "PROFILE": "smoke", "MFM": f"{sys.executable} -m pipeline",
           "MFM_ARGS": " ".join(f"'{a}'" for a in SMOKE_ARGS[2:]),
           "VERIFY": "tactile.trials@ch3 tactile.labels@ch3 dlo.stability",
           "EXPECT_RESTORE_ONLY": "1"}
    r = subprocess.run([str(REPO / ".ci" / "reproduce")], capture_output=True, text=True,
                       env=env, timeout=1200)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    plan = out.split("== the plan")[1].split("== the run")[0]
    assert "would restore" in plan and "would run" not in plan, plan
    run = out.split("== the run")[1].split("== the gate")[0]
    table = run[run.index("stage "):].splitlines()[1:-1]
    assert table and all(ln.split()[1] in ("restored", "frozen") for ln in table), run
    assert "stages up to date" in out.split("== the gate")[1] and "all " in \
        out.split("== the gate")[1]
    assert "verify: all outputs identical" in out
