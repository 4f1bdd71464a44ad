"""constraints.txt pins what `make` installs. pyproject's ranges say what the code works with; the
pins say what the smoke manifest, the run-cache and the published report were made with. Without
them a fresh machine took pyarrow 27.0.0 the day it was released, its Parquet bytes differed from
26.0.1's, and CI's smoke run matched the manifest in none of the 16 stages that write a table."""

from __future__ import annotations

import re
import subprocess
import tomllib
from importlib import metadata

import pytest
from conftest import REPO
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name
from packaging.version import Version

from pipeline.lockfile import OUTPUT_PACKAGES


def _pins() -> dict[str, Version]:
    pins = {}
    for n, line in enumerate((REPO / "constraints.txt").read_text().splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        m = re.fullmatch(r"([A-Za-z0-9_.\-]+)==([^\s;]+)", line)
        assert m, f"constraints.txt line {n}: {line!r} is not NAME==VERSION"
        name = canonicalize_name(m.group(1))
        assert name not in pins, f"constraints.txt line {n}: {name} pinned twice"
        pins[name] = Version(m.group(2))
    return pins


def _declared() -> list[Requirement]:
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        reqs += extra
    return [Requirement(r) for r in reqs]


def test_every_declared_dependency_is_pinned_inside_its_range():
    pins = _pins()
    for req in _declared():
        name = canonicalize_name(req.name)
        assert name in pins, f"pyproject.toml declares {req}, constraints.txt pins no {name}"
        assert req.specifier.contains(pins[name], prereleases=True), (
            f"constraints.txt pins {name}=={pins[name]}, outside pyproject.toml's {req}")
        for extra in req.extras:            # dask[distributed]: what the extra pulls in
            assert canonicalize_name(extra) in pins, f"{req}: extra {extra} is not pinned"


def test_the_makefile_installs_every_package_under_the_pins():
    text = (REPO / "Makefile").read_text()
    assert re.search(r"^PIN\s*:=\s*-c constraints\.txt$", text, re.M)
    pip = re.compile(r"pip install(?! --quiet --upgrade pip)")
    installs = [ln for ln in text.splitlines() if pip.search(ln)]
    assert installs and all("$(PIN)" in ln for ln in installs), installs
    for stamp in ("$(RUNTIME_STAMP):", "$(DEV_STAMP):"):     # a changed pin reinstalls
        rule = next(ln for ln in text.splitlines() if ln.startswith(stamp))
        assert "constraints.txt" in rule, rule


def _dry_setup(*args: str) -> list[str]:
    r = subprocess.run(["make", "-n", "-B", "-C", str(REPO), ".venv/.mfm-runtime", *args],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    return [ln for ln in r.stdout.splitlines() if "pip install" in ln and "--upgrade pip" not in ln]


def test_torch_index_reaches_only_the_torch_install():
    """`make setup TORCH_INDEX=...` (the GitHub workflow: PyPI's Linux torch is the CUDA build)
    adds that index to torch's install alone; without it no index is named."""
    index = "https://download.pytorch.org/whl/cpu"
    torch_line, project_line = _dry_setup(f"TORCH_INDEX={index}")
    assert f"--extra-index-url {index}" in torch_line and "torch==" in torch_line, torch_line
    assert "index-url" not in project_line, project_line
    assert all("index-url" not in ln for ln in _dry_setup())
    workflow = (REPO / ".github" / "workflows" / "reproduce.yml").read_text()
    assert f"make setup TORCH_INDEX={index}" in workflow


def test_the_packages_that_write_bytes_are_installed_at_their_pins():
    """The venv the suite runs in holds the pinned versions of everything that can change an
    output's bytes; a stale venv is named here rather than as a manifest mismatch."""
    pins = _pins()
    stale = []
    for dist in OUTPUT_PACKAGES:
        want = pins.get(canonicalize_name(dist))
        assert want is not None, f"constraints.txt pins no {dist}"
        have = Version(metadata.version(dist))
        if Version(have.public) != want:      # torch 2.13.0+cpu is the pin 2.13.0
            stale.append(f"{dist} {have} (pinned {want})")
    if stale:
        pytest.fail("this venv is not constraints.txt's: " + "; ".join(stale)
                    + "; reinstall it: make clean-venv test")


def test_a_manifest_mismatch_names_the_package_that_moved():
    """A lock made with another pyarrow than the manifest's entry: the drift says which."""
    import smoke_manifest as sm

    doc = sm.load()
    kind = next(iter(doc["kinds"]))
    made = doc["kinds"][kind]["packages"]
    env = {**made, "pyarrow": "27.0.0", "cpu": "x"}
    lock = {"stages": {"a": {"env": env, "outputs_hash": "0" * 64}}}
    assert sm.drift(lock, kind) == [f"pyarrow {made['pyarrow']} -> 27.0.0"]
    same = {"stages": {"a": {"env": {**made, "cpu": "x"}}}}
    assert sm.drift(same, kind) == []
    assert sm.drift(lock, "a kind the manifest does not hold") == []


def test_verify_says_which_package_versions_differ_from_the_lock():
    """An old lock records no pyarrow; a lock of another venv another one: both are said."""
    from pipeline.verify import _env_diff

    assert _env_diff({"numpy": "2.4.6", "pyarrow": "26.0.1"},
                     {"numpy": "2.4.6", "pyarrow": "27.0.0"}) == [
        "pyarrow: recorded '26.0.1', now '27.0.0'"]
    assert _env_diff({"numpy": "2.4.6"}, {"numpy": "2.4.6", "scipy": "1.17.1"}) == [
        "scipy: not recorded, now '1.17.1'"]
    assert _env_diff({"rosbags": "0.11.9"}, {}) == ["rosbags: recorded '0.11.9', not installed now"]
