"""A clone handed to a lab has no ../shared: every test that needs the licensed checkpoint must
skip there, by name, and never error (a module-scoped fixture that read the checkpoint before
the skip once made a bare clone's `make test` red). Under CI=true the same tests fail instead
(conftest.require_checkpoint, tested in test_force_net.py)."""

from __future__ import annotations

import os
import re
import subprocess
import sys

from conftest import REPO


def test_a_bare_clone_skips_every_checkpoint_test_by_name(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env |= {"MFM_SHARED": str(tmp_path / "no-shared"), "PYTHONPATH": str(REPO / "tests")}
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "bare_clone", "-p",
                        "no:cacheprovider", str(REPO / "tests")], cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out
    summary = out.strip().splitlines()[-1]
    assert "error" not in summary and "failed" not in summary and "passed" not in summary, out
    skipped = int(re.search(r"(\d+) skipped", summary).group(1))
    assert skipped >= 8, out        # test_force_net, the press fixtures and stage tests
    reasons = [ln for ln in out.splitlines() if ln.startswith("SKIPPED")]
    assert reasons and all("the reference checkpoint is not in" in ln and "no-shared" in ln
                           for ln in reasons), out


def test_checkpoint_tests_go_through_the_fixture():
    """The check above finds a test by its ``checkpoint`` fixture: a test reaching ../shared
    another way would escape it."""
    for path in sorted((REPO / "tests").rglob("*.py")):
        if path.name in ("conftest.py", "test_bare_clone.py"):
            continue
        text = path.read_text()
        calls = re.findall(r"^\s*(?:conftest\.)?require_checkpoint\(\)", text, re.M)
        assert path.name == "test_force_net.py" or not calls, path.name  # it tests the rule
        assert not re.search(r"\bSHARED\b", text), f"{path.name}: use the checkpoint fixture"


def test_a_missing_required_import_skips_here_and_fails_in_ci(monkeypatch):
    import pytest
    from conftest import require

    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="no_such_module_mfm is not installed, and "
                                                    "CI must have it"):
        require("no_such_module_mfm")
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception):
        require("no_such_module_mfm")
    assert require("json").dumps([1]) == "[1]"
